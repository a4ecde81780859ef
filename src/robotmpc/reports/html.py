"""The self-contained HTML page of a run, generated from the run's own data.

``build_report(out)`` reads only what a run stored in ``out`` (``manifest.json``, ``data/``,
``figures/``, ``animations/``) and writes ``out/report.html`` with every image embedded, so
the page reads offline and can be mailed as one file. Nothing is solved here.

Which page: the report's reproduction (``reports/templates/report.html.j2``: every number
beside the report's), a two-link problem of the user's (``two_link.html.j2``: its arm and
task, no comparison) or an arm (``robotmpc.reports.arm_page``). The words are the
templates'; this module gathers the data they state (``robotmpc.reports.report_data``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from robotmpc.reports.files import read_json_object
from robotmpc.reports.report_data import (
    closed_loop_data,
    common_context,
    open_loop_data,
    stored_problem,
    write_page,
)

__all__ = ["build_report"]


def build_report(out: str | Path) -> Path:
    """Write ``out/report.html`` from the data a run stored in ``out``; returns its path.

    A run about an arm (its manifest names one) gets the arm's page
    (``robotmpc.reports.arm_page``), a two-link problem of the user's its own page, the
    report's reproduction the page that compares it with the report."""
    out = Path(out)
    manifest = read_json_object(out / "manifest.json") or {}
    if manifest.get("arm"):
        from robotmpc.reports.arm_page import build_arm_page

        return build_arm_page(out, manifest)
    if manifest.get("two_link"):
        return _two_link_page(out, manifest)
    data = out / "data"
    context = common_context(out, manifest)
    context.update(
        problem=stored_problem(read_json_object(data / "problem.json"), manifest),
        open_loop=open_loop_data((read_json_object(data / "open_loop_rows.json") or {}).get("rows", [])),
        closed_loop=closed_loop_data(
            (read_json_object(data / "closed_loop_rows.json") or {}).get("rows", [])
        ),
    )
    return write_page(out, "report.html.j2", context)


def _two_link_page(out: Path, manifest: dict[str, Any]) -> Path:
    data = out / "data"
    problem = read_json_object(data / "two_link.json")
    if problem is None:
        from robotmpc.errors import ConfigError

        raise ConfigError(f"`{out}` holds no data/two_link.json: not a two-link run's folder")
    context = common_context(out, manifest)
    context.update(
        problem=problem,
        open_loop=read_json_object(data / "arm_open_loop.json") or {},
        closed_loop=read_json_object(data / "arm_closed_loop.json") or {},
    )
    return write_page(out, "two_link.html.j2", context)
