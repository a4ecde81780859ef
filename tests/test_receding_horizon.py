"""Receding-horizon NMPC with the terminal ingredients: value decrease, convergence, region of attraction."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from robotmpc import ArmParameters, ConfigError
from robotmpc.cli import main
from robotmpc.control.plant import Plant
from robotmpc.control.receding import (
    DECREASE_RTOL,
    RecedingHorizonMpc,
    RecedingHorizonSettings,
    region_of_attraction,
    rest_to_rest_guess,
    run_receding_horizon,
)
from robotmpc.control.terminal import design_terminal
from robotmpc.models import OdeModel
from robotmpc.models.integrators import RK4
from robotmpc.models.two_link import arm_model
from robotmpc.ocp.problems import REPORT_START, REPORT_TARGET
from robotmpc.ocp.results import SolveStatus

BENCHMARK = ArmParameters.benchmark()


@pytest.fixture(scope="module")
def ingredients():
    return design_terminal()


@pytest.fixture(scope="module")
def controller(ingredients):
    return RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=3.0, h=0.1, delta=0.1))


@pytest.fixture(scope="module")
def nominal_run(controller):
    return run_receding_horizon(controller, Plant(BENCHMARK), REPORT_START, duration=6.0)


class _ModelPlant:
    """The OCP's own discretisation (RK4, step h) as the plant: the exactly nominal case."""

    def __init__(self, h):
        self._step = RK4().step_function(arm_model(BENCHMARK).f, h)

    def simulate(self, x0, u, h, *, t0=0.0, rng=None):
        states = [np.asarray(x0, dtype=float)]
        for uk in u:
            states.append(np.asarray(self._step(states[-1], uk), dtype=float).ravel())
        x = np.array(states)
        t = t0 + h * np.arange(x.shape[0])
        return SimpleNamespace(x=x, u_applied=np.asarray(u), t_dense=t, x_dense=x, success=True, message="")


def test_report_start_converges_into_omega_alpha(nominal_run, ingredients):
    r = nominal_run
    assert r.failures == 0 and r.plant_ok
    assert len(r.steps) == 60 and r.x.shape == (61, 4) and r.u.shape == (60, 2)
    assert r.entered_index is not None and r.stays_inside
    assert 4.0 < r.entered_time < 6.0  # the first plan reaches Omega_alpha at T = 3 s; the loop later
    assert r.levels[-1] < 0.5 * ingredients.alpha
    # Every plan meets the terminal constraint and the bounds.
    for plan in r.plans:
        assert ingredients.level(plan.x[-1]) <= ingredients.alpha * (1 + 1e-6)
        assert np.max(np.abs(plan.u)) <= 1000 + 1e-6 and np.max(np.abs(plan.x[1:, 2:])) <= 1.5 * np.pi + 1e-6


def test_value_decreases_by_the_stage_cost_at_every_step(nominal_run):
    r = nominal_run
    assert np.all(np.diff(r.values) < 0)  # V falls at every sample
    assert r.value_decreasing
    # V_k - V_{k+1} >= l_k to DECREASE_RTOL V_k; the worst deficit is RK4's error against RK45.
    assert np.all(r.relative_margins >= -DECREASE_RTOL)
    assert -DECREASE_RTOL < r.worst_relative_margin < 0
    np.testing.assert_allclose(r.decrease_margins, r.values[:-1] - r.values[1:] - r.stage_costs[:-1])


def test_value_decrease_is_exact_when_the_plant_is_the_ocp_model(controller):
    """With the OCP's own discretisation as the plant the inequality holds without tolerance."""
    r = run_receding_horizon(controller, _ModelPlant(0.1), REPORT_START, duration=6.0)
    assert r.failures == 0 and r.stays_inside
    assert np.all(r.decrease_margins >= -1e-9 * r.values[:-1])


def test_stage_cost_is_the_ocps(controller, nominal_run):
    """l_k as the OCP measures it: the first plan's cost over its first interval."""
    plan = nominal_run.plans[0]
    settings = controller.settings
    first = settings.stage_cost(plan.x[:2], plan.u[:1])
    e0, e1 = plan.x[0] - REPORT_TARGET, plan.x[1] - REPORT_TARGET
    q = np.diag([1e3, 1e3, 1e2, 1e2])
    expected = 0.1 * 10 * plan.u[0] @ plan.u[0] + 0.05 * (e0 @ q @ e0 + e1 @ q @ e1)
    assert first == pytest.approx(expected, rel=1e-12)
    whole = settings.stage_cost(plan.x, plan.u)
    assert whole + plan.terminal_cost == pytest.approx(plan.cost, rel=1e-9)


def test_horizon_search_report_start(ingredients):
    """On the 0.1 s grid, 2.1 s is the shortest horizon from which IPOPT reaches Omega_alpha."""
    short = RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=2.1))
    assert short.feasible_plan(short.plan(REPORT_START))
    shorter = RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=2.0))
    result = shorter.plan(REPORT_START)
    assert result.status is SolveStatus.INFEASIBLE and not shorter.feasible_plan(result)


def test_region_of_attraction_does_not_depend_on_workers(ingredients, tmp_path):
    settings = RecedingHorizonSettings(ingredients, horizon=3.0)
    q1 = [REPORT_START[0], REPORT_TARGET[0], 5.0]
    q2 = [REPORT_START[1], 0.0, 4.0]
    serial = region_of_attraction(settings, q1, q2, workers=1)
    parallel = region_of_attraction(settings, q1, q2, workers=2)
    assert serial.feasible.shape == (3, 3) and parallel.workers == 2
    np.testing.assert_array_equal(serial.feasible, parallel.feasible)
    np.testing.assert_array_equal(serial.status, parallel.status)
    np.testing.assert_allclose(serial.values, parallel.values, rtol=1e-12, equal_nan=True)
    assert serial.feasible[0, 0]  # the report's start
    assert serial.feasible[1, 1] and serial.values[1, 1] < 1e-6  # the target itself costs nothing
    from robotmpc.reports.figures import plot_region_of_attraction, save_figure

    path = save_figure(
        plot_region_of_attraction(serial, x_target=REPORT_TARGET, start=REPORT_START), tmp_path / "roa.png"
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_settings_validate(ingredients):
    with pytest.raises(ConfigError, match=r"`horizon` = 0.25 s must be a multiple of `h` = 0.1 s"):
        RecedingHorizonSettings(ingredients, horizon=0.25)
    with pytest.raises(ConfigError, match=r"`delta` must be at most the horizon"):
        RecedingHorizonSettings(ingredients, horizon=1.0, delta=2.0)
    # A target held by a torque u_s != 0 (a forced equilibrium) is accepted: the OCP is posed
    # in v = u - u_s, its input box moved by -u_s, and holding x_f with u_s costs nothing.
    shifted = dataclasses.replace(
        ingredients,
        linearization=dataclasses.replace(ingredients.linearization, u_target=np.array([50.0, 0.0])),
    )
    settings = RecedingHorizonSettings(shifted)
    bounds = settings.problem().bounds
    assert bounds.u_min == (-1050.0, -1000.0) and bounds.u_max == (950.0, 1000.0)
    at_rest = np.tile(REPORT_TARGET, (3, 1))
    assert settings.stage_cost(at_rest, np.array([[50.0, 0.0]] * 2)) == 0.0
    assert settings.stage_cost(at_rest, np.zeros((2, 2))) == pytest.approx(2 * 0.1 * 10 * 50.0**2)


def test_cli_receding_mode_json(capsys, tmp_path):
    plot = tmp_path / "rh.png"
    code = main(
        ["mpc", "--mode", "receding", "--horizon", "3", "--duration", "1", "--json", "--plot", str(plot)]
    )
    record = json.loads(capsys.readouterr().out)
    assert code == 0
    assert record["horizon"] == 3.0 and record["steps"] == 5 and record["failures"] == 0
    assert np.all(np.diff(record["values"]) < 0)
    assert {"K", "P", "alpha", "kappa"} <= set(record["terminal"])
    assert plot.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--estimator", "ekf"], "the `ekf` estimator needs `noise_std` > 0 on every state"),
        (["--open-loop"], "--open-loop applies to --mode shrinking only"),
        (["--horizon", "0.25"], "must be a multiple of `h`"),
        (["--mode", "sideways"], "argument --mode: invalid choice"),
    ],
)
def test_cli_receding_bad_input_exits_2(capsys, argv, message):
    args = ["mpc", "--mode", "receding", *argv] if argv[0] != "--mode" else ["mpc", *argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


# -- the model comes from the design --------------------------------------------------------------


def _with_model(ingredients, model):
    """The same ingredients with another model of the arm's shape in their design."""
    return dataclasses.replace(ingredients, design=dataclasses.replace(ingredients.design, model=model))


def _arm_as_ode(nq):
    """The benchmark arm's ODE as an OdeModel: no ``inverse``; an arm when nq = 2."""
    arm = arm_model(BENCHMARK)
    return OdeModel(arm.ode, name="arm-ode", nq=nq, bounds=arm.bounds, default_start=REPORT_START)


def test_rest_to_rest_guess_without_inverse_dynamics_solves_for_the_torques(ingredients):
    """A model without ``inverse`` gets the torques by Gauss-Newton on its ODE: the same ones."""
    with_inverse = RecedingHorizonSettings(ingredients, horizon=3.0)
    generic = RecedingHorizonSettings(_with_model(ingredients, _arm_as_ode(2)), horizon=3.0)
    x0 = (1.0, -2.0, 0.0, 0.0)
    reference, guess = rest_to_rest_guess(with_inverse, x0), rest_to_rest_guess(generic, x0)
    np.testing.assert_array_equal(guess.x, reference.x)
    np.testing.assert_allclose(guess.u, reference.u, rtol=1e-9, atol=1e-9)
    # The torques give the smoothstep's accelerations (inside the bounds, nothing is clipped).
    assert np.max(np.abs(guess.u)) < 1000
    accelerations = arm_model(BENCHMARK).state_derivative(guess.x[:-1], guess.u)[:, 2:]
    s = np.linspace(0.0, 1.0, 31)[:-1, None]
    expected = (np.asarray(REPORT_TARGET) - x0)[None, :2] * (6 - 12 * s) / 3.0**2
    np.testing.assert_allclose(accelerations, expected, rtol=1e-9, atol=1e-9)


def test_arm_only_parts_reject_other_models(ingredients, controller):
    settings = RecedingHorizonSettings(_with_model(ingredients, _arm_as_ode(None)), horizon=3.0)
    with pytest.raises(ConfigError, match=r"`rest_to_rest_guess` needs an arm .*model `arm-ode` is none"):
        rest_to_rest_guess(settings, REPORT_START)
    with pytest.raises(ConfigError, match=r"`region_of_attraction` needs an arm"):
        region_of_attraction(settings, [0.0], [0.0], workers=1)
    # The plant must have the controller's model's shapes; x0 its state count.
    three_states = OdeModel.from_expression(
        x := ca.SX.sym("x", 3), u := ca.SX.sym("u", 1), ca.vertcat(x[1], u[0], -x[2])
    )
    with pytest.raises(
        ConfigError, match=r"`plant` has 3 states and 1 inputs; the controller's model has 4 and 2"
    ):
        run_receding_horizon(controller, Plant(three_states), REPORT_START, duration=0.1)
    with pytest.raises(ConfigError, match=r"`x0` must have shape \(4,\), got \(3,\)"):
        run_receding_horizon(controller, Plant(BENCHMARK), (0.0, 0.0, 0.0), duration=0.1)
