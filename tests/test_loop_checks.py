"""The closed loop checks itself (issue 25): every step records the state its plan predicted
at the next sample and the state the plant reached there, and how far the plant's path left
the state bounds; a loop beyond the tolerances ends with a failure outcome and its reasons
(``robotmpc mpc`` then exits 1)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robotmpc import ArmParameters
from robotmpc.control.loop import BOUND_TOL, PREDICTION_TOL, simulate_closed_loop
from robotmpc.control.plant import Plant
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc

BENCHMARK = ArmParameters.benchmark()


@pytest.fixture(scope="module")
def controller():
    controller = ShrinkingHorizonMpc(ShrinkingHorizonSettings(delta=0.2))
    controller.prebuild()
    return controller


@pytest.fixture(scope="module")
def nominal(controller):
    return simulate_closed_loop(controller, Plant(BENCHMARK))


def test_a_nominal_loop_predicts_its_plant_and_stays_in_its_bounds(nominal, controller):
    """Without mismatch the plan's node at the next sample is the plant's state there to the
    OCP integrator's (RK4, h = 0.1 s) accuracy against the plant's RK45, and the recorded
    prediction is the applied plan's own node."""
    r = nominal
    assert r.outcome == "ok" and r.failure_reasons == ()
    assert r.predicted.shape == r.reached.shape == (15, 4)
    m = controller.settings.intervals_per_step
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


def test_a_loop_whose_plans_mispredict_the_plant_fails_with_the_reason(controller):
    r = simulate_closed_loop(_Lying(controller), Plant(BENCHMARK))
    assert r.failures == 0 and r.plant_ok  # every solve "succeeded"
    assert r.max_prediction_error == pytest.approx(1.0, abs=1e-2)
    assert r.outcome == "prediction_off"
    assert any("plan's prediction" in reason for reason in r.failure_reasons)
    assert "prediction_off" in r.summary().splitlines()[0]


def test_a_loop_whose_plant_leaves_the_state_bounds_fails_with_the_reason(controller, nominal):
    """The nominal run judged against joint-speed bounds of 1 rad/s, tighter than the plans'
    own: the excess is measured on the plant's grid states (judged) and its dense path."""
    settings = controller.settings
    lo, hi = settings.bounds.x_arrays()
    tight = replace(settings.bounds, x_min=(lo[0], lo[1], -1.0, -1.0), x_max=(hi[0], hi[1], 1.0, 1.0))
    excess = float(np.max(np.abs(nominal.x[:, 2:]))) - 1.0
    path_excess = float(np.max(np.abs(nominal.x_dense[:, 2:]))) - 1.0
    assert path_excess >= excess > BOUND_TOL  # (the benchmark's move is faster than 1 rad/s)
    judged = simulate_closed_loop(_Judged(controller, tight), Plant(BENCHMARK))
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
