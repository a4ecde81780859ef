"""The MuJoCo plant in a real closed loop: the shrinking horizon with the EKF on a small arm,
against robotmpc's own plant, and with a payload the controller does not know."""

from __future__ import annotations

import numpy as np
import pytest

from robotmpc.control.effects import Payload, PlantEffects, TorqueDelay
from robotmpc.control.estimators import ExtendedKalmanFilter, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.mujoco_plant import MujocoPlant, MujocoRun
from robotmpc.control.plant import Plant, PlantLike, PlantWithRuns
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.models.arms import RobotArm, load_arm
from robotmpc.ocp.problems import SoftTerminal

pytest.importorskip("mujoco")

SENSOR_STD = 1e-3  # rad and rad/s
SEED = 3
PAYLOAD_KG = 0.5


@pytest.fixture(scope="module")
def arm() -> RobotArm:
    return load_arm("twodofs")  # two revolute joints, 0.55 kg links, 30 N m, 1 rad/s


@pytest.fixture(scope="module")
def controller(arm: RobotArm) -> ShrinkingHorizonMpc:
    """From rest at q = 0 to rest at (0.8, -0.6) rad in 1.5 s: 30 intervals, a solve every 0.25 s."""
    settings = ShrinkingHorizonSettings(
        model=arm, tf=1.5, h=0.05, delta=0.25, R=0.1, terminal=SoftTerminal(1e4)
    )
    mpc = ShrinkingHorizonMpc(settings)
    mpc.prebuild()
    return mpc


def closed_loop(controller: ShrinkingHorizonMpc, arm: RobotArm, plant: PlantLike) -> ClosedLoopResult:
    ekf = ExtendedKalmanFilter(arm, process_noise_std=0.05, measurement_noise_std=SENSOR_STD)
    return simulate_closed_loop(controller, plant, estimator=ekf, sensor=Sensor(SENSOR_STD), rng=SEED)


@pytest.fixture(scope="module")
def reference(controller: ShrinkingHorizonMpc, arm: RobotArm) -> ClosedLoopResult:
    return closed_loop(controller, arm, Plant(arm))


@pytest.fixture(scope="module")
def mujoco(controller: ShrinkingHorizonMpc, arm: RobotArm) -> ClosedLoopResult:
    return closed_loop(controller, arm, MujocoPlant(arm))


def test_both_plants_are_loop_plants(arm: RobotArm) -> None:
    plants: list[PlantLike] = [Plant(arm), MujocoPlant(arm)]  # (mypy: both are PlantLike)
    assert all(isinstance(p, PlantWithRuns) for p in plants)
    stateless = Plant(arm)
    assert stateless.start(np.zeros(4), 1) is stateless  # its state is all in x
    assert isinstance(MujocoPlant(arm).start(np.zeros(4), 1), MujocoRun)


def test_mujoco_loop_repeats_the_plants_loop(reference: ClosedLoopResult, mujoco: ClosedLoopResult) -> None:
    for run in (reference, mujoco):
        assert run.outcome == "ok" and len(run.steps) == 6 and run.x.shape == (31, 4)
    assert np.abs(reference.terminal_error).max() < 5e-3  # a motion that arrives
    assert np.abs(reference.x[-1] - reference.x[0]).max() > 0.5  # ... after moving
    # The same seed, so the same measurements; the plants agree to MuJoCo RK4's 1 ms error.
    np.testing.assert_allclose(mujoco.terminal_error, reference.terminal_error, rtol=0, atol=1e-6)
    np.testing.assert_allclose(mujoco.x, reference.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(mujoco.y, reference.y, rtol=0, atol=1e-6)


def test_an_unknown_payload_hurts(
    controller: ShrinkingHorizonMpc, arm: RobotArm, mujoco: ClosedLoopResult
) -> None:
    """0.5 kg at the tip, unknown to the controller and its EKF (measured: the worst terminal
    error grows from 1.4e-3 to 0.44, on dq2 in rad/s)."""
    loaded = closed_loop(controller, arm, MujocoPlant(arm, effects=PlantEffects(payload=Payload(PAYLOAD_KG))))
    # Every solve succeeds; the unknown payload takes the plant past its speed bounds.
    assert loaded.failures == 0 and loaded.outcome == "bounds_left"
    nominal_error = np.abs(mujoco.terminal_error).max()
    loaded_error = np.abs(loaded.terminal_error).max()
    assert loaded_error > 30 * nominal_error and loaded_error > 0.05
    # The payload is the one robotmpc's own arm model carries: the same loop on Plant.
    own = closed_loop(controller, arm, Plant(arm.with_payload(PAYLOAD_KG)))
    np.testing.assert_allclose(loaded.terminal_error, own.terminal_error, rtol=0, atol=1e-6)


def test_a_run_goes_on_only_from_its_end(arm: RobotArm) -> None:
    plant = MujocoPlant(arm, effects=PlantEffects(delay=TorqueDelay(20)))
    run = plant.start(np.zeros(4), 0)
    u = np.tile([0.5, -0.3], (3, 1))
    first = run.simulate(np.zeros(4), u, 0.01, t0=0.0)
    np.testing.assert_array_equal(run.x, first.x[-1])
    assert run.t == pytest.approx(0.03)
    second = run.simulate(first.x[-1], 2 * u, 0.01, t0=0.03)
    whole = plant.simulate(np.zeros(4), np.vstack([u, 2 * u]), 0.01)
    np.testing.assert_allclose(second.x, whole.x[3:], rtol=0, atol=1e-13)  # the delay line went on
    with pytest.raises(ConfigError, match=r"`x0` must be the state where the run stands"):
        run.simulate(np.zeros(4), u, 0.01, t0=0.06)
    with pytest.raises(ConfigError, match=r"`t0` must be the run's time 0.06 s"):
        run.simulate(second.x[-1], u, 0.01, t0=1.0)
