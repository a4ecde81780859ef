"""Hardening: absurd inputs end cleanly, and every number field is accepted with a meaning or
refused as a ConfigError naming the field (issue items 1-7)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from robotmpc import ArmParameters, ConfigError, forward_dynamics
from robotmpc._validation import (
    MAX_STD,
    MAX_TIME_S,
    finite_number,
    finite_vector,
    integer_count,
    positive_number,
    real_array,
    std_vector,
)
from robotmpc.cli import build_parser, main
from robotmpc.control.estimators import ExtendedKalmanFilter, Sensor
from robotmpc.control.plant import CompiledRK4, InputHold, Plant, TorqueDisturbance, _states
from robotmpc.control.receding import RecedingHorizonSettings, run_receding_horizon
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.terminal import design_terminal
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.models.bounds import Bounds
from robotmpc.models.integrators import RK4
from robotmpc.models.two_link import arm_model
from robotmpc.ocp.problems import (
    FixedTimeProblem,
    MinimumTimeProblem,
    SoftTerminal,
    whole_multiple,
)
from robotmpc.ocp.results import InitialGuess, SolveStatus
from robotmpc.ocp.solver import OcpSolver

BENCHMARK = ArmParameters.benchmark()
BENCHMARK_VALUES = BENCHMARK.as_dict()
HUGE = 10**400  # a 401-digit integer: beyond the range of a float
START = (-5.0, -4.0, 0.0, 0.0)


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# -- 1. the plant ends absurd integrations cleanly ------------------------------------------


@pytest.mark.parametrize(
    ("method", "std"),
    [
        ("RK45", 1e8),
        ("RK45", 1e12),
        ("RK45", 1e100),
        ("RK45", 1e150),
        ("Radau", 1e8),
        ("Radau", 1e150),
        ("LSODA", 1e8),
        ("BDF", 1e150),
    ],
)
def test_plant_with_absurd_disturbance_fails_within_its_budget(method: str, std: float) -> None:
    plant = Plant(BENCHMARK, method=method, disturbance=TorqueDisturbance(std))
    started = time.perf_counter()
    trajectory = plant.simulate(START, np.zeros((3, 2)), 0.1, rng=0)
    assert time.perf_counter() - started < 5.0
    assert not trajectory.success
    assert "interval 0" in trajectory.message or "interval 1" in trajectory.message
    assert trajectory.x.shape == (4, 4) and np.isnan(trajectory.x[-1]).all()
    assert trajectory.x_dense.shape[0] == trajectory.t_dense.shape[0]
    with pytest.raises(Exception, match="failed"):
        trajectory.raise_for_status()


def test_plant_budget_and_nonfinite_states_end_the_integration() -> None:
    huge_input = np.full((2, 2), 1e300)
    for hold in InputHold:
        trajectory = Plant(BENCHMARK, hold=hold).simulate(START, huge_input, 0.1)
        assert not trajectory.success and "failed" in trajectory.message
    # The budget is the plant's: a small one ends even a normal interval, with its name.
    small = Plant(BENCHMARK, max_evaluations=5).simulate(START, np.zeros((1, 2)), 0.1)
    assert not small.success and "`max_evaluations`" in small.message
    assert small.nfev == 6
    # The default budget leaves normal motions alone (the report's need at most ~60).
    normal = Plant(BENCHMARK).simulate(START, np.full((5, 2), 500.0), 0.1)
    assert normal.success and normal.nfev < 1000
    compiled = Plant(BENCHMARK, method=CompiledRK4()).simulate(START, huge_input, 0.1)
    assert not compiled.success and "no longer finite" in compiled.message
    tiny_steps = Plant(BENCHMARK, method=CompiledRK4(max_step=1e-300))
    with pytest.raises(ConfigError, match=r"`h / \(10 max_step\)` = an integer of 299 digits exceeds"):
        tiny_steps.simulate(START, np.zeros((1, 2)), 0.1)
    with pytest.raises(ConfigError, match=r"`max_evaluations` must be an integer >= 1"):
        Plant(BENCHMARK, max_evaluations=0)
    with pytest.raises(ConfigError, match=r"`max_evaluations` must be an integer >= 1"):
        Plant(BENCHMARK, max_evaluations=True)


def test_plant_reads_an_empty_solve_ivp_result() -> None:
    """solve_ivp returns ``y`` as an empty list when not one output point was reached."""
    assert _states(SimpleNamespace(y=[]), 4).shape == (0, 4)
    assert _states(SimpleNamespace(y=np.ones((4, 3))), 4).shape == (3, 4)


def test_closed_loop_stops_when_the_plant_fails() -> None:
    settings = ShrinkingHorizonSettings(tf=0.6, h=0.1, delta=0.2)
    scenario = ClosedLoopScenario(settings=settings, disturbance_std=1e8)
    started = time.perf_counter()
    result = run_scenario(scenario)
    assert time.perf_counter() - started < 30.0
    assert not result.plant_ok and "max_evaluations" in result.plant_message
    assert len(result.steps) == 1  # stopped at the first sample
    assert result.to_dict()["plant_ok"] is False


@pytest.mark.parametrize("integrator", ["rk45", "compiled-rk4"])
def test_cli_mpc_with_absurd_disturbance_ends_with_exit_1(
    integrator: str, capsys: pytest.CaptureFixture[str]
) -> None:
    started = time.perf_counter()
    argv = ["mpc", "--tf", "0.4", "--disturbance-std", "1e8", "--plant-integrator", integrator]
    code, out, err = _run(argv, capsys)
    assert time.perf_counter() - started < 30.0
    assert code == 1
    assert "plant integration failed" in err and "plant           FAILED" in out


def test_cli_mpc_refuses_a_disturbance_beyond_the_float_range(capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _run(["mpc", "--disturbance-std", "1e308"], capsys)
    assert code == 2
    assert "`disturbance_std` must be at most 1e+150" in err and len(err.strip().splitlines()) == 1


# -- 2. exit codes of robotmpc mpc --------------------------------------------------------------


def test_cli_mpc_exit_code_counts_failed_solves(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _run(["mpc", "--tf", "0.4", "--weight", "1e308", "--json"], capsys)
    record = json.loads(out)
    assert record["failures"] == record["steps"] == 2 and record["plant_ok"] is True
    assert code == 1 and "2 of 2 solves failed" in err
    code, out, _ = _run(["mpc", "--tf", "0.4"], capsys)
    assert code == 0 and "steps           2 (0 failed)" in out


def test_cli_mpc_exit_codes_are_one_rule_for_every_mode(capsys: pytest.CaptureFixture[str]) -> None:
    from robotmpc.cli.mpc import _exit_code

    assert _exit_code(True, "", 0, 5) == 0
    assert _exit_code(True, "", 1, 5) == 1
    assert _exit_code(False, "boom", 0, 5) == 1
    assert _exit_code(False, "boom", 2, 5) == 1
    err = capsys.readouterr().err
    assert "1 of 5 solves failed" in err and "plant integration failed: boom" in err
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    help_text = subparsers.choices["mpc"].format_help()  # type: ignore[attr-defined]
    assert "exit codes (every mode):" in help_text
    for line in ("0  the loop ran and every solve succeeded", "1  the loop ran, but", "2  bad input"):
        assert line in help_text


# -- 3. overflow and huge numbers ---------------------------------------------------------------


def test_huge_integers_are_refused_naming_the_field() -> None:
    with pytest.raises(ConfigError, match=r"arm parameter `b1` .* range of floating point.*401 digits"):
        ArmParameters(**{**BENCHMARK_VALUES, "b1": HUGE})
    with pytest.raises(ConfigError, match=r"physical parameter `l1` .* range of floating point"):
        ArmParameters.from_physical(1.0, 1.0, 0.0, 0.1, 0.1, HUGE, 1.0)
    with pytest.raises(ConfigError, match=r"`tf` must be a number > 0 \(s\) within the range"):
        FixedTimeProblem(tf=HUGE)
    with pytest.raises(ConfigError, match=r"`x0` must be an array of numbers within the range"):
        FixedTimeProblem(x0=[HUGE, 0, 0, 0])
    with pytest.raises(ConfigError, match=r"`R` must be a number or 2 numbers within the range"):
        FixedTimeProblem(R=HUGE)
    with pytest.raises(ConfigError, match=r"`weight` must be a number >= 0 within the range"):
        SoftTerminal(HUGE)
    with pytest.raises(
        ConfigError,
        match=r"`N` = an integer of 401 digits exceeds the limit of 5,000 intervals; set ROBOTMPC_MAX_INTERVALS",
    ):
        FixedTimeProblem(N=HUGE)
    with pytest.raises(ConfigError, match=r"`noise_std` must be a number or 4 numbers within the range"):
        std_vector(HUGE, 4, "noise_std")
    with pytest.raises(ConfigError, match=r"`u_min` must be a sequence of numbers"):
        Bounds((-HUGE,), (1.0,), (), ())


def test_huge_integer_in_a_parameter_file_is_refused_by_every_command(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = "\n".join(f"{key} = {value!r}" for key, value in BENCHMARK_VALUES.items())
    path = _write(tmp_path / "huge.toml", text.replace("b1 = 200.0", "b1 = " + "1" * 400))
    for argv in (["ocp", "--model", str(path)], ["mpc", "--model", str(path)]):
        code, _, err = _run(argv, capsys)
        assert code == 2 and "arm parameter `b1`" in err and "400 digits" in err


def test_physical_products_that_overflow_are_refused(tmp_path: Path) -> None:
    text = "[physical]\nm1 = 1\nm2 = 1\nm3 = 0\nJ1 = 0.1\nJ2 = 0.1\nl1 = 1e200\nl2 = 1\n"
    with pytest.raises(ConfigError, match=r"physical parameters out of the range .* `l1` = 1e\+200"):
        ArmParameters.from_toml(_write(tmp_path / "long.toml", text))
    with pytest.raises(ConfigError, match=r"physical parameters out of the range .* `m2` = 1e\+308"):
        ArmParameters.from_physical(1.0, 1e308, 1.0, 0.1, 0.1, 10.0, 10.0)
    # numpy scalars of any width are numbers, computed in double precision.
    single = ArmParameters.from_physical(np.float32(1.5), np.int64(1), 0, 0.1, 0.1, 1, 1)
    assert single == ArmParameters.from_physical(1.5, 1.0, 0.0, 0.1, 0.1, 1.0, 1.0)


def test_mass_matrix_check_is_robust_to_scale() -> None:
    # Positive definite, but det B = 1e600 overflows: the dynamics would divide by inf.
    with pytest.raises(ConfigError, match=r"out of the range of floating point: det B = 1e\+600"):
        ArmParameters(**{**BENCHMARK_VALUES, "b1": 1e300, "b2": 0.0, "b5": 1e300})
    # Indefinite at this scale (det B = 1e300 1e300 - (2e300)^2 < 0): once hidden by inf - inf = NaN.
    with pytest.raises(ConfigError, match=r"singular or indefinite: det B = -3e\+600 <= 0"):
        ArmParameters(1e300, 0.0, 1e300, 1e300, 1e300, 0.0, 1.0, 1.0)
    with pytest.raises(ConfigError, match=r"det B = 1e-400 .* not a normal float"):
        ArmParameters(1e-200, 0.0, 0.0, 0.0, 1e-200, 0.0, 1.0, 1.0)
    # Exactly singular at any scale by a power of two stays refused; a fine scale is accepted.
    for scale in (2.0**-500, 1.0, 2.0**500):
        with pytest.raises(ConfigError, match=r"singular"):
            ArmParameters(3 * scale, scale, scale, scale, scale, 0.0, 1.0, 1.0)
    big = ArmParameters(**{**BENCHMARK_VALUES, "b1": 2e100, "b2": 5e99, "b5": 1.2e100})
    xdot = forward_dynamics(big, [0.1, 0.2, 0.3, 0.4], [1.0, 1.0])
    assert np.isfinite(xdot).all()


def test_times_beyond_the_maximum_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert MAX_TIME_S == 1e9
    with pytest.raises(ConfigError, match=r"`tf` must be at most 1e\+09 \(s\), got 1e\+308"):
        FixedTimeProblem(tf=1e308)
    with pytest.raises(ConfigError, match=r"`tf_max` must be at most 1e\+09"):
        MinimumTimeProblem(tf_max=1e300)
    with pytest.raises(ConfigError, match=r"`tf` must be at most 1e\+09"):
        ShrinkingHorizonSettings(tf=1e308)
    with pytest.raises(ConfigError, match=r"`h` must be at most 1e\+09"):
        Plant(BENCHMARK).simulate(START, np.zeros((1, 2)), 1e308)
    with pytest.raises(ConfigError, match=r"`t0` must lie within"):
        Plant(BENCHMARK).simulate(START, np.zeros((1, 2)), 0.1, t0=1e300)
    assert whole_multiple(1e308, 1e-300) is None  # an infinite ratio is no multiple (no OverflowError)
    for argv in (["ocp", "--tf", "1e308"], ["mpc", "--tf", "1e308"]):
        code, _, err = _run(argv, capsys)
        assert code == 2 and "`tf` must be at most 1e+09" in err


# -- 4. size limits, before any work ------------------------------------------------------------


def test_interval_and_step_limits_are_checked_in_the_records(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROBOTMPC_MAX_INTERVALS", raising=False)
    monkeypatch.delenv("ROBOTMPC_MAX_STEPS", raising=False)
    started = time.perf_counter()
    with pytest.raises(ConfigError, match=r"`N` = 100000 exceeds the limit of 5,000 intervals"):
        FixedTimeProblem(N=100_000)
    with pytest.raises(ConfigError, match=r"ROBOTMPC_MAX_INTERVALS"):
        MinimumTimeProblem(N=99999999999999999999999)
    with pytest.raises(ConfigError, match=r"`tf / h` = 10000000 exceeds the limit of 5,000 intervals"):
        ShrinkingHorizonSettings(tf=1e6)
    with pytest.raises(ConfigError, match=r"`tf / h` = an integer of \d+ digits exceeds the limit"):
        ShrinkingHorizonSettings(tf=1.0, h=1e-300, delta=1.0)
    with pytest.raises(ConfigError, match=r"`substeps` = 10000 exceeds the limit"):
        RK4(substeps=10_000)
    assert time.perf_counter() - started < 2.0
    assert FixedTimeProblem(N=5000).N == 5000
    assert RK4(substeps=np.int64(2)).substeps == 2
    monkeypatch.setenv("ROBOTMPC_MAX_INTERVALS", "200000")
    assert FixedTimeProblem(N=100_000).N == 100_000
    monkeypatch.setenv("ROBOTMPC_MAX_INTERVALS", "20000")
    monkeypatch.setenv("ROBOTMPC_MAX_STEPS", "1000")
    with pytest.raises(ConfigError, match=r"`tf / delta` = 10000 exceeds the limit of 1,000 steps"):
        ShrinkingHorizonSettings(tf=1000.0, h=0.1, delta=0.1)


@pytest.fixture(scope="module")
def receding_settings() -> RecedingHorizonSettings:
    return RecedingHorizonSettings(design_terminal(), horizon=3.0, h=0.1, delta=0.1)


def test_receding_limits(receding_settings: RecedingHorizonSettings, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROBOTMPC_MAX_INTERVALS", raising=False)
    monkeypatch.delenv("ROBOTMPC_MAX_STEPS", raising=False)
    terminal = receding_settings.terminal
    with pytest.raises(ConfigError, match=r"`horizon` must be at most 1e\+09"):
        RecedingHorizonSettings(terminal, horizon=1e308)
    with pytest.raises(ConfigError, match=r"`horizon / h` = 1000000 exceeds the limit of 5,000 intervals"):
        RecedingHorizonSettings(terminal, horizon=1e5)
    controller = SimpleNamespace(settings=receding_settings)  # refused before the loop needs more
    with pytest.raises(ConfigError, match=r"`duration / delta` = 1000000 exceeds the limit of 100,000 steps"):
        run_receding_horizon(controller, None, duration=1e5)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`duration` must be at most 1e\+09"):
        run_receding_horizon(controller, None, duration=1e308)  # type: ignore[arg-type]


# -- 5. noise magnitudes, up front ---------------------------------------------------------------


def test_noise_and_disturbance_magnitudes_are_refused_up_front(capsys: pytest.CaptureFixture[str]) -> None:
    assert MAX_STD == 1e150
    for make in (
        lambda: Sensor(1e308),
        lambda: TorqueDisturbance((1.0, 1e151)),
        lambda: ExtendedKalmanFilter(BENCHMARK, process_noise_std=1e200, measurement_noise_std=0.1),
        lambda: ClosedLoopScenario(estimator=EstimatorKind.NOISY, noise_std=1e308),
    ):
        with pytest.raises(ConfigError, match=r"must be at most 1e\+150"):
            make()
    # At the maximum the variance and a measurement of a finite state stay finite.
    sensor = Sensor(MAX_STD)
    assert np.isfinite(sensor.covariance_for(4)).all()
    assert np.isfinite(sensor.measure(np.full(4, 1e10), 0)).all()
    started = time.perf_counter()
    code, _, err = _run(["mpc", "--noise-std", "1e308"], capsys)
    assert code == 2 and "`noise_std` must be at most 1e+150" in err
    assert time.perf_counter() - started < 10.0


# -- 6. the Python API --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x", "u", "match"),
    [
        ([math.nan, 0, 0, 0], [0, 0], r"all components of `x` must be finite"),
        ([0, 0, math.inf, 0], [0, 0], r"all components of `x` must be finite"),
        ([0, 0, 0, 0], [-math.inf, 0], r"all components of `u` must be finite"),
        ([None, 0, 0, 0], [0, 0], r"`x` must be an array of numbers"),
        ([0, 0, 0, 0], [0, None], r"`u` must be an array of numbers"),
        ([0, 0, 0, 0], [True, False], r"`u` must be an array of numbers"),
        ([HUGE, 0, 0, 0], [0, 0], r"`x` must be an array of numbers within the range"),
    ],
)
def test_forward_dynamics_refuses_what_is_no_finite_number(x: object, u: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        forward_dynamics(BENCHMARK, x, u)  # type: ignore[arg-type]


def test_forward_dynamics_names_bad_parameters() -> None:
    for params in (None, {"b1": 1.0}, BENCHMARK_VALUES):
        with pytest.raises(ConfigError, match=r"`params` must be ArmParameters"):
            forward_dynamics(params, np.zeros(4), np.zeros(2))  # type: ignore[arg-type]
    # numpy scalars and float32 arrays are numbers.
    reference = forward_dynamics(BENCHMARK, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0])
    single = forward_dynamics(BENCHMARK, np.array([0.1, 0.2, 0.3, 0.4]), np.array([1, 2], dtype=np.int32))
    np.testing.assert_array_equal(single, reference)


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"bounds": "x"}, r"`bounds` must be Bounds or None"),
        ({"guide": "joint2-later"}, r"`guide` must be GuidingConstraints or None"),
        ({"x0": "abcd"}, r"`x0` must be an array of numbers, got 'abcd'"),
        ({"x_target": [0, 0, None, 0]}, r"`x_target` must be an array of numbers"),
        ({"R": ""}, r"`R` must be a number or 2 numbers"),
        ({"R": "10"}, r"`R` must be a number or 2 numbers"),
        ({"N": 10**30}, r"`N` = an integer of 31 digits exceeds the limit of 5,000 intervals"),
        ({"N": 2.0}, r"`N` must be an integer >= 1"),
        ({"tf": True}, r"`tf` must be a number > 0"),
        ({"t0": "0"}, r"`t0` must be a number"),
        ({"Q": [["a"]]}, r"`Q` must be a square matrix of numbers"),
    ],
)
def test_fixed_time_problem_refuses_bad_fields(changes: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        FixedTimeProblem(**changes)  # type: ignore[arg-type]


def test_numpy_scalars_are_numbers_everywhere() -> None:
    for kind in (np.float32, np.float64, np.float16, np.int32, np.int64):
        problem = FixedTimeProblem(
            tf=kind(3), N=np.int32(30), R=kind(10), terminal=SoftTerminal(kind(100)), t0=kind(0)
        )
        assert problem.tf == 3.0 and problem.R == (10.0, 10.0) and problem.terminal.weight == 100.0
        assert isinstance(problem.tf, float) and isinstance(problem.N, int)
    assert SoftTerminal(np.float32(1e7)).weight == float(np.float32(1e7))
    settings = ShrinkingHorizonSettings(tf=np.float32(3), fallback_weight=np.float32(1e10))
    assert settings.fallback_weight == float(np.float32(1e10))
    assert finite_number(np.float32(0.5), "v") == 0.5 and positive_number(np.int8(3), "v") == 3.0
    assert integer_count(np.uint16(7), "n") == 7
    for bad in (True, np.bool_(True), "1", None, 1 + 2j):
        with pytest.raises(ConfigError, match=r"`v` must be"):
            finite_number(bad, "v")
    with pytest.raises(ConfigError, match=r"`fallback_weight` must be a number >= 0"):
        ShrinkingHorizonSettings(fallback_weight="high")  # type: ignore[arg-type]
    assert real_array([np.float32(1.5), 2], "v").dtype == np.float64
    assert finite_vector([2**70, 1], 2, "v") == (float(2**70), 1.0)  # plain ints of any size that fit


@pytest.fixture(scope="module")
def small_solver() -> OcpSolver:
    return OcpSolver(FixedTimeProblem(tf=3.0, N=6, terminal=SoftTerminal(1e3)))


def test_solver_refuses_bad_arguments(small_solver: OcpSolver) -> None:
    with pytest.raises(ConfigError, match=r"`problem` must be a FixedTimeProblem or MinimumTimeProblem"):
        OcpSolver(None)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`transcription` must be MultipleShooting"):
        OcpSolver(FixedTimeProblem(N=5), transcription="rk4")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`options` must be IpoptOptions"):
        OcpSolver(FixedTimeProblem(N=5), options={"tol": 1e-6})  # type: ignore[arg-type]
    solver = small_solver
    x0, target = np.asarray(solver.problem.x0), np.asarray(solver.problem.x_target)
    guess = solver.default_guess(x0, target)
    nan_x = InitialGuess(x=np.full_like(guess.x, np.nan), u=guess.u)
    with pytest.raises(ConfigError, match=r"all components of initial guess `x` must be finite"):
        solver.solve(initial_guess=nan_x)
    inf_u = InitialGuess(x=guess.x, u=np.full_like(guess.u, np.inf))
    with pytest.raises(ConfigError, match=r"all components of initial guess `u` must be finite"):
        solver.solve(initial_guess=inf_u)
    with pytest.raises(ConfigError, match=r"`initial_guess` must be an InitialGuess"):
        solver.solve(initial_guess="linear")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`terminal_weight` must be a number >= 0 within the range"):
        solver.solve(terminal_weight=HUGE)
    with pytest.raises(ConfigError, match=r"`terminal_weight` must be a finite number >= 0"):
        solver.solve(terminal_weight="1")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`x0` must be an array of numbers"):
        solver.solve([None, 0, 0, 0])
    result = solver.solve(terminal_weight=np.float32(1e3))
    assert result.status is SolveStatus.SOLVED
    assert result.terminal_cost == pytest.approx(solver.solve().terminal_cost, rel=1e-9)


def test_integrator_fields_take_numpy_integers() -> None:
    from robotmpc.models.integrators import Collocation

    assert Collocation(degree=np.int64(3)).degree == 3
    with pytest.raises(ConfigError, match=r"collocation `degree`"):
        Collocation(degree=True)  # type: ignore[arg-type]


# -- 7. a [physical] table with other keys --------------------------------------------------------


def test_physical_table_refuses_keys_beside_it(tmp_path: Path) -> None:
    table = "[physical]\nm1 = 1\nm2 = 1\nm3 = 0\nJ1 = 0.1\nJ2 = 0.1\nl1 = 1\nl2 = 1\n"
    with pytest.raises(
        ConfigError, match=r"unknown key `b1` in `.*extra\.toml` beside the `\[physical\]` table"
    ):
        ArmParameters.from_toml(_write(tmp_path / "extra.toml", "b1 = 3.0\n" + table))
    with pytest.raises(ConfigError, match=r"unknown key `arm` .* beside the `\[physical\]` table"):
        ArmParameters.from_toml(_write(tmp_path / "both.toml", table + "[arm]\nb1 = 1\n"))
    alone = ArmParameters.from_toml(_write(tmp_path / "alone.toml", table))
    assert alone == ArmParameters.from_physical(1, 1, 0, 0.1, 0.1, 1, 1, name="alone")
    assert arm_model(alone).nx == 4
