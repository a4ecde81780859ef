"""Shrinking-horizon NMPC in closed loop, checked against the principle of optimality and the report."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from robotmpc import ArmParameters, ConfigError, ExactTerminal, FixedTimeProblem, OcpSolver, SoftTerminal
from robotmpc.cli import main
from robotmpc.control.loop import BOUND_TOL, PREDICTION_TOL, simulate_closed_loop
from robotmpc.control.plant import Plant
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.ocp.results import OcpResult, SolveStatus

BENCHMARK = ArmParameters.benchmark()
MISMATCHED = ArmParameters.mismatched()


@pytest.fixture(scope="module")
def soft_controller():
    controller = ShrinkingHorizonMpc(ShrinkingHorizonSettings(delta=0.2))
    controller.prebuild()
    return controller


@pytest.fixture(scope="module")
def nominal_run(soft_controller):
    return simulate_closed_loop(soft_controller, Plant(BENCHMARK))


def test_nominal_loop_repeats_the_open_loop_soft_solution(nominal_run):
    """Principle of optimality: without noise or mismatch each plan continues the first."""
    open_loop = OcpSolver(FixedTimeProblem(terminal=SoftTerminal(1e7))).solve()
    r = nominal_run
    assert r.failures == 0 and r.plant_ok
    assert len(r.steps) == 15 and r.x.shape == (31, 4) and r.u.shape == (30, 2)
    np.testing.assert_allclose(r.u, open_loop.u, atol=0.5)  # N m, against |u| ~ 500
    assert r.max_plan_deviation() < 0.5
    # The fixed weight repeats the open-loop soft terminal error, about 0.22 rad on q1.
    np.testing.assert_allclose(r.terminal_error, open_loop.terminal_error, atol=5e-3)
    assert r.energy == pytest.approx(open_loop.stage_cost, rel=1e-3)


def test_delta_h_bookkeeping(nominal_run):
    r = nominal_run
    np.testing.assert_allclose(r.t_samples, 0.2 * np.arange(15))
    assert [plan.u.shape[0] for plan in r.plans] == list(range(30, 0, -2))
    for plan, tk in zip(r.plans, r.t_samples, strict=True):
        assert plan.t[0] == pytest.approx(tk) and plan.t[-1] == pytest.approx(3.0)
    # Over [tk, tk + delta) the plant receives the plan's first two inputs.
    for k, plan in enumerate(r.plans):
        np.testing.assert_array_equal(r.u[2 * k : 2 * k + 2], np.clip(plan.u[:2], -1000, 1000))


def test_open_loop_is_delta_equal_tf():
    settings = ShrinkingHorizonSettings(delta=3.0, terminal=ExactTerminal())
    r = simulate_closed_loop(ShrinkingHorizonMpc(settings), Plant(BENCHMARK))
    assert len(r.steps) == 1 and r.plans[0].u.shape == (30, 2)
    # The only error is RK4's discretisation error against RK45 at 1e-10.
    assert 1e-5 < np.max(np.abs(r.terminal_error)) < 5e-3


def test_feedback_beats_open_loop_under_mismatch():
    """Table 3's point: closed loop with the wrong model beats open loop with it."""
    hard = {"terminal": ExactTerminal(), "fallback_weight": 1e10}
    open_loop = run_scenario(
        ClosedLoopScenario(
            settings=ShrinkingHorizonSettings(model=MISMATCHED, delta=3.0, **hard), plant_model=BENCHMARK
        )
    )
    closed = run_scenario(
        ClosedLoopScenario(
            settings=ShrinkingHorizonSettings(model=MISMATCHED, delta=0.1, **hard), plant_model=BENCHMARK
        )
    )
    assert np.max(np.abs(open_loop.terminal_error[:2])) > 0.3
    assert np.max(np.abs(closed.terminal_error[:2])) <= 0.01  # the bound on angles
    assert np.max(np.abs(closed.terminal_error)) < 0.05
    # The last step has one interval: fewer inputs than terminal conditions, so soft at once.
    assert closed.steps[-1].used_fallback and not closed.steps[0].used_fallback


def test_shrinking_weight_schedule():
    settings = ShrinkingHorizonSettings(delta=0.5, schedule=TerminalWeightSchedule.SHRINKING)
    r = simulate_closed_loop(ShrinkingHorizonMpc(settings), Plant(BENCHMARK))
    weights = [step.terminal_weight for step in r.steps]
    np.testing.assert_allclose(weights, [1e7 * (3.0 - 0.5 * k) / 3.0 for k in range(6)])


def test_same_seed_same_run_and_noise_changes_it():
    settings = ShrinkingHorizonSettings(delta=0.5)
    controller = ShrinkingHorizonMpc(settings)
    noisy = ClosedLoopScenario(settings=settings, estimator=EstimatorKind.NOISY, noise_std=(0.1,) * 4, seed=7)
    first = run_scenario(noisy, controller)
    again = run_scenario(noisy, controller)
    other = run_scenario(ClosedLoopScenario(**{**noisy.__dict__, "seed": 8}), controller)
    np.testing.assert_array_equal(first.x, again.x)
    np.testing.assert_array_equal(first.u, again.u)
    assert not np.allclose(first.x, other.x)
    assert np.max(np.abs(first.x_hat - first.x[::5][: len(first.x_hat)])) > 0.01


def test_ekf_scenario_runs_and_estimates_better_than_the_sensor():
    settings = ShrinkingHorizonSettings(delta=0.2)
    scenario = ClosedLoopScenario(
        settings=settings, estimator=EstimatorKind.EKF, noise_std=(0.05,) * 4, seed=3
    )
    r = run_scenario(scenario)
    true_at_samples = r.x[::2][: len(r.t_samples)]
    assert r.failures == 0
    estimate_error = np.sqrt(np.mean((r.x_hat[3:] - true_at_samples[3:]) ** 2))
    measurement_error = np.sqrt(np.mean((r.y[3:] - true_at_samples[3:]) ** 2))
    assert estimate_error < measurement_error


class _FailingSolver:
    """Wraps a solver; its solves at chosen horizons report failure."""

    def __init__(self, solver, fail):
        self._solver, self._fail = solver, fail
        self.build_time_s = 0.0

    def solve(self, *args, **kwargs):
        result = self._solver.solve(*args, **kwargs)
        if result.u.shape[0] in self._fail:
            return OcpResult(
                **{**result.__dict__, "status": SolveStatus.MAX_ITERATIONS, "solver_status": "forced"}
            )
        return result


def test_a_failed_step_keeps_the_previous_plan_and_the_loop_goes_on():
    settings = ShrinkingHorizonSettings(delta=0.2)
    controller = ShrinkingHorizonMpc(settings)
    for intervals in range(30, 0, -2):
        controller._solvers[(intervals, False)] = _FailingSolver(controller.solver(intervals), fail={26, 24})
    r = simulate_closed_loop(controller, Plant(BENCHMARK))
    assert r.failures == 2
    failed = [step for step in r.steps if step.failed]
    assert [step.index for step in failed] == [2, 3]
    assert all(step.applied_previous and step.solver_status == "forced" for step in failed)
    # Steps 2 and 3 apply the rest of step 1's plan.
    np.testing.assert_allclose(r.u[4:8], r.plans[1].u[2:6])
    assert len(r.steps) == 15 and r.plant_ok


def test_settings_validation():
    with pytest.raises(ConfigError, match=r"`delta` = 0.15 s must be a multiple of `h` = 0.1 s"):
        ShrinkingHorizonSettings(delta=0.15)
    with pytest.raises(ConfigError, match=r"`delta` must be at most tf = 3 s"):
        ShrinkingHorizonSettings(delta=4.0)
    with pytest.raises(ConfigError, match=r"`tf` = 3 s must be a multiple of `h` = 0.7 s"):
        ShrinkingHorizonSettings(h=0.7, delta=1.4)
    with pytest.raises(ConfigError, match=r"`h` must be a finite number > 0"):
        ShrinkingHorizonSettings(h=-0.1)
    with pytest.raises(ConfigError, match="needs the `noisy` or `ekf` estimator"):
        ClosedLoopScenario(noise_std=(0.1,) * 4)
    with pytest.raises(ConfigError, match="`noise_std` must be >= 0"):
        ClosedLoopScenario(noise_std=(-0.1,) * 4, estimator=EstimatorKind.NOISY)
    with pytest.raises(ConfigError, match="`seed` must be an integer >= 0"):
        ClosedLoopScenario(seed=-1)


def test_mpc_cli_json_contract(capsys):
    assert main(["mpc", "--json", "--delta", "0.5"]) == 0
    record = json.loads(capsys.readouterr().out)
    for key in ("terminal_error", "x_final", "energy", "steps", "failures", "solve_time_s", "t", "x", "u"):
        assert key in record
    assert set(record["solve_time_s"]) >= {"median", "max"}
    assert record["steps"] == 6 and record["failures"] == 0
    assert len(record["u"]) == 30 and len(record["x"]) == 31


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["mpc", "--delta", "0.15"], "`delta` = 0.15 s must be a multiple of `h` = 0.1 s"),
        (["mpc", "--delta", "5"], "`delta` must be at most tf = 3 s"),
        (["mpc", "--noise-std=-1"], "argument --noise-std: must be one or more comma-separated numbers >= 0"),
        (["mpc", "--noise-std", "0.1,0.2"], "`noise_std` must be a scalar or have shape (4,), got (2,)"),
        (["mpc", "--estimator", "kalman"], "argument --estimator: invalid choice: 'kalman'"),
        (["mpc", "--terminal-weight", "linear"], "argument --terminal-weight: invalid choice"),
        (["mpc", "--plant-params", "x"], "model must be benchmark, mismatched, FILE.toml"),
    ],
)
def test_mpc_cli_bad_input(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_compiled_plant_scenario_agrees_with_the_reference_plant():
    from robotmpc.experiments.scenarios import PlantIntegrator

    settings = ShrinkingHorizonSettings(delta=0.5)
    controller = ShrinkingHorizonMpc(settings)
    reference = run_scenario(ClosedLoopScenario(settings=settings), controller)
    compiled = run_scenario(
        ClosedLoopScenario(settings=settings, plant_integrator=PlantIntegrator.COMPILED_RK4), controller
    )
    np.testing.assert_allclose(compiled.x, reference.x, atol=1e-7)
    with pytest.raises(ConfigError, match="`plant_integrator` must be one of rk45, compiled-rk4"):
        ClosedLoopScenario(plant_integrator="euler")


def test_study_base_accepts_the_plant_integrator():
    from robotmpc.experiments.scenarios import PlantIntegrator
    from robotmpc.experiments.studies import parse_study

    study = parse_study(
        '[study]\nname = "p"\nseeds = 1\n[base]\ndelta = 1.0\nplant_integrator = "compiled-rk4"\n'
    )
    assert study.configurations[0].scenario.plant_integrator is PlantIntegrator.COMPILED_RK4
    with pytest.raises(ConfigError, match="plant_integrator"):
        parse_study('[study]\nname = "p"\nseeds = 1\n[base]\nplant_integrator = "euler"\n')


# -- the loop checks itself: predictions and state bounds (issue 25) ------------------------


def test_a_nominal_loop_predicts_its_plant_and_stays_in_its_bounds(nominal_run, soft_controller):
    """Without mismatch the plan's node at the next sample is the plant's state there to the
    OCP integrator's (RK4, h = 0.1 s) accuracy against the plant's RK45, and the recorded
    prediction is the applied plan's own node."""
    r = nominal_run
    assert r.outcome == "ok" and r.failure_reasons == ()
    assert r.predicted.shape == r.reached.shape == (15, 4)
    m = soft_controller.settings.intervals_per_step
    for k, plan in enumerate(r.plans):
        np.testing.assert_array_equal(r.predicted[k], plan.x[m])
        np.testing.assert_array_equal(r.reached[k], r.x[(k + 1) * m])
    assert 0 < r.max_prediction_error < 1e-2 < PREDICTION_TOL
    assert r.max_bound_excess <= BOUND_TOL
    record = r.to_dict()
    assert record["outcome"] == "ok" and record["failure_reasons"] == []
    assert record["step_records"][0]["prediction_error"] == pytest.approx(r.prediction_error[0])
    assert "max |prediction error|" in r.summary()


class _Lying:
    """A controller whose plans say their states are 1 off what their inputs do."""

    def __init__(self, controller: ShrinkingHorizonMpc) -> None:
        self.controller = controller
        self.settings = controller.settings

    def plan(self, step, x_hat, previous, theta=None):
        plan, used_fallback, weight = self.controller.plan(step, x_hat, previous)
        return replace(plan, x=plan.x + 1.0), used_fallback, weight


def test_a_loop_whose_plans_mispredict_the_plant_fails_with_the_reason(soft_controller):
    r = simulate_closed_loop(_Lying(soft_controller), Plant(BENCHMARK))
    assert r.failures == 0 and r.plant_ok  # every solve "succeeded"
    assert r.max_prediction_error == pytest.approx(1.0, abs=1e-2)
    assert r.outcome == "prediction_off"
    assert any("plan's prediction" in reason for reason in r.failure_reasons)
    assert "prediction_off" in r.summary().splitlines()[0]


def test_a_loop_whose_plant_leaves_the_state_bounds_fails_with_the_reason(soft_controller, nominal_run):
    """The nominal_run run judged against joint-speed bounds of 1 rad/s, tighter than the plans'
    own: the excess is measured on the plant's grid states (judged) and its dense path."""
    settings = soft_controller.settings
    lo, hi = settings.bounds.x_arrays()
    tight = replace(settings.bounds, x_min=(lo[0], lo[1], -1.0, -1.0), x_max=(hi[0], hi[1], 1.0, 1.0))
    excess = float(np.max(np.abs(nominal_run.x[:, 2:]))) - 1.0
    path_excess = float(np.max(np.abs(nominal_run.x_dense[:, 2:]))) - 1.0
    assert path_excess >= excess > BOUND_TOL  # (the benchmark's move is faster than 1 rad/s)
    judged = simulate_closed_loop(_Judged(soft_controller, tight), Plant(BENCHMARK))
    assert judged.max_bound_excess == pytest.approx(excess, rel=1e-6)
    assert judged.max_path_bound_excess == pytest.approx(path_excess, rel=1e-6)
    assert judged.outcome == "bounds_left"
    assert any("left the state bounds" in reason for reason in judged.failure_reasons)


class _Judged:
    """The controller's plans under settings whose state bounds are ``bounds``."""

    def __init__(self, controller: ShrinkingHorizonMpc, bounds) -> None:
        self.controller = controller
        self.settings = replace(controller.settings, bounds=bounds)

    def plan(self, step, x_hat, previous, theta=None):
        return self.controller.plan(step, x_hat, previous)
