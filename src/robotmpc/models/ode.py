"""Any user model: a CasADi ODE with names, units, bounds and (optionally) a task."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_vector
from robotmpc.errors import ConfigError
from robotmpc.models.base import batched_call, solve_equilibrium_input
from robotmpc.models.bounds import Bounds

__all__ = ["OdeModel"]


def _strings(value: Any, count: int, what: str, field_name: str) -> tuple[Any, ...]:
    """``value`` as a tuple, refusing a bare string and anything that is not a sequence."""
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        raise ConfigError(f"`{field_name}` must be a sequence of {count} {what}, got {value!r}")
    return tuple(value)


def _names(value: Sequence[str] | None, count: int, prefix: str, field_name: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{prefix}{i + 1}" for i in range(count))
    names = _strings(value, count, "names", field_name)
    if len(names) != count or not all(isinstance(n, str) and n for n in names):
        raise ConfigError(f"`{field_name}` must be {count} non-empty strings, got {list(names)!r}")
    if len(set(names)) != count:
        raise ConfigError(f"`{field_name}` must be distinct, got {list(names)!r}")
    return names


def _units(value: Sequence[str] | None, count: int, field_name: str) -> tuple[str, ...]:
    if value is None:
        return ("",) * count
    units = _strings(value, count, "units", field_name)
    if len(units) != count or not all(isinstance(u, str) for u in units):
        raise ConfigError(f"`{field_name}` must be {count} strings, got {list(units)!r}")
    return units


@dataclass(frozen=True, eq=False)
class OdeModel:
    """A model ``dx/dt = f(x, u)`` given as a CasADi function, immutable and validated.

    Parameters
    ----------
    ode: CasADi ``Function`` with two inputs (x of shape (nx, 1), u of shape (nu, 1)) and
        one output dx/dt of shape (nx, 1); ``from_expression`` builds it from symbols.
    name: what reports and errors call the model.
    x_names, u_names: one name per state and input (default x1.., u1..).
    x_units, u_units: their units (default dimensionless), e.g. "rad", "N m".
    bounds: the default box bounds (default: none).
    nq: for an arm with state [q, dq], its joint count (nx = 2 nq); else None.
    default_start, default_target: a task's start and target state, (nx,), or None.

    Two models are equal (and hash alike, e.g. as cache keys in worker processes) when their
    ODEs serialise alike and every other field is equal.
    """

    ode: ca.Function
    name: str = "ode"
    # None means the default named above; after construction each field holds its value.
    x_names: tuple[str, ...] = None  # type: ignore[assignment]
    u_names: tuple[str, ...] = None  # type: ignore[assignment]
    x_units: tuple[str, ...] = None  # type: ignore[assignment]
    u_units: tuple[str, ...] = None  # type: ignore[assignment]
    bounds: Bounds = None  # type: ignore[assignment]
    nq: int | None = None
    default_start: tuple[float, ...] | None = None
    default_target: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        f = self.ode
        if not isinstance(f, ca.Function):
            raise ConfigError(f"`ode` must be a CasADi Function of (x, u), got {type(f).__name__}")
        if f.n_in() != 2 or f.n_out() != 1:
            raise ConfigError(
                f"`ode` must take (x, u) and return dx/dt, got {f.n_in()} inputs, {f.n_out()} outputs"
            )
        nx, nu = f.size1_in(0), f.size1_in(1)
        if f.size2_in(0) != 1 or f.size2_in(1) != 1 or nx < 1 or nu < 1:
            raise ConfigError(f"`ode` inputs must be column vectors, got {f.size_in(0)} and {f.size_in(1)}")
        if f.size_out(0) != (nx, 1):
            raise ConfigError(f"`ode` output must have shape ({nx}, 1) like x, got {f.size_out(0)}")
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"`name` must be a non-empty string, got {self.name!r}")
        object.__setattr__(self, "x_names", _names(self.x_names, nx, "x", "x_names"))
        object.__setattr__(self, "u_names", _names(self.u_names, nu, "u", "u_names"))
        object.__setattr__(self, "x_units", _units(self.x_units, nx, "x_units"))
        object.__setattr__(self, "u_units", _units(self.u_units, nu, "u_units"))
        bounds = Bounds.unbounded(nx, nu) if self.bounds is None else self.bounds
        if not isinstance(bounds, Bounds):
            raise ConfigError(f"`bounds` must be Bounds or None, got {type(bounds).__name__}")
        object.__setattr__(self, "bounds", bounds.check_dimensions(nx, nu))
        if self.nq is not None and (
            isinstance(self.nq, bool) or not isinstance(self.nq, int) or 2 * self.nq != nx
        ):
            raise ConfigError(f"`nq` must be nx / 2 = {nx / 2:g} for a state [q, dq], got {self.nq!r}")
        for key in ("default_start", "default_target"):
            value = getattr(self, key)
            if value is not None:
                object.__setattr__(self, key, finite_vector(value, nx, key))
        shared = sorted(set(self.x_names) & set(self.u_names))
        if shared:
            raise ConfigError(f"`x_names` and `u_names` must differ, both have {shared[0]!r}")

    @functools.cached_property
    def _key(self) -> tuple[Any, ...]:
        return (
            self.ode.serialize(),
            self.name,
            self.x_names,
            self.u_names,
            self.x_units,
            self.u_units,
            self.bounds,
            self.nq,
            self.default_start,
            self.default_target,
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, OdeModel) and (other is self or other._key == self._key)

    def __hash__(self) -> int:
        return hash(self._key)

    @classmethod
    def from_expression(cls, x: Any, u: Any, xdot: Any, **options: Any) -> OdeModel:
        """A model from CasADi symbols x (nx), u (nu) and the expression dx/dt (nx)."""
        try:
            ode = ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"])
        except (RuntimeError, NotImplementedError, TypeError) as exc:
            raise ConfigError(f"`xdot` must be an expression of the symbols x and u only: {exc}") from None
        return cls(ode, **options)

    @property
    def nx(self) -> int:
        return int(self.ode.size1_in(0))

    @property
    def nu(self) -> int:
        return int(self.ode.size1_in(1))

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Numeric dx/dt for x (nx,) or (n, nx) and u (nu,) or (n, nu)."""
        return batched_call(self.ode, x, u)

    def equilibrium_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """The input u (nu,) with f(x, u) = 0 (Gauss-Newton); ConfigError if there is none."""
        return solve_equilibrium_input(self.ode, np.asarray(finite_vector(x, self.nx, "x")))

    def guide_expression(self, x: Any) -> Any | None:
        """A user ODE offers no guiding constraints."""
        return None
