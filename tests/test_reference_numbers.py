"""Every number of the stored reference outputs is reproduced (the architecture's promise).

``tests/data/reference/*.json`` hold the JSON output of four commands, stored before the
layers were reorganised:

- ``robotmpc reproduce open-loop --json``
- ``robotmpc reproduce closed-loop --seeds 5 --json``
- ``robotmpc stability --json``
- ``robotmpc bench --json --mc-runs 0`` (compared: terminal errors, failures per closed loop,
  descriptions; run here with one repetition)

Each number must agree to 1e-9 relative; numbers below 1e-12 in magnitude (terminal errors
of exact solves, ~1e-35) are compared as zero to 1e-12. Timings are not compared.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from robotmpc.cli import main

REFERENCE = Path(__file__).parent / "data" / "reference"
RTOL = 1e-9
ATOL = 1e-12
TIMING_KEYS = {"ratio_vs_baseline", "machine", "monte_carlo", "repetitions"}


def is_timing(key: str) -> bool:
    return key in TIMING_KEYS or key.endswith("_s") or "time" in key


def differences(expected: Any, actual: Any, where: str = "") -> list[str]:
    """Where ``actual`` departs from ``expected`` (nested dicts, lists, numbers, strings)."""
    if isinstance(expected, dict):
        if not isinstance(actual, dict):
            return [f"{where}: expected a mapping, got {actual!r}"]
        found = []
        for key, value in expected.items():
            if is_timing(key):
                continue
            if key not in actual:
                found.append(f"{where}.{key}: missing")
            else:
                found += differences(value, actual[key], f"{where}.{key}")
        return found
    if isinstance(expected, list):
        if not isinstance(actual, list) or len(actual) != len(expected):
            return [f"{where}: expected {len(expected)} items, got {actual!r:.80}"]
        return [
            d
            for i, (e, a) in enumerate(zip(expected, actual, strict=True))
            for d in differences(e, a, f"{where}[{i}]")
        ]
    if isinstance(expected, bool) or expected is None or isinstance(expected, str):
        return [] if expected == actual else [f"{where}: expected {expected!r}, got {actual!r}"]
    if isinstance(expected, (int, float)):
        if not isinstance(actual, (int, float)) or isinstance(actual, bool):
            return [f"{where}: expected {expected!r}, got {actual!r}"]
        if math.isclose(expected, actual, rel_tol=RTOL, abs_tol=ATOL):
            return []
        return [f"{where}: expected {expected!r}, got {actual!r}"]
    return [f"{where}: cannot compare {expected!r}"]


def run_json(argv: list[str], capsys: pytest.CaptureFixture[str]) -> Any:
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def load(name: str) -> Any:
    return json.loads((REFERENCE / f"{name}.json").read_text(encoding="utf-8"))


def rows_by_key(data: Any) -> dict[tuple[str, str], Any]:
    return {(row["experiment"], row["quantity"]): row for row in data["rows"]}


@pytest.mark.parametrize(
    ("name", "argv"),
    [
        ("open_loop", ["reproduce", "open-loop", "--json"]),
        ("closed_loop", ["reproduce", "closed-loop", "--seeds", "5", "--json"]),
    ],
)
def test_reproductions_agree_with_the_stored_numbers(name, argv, capsys):
    expected, actual = load(name), run_json(argv, capsys)
    assert len(actual["rows"]) == len(expected["rows"])
    assert rows_by_key(actual).keys() == rows_by_key(expected).keys()
    found = differences(expected, actual, name)
    assert not found, "\n".join(found[:20])


def test_stability_agrees_with_the_stored_numbers(capsys):
    found = differences(load("stability"), run_json(["stability", "--json"], capsys), "stability")
    assert not found, "\n".join(found[:20])


def test_bench_terminal_errors_agree_with_the_stored_numbers(capsys):
    expected = load("bench")
    actual = run_json(["bench", "--json", "--mc-runs", "0", "--repetitions", "1"], capsys)
    assert [m["name"] for m in actual["modes"]] == [m["name"] for m in expected["modes"]]
    # Failures are summed over repetitions: compare them per closed loop.
    for data in (expected, actual):
        for mode in data["modes"]:
            mode["failures"] /= data["repetitions"]
    found = differences(expected["modes"], actual["modes"], "bench.modes")
    assert not found, "\n".join(found[:20])


def test_the_comparison_itself_catches_a_change():
    """The checker: a relative change of 1e-8 and a changed string are reported, a timing is not."""
    stored = {"cost": 6.1e6, "note": "joint2-later", "solve_time_s": 1.0, "error": 4e-36}
    assert differences(stored, {**stored, "solve_time_s": 9.0, "error": -3e-20}) == []
    assert differences(stored, {**stored, "cost": 6.1e6 * (1 + 1e-8)})
    assert differences(stored, {**stored, "note": "joint2-earlier"})
