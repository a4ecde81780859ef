"""The HTML page of a run about an arm (``robotmpc run`` with ``model``): that arm, its task
and this run's own numbers, built only from what the run stored.

Reads ``manifest.json``, ``data/arm.json`` (the arm and the task,
``robotmpc.reports.arm_run.arm_description``), ``data/arm_open_loop.json``,
``data/arm_closed_loop.json``, ``figures/arm_*.png`` and ``animations/*.gif``; writes
``report.html`` (the template ``reports/templates/arm.html.j2``) with every image embedded.
Nothing is solved here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from robotmpc.reports.files import read_json_object
from robotmpc.reports.report_data import common_context, write_page

__all__ = ["build_arm_page"]


def _units(arm: dict[str, Any], key: str) -> str:
    """The joints' unit when they share one, else ``"m or rad"`` (``key``: unit or effort_unit)."""
    units = {str(joint[key]) for joint in arm.get("joints", [])}
    return units.pop() if len(units) == 1 else " or ".join(sorted(units))


def _weights(task: dict[str, Any]) -> list[Any]:
    weight = task.get("R")
    return list(weight) if isinstance(weight, (list, tuple)) else [weight]


def build_arm_page(out: str | Path, manifest: dict[str, Any] | None = None) -> Path:
    """Write ``out/report.html`` for an arm run from its stored data; returns its path."""
    out = Path(out)
    manifest = manifest if manifest is not None else read_json_object(out / "manifest.json") or {}
    arm = read_json_object(out / "data" / "arm.json")
    if arm is None:
        from robotmpc.errors import ConfigError

        raise ConfigError(f"`{out}` holds no data/arm.json: not an arm run's folder")
    context = common_context(out, manifest)
    context.update(
        arm=arm,
        open_loop=read_json_object(out / "data" / "arm_open_loop.json") or {},
        closed_loop=read_json_object(out / "data" / "arm_closed_loop.json") or {},
        source_name=Path(arm.get("source") or arm.get("spec") or "").name,
        position_unit=_units(arm, "unit"),
        effort_unit=_units(arm, "effort_unit"),
        weights=_weights(arm.get("task") or {}),
        skipped=manifest.get("skipped_parts") or {},
    )
    return write_page(out, "arm.html.j2", context)
