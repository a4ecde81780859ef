"""Random numbers: the seeds robotmpc accepts wherever it draws them (plant, sensor, terminal
check), and the noise intensities of its disturbance and sensor records."""

from __future__ import annotations

from typing import Any, TypeAlias

import numpy as np
from numpy.typing import NDArray

from robotmpc._validation import std_vector
from robotmpc.errors import ConfigError

__all__ = [
    "RngLike",
    "StdSpec",
    "as_generator",
    "noise_std",
    "std_for",
]

RngLike: TypeAlias = np.random.Generator | int | None
"""A seed as SciPy's SPEC 7 has it: a ``Generator``, an integer seed, or ``None`` (fresh entropy)."""


def as_generator(rng: RngLike, name: str = "rng") -> np.random.Generator:
    """``np.random.default_rng(rng)``, with a ``ConfigError`` naming the argument on bad input."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, bool) or not (rng is None or isinstance(rng, (int, np.integer))):
        raise ConfigError(f"`{name}` must be a numpy Generator, an integer seed or None, got {rng!r}")
    try:
        return np.random.default_rng(rng)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"`{name}` is not a valid seed: {exc}") from None


# -- noise intensities ------------------------------------------------------------------------------


def noise_std(value: Any, name: str) -> float | tuple[float, ...]:
    """A standard deviation as given: a scalar (for every component) or a sequence (one per
    component, which fixes the length), each finite and >= 0."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise ConfigError(f"`{name}` must be a number or a sequence of numbers, got {value!r}") from None
    if array.dtype == bool or not np.issubdtype(array.dtype, np.number):
        raise ConfigError(f"`{name}` must be a number or a sequence of numbers, got {value!r}")
    if array.ndim == 0:
        return std_vector(array, 1, name)[0]
    if array.ndim != 1 or array.size == 0:
        raise ConfigError(
            f"`{name}` must be a number or a non-empty sequence of numbers, got shape {array.shape}"
        )
    return std_vector(array, array.size, name)


def std_for(std: float | tuple[float, ...], length: int, name: str, what: str) -> NDArray[np.float64]:
    """``std`` as an array of ``length`` values: a scalar is broadcast, a sequence must have
    that length (else a ``ConfigError`` naming ``name``; ``what`` says what is counted)."""
    if isinstance(std, tuple):
        if len(std) != length:
            raise ConfigError(
                f"`{name}` has {len(std)} values, one per {what}, but the model has {length} {what}s"
            )
        return np.asarray(std, dtype=float)
    return np.full(length, float(std))


class StdSpec:
    """``size``, ``std_vector`` and ``std_for`` of a record whose standard deviation is a
    scalar (any count) or a tuple (which fixes the count); the record names its value in
    ``_std_value`` and what it counts in ``_STD_WHAT`` (state, input)."""

    _STD_WHAT = "entry"

    @property
    def _std_value(self) -> float | tuple[float, ...]:
        raise NotImplementedError

    @property
    def size(self) -> int | None:
        """The count the std fixes, or None for a scalar (any count)."""
        value = self._std_value
        return len(value) if isinstance(value, tuple) else None

    @property
    def std_vector(self) -> NDArray[np.float64]:
        """The standard deviations as an array: shape (count,), or () for a scalar (broadcasts)."""
        return np.asarray(self._std_value, dtype=float)

    def _std_for(self, count: int, name: str) -> NDArray[np.float64]:
        value = self._std_value
        return std_for(value if isinstance(value, tuple) else float(value), count, name, self._STD_WHAT)
