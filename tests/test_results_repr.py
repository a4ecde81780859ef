"""Short ``repr`` and ``summary()`` of the result records a user meets.

Every record prints as one line (type, model, status, key scalars, array shapes) instead of
its arrays, solver statistics and plans; ``summary()`` states that result's own figures
(checked here against the record's fields, parsed back from the text) with the units of its
model's variables. Small problems: the benchmark with N = 10, a one-input cart model.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import re

import numpy as np
import pytest

from robotmpc import FixedTimeProblem, MinimumTimeProblem, OcpSolver
from robotmpc.experiments.studies.multistart import multistart

MAX_REPR = 300


def figure(summary: str, label: str) -> str:
    """The value that ``summary`` gives for the quantity ``label`` (the first token after it)."""
    match = re.search(rf"^\s*{re.escape(label)}\s{{2,}}(\S+(?: \S+)*)", summary, flags=re.MULTILINE)
    assert match is not None, f"no line for {label!r} in\n{summary}"
    return match.group(1)


def table_row(summary: str, first: str, unit: str) -> list[str]:
    """The cells of the table row that starts with ``first`` followed by ``unit``."""
    match = re.search(rf"^\s*{re.escape(first)}\s+{re.escape(unit)}\s+(.*)$", summary, flags=re.MULTILINE)
    assert match is not None, f"no row {first!r} [{unit}] in\n{summary}"
    return re.split(r"\s{2,}", match.group(1).strip())


def agrees(text: str, value: float, rel: float = 1e-3) -> bool:
    """``text`` states ``value`` (to ``rel``; ``below 1e-12`` for a magnitude below 1e-12,
    ``exact`` for 0)."""
    if text in ("below 1e-12", "exact"):
        return 0 < abs(value) < 1e-12 if text != "exact" else value == 0
    return float(text) == pytest.approx(value, rel=rel, abs=1e-300)


def one_short_line(text: str) -> None:
    assert "\n" not in text and len(text) < MAX_REPR, text


# -- OcpResult -----------------------------------------------------------------------------------


def test_ocp_repr_is_one_line_with_model_status_and_shapes(benchmark_ocp):
    named = dataclasses.replace(benchmark_ocp, model_name="benchmark")
    text = repr(named)
    one_short_line(text)
    assert text.startswith("OcpResult(model='benchmark', ")
    assert f"status={benchmark_ocp.status.value}" in text
    assert f"x {benchmark_ocp.x.shape}" in text and f"u {benchmark_ocp.u.shape}" in text
    assert agrees(re.search(r"cost=(\S+),", text).group(1), benchmark_ocp.cost)
    assert f"N={benchmark_ocp.u.shape[0]}," in text
    assert str(named) == text
    # Without a known model the repr says nothing of one.
    assert "model=" not in repr(dataclasses.replace(benchmark_ocp, model_name=None))


def test_model_name_changes_neither_equality_nor_pickling(benchmark_ocp):
    named = dataclasses.replace(benchmark_ocp, model_name="benchmark")
    assert named == benchmark_ocp  # the same arrays; the name is not compared
    restored = pickle.loads(pickle.dumps(named))
    assert restored.model_name == "benchmark" and repr(restored) == repr(named)
    np.testing.assert_array_equal(restored.x, named.x)
    fields = {f.name for f in dataclasses.fields(named)}
    assert {"status", "cost", "t", "x", "u", "terminal_error", "stats", "warm_start", "variables"} <= fields


def test_ocp_summary_states_its_cost_and_terminal_error_with_units(cart_ocp):
    r = dataclasses.replace(cart_ocp, model_name="cart")
    text = r.summary()
    assert text.splitlines()[0].startswith(f"OcpResult of model 'cart': {r.status.value}")
    assert agrees(figure(text, "cost"), r.cost) and agrees(figure(text, "end time tf"), r.tf)
    assert agrees(figure(text, "terminal cost"), r.terminal_cost)
    assert agrees(figure(text, "max |x(tf) - x_target|"), float(np.max(np.abs(r.terminal_error))), 1e-2)
    assert int(figure(text, "intervals N")) == r.u.shape[0]
    for i, (name, unit) in enumerate(zip(r.names.x_names, r.names.x_units, strict=True)):
        start, end, error = table_row(text, name, unit)
        assert agrees(start, r.x[0, i]) if r.x[0, i] else float(start) == 0.0
        assert agrees(end, r.x[-1, i], 1e-4) and agrees(error, r.terminal_error[i], 1e-2)
    low, high = table_row(text, "F", "N")
    assert agrees(low, r.u.min(), 1e-4) and agrees(high, r.u.max(), 1e-4)


def test_exact_zeros_and_tiny_errors_are_said_as_such(benchmark_ocp):
    """An error of 4e-36 reads as below 1e-12, an exact zero as exact, others as numbers."""
    errors = np.array([0.0, 4e-36, -2e-13, 0.25])
    r = dataclasses.replace(benchmark_ocp, terminal_error=errors)
    text = r.summary()
    cells = [
        table_row(text, name, unit)[2] for name, unit in zip(r.names.x_names, r.names.x_units, strict=True)
    ]
    assert cells == ["exact", "below 1e-12", "below 1e-12", "0.25"]
    assert figure(text, "max |x(tf) - x_target|") == "0.25"
    assert "terminal_error_max=below 1e-12" in repr(dataclasses.replace(r, terminal_error=errors[:3]))


def test_minimum_time_repr_gives_the_free_end_time():
    r = OcpSolver(MinimumTimeProblem(N=10)).solve()
    text = repr(r)
    one_short_line(text)
    assert agrees(re.search(r"tf=(\S+) s", text).group(1), r.tf, 1e-4)
    assert r.tf < 3.0  # faster than the fixed-time transfer: the end time is the solve's own
    assert agrees(figure(r.summary(), "end time tf"), r.tf, 1e-4)


# -- closed loops ------------------------------------------------------------------------------


def test_closed_loop_repr_is_short_and_names_the_model(closed_loop):
    text = repr(closed_loop)
    one_short_line(text)
    assert text.startswith("ClosedLoopResult(model='benchmark', status=ok, ")
    assert f"steps={len(closed_loop.steps)}," in text and f"failures={closed_loop.failures}," in text
    assert f"x {closed_loop.x.shape}" in text and f"u {closed_loop.u.shape}" in text
    error = float(np.max(np.abs(closed_loop.terminal_error)))
    assert agrees(re.search(r"terminal_error_max=(\S+),", text).group(1), error, 1e-2)
    # The records that hold plans print short too: a tuple of them stays a few lines' worth.
    assert len(repr(closed_loop.plans)) < MAX_REPR * len(closed_loop.plans)


def test_closed_loop_summary_states_its_own_figures(closed_loop):
    r = closed_loop
    text = r.summary()
    assert int(figure(text, "steps")) == len(r.steps) and int(figure(text, "failed solves")) == r.failures
    assert agrees(figure(text, "max |x(tf) - x_target|"), float(np.max(np.abs(r.terminal_error))), 1e-2)
    assert agrees(figure(text, "energy, integral of u'Ru dt"), r.energy)
    assert agrees(figure(text, "sampling interval delta"), r.settings.delta)
    assert agrees(figure(text, "solve time, max"), float(np.max(r.solve_times)), 1e-2)
    assert "soft, w = 1e7" in text  # the settings' terminal weight
    names = r.variables
    for i, (name, unit) in enumerate(zip(names.x_names, names.x_units, strict=True)):
        assert agrees(table_row(text, name, unit)[2], r.terminal_error[i], 1e-2)


def test_receding_horizon_repr_and_summary(receding):
    r = receding
    text = repr(r)
    one_short_line(text)
    assert text.startswith("RecedingHorizonResult(model='cart', ")
    assert f"steps={len(r.steps)}," in text and f"x {r.x.shape}" in text and f"u {r.u.shape}" in text
    summary = r.summary()
    assert int(figure(summary, "steps")) == len(r.steps)
    assert agrees(figure(summary, "terminal level alpha"), r.settings.terminal.alpha)
    entered = figure(summary, "entered Omega_alpha at")
    assert entered == "never" if r.entered_time is None else agrees(entered, r.entered_time)
    error = r.x_final - np.asarray(r.settings.terminal.x_target)
    assert agrees(figure(summary, "max |x(end) - x_target|"), float(np.max(np.abs(error))), 1e-2)
    assert agrees(table_row(summary, "v", "m/s")[2], error[1], 1e-2)


def test_multistart_repr_and_summary():
    result = multistart(FixedTimeProblem(N=10), 3, seed=1)
    text = repr(result)
    one_short_line(text)
    assert text.startswith("MultistartResult(model='benchmark', starts=3, ")
    assert f"optima={len(result.optima)}," in text and f"failures={result.failures}," in text
    summary = result.summary()
    assert len(summary.splitlines()) == 2 + len(result.optima)
    for rank, optimum in enumerate(result.optima, start=1):
        row = re.search(rf"^\s*{rank}\s+(\S+)\s+(\S+)\s+(\d+)", summary, flags=re.MULTILINE)
        assert row is not None and agrees(row.group(1), optimum.cost)
        assert row.group(2) == optimum.joint_order and int(row.group(3)) == optimum.count
    assert not math.isnan(result.optima[0].cost)


def test_a_solved_result_names_its_model() -> None:
    """The solvers fill ``model_name``, so the repr says which model was solved."""
    from robotmpc import FixedTimeProblem, OcpSolver

    result = OcpSolver(FixedTimeProblem(N=10)).solve()
    assert result.model_name == "benchmark"
    assert "model='benchmark'" in repr(result)
