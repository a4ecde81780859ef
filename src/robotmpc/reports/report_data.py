"""The data that the pages state, gathered from what a run stored (no words, no solving).

The report's reproduction stores comparison rows (``data/open_loop_rows.json``,
``data/closed_loop_rows.json``: experiment, quantity, unit, report, robotmpc, note); this
module groups them into the tables of the page (Table 3 as the report's grid of cases and
terminal errors, figure 12 as a grid of cases), and picks the numbers that the page's
sentences state (``open_loop_data``, ``closed_loop_data``). Every number formatted here is
formatted for reading (``robotmpc.reports.page``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from robotmpc._files import atomic_write_text
from robotmpc.experiments.reproduction.table import is_error_quantity
from robotmpc.reports.files import read_json_object
from robotmpc.reports.page import embedded, error_text, number, percent, readable, render_page, seconds

__all__ = [
    "closed_loop_data",
    "common_context",
    "grid",
    "images",
    "open_loop_data",
    "outline",
    "settings_data",
    "stability_data",
    "stored_problem",
    "write_page",
]

Row = dict[str, Any]

_HEADING = re.compile(r'<section id="([^"]+)">\s*<h([23])>(.*?)</h\2>', re.DOTALL)
CONTENTS = "<!--contents-->"
"""Where a template wants its table of contents."""


# -- the table of contents ---------------------------------------------------------------------


def outline(page: str) -> str:
    """``page`` with its table of contents in place of ``CONTENTS``: a link to every
    ``<section id>`` whose heading is an ``<h2>``, and under it to those with an ``<h3>``."""
    if CONTENTS not in page:
        return page
    entries: list[dict[str, Any]] = []
    for anchor, level, title in _HEADING.findall(page):
        text = re.sub(r"<[^>]+>", "", title).strip()
        if level == "2":
            entries.append({"id": anchor, "title": text, "children": []})
        elif entries:
            entries[-1]["children"].append({"id": anchor, "title": text})
    return page.replace(CONTENTS, render_page("toc.html.j2", entries=entries), 1)


# -- rows ----------------------------------------------------------------------------------------


def _value_text(value: Any, quantity: str) -> str:
    return error_text(value) if is_error_quantity(quantity) else number(value)


def row_view(row: Row) -> dict[str, Any]:
    """A comparison row with its numbers as text: ``value_text``, ``report_text``,
    ``difference_text``; ``relative_text`` only where a relative difference reads (not for
    errors, whose reference may be a few thousandths)."""
    quantity = str(row.get("quantity", ""))
    relative = row.get("relative_difference")
    return {
        "experiment": readable(str(row.get("experiment", ""))),
        "quantity": quantity,
        "unit": str(row.get("unit") or ""),
        "note": readable(str(row.get("note") or "")),
        "value_text": _value_text(row.get("robotmpc"), quantity),
        "report_text": _value_text(row.get("report"), quantity),
        "difference_text": number(row.get("difference")) if row.get("report") is not None else "-",
        "relative_text": "-" if is_error_quantity(quantity) else percent(relative),
    }


def _group(rows: Sequence[Row]) -> dict[str, Any]:
    return {
        "rows": [row_view(row) for row in rows],
        "compared": any(row.get("report") is not None for row in rows),
    }


def _find(rows: Sequence[Row], experiment: str, quantity: str) -> Row | None:
    return next(
        (r for r in rows if r.get("experiment") == experiment and r.get("quantity") == quantity), None
    )


def _find_prefix(rows: Sequence[Row], prefix: str, quantity: str) -> Row | None:
    return next(
        (
            r
            for r in rows
            if str(r.get("experiment", "")).startswith(prefix) and r.get("quantity") == quantity
        ),
        None,
    )


def _float(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _ratio(value: Any, reference: Any) -> float | None:
    """value / reference - 1, or None."""
    a, b = _float(value), _float(reference)
    return None if a is None or b is None or b == 0 else a / b - 1


def grid(
    rows: Sequence[Row],
    case_of: Callable[[Row], str | None],
    *,
    verdicts: bool = False,
) -> dict[str, Any]:
    """Rows as a grid: one line per case (``case_of(row)``, None to leave a row out, in order
    of first appearance), one column per quantity (with its unit), each cell this run's
    value (``ours``) beside the reference's (``theirs``); with ``verdicts``, ``better`` or
    ``worse`` where this run's value is below or above the reference's."""
    cases: dict[str, dict[str, Row]] = {}
    columns: dict[str, str] = {}
    for row in rows:
        case = case_of(row)
        if case is None:
            continue
        quantity = str(row.get("quantity", ""))
        unit = str(row.get("unit") or "")
        columns.setdefault(quantity, f"{quantity} [{unit}]" if unit else quantity)
        cases.setdefault(case, {})[quantity] = row
    lines = []
    for case, by_quantity in cases.items():
        cells = []
        for quantity in columns:
            row = by_quantity.get(quantity, {})
            ours, theirs = _float(row.get("robotmpc")), _float(row.get("report"))
            verdict = ""
            if verdicts and ours is not None and theirs is not None:
                verdict = "better" if ours < theirs else "worse" if ours > theirs else ""
            cells.append(
                {
                    "ours": _value_text(ours, quantity),
                    "theirs": _value_text(theirs, quantity),
                    "verdict": verdict,
                }
            )
        lines.append({"name": readable(case), "cells": cells})
    compared = any(row.get("report") is not None for row in rows if case_of(row) is not None)
    return {"columns": list(columns.values()), "rows": lines, "compared": compared}


# -- section 2 -----------------------------------------------------------------------------------

_OPTIMA = re.compile(r"([0-9.]+e[+-]?\d+) \(([\w-]+), (\d+)x\)")
_STARTS = re.compile(r"best of (\d+) starts")
_TYPE = re.compile(r"optimum type ([\w-]+)")
_DIAG = re.compile(r"R=diag\(([^,]+), ([^)]+)\)")


def _kind(experiment: str) -> str:
    """Which table of section 2 a row belongs to."""
    for prefix, kind in (
        ("exact terminal", "optima"),
        ("guide", "optima"),
        ("soft terminal", "soft"),
        ("cost over N", "N"),
        ("integrator", "integrators"),
        ("minimum time", "minimum_time"),
    ):
        if experiment.startswith(prefix):
            return kind
    return "other"


def _optimum(row: Row | None) -> dict[str, Any] | None:
    if row is None:
        return None
    kind = _TYPE.search(str(row.get("note", "")))
    return {
        "cost": row.get("robotmpc"),
        "report": row.get("report"),
        "relative": _ratio(row.get("robotmpc"), row.get("report")),
        "type": kind.group(1) if kind else None,
        "experiment": row.get("experiment"),
    }


def _guided(rows: Sequence[Row], order: str) -> dict[str, Any] | None:
    row = next(
        (
            r
            for r in rows
            if str(r.get("experiment", "")).startswith(f"guide {order}, best of")
            and r.get("quantity") == "cost"
        ),
        None,
    )
    return None if row is None else _optimum(row)


def _minimum_times(rows: Sequence[Row]) -> list[dict[str, Any]]:
    found = []
    for row in rows:
        experiment = str(row.get("experiment", ""))
        match = _DIAG.search(experiment)
        if experiment.startswith("minimum time, R=") and match and row.get("quantity") == "tf":
            found.append(
                {
                    "R1": float(match.group(1)),
                    "R2": float(match.group(2)),
                    "tf": row.get("robotmpc"),
                    "report": row.get("report"),
                }
            )
    base = next((m for m in found if m["R2"] == 0 and m["R1"] == 0), None)
    for entry in found:
        entry["increase"] = _ratio(entry["tf"], base["tf"]) if base else None
        entry["report_increase"] = _ratio(entry["report"], base["report"]) if base else None
        tf, report = _float(entry["tf"]), _float(entry["report"])
        entry["gap"] = None if tf is None or report is None else abs(tf - report)
        base_report = _float(base["report"]) if base else None
        entry["below_report_base"] = tf is not None and base_report is not None and tf < base_report
    return found


def open_loop_data(rows: Sequence[Row]) -> dict[str, Any] | None:
    """Section 2's tables (``groups`` by kind: optima, soft, N, integrators, minimum_time,
    other) and the numbers its sentences state; None without rows."""
    if not rows:
        return None
    kinds: dict[str, list[Row]] = {}
    for row in rows:
        kinds.setdefault(_kind(str(row.get("experiment", ""))), []).append(row)
    best_row = _find_prefix(rows, "exact terminal, N=30, best of", "cost")
    starts = _STARTS.search(str(best_row.get("experiment", ""))) if best_row else None
    optima = [
        {"cost": float(cost), "type": kind, "count": int(count)}
        for cost, kind, count in _OPTIMA.findall(str(best_row.get("note", "")) if best_row else "")
    ]
    trapped = _find(rows, "guide joint2-later, linear guess only", "cost")
    earlier = _guided(rows, "joint2-earlier")
    later = _guided(rows, "joint2-later")
    limit = _find(rows, "minimum time, N -> infinity (Richardson)", "tf")
    return {
        "groups": {
            kind: _group(found) for kind, found in kinds.items() if kind not in ("soft", "N", "integrators")
        },
        "soft": grid(kinds["soft"], _experiment) if "soft" in kinds else None,
        "over_N": grid(kinds["N"], _experiment) if "N" in kinds else None,
        "integrators": grid(kinds["integrators"], _experiment) if "integrators" in kinds else None,
        "linear": _optimum(_find(rows, "exact terminal, N=30, linear guess", "cost")),
        "best": _optimum(best_row),
        "starts": int(starts.group(1)) if starts else None,
        "optima": optima,
        "later": later,
        "earlier": earlier,
        "trapped": None
        if trapped is None
        else {
            "cost": trapped.get("robotmpc"),
            "report": earlier["report"] if earlier else None,
            "relative": _ratio(trapped.get("robotmpc"), earlier["report"] if earlier else None),
            "above_best": bool(
                later and _float(later["cost"]) and trapped["robotmpc"] > later["cost"] * (1 + 1e-6)
            ),
        },
        "minimum_times": _minimum_times(rows),
        "limit": None
        if limit is None
        else {
            "tf": limit.get("robotmpc"),
            "report": limit.get("report"),
            "note": str(limit.get("note") or ""),
        },
    }


def _experiment(row: Row) -> str:
    return str(row.get("experiment", ""))


# -- section 3 -----------------------------------------------------------------------------------

_TABLE3 = re.compile(r"Table 3, (.+); (.+)")
_FIGURE12 = re.compile(r"figure 12, (.+)")
_SEEDS = re.compile(r"over (\d+) seeds")
_MEDIAN = re.compile(r"^median (.+) over \d+ seeds$")
_TREMBLING = re.compile(r"u2: ([0-9.eE+-]+) N m; failed steps (\d+)")


def _table3_setting(setting: str) -> Callable[[Row], str | None]:
    def case(row: Row) -> str | None:
        match = _TABLE3.fullmatch(str(row.get("experiment", "")))
        return match.group(1) if match and match.group(2) == setting else None

    return case


def _errors(rows: Sequence[Row], setting: str, case: str) -> list[float]:
    return [
        float(r["robotmpc"])
        for r in rows
        if r.get("experiment") == f"Table 3, {case}; {setting}" and _float(r.get("robotmpc")) is not None
    ]


def _report_errors(rows: Sequence[Row], case: str) -> list[float]:
    return [
        float(r["report"])
        for r in rows
        if str(r.get("experiment", "")).startswith(f"Table 3, {case};")
        and _float(r.get("report")) is not None
    ][:4]


def _largest_angle(rows: Sequence[Row], experiment: str, key: str) -> float | None:
    values = [
        _float(r.get(key)) for r in rows if r.get("experiment") == experiment and str(r.get("unit")) == "rad"
    ]
    found = [v for v in values if v is not None]
    return max(found) if found else None


def _table3_facts(rows: Sequence[Row], settings: list[str]) -> dict[str, Any]:
    """The numbers the Table 3 sentences state (None where a case is missing): the largest
    angle error of the nominal case (correct model, 0.2 s) under the report's stated settings,
    the report's and robotmpc's; the range of the mismatched open loop's errors (robotmpc's
    and the report's); the largest error of the mismatched closed loop at 0.1 s (robotmpc's,
    the report's) and how many times smaller it is than the open loop's."""
    ours = next((s for s in settings if s.startswith("robotmpc")), None)
    stated = next((s for s in settings if s.startswith("report")), None)
    nominal = "closed loop, correct, 0.2 s"
    facts: dict[str, Any] = dict.fromkeys(
        ("stated_nominal", "report_nominal", "ours_nominal", "drift", "report_drift", "closed", "factor")
    )
    facts.update(ours=ours, stated=stated)
    report_closed = _report_errors(rows, "closed loop, mismatched, 0.1 s")
    facts["report_closed"] = max(report_closed) if report_closed else None
    if stated:
        facts["stated_nominal"] = _largest_angle(rows, f"Table 3, {nominal}; {stated}", "robotmpc")
        facts["report_nominal"] = _largest_angle(rows, f"Table 3, {nominal}; {stated}", "report")
    if ours:
        facts["ours_nominal"] = _largest_angle(rows, f"Table 3, {nominal}; {ours}", "robotmpc")
        drift = _errors(rows, ours, "open loop, mismatched")
        report_drift = _report_errors(rows, "open loop, mismatched")
        closed = _errors(rows, ours, "closed loop, mismatched, 0.1 s")
        facts["drift"] = (min(drift), max(drift)) if drift else None
        facts["report_drift"] = (min(report_drift), max(report_drift)) if report_drift else None
        facts["closed"] = max(closed) if closed else None
        facts["factor"] = max(drift) / max(closed) if drift and closed and max(closed) > 0 else None
    return facts


def _figure12_case(row: Row) -> str | None:
    match = _FIGURE12.fullmatch(str(row.get("experiment", "")))
    return match.group(1) if match and "median |error" in str(row.get("quantity", "")) else None


def _figure12_name(row: Row) -> str | None:
    match = _FIGURE12.fullmatch(str(row.get("experiment", "")))
    return match.group(1) if match else None


def _trembling(rows: Sequence[Row]) -> list[dict[str, Any]]:
    found = []
    for row in rows:
        match = _FIGURE12.fullmatch(str(row.get("experiment", "")))
        if match and str(row.get("quantity", "")).startswith("median input variation"):
            extra = _TREMBLING.search(str(row.get("note", "")))
            found.append(
                {
                    "case": match.group(1),
                    "u1": _float(row.get("robotmpc")),
                    "u2": float(extra.group(1)) if extra else None,
                    "failures": int(extra.group(2)) if extra else None,
                }
            )
    return found


def _schedule_effect(rows: Sequence[Row], trembling: list[dict[str, Any]]) -> dict[str, int]:
    """In how many (delta, noise) pairs the shrinking weight trembles less and misses more."""
    by_case = {entry["case"]: entry for entry in trembling}
    calmer = raised = pairs = 0
    for case, fixed in by_case.items():
        if not case.endswith("fixed weight"):
            continue
        shrinking = by_case.get(case.replace("fixed weight", "shrinking weight"))
        if shrinking is None or fixed["u1"] is None or shrinking["u1"] is None:
            continue
        pairs += 1
        calmer += shrinking["u1"] < fixed["u1"]
        errors = {
            name: max(
                (
                    float(r["robotmpc"])
                    for r in rows
                    if r.get("experiment") == f"figure 12, {name}" and _figure12_case(r)
                ),
                default=math.nan,
            )
            for name in (case, shrinking["case"])
        }
        raised += errors[shrinking["case"]] > errors[case]
    return {"pairs": pairs, "calmer": calmer, "raised": raised}


def closed_loop_data(rows: Sequence[Row]) -> dict[str, Any] | None:
    """Section 3's tables: ``table3`` (one grid per controller setting, this run's terminal
    errors beside the report's), ``figure12`` (median errors over seeds beside the report's
    single draws), ``trembling`` (input total variation), ``plans`` (figure 10 rows) and the
    numbers its sentences state; None without rows."""
    if not rows:
        return None
    settings: list[str] = []
    for row in rows:
        match = _TABLE3.fullmatch(str(row.get("experiment", "")))
        if match and match.group(2) not in settings:
            settings.append(match.group(2))
    settings.sort(key=lambda s: not s.startswith("robotmpc"))  # ours first, then the report's stated settings
    seeds = next((_SEEDS.search(str(r.get("quantity", ""))) for r in rows if _figure12_case(r)), None)
    trembling = _trembling(rows)
    # Figure 12's columns are the errors; "median ... over N seeds" is said by the grid's header.
    figure12_rows = [
        {**r, "quantity": _MEDIAN.sub(r"\1", str(r.get("quantity", "")))} for r in rows if _figure12_case(r)
    ]
    return {
        "table3": [{"setting": s, "grid": grid(rows, _table3_setting(s), verdicts=True)} for s in settings],
        "facts": _table3_facts(rows, settings),
        "figure12": grid(figure12_rows, _figure12_name) if figure12_rows else None,
        "trembling": trembling,
        "effect": _schedule_effect(rows, trembling),
        "seeds": int(seeds.group(1)) if seeds else None,
        "plans": _group([r for r in rows if str(r.get("experiment", "")).startswith("figure 10")]),
        "other": _group(
            [
                r
                for r in rows
                if not _TABLE3.fullmatch(str(r.get("experiment", "")))
                and not str(r.get("experiment", "")).startswith(("figure 10", "figure 12"))
            ]
        ),
    }


# -- stability, problem, settings -----------------------------------------------------------------


def stability_data(record: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stored stability record with ``check``, ``receding`` and ``region`` (empty when
    absent); None when the part did not run."""
    if not record:
        return None
    if record.get("error"):
        return {"error": readable(str(record["error"]))}
    return {
        **record,
        "check": record.get("sample_check") or {},
        "receding": record.get("receding_horizon") or {},
        "region": record.get("region_of_attraction") or {},
    }


def stored_problem(record: dict[str, Any] | None, manifest: dict[str, Any]) -> dict[str, Any] | None:
    """The run's problem record (``data/problem.json``); for a folder of an earlier robotmpc
    without one, the report's problem with the scenario's parameters when they can be read."""
    if record:
        return record
    from robotmpc.errors import ConfigError
    from robotmpc.reports.two_link_run import report_problem

    params = (manifest.get("scenario") or {}).get("params", "benchmark")
    try:
        return report_problem(str(params))
    except (ConfigError, OSError):
        return None


def _setting_text(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (list, tuple)):
        return ", ".join(_setting_text(v) for v in value) if value else "none"
    if isinstance(value, dict):
        return "; ".join(f"{k} {_setting_text(v)}" for k, v in value.items() if v is not None)
    return number(value) if isinstance(value, (int, float)) else str(value)


def settings_data(manifest: dict[str, Any]) -> dict[str, Any]:
    """The scenario, the versions and machine, and the wall times as (label, text) pairs."""
    scenario = manifest.get("scenario") or {}
    versions = dict(manifest.get("versions") or {})
    machine = manifest.get("machine") or {}
    rows = [(package, str(version)) for package, version in versions.items()]
    if manifest.get("git_revision"):
        rows.append(("git revision", str(manifest["git_revision"])))
    if machine.get("cpus") is not None:
        rows.append(("CPUs", str(machine["cpus"])))
    if machine.get("platform"):
        rows.append(("platform", str(machine["platform"])))
    if manifest.get("started"):
        rows.append(("started", str(manifest["started"])))
    times = [(part, seconds(value)) for part, value in (manifest.get("wall_times_s") or {}).items()]
    return {
        "scenario": [(key, _setting_text(value)) for key, value in scenario.items()],
        "versions": rows,
        "times": times,
    }


# -- what every page shows, and writing it -----------------------------------------------------


def images(folder: Path, suffix: str, mime: str) -> dict[str, str]:
    """Every ``*suffix`` file of ``folder`` as a ``data:`` URI, by file name."""
    if not folder.is_dir():
        return {}
    return {path.name: embedded(path, mime) for path in sorted(folder.glob(f"*{suffix}")) if path.is_file()}


def _trajectory_labels(out: Path) -> dict[str, str]:
    stored = read_json_object(out / "data" / "trajectories.json") or {}
    return {
        f"{key}.gif": str(record.get("label", key))
        for key, record in stored.items()
        if isinstance(record, dict)
    }


def write_page(out: Path, template: str, context: dict[str, Any]) -> Path:
    """Render ``template`` with ``context``, put in its table of contents, write report.html."""
    page = outline(render_page(template, **context)).lstrip()
    path = out / "report.html"
    atomic_write_text(path, page, prefix=f".{path.name}.", suffix=".tmp")
    return path


def common_context(out: Path, manifest: dict[str, Any]) -> dict[str, Any]:
    """What every page shows: the figures and animations (``data:`` URIs by file name), the
    motions' labels (by GIF name), the settings, the stability record and the obstacles'
    (``data/obstacles.json``; None without)."""
    return {
        "manifest": manifest,
        "figures": images(out / "figures", ".png", "image/png"),
        "animations": images(out / "animations", ".gif", "image/gif"),
        "motions": _trajectory_labels(out),
        "settings": settings_data(manifest),
        "stability": stability_data(read_json_object(out / "data" / "stability.json")),
        "obstacles": read_json_object(out / "data" / "obstacles.json"),
    }
