"""The reproductions of the report's sections 2 and 3 meet the report's figures, and their
numbers are the stored reference outputs (``tests/data/reference/open_loop.json`` and
``closed_loop.json``, at the tolerances of ``tolerances.toml``).

The fixtures are the reproductions that ``robotmpc reproduce open-loop`` and ``robotmpc
reproduce closed-loop --seeds 5`` print, each computed once for all the tests below."""

from __future__ import annotations

import json
import math
import re

import pytest

from reference_tolerances import load, row_differences
from robotmpc.cli import main
from robotmpc.experiments.reproduction import format_table, reproduce_closed_loop, reproduce_open_loop
from robotmpc.experiments.reproduction.closed_loop import FIGURE12
from robotmpc.experiments.reproduction.open_loop import extrapolate_limit
from robotmpc.models.two_link import joint_order
from robotmpc.reports.reproduction_figures import write_closed_loop_figures, write_open_loop_figures

SEEDS = 5
"""Seeds per figure-12 case, as the stored closed-loop output was made."""


@pytest.fixture(scope="module")
def open_loop():
    return reproduce_open_loop()


@pytest.fixture(scope="module")
def closed_loop():
    return reproduce_closed_loop(seeds=SEEDS)


def _as_printed(rows) -> dict:
    """The rows as ``--json`` prints them (through JSON, so that floats and None are as read)."""
    return json.loads(json.dumps({"rows": [row.to_dict() for row in rows]}))


@pytest.mark.parametrize("name", ["open_loop", "closed_loop"])
def test_the_reproductions_agree_with_the_stored_numbers(name, request, tolerances):
    rows = request.getfixturevalue(name).rows
    found = row_differences(load(name), _as_printed(rows), name, tolerances)
    assert not found, "\n".join(found[:20])


def test_reproduce_open_loop_cli_json(capsys, monkeypatch, open_loop):
    """The command prints the reproduction's rows, as the stored output was made."""
    import robotmpc.experiments.reproduction as reproduction

    monkeypatch.setattr(reproduction, "reproduce_open_loop", lambda *a, **kw: open_loop)
    assert main(["reproduce", "open-loop", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == _as_printed(open_loop.rows)


def _row(rows, experiment, quantity):
    matches = [row for row in rows if row.experiment == experiment and row.quantity == quantity]
    assert len(matches) == 1, (experiment, quantity)
    return matches[0]


def test_open_loop_table_meets_the_report(open_loop):
    rows = open_loop.rows
    exact = _row(rows, "exact terminal, N=30, linear guess", "cost")
    assert exact.robotmpc <= exact.report
    assert _row(rows, "exact terminal, N=30, linear guess", "max |terminal error|").robotmpc < 1e-6
    best = _row(rows, "exact terminal, N=30, best of 16 starts", "cost")
    assert best.robotmpc <= exact.robotmpc
    assert _row(rows, "exact terminal, N=30, best of 16 starts", "max |terminal error|").robotmpc < 1e-6
    # Both optima found and told apart: as the report says, joint2-later is the lower one.
    for suffix in ("", " windowed"):
        later = _row(rows, f"guide joint2-later{suffix}, best of 16 starts", "cost")
        earlier = _row(rows, f"guide joint2-earlier{suffix}, best of 16 starts", "cost")
        assert later.robotmpc < earlier.robotmpc - 1e4
        assert later.robotmpc <= later.report and earlier.robotmpc <= earlier.report
        assert "dq1 >= dq2 early" in later.note and "dq1 <= dq2 early" in earlier.note
    assert joint_order(open_loop.solutions["guide joint2-later"]) == "joint2-later"
    assert joint_order(open_loop.solutions["guide joint2-earlier"]) == "joint2-earlier"
    stage = [_row(rows, f"soft terminal, w={w:.0e}", "stage cost").robotmpc for w in (1e6, 1e7, 1e8)]
    assert stage[0] < stage[1] < stage[2]
    minimum = _row(rows, "minimum time, R=diag(0, 0), N=30", "tf")
    assert minimum.robotmpc <= 2.303
    assert _row(rows, "minimum time, R=diag(0, 0.0001), N=30", "tf").robotmpc == pytest.approx(
        3.696, abs=0.01
    )
    assert open_loop.min_time_limit_s is not None and open_loop.min_time_limit_s < minimum.robotmpc
    text = format_table(rows)
    assert "exact terminal, N=30, linear guess" in text and "6.5404e6" in text
    exact_line = next(
        line for line in text.splitlines() if "linear guess" in line and "terminal error" in line
    )
    assert "below 1e-12" in exact_line or "exact" in exact_line  # not the solver's 1e-36 round-off
    assert not re.search(r"[+-]\d{4,}\.\d\d %", text)  # no percentage against a tiny reference


def test_richardson_extrapolation_recovers_a_known_limit():
    values = [1.0 + 0.5 * h**2 for h in (0.4, 0.2, 0.1)]
    limit, order = extrapolate_limit(values)
    assert limit == pytest.approx(1.0, abs=1e-12) and order == pytest.approx(2.0)
    assert math.isnan(extrapolate_limit([1.0, 2.0, 1.5])[1])


def test_table3_robotmpc_settings_meet_the_report(closed_loop):
    rows = [row for row in closed_loop.rows if row.experiment.endswith("robotmpc (exact terminal)")]
    by_column = {}
    for row in rows:
        by_column.setdefault(row.experiment.split(";")[0], []).append(row)
    # Closed loop with correct parameters: far below the report's magnitudes.
    for row in by_column["Table 3, closed loop, correct, 0.2 s"]:
        assert row.robotmpc < row.report
    # Mismatch at 0.1 s: angle errors of 0.01 rad or less (the requirement).
    mismatch = by_column["Table 3, closed loop, mismatched, 0.1 s"]
    assert all(row.robotmpc <= 0.01 for row in mismatch[:2])
    assert all(row.robotmpc < 10 * row.report for row in mismatch)  # same order or smaller


def test_table3_report_settings_repeat_the_soft_open_loop_error(closed_loop):
    """With w = 1e7 fixed, closed loop ends where the soft open-loop solution ends (~0.22 rad)."""
    results = closed_loop.table3["report's settings (w = 1e7)"]
    open_error = results["open loop, correct"].terminal_error
    closed_error = results["closed loop, correct, 0.2 s"].terminal_error
    assert abs(closed_error[0]) > 0.1
    assert max(abs(a - b) for a, b in zip(open_error, closed_error, strict=True)) < 5e-3


def test_figure10_plans_coincide(closed_loop):
    for result in closed_loop.figure10.values():
        assert result.max_plan_deviation() < 0.5  # N m, against inputs of hundreds


def test_noisy_statistics_shape(closed_loop):
    assert len(closed_loop.noisy) == len(FIGURE12)
    stats = closed_loop.noisy[0]
    assert stats.errors.shape == (SEEDS, 4) and stats.variation.shape == (SEEDS, 2)
    assert (stats.worst_error >= stats.median_error).all()


def test_figures_are_written(open_loop, closed_loop, tmp_path):
    paths = write_open_loop_figures(open_loop, tmp_path / "open")
    paths += write_closed_loop_figures(closed_loop, tmp_path / "closed")
    names = {path.name for path in paths}
    for expected in (
        "figure2_local_optima.png",
        "figure3_soft_terminal.png",
        "figure4_cost_over_N.png",
        "figure5_cost_over_integrator.png",
        "figure6_minimum_time.png",
        "figure7_minimum_time_regularised.png",
        "figure9_input_hold.png",
        "figure10_plans_robotmpc_settings.png",
        "figure11a_open_loop_robotmpc_settings.png",
        "figure12_statistics.png",
    ):
        assert expected in names
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_reproduce_cli_rejects_unknown_part(capsys):
    assert main(["reproduce", "section-9"]) == 2
    assert "invalid choice: 'section-9'" in capsys.readouterr().err


def test_reproduce_closed_loop_cli_json(capsys, monkeypatch, closed_loop):
    """The command prints the reproduction's rows (the reproduction itself is tested above)."""
    import robotmpc.experiments.reproduction as reproduction

    monkeypatch.setattr(reproduction, "reproduce_closed_loop", lambda **kw: closed_loop)
    assert main(["reproduce", "closed-loop", "--seeds", "1", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record == _as_printed(closed_loop.rows)
    experiments = {row["experiment"] for row in record["rows"]}
    assert any(name.startswith("Table 3, closed loop, mismatched, 0.1 s") for name in experiments)
    assert all({"report", "robotmpc", "difference"} <= set(row) for row in record["rows"])
