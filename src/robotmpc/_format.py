"""Numbers as text for reading: one set of formats for the terminal tables, the result
summaries and the report pages, so that each says the same thing the same way.

- ``number``: 5 significant digits in [1e-3, 1e5), else scientific with a bare exponent
  (``6.1185e6``, ``-4.2585e-36``, ``1e7``); integers as they are; ``-`` for None.
- ``error_text``: an error or residual: ``exact`` for 0, ``below 1e-12`` under ``TINY``.
- ``percent``: a relative difference as ``-6.45 %``; ``relative_percent`` one computed
  against a reference, ``-`` where that is missing, zero or round-off.
- ``seconds``: a duration as ``0.044 s``, ``27.4 s``, ``2 min 13 s``.
- ``readable``: stored text (a note, a name) with its numbers written as ``number`` does.

Stored data (JSON, CSV, Parquet) keeps full precision: these are for reading only.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

__all__ = [
    "BELOW_TINY",
    "EXACT",
    "TINY",
    "error_text",
    "is_number",
    "number",
    "percent",
    "readable",
    "seconds",
]

TINY = 1e-12
"""Errors below this magnitude are a solver's round-off, not a result."""
EXACT = "exact"
"""An error that is exactly zero."""
BELOW_TINY = "below 1e-12"
"""An error below ``TINY`` in magnitude."""


def _plain(value: Any) -> Any:
    """numpy scalars as Python ones (``np.float32(2)`` as ``2.0``, ``np.bool_`` as bool)."""
    return value.item() if isinstance(value, np.generic) else value


def is_number(value: Any) -> bool:
    """An int or float (numpy's included), not a bool."""
    value = _plain(value)
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _scientific(value: float, digits: int) -> str:
    """``6.1185e6``, ``1e7``: up to ``digits`` significant digits, a bare exponent."""
    mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
    if "." in mantissa:
        mantissa = mantissa.rstrip("0").rstrip(".")
    return f"{mantissa}e{int(exponent)}"


def number(value: Any, digits: int = 5) -> str:
    """A number for reading: ``digits`` significant digits in [1e-3, 1e5), else scientific
    (``6.1185e6``); integers as they are; ``nan``, ``inf``, ``-inf``; ``-`` for None;
    anything else as text."""
    value = _plain(value)
    if value is None:
        return "-"
    if not is_number(value) or isinstance(value, int):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    if value == 0:
        return "0"
    if 1e-3 <= abs(value) < 1e5:
        text = f"{value:.{digits}g}"
        return _scientific(value, digits) if "e" in text else text
    return _scientific(value, digits)


def error_text(value: Any, digits: int = 4) -> str:
    """An error or residual for reading: ``exact`` for 0, ``below 1e-12`` when smaller than
    ``TINY`` in magnitude, else ``number(value, digits)``."""
    value = _plain(value)
    if is_number(value) and math.isfinite(value):
        if value == 0:
            return EXACT
        if abs(value) < TINY:
            return BELOW_TINY
    return number(value, digits)


def percent(fraction: Any) -> str:
    """A relative difference (a fraction, -0.0645) as ``-6.45 %``; ``-`` for None and NaN."""
    fraction = _plain(fraction)
    if not is_number(fraction) or not math.isfinite(fraction):
        return "-"
    return f"{100 * fraction:+.2f} %"


def relative_percent(value: Any, reference: Any) -> str:
    """``value`` against ``reference`` as ``percent((value - reference) / |reference|)``;
    ``-`` when either is missing or the reference is 0 or below ``TINY`` in magnitude (a
    difference relative to round-off says nothing)."""
    value, reference = _plain(value), _plain(reference)
    if not (is_number(value) and is_number(reference)) or not abs(reference) >= TINY:
        return "-"
    return percent((value - reference) / abs(reference))


def seconds(value: Any) -> str:
    """A duration (s) for reading: ``0.044 s``, ``1.25 s``, ``27.4 s``, ``2 min 13 s`` from a
    minute on; ``-`` for None and NaN."""
    value = _plain(value)
    if not is_number(value) or not math.isfinite(value):
        return "-"
    if abs(value) >= 60:
        minutes, rest = divmod(round(abs(value)), 60)
        return f"{'-' if value < 0 else ''}{minutes} min {rest} s"
    if abs(value) >= 10:
        return f"{value:.1f} s"
    return f"{number(value, 2)} s" if abs(value) < 1 else f"{value:.2f} s"


_SCIENTIFIC = re.compile(r"(?<![\w.])(-?\d+(?:\.\d+)?)e([+-]?)0*(\d+)(?![\w.])")
_LONG_FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d{6,}(?![\w.])")


def readable(text: str) -> str:
    """Stored text (a note, an experiment's name, an error message) with its numbers written
    as ``number`` does: ``6.11852e+06`` as ``6.11852e6``, ``33.692699416227924`` as ``33.693``."""

    def exponent(match: re.Match[str]) -> str:
        sign = "-" if match.group(2) == "-" else ""
        return f"{match.group(1)}e{sign}{int(match.group(3))}"

    text = _SCIENTIFIC.sub(exponent, text)
    return _LONG_FLOAT.sub(lambda match: number(float(match.group(0))), text)
