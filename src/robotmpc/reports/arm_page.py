"""The HTML page of a run about an arm (``robotmpc run`` with ``model``): that arm, its task
and this run's own numbers, built only from what the run stored.

Reads ``manifest.json``, ``data/arm.json`` (the arm and the task,
``robotmpc.reports.arm_run.arm_description``), ``data/arm_open_loop.json``,
``data/arm_closed_loop.json``, ``figures/arm_*.png`` and ``animations/*.gif``; writes
``report.html`` with every image embedded. Nothing is solved here.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robotmpc._files import atomic_write_text
from robotmpc.reports.files import read_json_object
from robotmpc.reports.page import SCRIPT, STYLE, figures_html, number

__all__ = ["build_arm_page"]

_E = html.escape


def _facts(rows: Sequence[tuple[str, str]]) -> str:
    """A two-column table of label and (already escaped) value."""
    body = "".join(f"<tr><th>{_E(label)}</th><td>{value}</td></tr>" for label, value in rows)
    return f"<table><tbody>{body}</tbody></table>"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], numeric: Sequence[bool]) -> str:
    """A table of (already escaped) cells; ``numeric`` columns right-aligned."""
    head = "".join(f"<th>{_E(name)}</th>" for name in header)
    body = "".join(
        "<tr>"
        + "".join(
            f"<td class='num'>{cell}</td>" if right else f"<td>{cell}</td>"
            for cell, right in zip(row, numeric, strict=True)
        )
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _vector(values: Sequence[Any] | None, unit: str = "") -> str:
    if values is None:
        return "-"
    text = ", ".join(number(v) for v in values)
    return f"[{text}]" + (f" {_E(unit)}" if unit else "")


def _units(arm: dict[str, Any], key: str) -> str:
    """The joints' unit when they share one, else ``"rad or m"`` (``key``: unit or effort_unit)."""
    units = {joint[key] for joint in arm["joints"]}
    return units.pop() if len(units) == 1 else " or ".join(sorted(units))


def _cards(arm: dict[str, Any], open_loop: dict[str, Any], closed_loop: dict[str, Any]) -> str:
    cards = []
    fixed = open_loop.get("fixed_time")
    if fixed:
        cards.append((f"cost, tf = {number(fixed['tf'])} s", number(fixed["cost"]), fixed["status"]))
    fastest = open_loop.get("minimum_time")
    if fastest:
        cards.append(("minimum time", f"{fastest['tf']:.4f} s", fastest["status"]))
    if closed_loop:
        cards.append(
            (
                "closed loop, largest |x(tf) - target|",
                number(closed_loop["max_abs_terminal_error"]),
                f"{closed_loop['failures']} of {closed_loop['steps']} steps failed",
            )
        )
    cards.append(("joints", str(arm["dof"]), f"tip frame {arm['tip']}"))
    return (
        "<div class='cards'>"
        + "".join(
            f"<div class='card'><div class='value'>{_E(value)}</div>"
            f"<div class='label'>{_E(label)}<br>{_E(hint)}</div></div>"
            for label, value, hint in cards
        )
        + "</div>"
    )


def _arm_section(arm: dict[str, Any]) -> str:
    facts = [
        ("name", _E(arm["name"])),
        ("description", _E(arm["description"] or "-")),
        ("source file", f"<code>{_E(arm['source'] or arm['spec'])}</code>"),
        ("moving joints", str(arm["dof"])),
        ("tip frame", f"<code>{_E(arm['tip'])}</code>"),
        ("gravity in the base frame", _vector(arm["gravity"], "m/s^2")),
        ("joint damping in the model", "yes" if arm["damping"] else "no"),
    ]
    rows = [
        [
            str(i + 1),
            f"<code>{_E(joint['name'])}</code>",
            _E(joint["kind"]),
            number(joint["lower"]),
            number(joint["upper"]),
            _E(joint["unit"]),
            number(joint["velocity"]),
            number(joint["effort"]),
            _E(joint["effort_unit"]),
            number(arm["start"][i]),
            number(arm["target"][i]),
        ]
        for i, joint in enumerate(arm["joints"])
    ]
    header = (
        "#",
        "joint",
        "kind",
        "lower",
        "upper",
        "unit",
        "velocity limit (unit/s)",
        "effort limit",
        "effort unit",
        "start",
        "target",
    )
    numeric = (True, False, False, True, True, False, True, True, False, True, True)
    return "\n".join(
        [
            "<h2>The arm</h2>",
            _facts(facts),
            _table(header, rows, numeric),
            "<p class='note'>A limit shown as - is not given by the file (no bound).</p>",
        ]
    )


def _task_section(arm: dict[str, Any]) -> str:
    task = arm["task"]
    weight = task["R"]
    terminal = (
        "exact: x(tf) = target (at rest)"
        if task["terminal"] == "hard"
        else f"soft: w (x(tf) - target)'(x(tf) - target), w = {number(task['weight'])}"
    )
    position, effort = _units(arm, "unit"), _units(arm, "effort_unit")
    facts = [
        ("start (at rest)", _vector(arm["start"], position)),
        ("target (at rest)", _vector(arm["target"], position)),
        ("tip at the start", _vector(arm["start_tip"], "m")),
        ("tip at the target", _vector(arm["target_tip"], "m")),
        ("end time tf", f"{number(task['tf'])} s"),
        ("intervals N", f"{task['N']} (h = {number(arm['h'])} s), RK4, multiple shooting"),
        (
            "cost",
            f"integral of u'Ru dt, R = diag({_E(', '.join(number(v) for v in _as_list(weight)))})",
        ),
        ("terminal condition", _E(terminal)),
        (
            "bounds",
            _E(
                f"the file's limits (table above): lower <= q <= upper ({position}), "
                f"|dq| <= velocity ({position}/s), |u| <= effort ({effort})"
            ),
        ),
        (
            "minimum time",
            f"solved too, R = {number(task['minimum_time_R'])}" if task["minimum_time"] else "not solved",
        ),
    ]
    return "\n".join(["<h2>The task</h2>", _facts(facts)])


def _as_list(value: Any) -> list[Any]:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def _open_loop_section(open_loop: dict[str, Any], figures: Path) -> str:
    if not open_loop:
        return ""
    names = {"fixed_time": "fixed end time", "minimum_time": "minimum time"}
    rows = [
        [
            _E(names[key]),
            _E(record["status"]),
            number(record["cost"]),
            number(record["tf"]),
            str(record["iterations"]),
            number(1e3 * record["solve_time_s"]),
            number(record["max_abs_terminal_error"]),
        ]
        for key, record in open_loop.items()
        if key in names
    ]
    header = ("problem", "status", "cost", "tf (s)", "iterations", "solve time (ms)", "max |x(tf) - target|")
    return "\n".join(
        [
            "<h2>Open loop: optimal control</h2>",
            _table(header, rows, (False, False, True, True, True, True, True)),
            figures_html(
                figures,
                (
                    ("arm_open_loop.png", "The fixed-end-time optimum: one row per joint."),
                    ("arm_minimum_time.png", "The minimum-time motion: one row per joint."),
                ),
            ),
        ]
    )


def _closed_loop_section(arm: dict[str, Any], closed_loop: dict[str, Any], figures: Path) -> str:
    if not closed_loop:
        return ""
    loop = arm["loop"]
    times = closed_loop["solve_time_s"]
    payload = loop["plant_payload_kg"]
    facts = [
        ("control interval delta", f"{number(loop['delta'])} s"),
        (
            "estimator",
            _E(
                f"{loop['estimator']}, sensor noise std {number(loop['noise_std'])} (in the states' "
                f"units), EKF process std {number(loop['ekf_process_std'])}, seed {loop['seed']}"
            ),
        ),
        (
            "plant integrator",
            _E(
                loop["plant_integrator"]
                + (f"; the plant carries {payload:g} kg at the tip" if payload else "")
            ),
        ),
        ("steps (failed)", f"{closed_loop['steps']} ({closed_loop['failures']})"),
        ("terminal error x(tf) - target", _vector(closed_loop["terminal_error"])),
        ("energy (integral of u'Ru dt)", number(closed_loop["energy"])),
        (
            "solve time per step",
            f"median {number(_ms(times.get('median')))} ms, max {number(_ms(times.get('max')))} ms",
        ),
        ("solver build time", f"{number(closed_loop['build_time_s'])} s"),
        (
            "plant simulation",
            "ok" if closed_loop["plant_ok"] else f"FAILED: {_E(closed_loop['plant_message'])}",
        ),
    ]
    return "\n".join(
        [
            "<h2>Closed loop: shrinking-horizon NMPC</h2>",
            _facts(facts),
            figures_html(
                figures,
                (
                    (
                        "arm_closed_loop.png",
                        "The closed loop: the plant's states with the estimates, the applied input "
                        "with every step's plan.",
                    ),
                ),
            ),
        ]
    )


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else 1e3 * seconds


ANIMATIONS = (
    ("open_loop_optimum.gif", "The fixed-end-time optimum in 3D."),
    ("minimum_time.gif", "The minimum-time motion in 3D."),
    ("closed_loop.gif", "The closed loop in 3D."),
)


def build_arm_page(out: str | Path, manifest: dict[str, Any] | None = None) -> Path:
    """Write ``out/report.html`` for an arm run from its stored data; returns its path."""
    out = Path(out)
    manifest = manifest if manifest is not None else read_json_object(out / "manifest.json") or {}
    arm = read_json_object(out / "data" / "arm.json")
    if arm is None:
        from robotmpc.errors import ConfigError

        raise ConfigError(f"`{out}` holds no data/arm.json: not an arm run's folder")
    open_loop = read_json_object(out / "data" / "arm_open_loop.json") or {}
    closed_loop = read_json_object(out / "data" / "arm_closed_loop.json") or {}
    figures = out / "figures"
    name = arm["name"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>robotmpc: {_E(name)}, rest-to-rest motion</title>",
        f"<style>{STYLE}</style><script>{SCRIPT}</script></head><body>",
        f"<h1>{_E(name)}: rest-to-rest motion{' and NMPC' if closed_loop else ''}</h1>",
        f"<p class='subtitle'>robotmpc on the arm {_E(name)} with {arm['dof']} joints, read from "
        f"<code>{_E(Path(arm['source'] or arm['spec']).name)}</code>. Every number on this page is "
        "this run's own.</p>",
        _cards(arm, open_loop, closed_loop),
        _arm_section(arm),
        _task_section(arm),
        _open_loop_section(open_loop, figures),
        _closed_loop_section(arm, closed_loop, figures),
    ]
    animations = figures_html(out / "animations", ANIMATIONS, mime="image/gif")
    if animations:
        parts += ["<h2>Animations</h2>", f"<div class='animations'>{animations}</div>"]
    skipped = manifest.get("skipped_parts") or {}
    if skipped:
        items = "".join(f"<li>{_E(part)}: {_E(reason)}</li>" for part, reason in skipped.items())
        parts += ["<h2>Not run for an arm</h2>", f"<ul>{items}</ul>"]
    settings = {
        k: manifest.get(k)
        for k in ("scenario", "versions", "git_revision", "machine", "started", "wall_times_s")
    }
    parts += [
        "<h2>Run settings, versions and wall times</h2>",
        f"<pre>{_E(json.dumps(settings, indent=1))}</pre>",
        "</body></html>",
    ]
    path = out / "report.html"
    atomic_write_text(path, "\n".join(parts), prefix=f".{path.name}.", suffix=".tmp")
    return path
