"""Integration schemes for one shooting interval with constant input.

Each scheme is a small frozen object (a strategy): the transcription asks it for the
state at the end of an interval of length ``h`` from ``x`` under constant ``u``. Explicit
schemes return an expression; collocation adds its own variables and equalities, which the
transcription appends to the NLP.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

from robotmpc._validation import integer_count, is_number
from robotmpc.errors import ConfigError

__all__ = [
    "RK4",
    "Collocation",
    "ExplicitEuler",
    "Heun",
    "Integrator",
    "IntervalModel",
    "integrator_from_name",
]


@dataclass(frozen=True)
class IntervalModel:
    """What one interval adds to the NLP.

    Attributes
    ----------
    x_end: expression of the state at the interval's end, 4x1.
    variables: extra decision variables (column, possibly empty).
    equalities: expressions that must vanish (column, possibly empty).
    variable_guess: expression of a guess for ``variables`` from the interval's
        start and end state guesses, as a function ``(x_start, x_end) -> column``.
    """

    x_end: Any
    variables: Any
    equalities: Any
    variable_guess: ca.Function | None = None


class Integrator(ABC):
    """A one-interval integration scheme with piecewise-constant input."""

    name: str = "integrator"

    @abstractmethod
    def interval(self, f: ca.Function, x: Any, u: Any, h: Any, tag: str) -> IntervalModel:
        """The interval's contribution; ``tag`` names its extra symbols uniquely."""

    @property
    @abstractmethod
    def order(self) -> int:
        """The scheme's order of accuracy in h (global error O(h^order))."""

    @property
    @abstractmethod
    def is_explicit(self) -> bool:
        """True when an interval adds no decision variables (its end state is an expression)."""

    def step_function(self, f: ca.Function, h: float) -> ca.Function:
        """A numeric one-step map ``F(x, u) -> x(h)``; implicit schemes solve by Newton."""
        x = ca.SX.sym("x", f.size1_in(0))
        u = ca.SX.sym("u", f.size1_in(1))
        model = self.interval(f, x, u, h, "step")
        if model.variables.numel() == 0:
            return ca.Function("F", [x, u], [model.x_end], ["x", "u"], ["x_next"])
        residual = ca.Function("residual", [model.variables, ca.vertcat(x, u)], [model.equalities])
        solver = ca.rootfinder("solve_stages", "newton", residual, {"abstol": 1e-13})
        xs = ca.MX.sym("x", f.size1_in(0))
        us = ca.MX.sym("u", f.size1_in(1))
        assert model.variable_guess is not None
        stages = solver(model.variable_guess(xs, xs), ca.vertcat(xs, us))
        x_end = ca.Function("x_end", [model.variables, x, u], [model.x_end])(stages, xs, us)
        return ca.Function("F", [xs, us], [x_end], ["x", "u"], ["x_next"])


def _check_substeps(substeps: int) -> int:
    """An integer >= 1 (numpy integers too); each substep is one more step in the expression
    graph of every interval, so the substeps are bounded like intervals (``robotmpc.limits``)."""
    return integer_count(substeps, "substeps", limit="intervals")


@dataclass(frozen=True)
class _ExplicitScheme(Integrator):
    substeps: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "substeps", _check_substeps(self.substeps))

    @property
    def is_explicit(self) -> bool:
        return True

    @abstractmethod
    def _step(self, f: ca.Function, x: Any, u: Any, h: Any) -> Any: ...

    def interval(self, f: ca.Function, x: Any, u: Any, h: Any, tag: str) -> IntervalModel:
        dt = h / self.substeps
        for _ in range(self.substeps):
            x = self._step(f, x, u, dt)
        empty = ca.SX(0, 1)
        return IntervalModel(x_end=x, variables=empty, equalities=empty)


@dataclass(frozen=True)
class ExplicitEuler(_ExplicitScheme):
    """Explicit Euler, order 1."""

    name: str = field(default="euler", init=False)

    @property
    def order(self) -> int:
        return 1

    def _step(self, f: ca.Function, x: Any, u: Any, h: Any) -> Any:
        return x + h * f(x, u)


@dataclass(frozen=True)
class Heun(_ExplicitScheme):
    """Heun's method (explicit trapezoid), order 2."""

    name: str = field(default="heun", init=False)

    @property
    def order(self) -> int:
        return 2

    def _step(self, f: ca.Function, x: Any, u: Any, h: Any) -> Any:
        k1 = f(x, u)
        k2 = f(x + h * k1, u)
        return x + h / 2 * (k1 + k2)


@dataclass(frozen=True)
class RK4(_ExplicitScheme):
    """The classical fourth-order Runge-Kutta method."""

    name: str = field(default="rk4", init=False)

    @property
    def order(self) -> int:
        return 4

    def _step(self, f: ca.Function, x: Any, u: Any, h: Any) -> Any:
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass(frozen=True)
class Collocation(Integrator):
    """Direct collocation on Legendre or Radau points of a given degree.

    Legendre of degree d has order 2d, Radau order 2d - 1. The states at the collocation
    points are extra decision variables, tied to the dynamics by equalities.
    """

    degree: int = 3
    scheme: Literal["legendre", "radau"] = "legendre"
    name: str = field(default="collocation", init=False)

    def __post_init__(self) -> None:
        if not (
            is_number(self.degree) and isinstance(self.degree, (int, np.integer)) and 1 <= self.degree <= 9
        ):
            raise ConfigError(f"collocation `degree` must be an integer in 1..9, got {self.degree!r}")
        object.__setattr__(self, "degree", int(self.degree))
        if self.scheme not in ("legendre", "radau"):
            raise ConfigError(f"collocation `scheme` must be `legendre` or `radau`, got {self.scheme!r}")

    @property
    def is_explicit(self) -> bool:
        return False

    @property
    def order(self) -> int:
        return 2 * self.degree if self.scheme == "legendre" else 2 * self.degree - 1

    def _coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """C[j, r]: derivative of Lagrange basis j at point r; D[j]: basis j at tau = 1."""
        tau = np.concatenate([[0.0], ca.collocation_points(self.degree, self.scheme)])
        d = self.degree
        c = np.zeros((d + 1, d + 1))
        end = np.zeros(d + 1)
        for j in range(d + 1):
            basis = np.poly1d([1.0])
            for r in range(d + 1):
                if r != j:
                    basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
            end[j] = basis(1.0)
            derivative = np.polyder(basis)
            for r in range(d + 1):
                c[j, r] = derivative(tau[r])
        return c, end

    def interval(self, f: ca.Function, x: Any, u: Any, h: Any, tag: str) -> IntervalModel:
        c, end = self._coefficients()
        nx = f.size1_in(0)
        stages = [ca.SX.sym(f"xc_{tag}_{j}", nx) for j in range(1, self.degree + 1)]
        points = [x, *stages]
        equalities = []
        for r in range(1, self.degree + 1):
            slope = sum(c[j, r] * points[j] for j in range(self.degree + 1))
            equalities.append(h * f(points[r], u) - slope)
        x_end = sum(end[j] * points[j] for j in range(self.degree + 1))
        tau = ca.collocation_points(self.degree, self.scheme)
        xa = ca.SX.sym("xa", nx)
        xb = ca.SX.sym("xb", nx)
        guess = ca.Function("guess", [xa, xb], [ca.vertcat(*[xa + t * (xb - xa) for t in tau])])
        return IntervalModel(
            x_end=x_end,
            variables=ca.vertcat(*stages),
            equalities=ca.vertcat(*equalities),
            variable_guess=guess,
        )


INTEGRATOR_NAMES = ("euler", "heun", "rk4", "collocation")


def integrator_from_name(
    name: str, *, substeps: int = 1, degree: int = 3, scheme: str = "legendre"
) -> Integrator:
    """The integrator named in a config file or on the command line."""
    if name == "euler":
        return ExplicitEuler(substeps=substeps)
    if name == "heun":
        return Heun(substeps=substeps)
    if name == "rk4":
        return RK4(substeps=substeps)
    if name == "collocation":
        if scheme not in ("legendre", "radau"):
            raise ConfigError(f"collocation `scheme` must be `legendre` or `radau`, got {scheme!r}")
        return Collocation(degree=degree, scheme=scheme)  # type: ignore[arg-type]
    raise ConfigError(f"integrator must be one of {', '.join(INTEGRATOR_NAMES)}, got `{name}`")
