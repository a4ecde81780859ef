"""Parts shared by robotmpc's self-contained HTML pages: numbers as text for reading, figures
embedded as data URIs, and the jinja2 templates (``robotmpc/reports/templates``) that hold
the pages' words, their style and their own checks (read by the browser tests).

``number``, ``error_text``, ``percent``, ``seconds`` and ``readable`` are
``robotmpc._format``'s, shared with the terminal tables and the result summaries; ``compact``
and ``vector`` are the page's own.

A page is ``render_page(template, **context)``: the context holds only this run's data
(numbers, names, embedded images); every sentence lives in the template. Autoescaping is on:
text from the data is escaped, and an undefined name is an error, not an empty string.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jinja2
from markupsafe import Markup, escape

from robotmpc._format import error_text, is_number, number, percent, readable, seconds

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


def compact(value: Any) -> str:
    """A setting as short as it reads: ``1e-6``, ``0.0001``, ``10``; ``-`` for None."""
    if not is_number(value):
        return "-" if value is None else str(value)
    return readable(f"{value:g}")


def vector(values: Sequence[Any] | None, unit: str = "", digits: int = 5) -> str:
    """``[0.8, -0.6] rad``; ``-`` for None."""
    if values is None:
        return "-"
    text = "[" + ", ".join(number(v, digits) for v in values) + "]"
    return f"{text} {unit}" if unit else text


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
