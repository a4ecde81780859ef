"""Parts shared by robotmpc's self-contained HTML pages: numbers as text for reading, figures
embedded as data URIs, and the jinja2 templates (``robotmpc/reports/templates``) that hold
the pages' words, their style and their own checks (read by the browser tests).

A page is ``render_page(template, **context)``: the context holds only this run's data
(numbers, names, embedded images); every sentence lives in the template. Autoescaping is on:
text from the data is escaped, and an undefined name is an error, not an empty string.
"""

from __future__ import annotations

import base64
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jinja2
from markupsafe import Markup, escape

__all__ = [
    "compact",
    "embedded",
    "error_text",
    "number",
    "percent",
    "readable",
    "render_page",
    "seconds",
    "vector",
]

TINY = 1e-12
"""Errors below this magnitude are said as "below 1e-12" (a solver's round-off, not a result)."""


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _scientific(value: float, digits: int) -> str:
    """``6.1185e6``, ``-4.2585e-36``: a mantissa of ``digits`` significant digits, a bare exponent."""
    mantissa, exponent = f"{value:.{digits - 1}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def number(value: Any, digits: int = 5) -> str:
    """A number for reading: ``digits`` significant digits in [1e-3, 1e5), else scientific
    (``6.1185e6``); integers as they are; ``-`` for None; anything else as text."""
    if value is None:
        return "-"
    if not _is_number(value):
        return str(value)
    if isinstance(value, int):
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
    """An error or residual for reading: ``exact`` for 0, ``below 1e-12`` for round-off,
    else ``number(value, digits)``."""
    if _is_number(value) and math.isfinite(value):
        if value == 0:
            return "exact"
        if abs(value) < TINY:
            return "below 1e-12"
    return number(value, digits)


def compact(value: Any) -> str:
    """A setting as short as it reads: ``1e-6``, ``0.0001``, ``10``; ``-`` for None."""
    if not _is_number(value):
        return "-" if value is None else str(value)
    return readable(f"{value:g}")


def percent(value: Any) -> str:
    """A relative difference (a fraction) as ``-6.45 %``; ``-`` for None."""
    if not _is_number(value) or not math.isfinite(value):
        return "-"
    return f"{100 * value:+.2f} %"


def seconds(value: Any) -> str:
    """A duration for reading: ``27.4 s``, ``0.044 s``, ``2 min 13 s``; ``-`` for None."""
    if not _is_number(value) or not math.isfinite(value):
        return "-"
    if value >= 120:
        minutes, rest = divmod(round(value), 60)
        return f"{minutes} min {rest} s"
    if value >= 10:
        return f"{value:.1f} s"
    return f"{value:.2g} s" if value < 1 else f"{value:.2f} s"


def vector(values: Sequence[Any] | None, unit: str = "", digits: int = 5) -> str:
    """``[0.8, -0.6] rad``; ``-`` for None."""
    if values is None:
        return "-"
    text = "[" + ", ".join(number(v, digits) for v in values) + "]"
    return f"{text} {unit}" if unit else text


_SCIENTIFIC = re.compile(r"(?<![\w.])(-?\d+(?:\.\d+)?)e([+-]?)0*(\d+)(?![\w.])")
_LONG_FLOAT = re.compile(r"(?<![\w.])-?\d+\.\d{6,}(?![\w.])")


def readable(text: str) -> str:
    """Stored text (a note, an experiment's name, an error message) with its numbers written
    as on the page: ``6.11852e+06`` as ``6.11852e6``, ``33.692699416227924`` as ``33.693``."""

    def exponent(match: re.Match[str]) -> str:
        sign = "-" if match.group(2) == "-" else ""
        return f"{match.group(1)}e{sign}{int(match.group(3))}"

    text = _SCIENTIFIC.sub(exponent, text)
    return _LONG_FLOAT.sub(lambda match: number(float(match.group(0))), text)


def embedded(path: Path, mime: str) -> str:
    """The file as a ``data:`` URI."""
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _nowrap(text: str) -> Markup:
    """Text that a line never breaks inside (a number in a sentence)."""
    return Markup('<span class="n">') + escape(text) + Markup("</span>")


def _environment() -> jinja2.Environment:
    environment = jinja2.Environment(
        loader=jinja2.PackageLoader("robotmpc.reports", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        lstrip_blocks=True,
    )
    environment.filters.update(
        num=number,
        g=compact,
        err=error_text,
        pct=percent,
        readable=readable,
        sec=seconds,
        vec=vector,
        nowrap=_nowrap,
    )
    return environment


def render_page(template: str, **context: Any) -> str:
    """The page ``template`` (a file of ``robotmpc/reports/templates``) filled with ``context``."""
    return _environment().get_template(template).render(**context)
