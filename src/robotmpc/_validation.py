"""Validators shared by the records of robotmpc: each raises a ``ConfigError`` naming the field."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError

__all__ = [
    "broadcast_vector",
    "finite_array",
    "finite_number",
    "finite_vector",
    "positive_number",
    "std_vector",
]


def finite_vector(value: Any, length: int, name: str) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` finite floats."""
    array = np.asarray(value, dtype=float)
    if array.shape != (length,):
        raise ConfigError(f"`{name}` must have shape ({length},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"all components of `{name}` must be finite, got {array.tolist()}")
    return tuple(float(v) for v in array)


def broadcast_vector(value: Any, length: int, name: str) -> tuple[float, ...]:
    """One number (for every entry) or ``length`` numbers, all finite, as a tuple of floats."""
    if isinstance(value, (bool, np.bool_, str)):
        raise ConfigError(f"`{name}` must be a number or {length} numbers, got {value!r}")
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`{name}` must be a number or {length} numbers, got {value!r}") from None
    return finite_vector(np.full(length, float(array)) if array.ndim == 0 else array, length, name)


def std_vector(value: Any, length: int, name: str, *, positive: bool = False) -> tuple[float, ...]:
    """A standard deviation given as a scalar (broadcast) or ``length`` values, each finite >= 0."""
    array = np.asarray(value)
    if array.dtype == bool or not np.issubdtype(array.dtype, np.number):
        raise ConfigError(f"`{name}` must be a number or {length} numbers, got {value!r}")
    array = array.astype(float)
    if array.ndim == 0:
        array = np.full(length, float(array))
    if array.shape != (length,):
        raise ConfigError(f"`{name}` must be a scalar or have shape ({length},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"all components of `{name}` must be finite, got {array.tolist()}")
    if positive and np.any(array <= 0):
        raise ConfigError(f"`{name}` must be > 0, got {array.tolist()}")
    if np.any(array < 0):
        raise ConfigError(f"`{name}` must be >= 0, got {array.tolist()}")
    return tuple(float(v) for v in array)


def finite_array(value: ArrayLike, shape: tuple[int | None, ...], name: str) -> NDArray[np.float64]:
    """``value`` as a float array of ``shape`` (``None`` = any length >= 1), all finite."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`{name}` must be an array of numbers, got {value!r}") from None

    def expected() -> str:
        inner = ", ".join("n" if s is None else str(s) for s in shape)
        return "(" + inner + ("," if len(shape) == 1 else "") + ")"

    if array.ndim != len(shape) or any(
        s is not None and a != s for a, s in zip(array.shape, shape, strict=True)
    ):
        raise ConfigError(f"`{name}` must have shape {expected()}, got {array.shape}")
    if any(s is None and a < 1 for a, s in zip(array.shape, shape, strict=True)):
        raise ConfigError(f"`{name}` must have shape {expected()} with n >= 1, got {array.shape}")
    if not np.isfinite(array).all():
        raise ConfigError(f"all components of `{name}` must be finite")
    return array


def positive_number(value: Any, name: str, *, unit: str = "") -> float:
    """A finite number > 0 (int or float, numpy scalars included; not bool); ``unit`` goes in the message."""
    suffix = f" ({unit})" if unit else ""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"`{name}` must be a number > 0{suffix}, got {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"`{name}` must be a finite number > 0{suffix}, got {value}")
    return float(value)


def finite_number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"`{name}` must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"`{name}` must be finite, got {value}")
    return float(value)
