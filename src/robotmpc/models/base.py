"""The model protocol: all that the layers above ``models`` know of a model.

A model is a controlled ODE ``dx/dt = f(x, u)`` with ``nx`` states and ``nu`` inputs. The
names below are a contract that problems, solvers, loops, plant, estimators, studies, plots
and users' scripts rely on:

- ``nx``, ``nu``: dimensions; ``x_names``, ``u_names``, ``x_units``, ``u_units``;
- ``ode``: a CasADi ``Function`` ``(x[nx], u[nu]) -> dx/dt[nx]``, with symbols or numbers;
- ``state_derivative(x, u)``: the numeric, batched wrapper ((nx,) or (n, nx));
- ``bounds``: the default box bounds on states and inputs;
- ``equilibrium_input(x)``: the input that holds the model at rest at ``x`` (f(x, u) = 0);
- ``default_start``, ``default_target``: a task's start and target, or None;
- ``guide_expression(x)``: an optional ordering constraint the model offers (None if none).

An arm has ``nq`` joints and the state ``x = [q, dq]`` (``nx = 2 nq``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import real_array
from robotmpc.errors import ConfigError
from robotmpc.models.bounds import Bounds

__all__ = [
    "BaseModelNames",
    "Model",
    "ModelSizes",
    "Variables",
    "batched_call",
    "inverse_dynamics",
    "inverse_dynamics_function",
    "offers_guide",
    "solve_equilibrium_input",
]


@runtime_checkable
class Model(Protocol):
    """A controlled ODE with names, units and bounds (see the module docstring)."""

    @property
    def name(self) -> str: ...

    @property
    def nx(self) -> int: ...

    @property
    def nu(self) -> int: ...

    @property
    def nq(self) -> int | None:
        """Joint count of an arm (x = [q, dq]), None for other models."""

    @property
    def ode(self) -> ca.Function: ...

    @property
    def x_names(self) -> tuple[str, ...]: ...

    @property
    def u_names(self) -> tuple[str, ...]: ...

    @property
    def x_units(self) -> tuple[str, ...]: ...

    @property
    def u_units(self) -> tuple[str, ...]: ...

    @property
    def bounds(self) -> Bounds: ...

    @property
    def default_start(self) -> tuple[float, ...] | None: ...

    @property
    def default_target(self) -> tuple[float, ...] | None: ...

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]: ...

    def equilibrium_input(self, x: ArrayLike) -> NDArray[np.float64]: ...

    def guide_expression(self, x: Any) -> Any | None: ...


class ModelSizes:
    """``nx`` and ``nu`` of the ``model`` an object holds (a mixin of plants and estimators)."""

    model: Model

    @property
    def nx(self) -> int:
        """The model's state count."""
        return int(self.model.nx)

    @property
    def nu(self) -> int:
        """The model's input count."""
        return int(self.model.nu)


class BaseModelNames:
    """Name, sizes, names, units and task (start, target) of the model in ``base`` (a mixin of
    model wrappers that change a model's dynamics, not what its states and inputs are)."""

    base: Model

    @property
    def name(self) -> str:
        return self.base.name

    @property
    def nx(self) -> int:
        return int(self.base.nx)

    @property
    def nu(self) -> int:
        return int(self.base.nu)

    @property
    def nq(self) -> int | None:
        return self.base.nq

    @property
    def x_names(self) -> tuple[str, ...]:
        return tuple(self.base.x_names)

    @property
    def u_names(self) -> tuple[str, ...]:
        return tuple(self.base.u_names)

    @property
    def x_units(self) -> tuple[str, ...]:
        return tuple(self.base.x_units)

    @property
    def u_units(self) -> tuple[str, ...]:
        return tuple(self.base.u_units)

    @property
    def default_start(self) -> tuple[float, ...] | None:
        return self.base.default_start

    @property
    def default_target(self) -> tuple[float, ...] | None:
        return self.base.default_target


@dataclass(frozen=True)
class Variables:
    """Names and units of a model's states and inputs, carried by results for tables and plots.

    ``nq`` is the joint count of an arm (x = [q, dq]), else None; ``tip``: the model is an arm
    with a tip frame (its ``tip_arm``), so results can say where the tip ended.
    """

    x_names: tuple[str, ...]
    x_units: tuple[str, ...]
    u_names: tuple[str, ...]
    u_units: tuple[str, ...]
    nq: int | None = None
    tip: bool = False

    @classmethod
    def of(cls, model: Model) -> Variables:
        """The names and units of ``model``."""
        return cls(
            tuple(model.x_names),
            tuple(model.x_units),
            tuple(model.u_names),
            tuple(model.u_units),
            model.nq,
            getattr(model, "tip_arm", None) is not None,
        )

    @classmethod
    def generic(cls, nx: int, nu: int) -> Variables:
        """x1.., u1.. without units (for results that do not know their model)."""
        return cls(
            tuple(f"x{i + 1}" for i in range(nx)),
            ("",) * nx,
            tuple(f"u{i + 1}" for i in range(nu)),
            ("",) * nu,
        )

    @property
    def nx(self) -> int:
        return len(self.x_names)

    @property
    def nu(self) -> int:
        return len(self.u_names)


def offers_guide(model: Model) -> bool:
    """True when the model offers a guide expression (guiding constraints can be posed)."""
    return model.guide_expression(ca.SX.sym("x", model.nx)) is not None


def _as_batch(value: ArrayLike, width: int, name: str) -> tuple[NDArray[np.float64], bool]:
    array = real_array(value, name)
    if array.ndim == 1 and array.shape[0] == width:
        batch, batched = array[None, :], False
    elif array.ndim == 2 and array.shape[1] == width:
        batch, batched = array, True
    else:
        raise ConfigError(f"`{name}` must have shape ({width},) or (n, {width}), got {array.shape}")
    return batch, batched


def batched_call(function: ca.Function, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """``function(x, u)`` for x of shape (nx,) or (n, nx) and u of shape (nu,) or (n, nu),
    every entry a number (else a ``ConfigError`` naming x or u); NaN and infinities pass
    through as IEEE arithmetic has them (numeric loops see them in the result).

    Returns shape (nout,), or (n, nout) when either argument is a batch.
    """
    nx, nu, nout = function.size1_in(0), function.size1_in(1), function.size1_out(0)
    xs, x_batched = _as_batch(x, nx, "x")
    us, u_batched = _as_batch(u, nu, "u")
    if x_batched and u_batched and xs.shape[0] != us.shape[0]:
        raise ConfigError(f"`x` and `u` batches differ in length: {xs.shape[0]} and {us.shape[0]}")
    n = xs.shape[0] if x_batched else us.shape[0]
    if n == 0:
        return np.zeros((0, nout))
    xs = np.broadcast_to(xs, (n, nx))
    us = np.broadcast_to(us, (n, nu))
    out = np.asarray(function.map(n)(xs.T, us.T)).T if n > 1 else np.asarray(function(xs[0], us[0])).T
    return out if (x_batched or u_batched) else out[0]


def _gauss_newton(
    step: ca.Function, nu: int, *args: Any, max_iter: int = 50, tol: float = 0.0
) -> NDArray[np.float64]:
    """u minimising ||r(u)||^2 by Gauss-Newton from u = 0, where ``step(*args, u) -> (r, dr/du)``;
    stops when max |r| <= tol or a step is negligible (least squares when no u zeroes r)."""
    u = np.zeros(nu)
    for _ in range(max_iter):
        value, jac = (np.asarray(v, dtype=float) for v in step(*args, u))
        if np.abs(value).max(initial=0.0) <= tol:
            break
        delta, *_ = np.linalg.lstsq(jac, -value.ravel(), rcond=None)
        u = u + delta
        if np.abs(delta).max(initial=0.0) <= 1e-14 * (1.0 + np.abs(u).max(initial=0.0)):
            break
    return u


def solve_equilibrium_input(
    ode: ca.Function, x: NDArray[np.float64], *, tol: float = 1e-10, max_iter: int = 50
) -> NDArray[np.float64]:
    """The input u that makes f(x, u) = 0, by Gauss-Newton on ||f(x, u)||^2 from u = 0.

    Raises ``ConfigError`` when no input brings f below ``tol`` (relative to 1 + |x|):
    the state is then no equilibrium of the model.
    """
    nu = ode.size1_in(1)
    u_sym = ca.SX.sym("u", nu)
    f = ode(ca.DM(x), u_sym)
    residual = ca.Function("residual", [u_sym], [f, ca.jacobian(f, u_sym)])
    scaled_tol = tol * (1.0 + float(np.abs(x).max(initial=0.0)))
    u = _gauss_newton(residual, nu, max_iter=max_iter, tol=scaled_tol)
    value = np.asarray(residual(u)[0], dtype=float).ravel()
    if np.abs(value).max() > scaled_tol:
        raise ConfigError(
            f"the state {np.round(x, 6).tolist()} is no equilibrium of the model: "
            f"the best input leaves |f(x, u)| = {np.abs(value).max():.3g}"
        )
    return u


def inverse_dynamics_function(model: Model) -> ca.Function | None:
    """The arm's own inverse dynamics ``inverse(x[nx], ddq[nq]) -> u[nu]`` when it has one
    (the two-link arm does), else None."""
    inverse = getattr(model, "inverse", None)
    nq = model.nq
    if nq is None or not isinstance(inverse, ca.Function) or inverse.n_in() != 2:
        return None
    if (inverse.size1_in(0), inverse.size1_in(1), inverse.size1_out(0)) != (model.nx, nq, model.nu):
        return None
    return inverse


def inverse_dynamics(model: Model, x: NDArray[np.float64], ddq: NDArray[np.float64]) -> NDArray[np.float64]:
    """The inputs (n, nu) that give an arm the accelerations ddq (n, nq) at the states x (n, nx):
    its own ``inverse`` when it has one, else Gauss-Newton on the accelerations of
    ``model.ode`` (exact in one step for an arm affine in u; least squares otherwise)."""
    inverse = inverse_dynamics_function(model)
    if inverse is not None:
        return np.array([np.asarray(inverse(x[k], ddq[k]), dtype=float).ravel() for k in range(x.shape[0])])
    nq = ddq.shape[1]
    x_sym, u_sym, a_sym = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("ddq", nq)
    residual = model.ode(x_sym, u_sym)[nq:] - a_sym
    step = ca.Function("gauss_newton", [x_sym, a_sym, u_sym], [residual, ca.jacobian(residual, u_sym)])
    return np.array(
        [_gauss_newton(step, model.nu, x[k], ddq[k], max_iter=20) for k in range(x.shape[0])]
    ).reshape(x.shape[0], model.nu)
