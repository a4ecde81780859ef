"""Stored reference numbers compared at the tolerance their computation guarantees.

``tests/data/reference/tolerances.toml`` says how closely each number of
``tests/data/reference/*.json`` must agree and why; ``differences`` and ``row_differences``
compare a command's output with the stored one by those rules. Used by
``test_reference_numbers.py`` and ``test_reproduction.py``.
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

from robotmpc.cli import main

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
