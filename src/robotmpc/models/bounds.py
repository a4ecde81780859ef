"""Box bounds on a model's states and inputs."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotmpc._validation import real_array
from robotmpc.errors import ConfigError

__all__ = ["MAX_BOUND", "Bounds"]

MAX_BOUND = 1e150
"""The largest finite bound: squares and products of bounds (terminal regions, scalings) must
stay finite floats. Larger means no bound: give inf."""


def _limits(value: Any, name: str) -> tuple[float, ...]:
    """A tuple of floats (infinities allowed, NaN not)."""
    try:
        array = real_array(value, name)
    except ConfigError:
        raise ConfigError(f"`{name}` must be a sequence of numbers, got {value!r}") from None
    if array.ndim != 1:
        raise ConfigError(f"`{name}` must be one-dimensional, got shape {array.shape}")
    if np.isnan(array).any():
        raise ConfigError(f"`{name}` must not contain NaN, got {array.tolist()}")
    huge = np.isfinite(array) & (np.abs(array) > MAX_BOUND)
    if huge.any():
        raise ConfigError(
            f"`{name}` must be at most {MAX_BOUND:g} in magnitude (inf for no bound), got {array[huge][0]:g}"
        )
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class Bounds:
    """Box bounds ``u_min <= u <= u_max`` (nu values each) and ``x_min <= x <= x_max`` (nx).

    Infinite entries leave a component free. The start node of a problem is never bounded
    (a measured state slightly outside a bound must not make the problem infeasible).
    """

    u_min: tuple[float, ...]
    u_max: tuple[float, ...]
    x_min: tuple[float, ...]
    x_max: tuple[float, ...]

    def __post_init__(self) -> None:
        for low, high in (("u_min", "u_max"), ("x_min", "x_max")):
            lower = _limits(getattr(self, low), low)
            upper = _limits(getattr(self, high), high)
            if len(lower) != len(upper):
                raise ConfigError(f"`{low}` and `{high}` differ in length: {len(lower)} and {len(upper)}")
            for i, (a, b) in enumerate(zip(lower, upper, strict=True)):
                if not a < b:
                    raise ConfigError(f"`{low}[{i}]` = {a:g} must be below `{high}[{i}]` = {b:g}")
            object.__setattr__(self, low, lower)
            object.__setattr__(self, high, upper)

    @classmethod
    def unbounded(cls, nx: int, nu: int) -> Bounds:
        """No bound on any state or input."""
        return cls((-math.inf,) * nu, (math.inf,) * nu, (-math.inf,) * nx, (math.inf,) * nx)

    @classmethod
    def symmetric(cls, u_max: Sequence[float], x_max: Sequence[float]) -> Bounds:
        """|u_i| <= u_max[i] and |x_i| <= x_max[i] (each > 0, inf for free)."""
        u = _positive_limits(u_max, "u_max")
        x = _positive_limits(x_max, "x_max")
        return cls(tuple(-v for v in u), u, tuple(-v for v in x), x)

    @classmethod
    def arm(cls, u_max: Sequence[float], dq_max: Sequence[float]) -> Bounds:
        """Bounds of an arm with state [q, dq]: |u_i| <= u_max[i] (N m), |dq_i| <= dq_max[i]
        (rad/s), joint angles free; one value per joint each."""
        dq = _positive_limits(dq_max, "dq_max")
        u = _positive_limits(u_max, "u_max")
        if len(u) != len(dq):
            raise ConfigError(f"`u_max` and `dq_max` differ in length: {len(u)} and {len(dq)}")
        return cls.symmetric(u, (math.inf,) * len(dq) + dq)

    def with_limits(
        self,
        *,
        u_max: float | Sequence[float] | None = None,
        dq_max: float | Sequence[float] | None = None,
        nq: int | None = None,
    ) -> Bounds:
        """These bounds with |u_i| <= u_max and, for an arm of ``nq`` joints (x = [q, dq]),
        |dq_i| <= dq_max instead of their own; one value for every entry or one per entry,
        each > 0. Every other bound stays as it is."""
        u_min, u_top, x_min, x_top = self.u_min, self.u_max, self.x_min, self.x_max
        if u_max is not None:
            u_top = _per_entry(u_max, self.nu, "u_max")
            u_min = tuple(-v for v in u_top)
        if dq_max is not None:
            if nq is None or 2 * nq != self.nx:
                raise ConfigError("`dq_max` bounds joint velocities: the model must be an arm (x = [q, dq])")
            dq = _per_entry(dq_max, nq, "dq_max")
            x_min = x_min[:nq] + tuple(-v for v in dq)
            x_top = x_top[:nq] + dq
        return Bounds(u_min, u_top, x_min, x_top)

    @property
    def nx(self) -> int:
        return len(self.x_min)

    @property
    def nu(self) -> int:
        return len(self.u_min)

    def check_dimensions(self, nx: int, nu: int, name: str = "bounds") -> Bounds:
        """Self, if it has nx state and nu input bounds; else a ConfigError naming ``name``."""
        if (self.nx, self.nu) != (nx, nu):
            raise ConfigError(
                f"`{name}` bound {self.nx} states and {self.nu} inputs; the model has {nx} and {nu}"
            )
        return self

    def u_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(u_min, u_max) as arrays of shape (nu,)."""
        return np.asarray(self.u_min), np.asarray(self.u_max)

    def x_arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(x_min, x_max) as arrays of shape (nx,)."""
        return np.asarray(self.x_min), np.asarray(self.x_max)


def _per_entry(value: float | Sequence[float], count: int, name: str) -> tuple[float, ...]:
    values = _positive_limits([value] * count if np.ndim(value) == 0 else value, name)
    if len(values) != count:
        raise ConfigError(f"`{name}` needs 1 or {count} values, got {len(values)}")
    return values


def _positive_limits(value: Any, name: str) -> tuple[float, ...]:
    values = _limits(value, name)
    if not values or min(values) <= 0:
        raise ConfigError(f"`{name}` must be > 0, got {list(values)}")
    return values
