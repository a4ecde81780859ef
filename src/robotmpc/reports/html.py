"""The self-contained HTML report of a run: tables beside the report's values, figures, animations.

``build_report(out)`` reads only what a run stored in ``out`` (``manifest.json``, ``data/``,
``figures/``, ``animations/``) and writes ``out/report.html`` with every image embedded, so
the page reads offline and can be mailed as one file. Nothing is solved here.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robotmpc._files import atomic_write_text
from robotmpc.reports.files import read_json_object
from robotmpc.reports.page import SCRIPT as _SCRIPT
from robotmpc.reports.page import STYLE as _STYLE
from robotmpc.reports.page import figures_html as _figures
from robotmpc.reports.page import number as _number

__all__ = ["build_report"]

SECTION2_FIGURES = (
    ("figure2_local_optima.png", "Figure 2: the two local optima picked by the guiding constraints."),
    ("figure3_soft_terminal.png", "Figure 3: the terminal penalty weight trades terminal error for energy."),
    ("figure4_cost_over_N.png", "Figure 4: cost over the number of intervals."),
    ("figure4_iterations_over_N.png", "Figure 4: IPOPT iterations over the number of intervals."),
    ("figure5_cost_over_integrator.png", "Figure 5: cost over integrators at N = 30."),
    ("figure6_minimum_time.png", "Figure 6: minimum time, bang-bang on joint 1."),
    (
        "figure7_minimum_time_regularised.png",
        "Figure 7: minimum time with a small input regulariser on joint 2.",
    ),
)
SECTION3_FIGURES = (
    (
        "figure9_input_hold.png",
        "Figure 9: zero-order hold reproduces the OCP; linear interpolation does not.",
    ),
    ("figure10_plans_report_settings.png", "Figure 10: the plans coincide (report's settings)."),
    ("figure10_plans_robotmpc_settings.png", "Figure 10: the plans coincide (robotmpc's settings)."),
    ("figure11a_open_loop_robotmpc_settings.png", "Figure 11a: open loop with the mismatched model."),
    (
        "figure11b_closed_loop_robotmpc_settings.png",
        "Figure 11b: closed loop with the mismatched model, 0.2 s.",
    ),
    ("figure11a_open_loop_report_settings.png", "Figure 11a with the report's weight."),
    ("figure11b_closed_loop_report_settings.png", "Figure 11b with the report's weight."),
    ("figure12_statistics.png", "Figure 12 as statistics over seeds."),
)
ANIMATIONS = (
    ("open_loop_optimum.gif", "The open-loop optimum (tf = 3 s, N = 30)."),
    ("minimum_time.gif", "The minimum-time motion with a small regulariser on joint 2."),
    ("closed_loop.gif", "A closed loop with the mismatched model, delta = 0.1 s."),
    ("receding_horizon.gif", "Receding-horizon NMPC with the terminal region, regulating at the target."),
)

EXPLANATIONS = {
    "open_loop": [
        "The report's costs are local optima from one initial guess. A multi-start search finds two "
        "local optima of the exact-terminal problem: 6.1185e6 (joint 1 leads, joint 2 peaks later) "
        "and 6.1460e6 (joint 2 peaks earlier; the linear-interpolation guess lands here). As the "
        "report says, the joint2-later optimum is the lower one; both are below its 6.5404e6 and 6.8751e6.",
        "From the linear guess alone, the joint2-later guided problem stops at a third local optimum, "
        "6.8925e6, within 0.3 % of the report's 6.8751e6: guiding constraints pick a family of "
        "solutions, not one point, and a search over guesses is still needed inside it.",
        "The minimum time is 2.268 s against the report's 2.303 s: again a better local optimum "
        "(random restarts find nothing lower). The R = diag(0, 1e-6) time is 1.05 % above our own "
        "R = 0 time but below the report's R = 0 time, so the two percentages do not compare; "
        "R = diag(0, 1e-4) matches the report to 5e-4 s.",
    ],
    "closed_loop": [
        "With a fixed soft weight the nominal shrinking-horizon loop repeats the open-loop soft "
        "solution (principle of optimality), so the report's stated w = 1e7 ends 0.22 rad from the "
        "target, far above its Table 3. robotmpc's settings (exact terminal state, soft retry at "
        "w = 1e10 where it is out of reach) meet the table's magnitudes.",
        "Open loop with the mismatched model drifts further than in the report (1.5-2.6 against "
        "0.5-1.1): the drift depends on the plan, and robotmpc's lower-cost optimum moves faster late "
        "in the motion. Feedback reduces the error by two orders of magnitude in both.",
        "The report's noisy runs are single draws; here each case is run over many seeds. The "
        "shrinking weight calms the trembling (input total variation over the last second) and "
        "raises the terminal error, as the report says.",
    ],
}


def _relative(value: Any) -> str:
    return "-" if value is None else f"{100 * value:+.2f}%"


def _rows_table(rows: Sequence[dict[str, Any]]) -> str:
    header = "".join(
        f"<th>{name}</th>"
        for name in ("experiment", "quantity", "report", "robotmpc", "difference", "relative", "explanation")
    )
    body = []
    for row in rows:
        quantity = row["quantity"] + (f" [{row['unit']}]" if row.get("unit") else "")
        body.append(
            "<tr>"
            f"<td>{html.escape(row['experiment'])}</td>"
            f"<td>{html.escape(quantity)}</td>"
            f"<td class='num'>{_number(row.get('report'))}</td>"
            f"<td class='num'>{_number(row.get('robotmpc'))}</td>"
            f"<td class='num'>{_number(row.get('difference'))}</td>"
            f"<td class='num'>{_relative(row.get('relative_difference'))}</td>"
            f"<td>{html.escape(row.get('note') or '')}</td>"
            "</tr>"
        )
    return f"<table><thead><tr>{header}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _notes(key: str) -> str:
    return "".join(f"<p class='note'>{html.escape(text)}</p>" for text in EXPLANATIONS.get(key, []))


def _find(rows: Sequence[dict[str, Any]], experiment: str, quantity: str) -> float | None:
    for row in rows:
        if row["experiment"] == experiment and row["quantity"] == quantity:
            value = row.get("robotmpc")
            return float(value) if value is not None else None
    return None


def _cards(open_rows: Sequence[dict[str, Any]], closed_rows: Sequence[dict[str, Any]]) -> str:
    cards = []
    cost = next(
        (
            row["robotmpc"]
            for row in open_rows
            if row["experiment"].startswith("exact terminal, N=30, best of")
        ),
        None,
    )
    if cost is not None:
        cards.append(("energy-optimal cost, tf = 3 s", f"{cost:.4e}", "report 6.5404e6"))
    tf = _find(open_rows, "minimum time, R=diag(0, 0), N=30", "tf")
    if tf is not None:
        cards.append(("minimum time", f"{tf:.4f} s", "report 2.303 s"))
    experiment = "Table 3, closed loop, mismatched, 0.1 s; robotmpc (exact terminal)"
    q1, q2 = _find(closed_rows, experiment, "|error q1|"), _find(closed_rows, experiment, "|error q2|")
    if q1 is not None and q2 is not None:
        cards.append(("closed loop, wrong model, 0.1 s", f"{max(q1, q2):.4f} rad", "largest angle error"))
    return (
        "<div class='cards'>"
        + "".join(
            f"<div class='card'><div class='value'>{html.escape(value)}</div>"
            f"<div class='label'>{html.escape(label)}<br>{html.escape(hint)}</div></div>"
            for label, value, hint in cards
        )
        + "</div>"
    )


STABILITY_FIGURES = (
    (
        "stability_receding_horizon.png",
        "Receding-horizon NMPC with the terminal cost and region: the value decreases.",
    ),
    (
        "stability_region_of_attraction.png",
        "Rest states from which the controller reaches the terminal region.",
    ),
)

STABILITY_NOTE = (
    "The report argues A1 to A6 in words. robotmpc computes Chen and Allgower's ingredients: the "
    "linearisation at the target, the LQR gain K, P from the Lyapunov equation with kappa, the level "
    "alpha_1 on which the linear feedback keeps the bounds, and the largest alpha <= alpha_1 on which "
    "the nonlinear remainder keeps the level decreasing (optimisation from several starts, cross-checked "
    "by sampling). The report's u-only stage cost does not satisfy A2 away from the target (u = 0 costs "
    "nothing), so a small state weight Q is added. The receding-horizon controller uses the terminal "
    "cost and the terminal constraint; its optimal value decreases from sample to sample by the stage "
    "cost, up to the OCP's discretisation error (RK4 against the RK45 plant)."
)


def _matrix(matrix: Sequence[Sequence[float]]) -> str:
    rows = "".join(
        "<tr>" + "".join(f"<td class='num'>{_number(v)}</td>" for v in row) + "</tr>" for row in matrix
    )
    return f"<table><tbody>{rows}</tbody></table>"


def _stability_section(record: dict[str, Any] | None, figures: Path) -> str:
    if not record:
        return ""
    check = record.get("sample_check", {})
    receding = record.get("receding_horizon", {})
    region = record.get("region_of_attraction", {})
    facts = [
        ("kappa (bound)", f"{_number(record.get('kappa'))} (< {_number(record.get('kappa_max'))})"),
        (
            "alpha_1 (bounds of the linear feedback)",
            f"{_number(record.get('alpha_1'))}, limited by {record.get('alpha_1_limited_by')}",
        ),
        (
            "alpha (terminal region)",
            f"{_number(record.get('alpha'))}, limited by {record.get('alpha_limited_by')}",
        ),
        ("margin kappa - worst ratio in Omega_alpha", _number(record.get("margin"))),
        ("Lyapunov residual", _number(record.get("lyapunov_residual"))),
        (
            "sampling cross-check",
            ", ".join(f"{k} {_number(v)}" for k, v in check.items() if not isinstance(v, (list, dict))),
        ),
        ("receding horizon: entered Omega_alpha at (s)", _number(receding.get("entered_time_s"))),
        (
            "receding horizon: worst value-decrease margin (relative)",
            _number(receding.get("worst_relative_margin")),
        ),
        (
            "region of attraction (feasible / points)",
            f"{region.get('feasible', '-')} / {region.get('points', '-')}",
        ),
    ]
    rows = "".join(
        f"<tr><th>{html.escape(label)}</th><td>{html.escape(str(value))}</td></tr>" for label, value in facts
    )
    parts = [
        "<h2>Stability: terminal cost and region (section 3e)</h2>",
        f"<p class='note'>{html.escape(STABILITY_NOTE)}</p>",
        f"<table><tbody>{rows}</tbody></table>",
    ]
    for key, label in (("K", "K (u = u_s + K (x - x_f))"), ("P", "P")):
        if isinstance(record.get(key), list):
            parts.append(f"<p><b>{html.escape(label)}</b></p>{_matrix(record[key])}")
    parts.append(_figures(figures, STABILITY_FIGURES))
    return "\n".join(parts)


def build_report(out: str | Path) -> Path:
    """Write ``out/report.html`` from the data a run stored in ``out``; returns its path.

    A run about an arm (its manifest names one) gets the arm's page
    (``robotmpc.reports.arm_page``), the report's benchmark this page."""
    out = Path(out)
    manifest = read_json_object(out / "manifest.json") or {}
    if manifest.get("arm"):
        from robotmpc.reports.arm_page import build_arm_page

        return build_arm_page(out, manifest)
    open_rows = (read_json_object(out / "data" / "open_loop_rows.json") or {}).get("rows", [])
    closed_rows = (read_json_object(out / "data" / "closed_loop_rows.json") or {}).get("rows", [])
    stability = read_json_object(out / "data" / "stability.json")
    figures = out / "figures"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        "<title>robotmpc: rest-to-rest control of a two-link arm</title>",
        f"<style>{_STYLE}</style><script>{_SCRIPT}</script></head><body>",
        "<h1>Rest-to-rest control of a two-link arm</h1>",
        "<p class='subtitle'>The report's study reproduced by robotmpc: every table beside the "
        "report's value, every figure redrawn, with animations of the arm.</p>",
        _cards(open_rows, closed_rows),
    ]
    if open_rows:
        parts += [
            "<h2>Section 2: open-loop optimal control and minimum time</h2>",
            _notes("open_loop"),
            _rows_table(open_rows),
            _figures(figures, SECTION2_FIGURES),
        ]
    if closed_rows:
        parts += [
            "<h2>Section 3: closed-loop shrinking-horizon NMPC</h2>",
            _notes("closed_loop"),
            _rows_table(closed_rows),
            _figures(figures, SECTION3_FIGURES),
        ]
    parts.append(_stability_section(stability, figures))
    animations = _figures(out / "animations", ANIMATIONS, mime="image/gif")
    if animations:
        parts += ["<h2>Animations</h2>", f"<div class='animations'>{animations}</div>"]
    parts += [
        "<h2>Run settings, versions and wall times</h2>",
        f"<pre>{html.escape(json.dumps({k: manifest.get(k) for k in ('scenario', 'versions', 'git_revision', 'machine', 'started', 'wall_times_s')}, indent=1))}</pre>",
        "</body></html>",
    ]
    path = out / "report.html"
    atomic_write_text(path, "\n".join(parts), prefix=f".{path.name}.", suffix=".tmp")
    return path
