"""Every number of the stored reference outputs is reproduced, to the tolerance its computation
guarantees.

``tests/data/reference/*.json`` hold the JSON output of four commands, stored before the
layers were reorganised:

- ``robotmpc reproduce open-loop --json`` and ``robotmpc reproduce closed-loop --seeds 5 --json``
  (compared in ``test_reproduction.py``, on the reproductions its other tests check)
- ``robotmpc stability --json``
- ``robotmpc bench --json --mc-runs 0`` (compared: terminal errors, failures per closed loop,
  descriptions; run here with one repetition)

``tests/data/reference/tolerances.toml`` says how closely each number must agree and why: exact
for settings and counts, rounding for closed forms, IPOPT's tolerance for an optimum, the
bisection's width for the terminal level, and so on. A number that no rule covers fails the
test, so a new key must be classed before it is stored. Timings are not compared.
``pytest --reference-exact`` compares every number at 1e-9 relative instead (bit-for-bit
reproduction on the machine that stored them; opt-in).
"""

from __future__ import annotations

import dataclasses

from reference_tolerances import (
    Tolerances,
    _text_differences,
    differences,
    load,
    rows_by_key,
    run_json,
)
from robotmpc import FixedTimeProblem, OcpSolver
from robotmpc.control.terminal import TerminalDesign, design_terminal
from robotmpc.models.two_link import ArmParameters, arm_model


def test_stability_agrees_with_the_stored_numbers(capsys, tolerances):
    found = differences(load("stability"), run_json(["stability", "--json"], capsys), "stability", tolerances)
    assert not found, "\n".join(found[:20])


def test_bench_terminal_errors_agree_with_the_stored_numbers(capsys, tolerances):
    expected = load("bench")
    actual = run_json(["bench", "--json", "--mc-runs", "0", "--repetitions", "1"], capsys)
    assert [m["name"] for m in actual["modes"]] == [m["name"] for m in expected["modes"]]
    # Failures are summed over repetitions: compare them per closed loop.
    for data in (expected, actual):
        for mode in data["modes"]:
            mode["failures"] /= data["repetitions"]
    found = differences(expected["modes"], actual["modes"], "bench/modes", tolerances)
    assert not found, "\n".join(found[:20])


def test_every_stored_number_has_a_tolerance():
    """Each stored number's place is covered by a rule (otherwise it could never be checked)."""
    rules = Tolerances.load()
    for name in ("open_loop", "closed_loop"):
        for row in load(name)["rows"]:
            for key in ("robotmpc", "report", "unit", "note"):
                rules.for_place(f"{name}/{row['experiment']}/{row['quantity']}/{key}")
    differences(load("stability"), load("stability"), "stability", rules)
    differences(load("bench")["modes"], load("bench")["modes"], "bench/modes", rules)


def test_the_comparison_itself_catches_a_change():
    """A change beyond a place's tolerance is reported, one within it and a timing are not."""
    rules = Tolerances.load()
    stored = load("stability")
    assert (
        differences(
            stored, {**stored, "solve_time_s": 9.0, "margin": stored["margin"] + 5e-6}, "stability", rules
        )
        == []
    )
    assert differences(stored, {**stored, "margin": stored["margin"] + 2e-5}, "stability", rules)
    assert differences(stored, {**stored, "alpha_limited_by": "dq1"}, "stability", rules)
    assert differences(stored, {**stored, "kappa": stored["kappa"] * (1 + 1e-7)}, "stability", rules)
    # Printed numbers in a text hold to their last digit, and the text around them exactly.
    note = "u2: 1150.1 N m; failed steps 0"
    loop = Tolerances.load().for_place("closed_loop/x/y/note")
    assert _text_differences(note, "u2: 1150.2 N m; failed steps 0", loop, "n") == []
    assert _text_differences(note, "u2: 1150.4 N m; failed steps 0", loop, "n")
    assert _text_differences(note, "u2: 1150.1 N m; failed steps 1", loop, "n")
    assert _text_differences(note, "u1: 1150.1 N m; failed steps 0", loop, "n")


PERTURBED = dataclasses.replace(ArmParameters.benchmark(), b2=50.0 * (1 + 1e-4), name="perturbed")
"""The benchmark arm with its b2 (the second link's mass times its length terms) 1e-4 larger."""


def test_a_small_change_of_the_model_fails_the_stored_open_loop_cost(tolerances):
    """The fixed-time optimum's cost holds with the benchmark arm and fails with b2 1e-4 larger."""
    row = rows_by_key(load("open_loop"))["exact terminal, N=30, linear guess", "cost"]
    row = {"robotmpc": row["robotmpc"], "report": row["report"]}
    place = "open_loop/exact terminal, N=30, linear guess/cost"
    for params, agrees in ((ArmParameters.benchmark(), True), (PERTURBED, False)):
        result = OcpSolver(FixedTimeProblem(model=arm_model(params))).solve()
        found = differences(row, {**row, "robotmpc": result.cost}, place, tolerances)
        assert (found == []) is agrees, (params.name, result.cost, found)


def test_a_small_change_of_the_model_fails_the_stored_terminal_ingredients(tolerances):
    """Chen and Allgower's ingredients of the arm with b2 1e-4 larger fail the stored ones: the
    linearisation, P, K and the level all move by more than their tolerances."""
    stored = load("stability")
    found = differences(
        stored, design_terminal(TerminalDesign(model=PERTURBED)).to_dict(), "stability", tolerances
    )
    moved = {place.split(":")[0].split("/")[1] for place in found}
    assert {"A", "B", "K", "P", "alpha"} <= moved, found[:10]
