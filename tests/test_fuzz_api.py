"""Random TOML documents and random API arguments raise only robotmpc's errors, or succeed.

Two properties, each with a fixed seed and a small example count in the default run (and
``slow``-marked variants with many examples):

- a TOML document built from the keys a study, a parameter file and a ``robotmpc run``
  scenario know, with hostile values (huge, negative, NaN, inf, text, lists, tables), is
  either accepted or refused with a ``ConfigError``;
- random arguments to the records of every layer (``Bounds``, ``OdeModel``, ``FixedTimeProblem``,
  ``MinimumTimeProblem``, ``ShrinkingHorizonSettings``, ``ClosedLoopScenario``, ``IpoptOptions``,
  ``SqpOptions``, ``ArmParameters``) either build or raise a ``ConfigError``: never a
  TypeError, ValueError, AttributeError or OverflowError of Python, numpy or CasADi.
"""

from __future__ import annotations

import contextlib
import math
import tomllib
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotmpc import (
    ArmParameters,
    Bounds,
    ClosedLoopScenario,
    FixedTimeProblem,
    IpoptOptions,
    MinimumTimeProblem,
    OdeModel,
    ShrinkingHorizonSettings,
)
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import parse_study
from robotmpc.ocp.sqp import SqpOptions
from robotmpc.reports.run import load_scenario

HOSTILE_NUMBERS = st.one_of(
    st.integers(min_value=-(10**400), max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 1e308, -1e308, 1e-320, 10**30, 2**63]),
)
HOSTILE = st.recursive(
    st.one_of(HOSTILE_NUMBERS, st.text(max_size=8), st.booleans(), st.none()),
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=8,
)


def _toml_value(value: Any) -> str:
    """``value`` written as TOML (None as an empty string; dictionaries as inline tables)."""
    if value is None:
        return '""'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return '"' + value.encode("unicode_escape").decode("ascii").replace('"', '\\\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in value.items()) + "}"


STUDY_BASE_KEYS = (
    "tf", "h", "delta", "open_loop", "terminal", "weight", "R", "u_max", "dq_max", "noise_std",
    "estimator", "disturbance_std", "seeds", "controller_params", "plant_params", "model",
    "plant_model", "x0", "plant_integrator", "fallback_weight", "schedule",
)  # fmt: skip
SCENARIO_KEYS = ("parts", "seeds", "n_sweep", "min_time_n", "params", "horizon", "region_grid")
PARAMETER_KEYS = ("b1", "b2", "b3", "b4", "b5", "c1", "g1", "g2")
PHYSICAL_KEYS = ("m1", "m2", "m3", "J1", "J2", "l1", "l2", "g")


def _document(entries: dict[str, Any]) -> str:
    return "\n".join(f"{key} = {_toml_value(value)}" for key, value in entries.items())


def _refused_or_accepted(build: Any) -> None:
    with contextlib.suppress(ConfigError):
        build()


def _check_study(base: dict[str, Any], seeds: Any, tmp: Path) -> None:
    text = f'[study]\nname = "fuzz"\nseeds = {_toml_value(seeds)}\n[base]\n{_document(base)}\n'
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return  # not TOML: the loaders' own TOML errors are tested elsewhere
    _refused_or_accepted(lambda: parse_study(text, base_dir=tmp))


def _check_parameter_file(entries: dict[str, Any], physical: bool, tmp: Path) -> None:
    path = tmp / "arm.toml"
    path.write_text(("[physical]\n" if physical else "") + _document(entries), encoding="utf-8")
    _refused_or_accepted(lambda: ArmParameters.from_toml(path))


def _check_scenario(entries: dict[str, Any], tmp: Path) -> None:
    path = tmp / "scenario.toml"
    path.write_text(_document(entries), encoding="utf-8")
    _refused_or_accepted(lambda: load_scenario(path))


def _subset(keys: tuple[str, ...]) -> st.SearchStrategy[dict[str, Any]]:
    return st.dictionaries(st.sampled_from(keys), HOSTILE, max_size=5)


FAST = settings(
    max_examples=60,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
MANY = settings(
    max_examples=1500,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@FAST
@given(base=_subset(STUDY_BASE_KEYS), seeds=HOSTILE)
def test_random_study_documents(tmp_path, base, seeds):
    _check_study(base, seeds, tmp_path)


@FAST
@given(entries=_subset(PARAMETER_KEYS + PHYSICAL_KEYS), physical=st.booleans())
def test_random_parameter_files(tmp_path, entries, physical):
    _check_parameter_file(entries, physical, tmp_path)


@FAST
@given(entries=_subset(SCENARIO_KEYS))
def test_random_scenario_files(tmp_path, entries):
    _check_scenario(entries, tmp_path)


# -- random API arguments -----------------------------------------------------------------------

_X = ca.SX.sym("x", 2)
_U = ca.SX.sym("u", 1)
_PENDULUM = OdeModel.from_expression(
    _X, _U, ca.vertcat(_X[1], -ca.sin(_X[0]) + _U[0]), default_start=(0.0, 0.0), default_target=(1.0, 0.0)
)

_UNIT_BOUNDS = {"u_min": (-1.0,), "u_max": (1.0,), "x_min": (-1.0, -1.0), "x_max": (1.0, 1.0)}

VALUES = st.one_of(
    HOSTILE,
    st.sampled_from([np.float32(1.5), np.int64(3), np.array([1.0, 2.0]), np.full((2, 2), np.nan), (), "x"]),
)

RECORDS = {
    "Bounds": (lambda **kw: Bounds(**{**_UNIT_BOUNDS, **kw}), ("u_min", "u_max", "x_min", "x_max")),
    "OdeModel": (lambda **kw: OdeModel(_PENDULUM.ode, **kw), ("name", "x_names", "u_units", "nq", "default_start", "bounds")),
    "FixedTimeProblem": (FixedTimeProblem, ("x0", "x_target", "tf", "N", "R", "terminal", "bounds", "guide", "t0", "Q")),
    "MinimumTimeProblem": (MinimumTimeProblem, ("x0", "N", "R", "tf_guess", "tf_min", "tf_max")),
    "ShrinkingHorizonSettings": (ShrinkingHorizonSettings, ("tf", "h", "delta", "R", "fallback_weight", "x_target")),
    "ClosedLoopScenario": (ClosedLoopScenario, ("x0", "noise_std", "disturbance_std", "seed", "ekf_process_std")),
    "IpoptOptions": (IpoptOptions, ("tol", "acceptable_tol", "max_iter", "print_level", "max_wall_time_s")),
    "SqpOptions": (SqpOptions, ("max_iter", "step_tol", "gap_tol", "trust_radius", "max_active", "optimize")),
    "ArmParameters": (lambda **kw: ArmParameters(**{**ArmParameters.benchmark().as_dict(), **kw}), (*PARAMETER_KEYS, "lengths")),
}  # fmt: skip


@st.composite
def record_arguments(draw: Any) -> tuple[str, dict[str, Any]]:
    name = draw(st.sampled_from(sorted(RECORDS)))
    _, fields = RECORDS[name]
    chosen = draw(st.lists(st.sampled_from(fields), min_size=1, max_size=3, unique=True))
    return name, {field: draw(VALUES) for field in chosen}


def _check_record(case: tuple[str, dict[str, Any]]) -> None:
    name, kwargs = case
    build, _ = RECORDS[name]
    _refused_or_accepted(lambda: build(**kwargs))


@FAST
@given(case=record_arguments())
def test_random_record_arguments(case):
    _check_record(case)


@pytest.mark.slow
@MANY
@given(case=record_arguments())
def test_random_record_arguments_many(case):
    _check_record(case)


@pytest.mark.slow
@MANY
@given(base=_subset(STUDY_BASE_KEYS), seeds=HOSTILE)
def test_random_study_documents_many(tmp_path, base, seeds):
    _check_study(base, seeds, tmp_path)
