"""Optimal-control problems as frozen records, of any model.

A problem says *what* is to be solved: the model, start and target, horizon, cost, bounds
and (where the model offers them) guiding constraints. How it is discretised is a ``MultipleShooting`` transcription;
the ``OcpSolver`` built from both solves it any number of times.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from robotmpc._validation import broadcast_vector, integer_count, real_array, real_number, time_span
from robotmpc._validation import finite_vector as _vector
from robotmpc._validation import positive_number as _positive
from robotmpc.errors import ConfigError
from robotmpc.models.base import Model, offers_guide
from robotmpc.models.bounds import Bounds
from robotmpc.models.two_link import (
    REPORT_START,
    REPORT_TARGET,
    ArmParameters,
    GuidingConstraints,
    JointOrder,
    arm_model,
    as_model,
)

__all__ = [
    "GRID_TOL",
    "REPORT_START",
    "REPORT_TARGET",
    "TERMINAL_KINDS",
    "Bounds",
    "EllipsoidalTerminalSet",
    "ExactTerminal",
    "FixedTimeProblem",
    "GuidingConstraints",
    "JointOrder",
    "MinimumTimeProblem",
    "SoftTerminal",
    "StateConstraint",
    "TerminalCondition",
    "checked_constraints",
    "grid_count",
    "terminal_from_name",
    "whole_multiple",
]

GRID_TOL = 1e-9
"""Relative tolerance within which a time is a whole multiple of a grid step."""


def whole_multiple(value: float, unit: float) -> int | None:
    """value / unit if it is a whole number >= 1 (to a relative GRID_TOL), else None
    (also when the ratio is not finite)."""
    ratio = value / unit
    if not math.isfinite(ratio):
        return None
    nearest = round(ratio)
    return int(nearest) if nearest >= 1 and abs(ratio - nearest) <= GRID_TOL * max(1.0, ratio) else None


def grid_count(value: float, unit: float) -> int:
    """value / unit for a time already validated as a whole multiple of the grid step."""
    count = whole_multiple(value, unit)
    if count is None:
        raise ValueError(f"{value} is not a whole multiple of {unit}")
    return count


def _benchmark_model() -> Model:
    return arm_model(ArmParameters.benchmark())


def _interval_count(value: Any, name: str = "N") -> int:
    """An integer >= 1 within the limit of intervals (``robotmpc.limits``), refused before
    any symbol is made."""
    return integer_count(value, name, limit="intervals")


@dataclass(frozen=True)
class ExactTerminal:
    """The terminal state is a constraint: x(tf) = x_target."""


@dataclass(frozen=True)
class SoftTerminal:
    """The terminal error is penalised: weight * (x(tf) - x_target)' P (x(tf) - x_target).

    ``P`` is (nx, nx) symmetric positive semidefinite (the identity when omitted); the
    problem checks its size against the model.
    """

    weight: float = 1e7
    P: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        weight = real_number(self.weight, "weight", expected="a number >= 0")
        if not (math.isfinite(weight) and weight >= 0):
            raise ConfigError(f"terminal `weight` must be a finite number >= 0, got {weight}")
        object.__setattr__(self, "weight", weight)
        if self.P is not None:
            p = _square_matrix(self.P, "terminal `P`")
            if np.linalg.eigvalsh(p).min() < -1e-10 * max(1.0, float(np.abs(p).max())):
                raise ConfigError("terminal `P` must be positive semidefinite")
            object.__setattr__(self, "P", _as_rows(p))

    def matrix(self, nx: int) -> np.ndarray:
        """P as an (nx, nx) array (the identity when omitted)."""
        return np.eye(nx) if self.P is None else np.asarray(self.P, dtype=float)


TerminalCondition = ExactTerminal | SoftTerminal


def _exact(weight: float) -> TerminalCondition:
    return ExactTerminal()


def _soft(weight: float) -> TerminalCondition:
    return SoftTerminal(weight)


TERMINAL_KINDS: Mapping[str, Callable[[float], TerminalCondition]] = MappingProxyType(
    {"hard": _exact, "soft": _soft}
)
"""The terminal condition each name of the command line and study files builds, from a soft weight."""


def terminal_from_name(name: str, weight: float) -> TerminalCondition:
    """``hard`` (the exact terminal state) or ``soft`` (weight ``weight``); ConfigError otherwise."""
    kind = TERMINAL_KINDS.get(name)
    if kind is None:
        raise ConfigError(f"`terminal` must be one of {', '.join(TERMINAL_KINDS)}, got {name!r}")
    return kind(weight)


@dataclass(frozen=True)
class EllipsoidalTerminalSet:
    """The terminal constraint (x(tf) - x_target)' P (x(tf) - x_target) <= alpha.

    ``P`` is 4x4 symmetric positive definite, ``alpha`` > 0 (Chen and Allgower's Omega_alpha).
    """

    P: tuple[tuple[float, ...], ...]
    alpha: float

    def __post_init__(self) -> None:
        p = _square_matrix(self.P, "terminal set `P`")
        if np.linalg.eigvalsh(p).min() <= 0:
            raise ConfigError("terminal set `P` must be positive definite")
        object.__setattr__(self, "P", tuple(tuple(float(v) for v in row) for row in p))
        object.__setattr__(self, "alpha", _positive(self.alpha, "alpha"))

    @property
    def P_matrix(self) -> np.ndarray:
        """P as an (nx, nx) array."""
        return np.asarray(self.P, dtype=float)


def _square_matrix(value: Any, name: str, size: int | None = None) -> np.ndarray:
    """A finite, symmetric square matrix (of ``size`` rows when given)."""
    try:
        p = real_array(value, name)
    except ConfigError:
        raise ConfigError(f"{name} must be a square matrix of numbers, got {value!r}") from None
    if p.ndim != 2 or p.shape[0] != p.shape[1] or p.shape[0] == 0 or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be a finite square matrix, got shape {p.shape}")
    if size is not None and p.shape[0] != size:
        raise ConfigError(f"{name} must be {size}x{size} (the model's nx), got {p.shape}")
    if not np.allclose(p, p.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(f"{name} must be symmetric")
    return p


def _as_rows(matrix: np.ndarray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _input_weight(value: Any, nu: int) -> tuple[float, ...]:
    """R's diagonal: a scalar (every input) or nu values, each finite >= 0."""
    r = broadcast_vector(value, nu, "R")
    if min(r) < 0:
        raise ConfigError(f"`R` must be >= 0 (the diagonal of the input weight), got {list(r)}")
    return r


def _task_state(
    value: Any, default: tuple[float, ...] | None, nx: int, name: str, model: Model
) -> tuple[float, ...]:
    if value is None:
        if default is None:
            raise ConfigError(f"`{name}` is required: model `{model.name}` has no default")
        value = default
    return _vector(value, nx, name)


def _common_checks(problem: FixedTimeProblem | MinimumTimeProblem) -> Model:
    """Validate the fields both problem kinds share; returns the model."""
    model = as_model(problem.model)
    object.__setattr__(problem, "model", model)
    nx, nu = model.nx, model.nu
    object.__setattr__(problem, "x0", _task_state(problem.x0, model.default_start, nx, "x0", model))
    target = _task_state(problem.x_target, model.default_target, nx, "x_target", model)
    object.__setattr__(problem, "x_target", target)
    object.__setattr__(problem, "N", _interval_count(problem.N))
    object.__setattr__(problem, "R", _input_weight(problem.R, nu))
    if not isinstance(problem.terminal, (ExactTerminal, SoftTerminal)):
        raise ConfigError("`terminal` must be ExactTerminal() or SoftTerminal(weight, P)")
    if isinstance(problem.terminal, SoftTerminal) and problem.terminal.P is not None:
        _square_matrix(problem.terminal.P, "terminal `P`", nx)
    bounds = model.bounds if problem.bounds is None else problem.bounds
    if not isinstance(bounds, Bounds):
        raise ConfigError(f"`bounds` must be Bounds or None, got {type(bounds).__name__}")
    object.__setattr__(problem, "bounds", bounds.check_dimensions(nx, nu))
    if problem.guide is not None:
        if not isinstance(problem.guide, GuidingConstraints):
            raise ConfigError("`guide` must be GuidingConstraints or None")
        if not offers_guide(model):
            raise ConfigError(f"`guide`: model `{model.name}` offers no guiding constraints")
    _check_constraints(problem, nx)
    return model


@dataclass(frozen=True)
class StateConstraint:
    """A path constraint c(x, t) >= lower on the states.

    It holds at every node after the start (the start is the measured state) and at
    ``intermediate`` equally spaced points inside every interval, the state there taken by
    one RK4 step from the interval's start node under its input, so that a fast motion cannot
    pass through a thin obstacle between two nodes.

    Parameters
    ----------
    function: a CasADi ``Function`` (x[nx], t[1]) -> c[m], t the absolute time in s.
    lower: the margin(s), one value or m values, in c's units.
    intermediate: points per interval (>= 0, at most 20).
    names: the m rows' names (default c1..cm), for results and messages.
    """

    function: ca.Function
    lower: float | tuple[float, ...] = 0.0
    intermediate: int = 0
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        f = self.function
        if not isinstance(f, ca.Function) or f.n_in() != 2 or f.n_out() != 1:
            raise ConfigError("StateConstraint `function` must be a CasADi Function (x, t) -> c")
        if f.size2_in(0) != 1 or f.numel_in(1) != 1 or f.size2_out(0) != 1:
            raise ConfigError(
                "StateConstraint `function` must take a column x and a scalar t and return a column c"
            )
        m = f.size1_out(0)
        object.__setattr__(self, "lower", tuple(broadcast_vector(self.lower, m, "StateConstraint `lower`")))
        count = integer_count(self.intermediate, "StateConstraint `intermediate`", minimum=0)
        if count > 20:
            raise ConfigError(f"StateConstraint `intermediate` must be at most 20, got {count}")
        object.__setattr__(self, "intermediate", count)
        names = tuple(self.names) or tuple(f"c{i + 1}" for i in range(m))
        if len(names) != m or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"StateConstraint `names` must be {m} non-empty strings, got {self.names!r}")
        object.__setattr__(self, "names", names)

    @property
    def size(self) -> int:
        """Rows per point, m."""
        return int(self.function.size1_out(0))

    @property
    def margins(self) -> tuple[float, ...]:
        """``lower`` as m values."""
        lower = self.lower
        return tuple(lower) if isinstance(lower, tuple) else (float(lower),) * self.size


def checked_constraints(constraints: Any, nx: int, field: str = "constraints") -> tuple[StateConstraint, ...]:
    """``constraints`` as a tuple of ``StateConstraint`` that take nx states; a ``ConfigError``
    naming ``field`` otherwise."""
    if not isinstance(constraints, (tuple, list)) or not all(
        isinstance(c, StateConstraint) for c in constraints
    ):
        raise ConfigError(f"`{field}` must be a tuple of StateConstraint")
    for c in constraints:
        if c.function.size1_in(0) != nx:
            raise ConfigError(
                f"`{field}`: a StateConstraint `function` takes x of {c.function.size1_in(0)} states, "
                f"the model has {nx}"
            )
    return tuple(constraints)


def _check_constraints(problem: FixedTimeProblem | MinimumTimeProblem, nx: int) -> None:
    object.__setattr__(problem, "constraints", checked_constraints(problem.constraints, nx))


@dataclass(frozen=True)
class FixedTimeProblem:
    """A transfer with fixed end time: min integral u'Ru dt (+ terminal penalty).

    ``model`` gives the dimensions, the default bounds and, where it has them, the default
    start and target (the two-link arm's are the report's); ``ArmParameters`` are accepted
    for the two-link arm of that set. ``R`` is the input weight's diagonal, one value per
    input or one for all.

    With ``Q`` the stage cost also weights the state error, integral (x - x_target)' Q
    (x - x_target) dt by the trapezoidal rule on the grid (for regulation, Chen-Allgower);
    ``terminal_set`` adds the constraint x(tf) in an ellipsoid around the target;
    ``constraints`` are path constraints on the states (``StateConstraint``).

    The horizon is [t0, tf] in s, split into N equal intervals of piecewise-constant input.
    ``t0 > 0`` describes the tail of a shrinking-horizon MPC problem; guiding-constraint
    windows stay fractions of tf counted from 0.
    """

    model: Model = field(default_factory=_benchmark_model)
    x0: tuple[float, ...] = None  # type: ignore[assignment]
    x_target: tuple[float, ...] = None  # type: ignore[assignment]
    tf: float = 3.0
    N: int = 30
    R: float | tuple[float, ...] = 10.0
    terminal: TerminalCondition = field(default_factory=ExactTerminal)
    bounds: Bounds = None  # type: ignore[assignment]
    guide: GuidingConstraints | None = None
    t0: float = 0.0
    Q: tuple[tuple[float, ...], ...] | None = None
    terminal_set: EllipsoidalTerminalSet | None = None
    constraints: tuple[StateConstraint, ...] = ()

    def __post_init__(self) -> None:
        model = _common_checks(self)
        object.__setattr__(self, "tf", time_span(self.tf, "tf"))
        t0 = real_number(self.t0, "t0", expected=f"a number with 0 <= t0 < tf = {self.tf}")
        if not (math.isfinite(t0) and 0 <= t0 < self.tf):
            raise ConfigError(f"`t0` must satisfy 0 <= t0 < tf = {self.tf}, got {self.t0}")
        object.__setattr__(self, "t0", t0)
        if self.Q is not None:
            q = _square_matrix(self.Q, "`Q`", model.nx)
            if np.linalg.eigvalsh(q).min() < -1e-12 * max(1.0, float(np.abs(q).max())):
                raise ConfigError("`Q` must be positive semidefinite")
            object.__setattr__(self, "Q", _as_rows(q))
        if self.terminal_set is not None:
            if not isinstance(self.terminal_set, EllipsoidalTerminalSet):
                raise ConfigError("`terminal_set` must be an EllipsoidalTerminalSet or None")
            _square_matrix(self.terminal_set.P, "terminal set `P`", model.nx)

    @property
    def Q_matrix(self) -> np.ndarray | None:
        """The state weight of the stage cost, (nx, nx), or None."""
        return None if self.Q is None else np.asarray(self.Q, dtype=float)

    @property
    def h(self) -> float:
        """Interval length in s."""
        return (self.tf - self.t0) / self.N


@dataclass(frozen=True)
class MinimumTimeProblem:
    """A transfer in minimum time through t = tau tf: min tf + integral_0^1 u'Ru dtau.

    ``model``, ``x0``, ``x_target``, ``R``, ``bounds`` and ``constraints`` as in
    ``FixedTimeProblem``.

    The end time is a decision variable within [tf_min, tf_max] s; ``tf_guess`` starts
    the solver. R = 0 is the pure minimum-time problem.
    """

    model: Model = field(default_factory=_benchmark_model)
    x0: tuple[float, ...] = None  # type: ignore[assignment]
    x_target: tuple[float, ...] = None  # type: ignore[assignment]
    N: int = 30
    R: float | tuple[float, ...] = 0.0
    terminal: TerminalCondition = field(default_factory=ExactTerminal)
    bounds: Bounds = None  # type: ignore[assignment]
    guide: GuidingConstraints | None = None
    tf_guess: float = 3.0
    tf_min: float = 0.1
    tf_max: float = 20.0
    constraints: tuple[StateConstraint, ...] = ()

    def __post_init__(self) -> None:
        _common_checks(self)
        for name in ("tf_guess", "tf_min", "tf_max"):
            object.__setattr__(self, name, time_span(getattr(self, name), name))
        if not self.tf_min <= self.tf_guess <= self.tf_max:
            raise ConfigError(
                f"`tf_guess` must lie in [tf_min, tf_max] = [{self.tf_min}, {self.tf_max}], "
                f"got {self.tf_guess}"
            )

    @property
    def t0(self) -> float:
        return 0.0


OcpProblem = FixedTimeProblem | MinimumTimeProblem
