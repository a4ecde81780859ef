"""Every number of the stored reference outputs is reproduced, to the tolerance its computation
guarantees.

``tests/data/reference/*.json`` hold the JSON output of four commands, stored before the
layers were reorganised:

- ``robotmpc reproduce open-loop --json``
- ``robotmpc reproduce closed-loop --seeds 5 --json``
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
import fnmatch
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from robotmpc import FixedTimeProblem, OcpSolver
from robotmpc.cli import main
from robotmpc.control.terminal import TerminalDesign, design_terminal
from robotmpc.models.two_link import ArmParameters, arm_model

REFERENCE = Path(__file__).parent / "data" / "reference"
TIMING_KEYS = {"ratio_vs_baseline", "machine", "monte_carlo", "repetitions"}
ROW_DERIVED = {"difference", "relative_difference"}
EXACT_RTOL, EXACT_ATOL = 1e-9, 1e-12
NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def is_timing(key: str) -> bool:
    return key in TIMING_KEYS or key.endswith("_s") or "time" in key


@dataclasses.dataclass(frozen=True)
class Tolerance:
    """|actual - stored| <= atol + rtol * |stored|, for the reason ``why``."""

    rtol: float
    atol: float
    why: str

    def holds(self, stored: float, actual: float) -> bool:
        return abs(actual - stored) <= self.atol + self.rtol * abs(stored)


@dataclasses.dataclass(frozen=True)
class Tolerances:
    """The rules of ``tolerances.toml``: the first pattern that matches a place gives its class."""

    rules: tuple[tuple[str, Tolerance], ...]
    exact: bool = False

    @classmethod
    def load(cls, path: Path = REFERENCE / "tolerances.toml", *, exact: bool = False) -> Tolerances:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        classes = {name: Tolerance(**spec) for name, spec in data["classes"].items()}
        return cls(tuple((rule["pattern"], classes[rule["class"]]) for rule in data["rule"]), exact)

    def for_place(self, place: str) -> Tolerance:
        if self.exact:
            return Tolerance(EXACT_RTOL, EXACT_ATOL, "bit-for-bit on the storing machine (--reference-exact)")
        for pattern, tolerance in self.rules:
            if fnmatch.fnmatchcase(place, pattern):
                return tolerance
        raise LookupError(f"{place}: no rule of tolerances.toml covers it")


def _printed_step(text: str) -> float:
    """One unit in the last printed digit of a number's text (1e-4 for "0.3714", 1e3 for
    "1.150e+06"); 0 for an integer ("12": a count, compared exactly)."""
    mantissa, _, exponent = text.lower().partition("e")
    if "." not in mantissa and not exponent:
        return 0.0
    decimals = len(mantissa.partition(".")[2])
    return 10.0 ** (int(exponent or 0) - decimals)


def _text_differences(stored: str, actual: str, tolerance: Tolerance, place: str) -> list[str]:
    """Texts equal but for their numbers, each within its printed precision or ``tolerance``
    (integers exactly)."""
    mismatch = [f"{place}: expected {stored!r}, got {actual!r}"]
    if NUMBER.sub("#", stored) != NUMBER.sub("#", actual):
        return mismatch
    for a_text, b_text in zip(NUMBER.findall(stored), NUMBER.findall(actual), strict=True):
        a, b = float(a_text), float(b_text)
        step = _printed_step(a_text)
        if not (abs(a - b) <= step * 1.0001 or (step and tolerance.holds(a, b)) or a == b):
            return mismatch
    return []


def differences(stored: Any, actual: Any, place: str, tolerances: Tolerances) -> list[str]:
    """Where ``actual`` departs from ``stored`` (nested dicts, lists, numbers, strings) by more
    than the tolerance of its place."""
    if isinstance(stored, dict):
        if not isinstance(actual, dict):
            return [f"{place}: expected a mapping, got {actual!r:.80}"]
        found = []
        for key, value in stored.items():
            if is_timing(key):
                continue
            if key not in actual:
                found.append(f"{place}/{key}: missing")
            else:
                found += differences(value, actual[key], f"{place}/{key}", tolerances)
        return found
    if isinstance(stored, list):
        if not isinstance(actual, list) or len(actual) != len(stored):
            return [f"{place}: expected {len(stored)} items, got {actual!r:.80}"]
        pairs = enumerate(zip(stored, actual, strict=True))
        return [d for i, (s, a) in pairs for d in differences(s, a, f"{place}/{i}", tolerances)]
    if isinstance(stored, bool) or stored is None:
        return [] if stored == actual else [f"{place}: expected {stored!r}, got {actual!r}"]
    tolerance = tolerances.for_place(place)
    if isinstance(stored, str):
        if not isinstance(actual, str):
            return [f"{place}: expected {stored!r}, got {actual!r}"]
        return _text_differences(stored, actual, tolerance, place)
    if not isinstance(actual, (int, float)) or isinstance(actual, bool):
        return [f"{place}: expected {stored!r}, got {actual!r}"]
    if tolerance.holds(stored, actual):
        return []
    return [f"{place}: expected {stored!r}, got {actual!r} (tolerance: {tolerance.why})"]


def row_differences(stored: Any, actual: Any, name: str, tolerances: Tolerances) -> list[str]:
    """A table's rows compared by (experiment, quantity); each row's ``difference`` and
    ``relative_difference`` must follow from its own ``robotmpc`` and ``report`` values."""
    stored_rows, actual_rows = rows_by_key(stored), rows_by_key(actual)
    if stored_rows.keys() != actual_rows.keys():
        return [f"{name}: rows {sorted(stored_rows.keys() ^ actual_rows.keys())} differ"]
    found = []
    for (experiment, quantity), row in stored_rows.items():
        place, mine = f"{name}/{experiment}/{quantity}", actual_rows[experiment, quantity]
        kept = {k: v for k, v in row.items() if k not in ROW_DERIVED | {"experiment", "quantity"}}
        found += differences(kept, mine, place, tolerances)
        found += _derived_differences(mine, place)
    return found


def _derived_differences(row: dict[str, Any], place: str) -> list[str]:
    ours, theirs = row["robotmpc"], row["report"]
    if not isinstance(theirs, (int, float)) or not isinstance(ours, (int, float)):
        return [] if row["difference"] is None else [f"{place}/difference: expected None"]
    expected = (ours - theirs, (ours - theirs) / theirs if theirs else None)
    got = (row["difference"], row["relative_difference"])
    if all(
        e == g or (e is not None and g is not None and math.isclose(e, g, rel_tol=1e-12))
        for e, g in zip(expected, got, strict=True)
    ):
        return []
    return [f"{place}: difference {got} does not follow from robotmpc {ours} and report {theirs}"]


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> Any:
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def load(name: str) -> Any:
    return json.loads((REFERENCE / f"{name}.json").read_text(encoding="utf-8"))


def rows_by_key(data: Any) -> dict[tuple[str, str], Any]:
    return {(row["experiment"], row["quantity"]): row for row in data["rows"]}


@pytest.fixture(scope="module")
def tolerances(request: pytest.FixtureRequest) -> Tolerances:
    return Tolerances.load(exact=bool(request.config.getoption("--reference-exact")))


@pytest.mark.parametrize(
    ("name", "argv"),
    [
        ("open_loop", ["reproduce", "open-loop", "--json"]),
        ("closed_loop", ["reproduce", "closed-loop", "--seeds", "5", "--json"]),
    ],
)
def test_reproductions_agree_with_the_stored_numbers(name, argv, capsys, tolerances):
    found = row_differences(load(name), run_json(argv, capsys), name, tolerances)
    assert not found, "\n".join(found[:20])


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
