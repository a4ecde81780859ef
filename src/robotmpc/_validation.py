"""Validators shared by the records of robotmpc: each raises a ``ConfigError`` naming the field.

What counts as a number, everywhere: a Python ``int`` or ``float`` or a numpy integer or
floating scalar (``np.float32``, ``np.int64``, ...); ``bool`` is refused, and so are strings,
complex numbers and integers beyond the range of a float (a 400-digit integer), each with a
message naming the field instead of an ``OverflowError`` or a bare ``ValueError``. Arrays
follow the same rule entry by entry (``None`` entries included).

Two magnitudes are bounded on purpose, with the reasons:

- ``MAX_TIME_S`` (1e9 s, about 32 years) bounds every time of a problem, loop or plant
  (end times, horizons, interval lengths, start times). Beyond it the products the
  transcription forms (interval length times the dynamics, times the cost) leave the range
  of floating point for any model of moderate scale, and the solver would stop on NaN
  instead of the input being refused.
- ``MAX_STD`` (1e150) bounds every standard deviation: its square, the variance (the EKF's
  covariances), must be a finite float, and a measurement ``x + std z`` of a finite state
  must stay finite, with room for both.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.limits import check_limit
from robotmpc.limits import limit as limit_of

__all__ = [
    "MAX_STD",
    "MAX_TIME_S",
    "broadcast_vector",
    "finite_array",
    "finite_number",
    "finite_vector",
    "integer_count",
    "is_number",
    "nonnegative_number",
    "positive_number",
    "real_array",
    "real_number",
    "std_vector",
    "time_span",
    "within_limit",
]

MAX_TIME_S = 1e9
"""The largest time robotmpc accepts, s (see the module docstring)."""

MAX_STD = 1e150
"""The largest standard deviation robotmpc accepts (see the module docstring)."""

_REPR_LENGTH = 60


def _shown(value: Any) -> str:
    """``repr(value)``, shortened: a huge integer by its digit count, anything long cut."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        digits = len(str(abs(int(value))))
        if digits > 20:
            return f"an integer of {digits} digits"
    text = repr(value)
    return text if len(text) <= _REPR_LENGTH else text[: _REPR_LENGTH - 3] + "..."


def is_number(value: Any) -> bool:
    """True for int, float and numpy integer and floating scalars; False for bool (and others)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def real_number(value: Any, name: str, *, expected: str = "a number") -> float:
    """``value`` as a float (non-finite floats pass through: the callers decide).

    A ``ConfigError`` naming ``name`` for anything but a number (see the module docstring)
    and for an integer beyond the range of a float; ``expected`` says what the field takes.
    """
    if not is_number(value):
        raise ConfigError(f"`{name}` must be {expected}, got {_shown(value)}")
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(
            f"`{name}` must be {expected} within the range of floating point (about 1.8e308), "
            f"got {_shown(value)}"
        ) from None


def finite_number(value: Any, name: str) -> float:
    """A finite number (int or float, numpy scalars included; not bool) as a float."""
    number = real_number(value, name)
    if not math.isfinite(number):
        raise ConfigError(f"`{name}` must be finite, got {number}")
    return number


def positive_number(value: Any, name: str, *, unit: str = "", maximum: float | None = None) -> float:
    """A finite number > 0 (int or float, numpy scalars included; not bool), at most
    ``maximum`` when given; ``unit`` goes in the message."""
    suffix = f" ({unit})" if unit else ""
    number = real_number(value, name, expected=f"a number > 0{suffix}")
    if not (math.isfinite(number) and number > 0):
        raise ConfigError(f"`{name}` must be a finite number > 0{suffix}, got {number}")
    if maximum is not None and number > maximum:
        raise ConfigError(f"`{name}` must be at most {maximum:g}{suffix}, got {number:g}")
    return number


def nonnegative_number(value: Any, name: str, *, unit: str = "") -> float:
    """A finite number >= 0 (int or float, numpy scalars included; not bool) as a float."""
    suffix = f" ({unit})" if unit else ""
    number = real_number(value, name, expected=f"a number >= 0{suffix}")
    if not (math.isfinite(number) and number >= 0):
        raise ConfigError(f"`{name}` must be a finite number >= 0{suffix}, got {number}")
    return number


def time_span(value: Any, name: str) -> float:
    """A time in s: a finite number > 0 and at most ``MAX_TIME_S``."""
    return positive_number(value, name, unit="s", maximum=MAX_TIME_S)


def integer_count(value: Any, name: str, *, minimum: int = 1, limit: str | None = None) -> int:
    """An integer >= ``minimum`` (Python or numpy integer; not bool) as an int; with ``limit``,
    at most that limit of ``robotmpc.limits`` (``check_limit``)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"`{name}` must be an integer >= {minimum}, got {_shown(value)}")
    number = int(value)
    if limit is not None:
        within_limit(number, limit, name)
    return number


def within_limit(value: int | float, limit: str, name: str) -> None:
    """``robotmpc.limits.check_limit``, with a huge integer shown by its digit count."""
    if isinstance(value, int) and value > 10**20 and value > limit_of(limit):
        raise ConfigError(
            f"`{name}` = {_shown(value)} exceeds the limit of {limit_of(limit):,} {limit}; "
            f"set ROBOTMPC_MAX_{limit.upper()} to raise it"
        )
    check_limit(value, limit, name)


def real_array(value: Any, name: str, *, expected: str = "an array of numbers") -> NDArray[np.float64]:
    """``value`` as a float array of its own shape, every entry a number (non-finite floats
    pass through); a ``ConfigError`` naming ``name`` otherwise (``expected`` says what the
    field takes)."""

    def refused() -> ConfigError:  # the message is built only for a refusal (it prints the value)
        return ConfigError(f"`{name}` must be {expected}, got {_shown(value)}")

    if isinstance(value, (str, bytes)):
        raise refused()
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        raise refused() from None
    kind = raw.dtype.kind
    if kind in "iuf":
        return raw.astype(float)
    if kind != "O":  # bool, str, bytes, complex, dates, structured
        raise refused()
    entries = raw.ravel()
    if not all(is_number(entry) for entry in entries):
        raise refused()
    try:
        return np.array([float(entry) for entry in entries], dtype=float).reshape(raw.shape)
    except OverflowError:
        raise ConfigError(
            f"`{name}` must be {expected} within the range of floating point (about 1.8e308), "
            f"got {_shown(value)}"
        ) from None


def finite_vector(value: Any, length: int, name: str) -> tuple[float, ...]:
    """``value`` as a tuple of ``length`` finite floats."""
    array = real_array(value, name)
    if array.shape != (length,):
        raise ConfigError(f"`{name}` must have shape ({length},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"all components of `{name}` must be finite, got {array.tolist()}")
    return tuple(float(v) for v in array)


def broadcast_vector(value: Any, length: int, name: str) -> tuple[float, ...]:
    """One number (for every entry) or ``length`` numbers, all finite, as a tuple of floats."""
    if isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"`{name}` must be a number or {length} numbers, got {_shown(value)}")
    array = real_array(value, name, expected=f"a number or {length} numbers")
    return finite_vector(np.full(length, float(array)) if array.ndim == 0 else array, length, name)


def std_vector(value: Any, length: int, name: str, *, positive: bool = False) -> tuple[float, ...]:
    """A standard deviation given as a scalar (broadcast) or ``length`` values, each finite,
    >= 0 (> 0 with ``positive``) and at most ``MAX_STD``."""
    if isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"`{name}` must be a number or {length} numbers, got {_shown(value)}")
    array = real_array(value, name, expected=f"a number or {length} numbers")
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
    if np.any(array > MAX_STD):
        raise ConfigError(
            f"`{name}` must be at most {MAX_STD:g} (its square, the variance, must stay a finite "
            f"float, and so must a measurement with it), got {array.tolist()}"
        )
    return tuple(float(v) for v in array)


def finite_array(value: ArrayLike, shape: tuple[int | None, ...], name: str) -> NDArray[np.float64]:
    """``value`` as a float array of ``shape`` (``None`` = any length >= 1), all finite."""
    array = real_array(value, name)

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
