"""Tests of robotmpc.control.mujoco_plant and models.arms.mjcf_writer: MuJoCo simulating the
same arm as robotmpc's own plant, and as the loop's plant."""

from __future__ import annotations

import pickle
import re

import casadi as ca
import numpy as np
import pytest

from robotmpc import ArmParameters, FixedTimeProblem, OcpSolver
from robotmpc.control.effects import Elasticity, PlantEffects, TorqueDelay
from robotmpc.control.loop import Decision, drive_loop
from robotmpc.control.mujoco_plant import MujocoIntegrator, MujocoPlant, MujocoTrajectory
from robotmpc.control.plant import InputHold, Plant, PlantTrajectory, TorqueDisturbance
from robotmpc.errors import ConfigError
from robotmpc.models import Bounds, OdeModel
from robotmpc.models.arms import RobotArm, load_arm
from robotmpc.models.arms.mjcf_writer import chain_mjcf, rigid_two_link_chain
from robotmpc.models.two_link import arm_model

mujoco = pytest.importorskip("mujoco")

# The benchmark's masses and lengths as far as a rigid body allows (b1, b2, b3, g1 as there).
REPORT_ARM = dict(m1=60.0, m2=50.0, m3=0.0, J1=111.5, J2=11.0, l1=1.0, l2=1.0)


@pytest.fixture(scope="module")
def panda() -> RobotArm:
    return load_arm("panda")


def compiled(xml: str):
    return mujoco.MjModel.from_xml_string(xml)


# -- the written model -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["panda", "ur5", "kinova", "double_pendulum"])
def test_written_model_has_robotmpcs_dynamics(name: str) -> None:
    arm = load_arm(name, damping=True)
    plant = MujocoPlant(arm)
    model = plant.mj_model
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    assert names == list(arm.joint_names)
    rng = np.random.default_rng(3)
    for _ in range(4):
        x = rng.uniform(-1.5, 1.5, arm.nx)
        u = rng.uniform(-5.0, 5.0, arm.nu)
        reference = np.asarray(arm.ode(x, u), dtype=float).ravel()
        scale = max(1.0, float(np.abs(reference).max()))
        np.testing.assert_allclose(plant.state_derivative(x, u), reference, rtol=0, atol=1e-11 * scale)


def test_numbers_are_written_at_full_precision(panda: RobotArm) -> None:
    model = compiled(chain_mjcf(panda.chain))
    for i, joint in enumerate(panda.chain.joints):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"body:{joint.name}")
        assert model.body_mass[body] == joint.body.mass  # exact: repr round-trips
        np.testing.assert_array_equal(model.body_pos[body], joint.placement.translation)
        np.testing.assert_array_equal(model.body_ipos[body], joint.body.com)
        assert model.jnt_limited[i] == 0  # no joint-limit constraint unless asked
    numbers = re.findall(r'mass="([^"]+)"', chain_mjcf(panda.chain))
    assert any(len(text) > 12 for text in numbers)  # more than mj_saveLastXML's 6 digits


def test_physical_two_link_chain_has_the_eight_parameters() -> None:
    for params in (
        ArmParameters.from_physical(**REPORT_ARM),
        ArmParameters.from_physical(m1=1.5, m2=0.7, m3=0.4, J1=0.02, J2=0.01, l1=0.5, l2=0.35, g=1.62),
    ):
        plant = MujocoPlant(params)
        assert plant.joint_names == ("q1", "q2")
        rng = np.random.default_rng(5)
        for _ in range(4):
            x = rng.uniform(-3.0, 3.0, 4)
            u = rng.uniform(-50.0, 50.0, 2)
            reference = arm_model(params).state_derivative(x, u)
            np.testing.assert_allclose(plant.state_derivative(x, u), reference, rtol=1e-12, atol=1e-12)


def test_angle_convention_is_the_reports() -> None:
    chain = rigid_two_link_chain(ArmParameters.from_physical(**REPORT_ARM))
    model = compiled(chain_mjcf(chain))
    data = mujoco.MjData(model)
    data.qpos[:] = [np.pi / 2, 0.0]  # upright
    mujoco.mj_forward(model, data)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tip")
    np.testing.assert_allclose(data.site_xpos[site], [0.0, 0.0, 2.0], atol=1e-15)
    data.qpos[:] = [0.0, np.pi / 2]  # link 1 along +x, link 2 up
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site_xpos[site], [1.0, 0.0, 1.0], atol=1e-15)


def test_benchmark_parameters_are_not_a_rigid_body() -> None:
    with pytest.raises(ConfigError, match=r"not a rigid body.*benchmark.*stays on robotmpc's own Plant"):
        MujocoPlant(ArmParameters.benchmark())
    with pytest.raises(ConfigError, match=r"not a rigid body"):
        MujocoPlant(arm_model(ArmParameters.mismatched()))
    no_lengths = ArmParameters(**ArmParameters.from_physical(**REPORT_ARM).as_dict())
    with pytest.raises(ConfigError, match=r"no link lengths"):
        MujocoPlant(no_lengths)
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    linear = OdeModel.from_expression(x, u, ca.vertcat(x[1], u[0], -x[2]), bounds=Bounds.unbounded(3, 1))
    with pytest.raises(ConfigError, match=r"must be a RobotArm or a rigid two-link arm"):
        MujocoPlant(linear)


# -- against today's plant -------------------------------------------------------------------------


def test_reports_whole_trajectory_agrees_with_plant_to_1e_6() -> None:
    params = ArmParameters.from_physical(**REPORT_ARM)
    result = OcpSolver(FixedTimeProblem(model=params)).solve().raise_for_status()
    h = float(result.t[1] - result.t[0])
    reference = Plant(params).simulate(result.x[0], result.u, h)
    trajectory = MujocoPlant(params).simulate(result.x[0], result.u, h)
    assert isinstance(trajectory, PlantTrajectory) and trajectory.success
    np.testing.assert_array_equal(trajectory.t, reference.t)
    assert np.abs(trajectory.x_dense - reference.x_dense).max() < 1e-6
    assert np.abs(reference.x[-1] - result.x[-1]).max() > 1e-3  # a motion to be matched, not a rest


def test_catalogue_arm_agrees_with_plant(panda: RobotArm) -> None:
    x0 = np.array(panda.default_start)
    u = panda.equilibrium_input(x0) + np.random.default_rng(8).uniform(-3.0, 3.0, (25, panda.nu))
    reference = Plant(panda).simulate(x0, u, 0.01, samples_per_interval=2)
    trajectory = MujocoPlant(panda).simulate(x0, u, 0.01, samples_per_interval=2)
    assert np.abs(reference.x[-1] - x0).max() > 1e-2
    np.testing.assert_allclose(trajectory.x_dense, reference.x_dense, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(trajectory.u_applied, u)


def test_disturbance_draws_as_plants_does() -> None:
    params = ArmParameters.from_physical(**REPORT_ARM)
    u = np.zeros((4, 2))
    disturbance = TorqueDisturbance(std=(3.0, 1.0))
    mine = MujocoPlant(params, disturbance=disturbance).simulate(
        np.array([0.1, 0.2, 0.0, 0.0]), u, 0.05, rng=2
    )
    theirs = Plant(params, disturbance=disturbance).simulate(np.array([0.1, 0.2, 0.0, 0.0]), u, 0.05, rng=2)
    np.testing.assert_array_equal(mine.u_applied, theirs.u_applied)
    np.testing.assert_allclose(mine.x, theirs.x, atol=1e-8)


def test_implicit_integrator_is_first_order_close() -> None:
    params = ArmParameters.from_physical(**REPORT_ARM)
    x0 = np.array([-1.0, 0.5, 0.0, 0.0])
    u = np.zeros((5, 2))
    rk4 = MujocoPlant(params).simulate(x0, u, 0.05)
    implicit = MujocoPlant(params, integrator=MujocoIntegrator.IMPLICIT).simulate(x0, u, 0.05)
    error = np.abs(rk4.x - implicit.x).max()
    assert 1e-6 < error < 5e-2


# -- as the loop's plant ---------------------------------------------------------------------------


class _GravityHold:
    """A loop policy that commands the gravity torques of the start pose plus a ramp."""

    def __init__(self, torque: np.ndarray, count: int) -> None:
        self.torque, self.count, self.k = torque, count, 0

    def decide(self, k: int, t: float, x_hat: np.ndarray) -> Decision:
        segment = np.tile(self.torque + 0.5 * k, (self.count, 1))
        return Decision(plan=None, segment=segment, record=k)  # type: ignore[arg-type]

    def advance(self, decision: Decision, x_next: np.ndarray) -> None:
        return None


def test_loop_continues_the_hidden_state_between_samples() -> None:
    params = ArmParameters.from_physical(**REPORT_ARM)
    effects = PlantEffects(delay=TorqueDelay(30), elasticity=Elasticity(stiffness=2e4, rotor_inertia=1.0))
    plant = MujocoPlant(params, effects=effects)
    x0 = np.array([0.3, 0.4, 0.0, 0.0])
    g = arm_model(params).equilibrium_input(x0)
    policy = _GravityHold(g, count=2)
    trace = drive_loop(policy, plant, x0, samples=5, h=0.05, delta=0.1, nu=2)
    whole = plant.simulate(x0, trace.u, 0.05)
    np.testing.assert_allclose(trace.x, whole.x, rtol=0, atol=1e-13)
    fresh = [plant.simulate(trace.x[2 * k], trace.u[2 * k : 2 * k + 2], 0.05, t0=1.0) for k in range(5)]
    restarted = np.vstack([x0] + [f.x[1:] for f in fresh])
    assert np.abs(restarted - whole.x).max() > 1e-6  # without continuation the delay line refills


def test_failure_is_reported_not_raised() -> None:
    params = ArmParameters.from_physical(**REPORT_ARM)
    trajectory = MujocoPlant(params).simulate(np.zeros(4), np.full((3, 2), 1e15), 0.1)
    assert isinstance(trajectory, MujocoTrajectory)
    assert not trajectory.success
    assert "left the range MuJoCo simulates" in trajectory.message
    assert np.isnan(trajectory.x[-1]).all()


def test_plant_pickles_and_compares_as_its_options(panda: RobotArm) -> None:
    plant = MujocoPlant(panda, effects=PlantEffects(delay=TorqueDelay(2)))
    copy = pickle.loads(pickle.dumps(plant))
    assert copy == plant and copy.xml == plant.xml
    assert copy != MujocoPlant(panda)


def test_joint_limits_are_off_unless_asked(panda: RobotArm) -> None:
    x0 = np.array(panda.default_start)
    x0[3] = panda.chain.joints[3].upper + 0.3  # beyond the elbow's upper limit
    u = np.tile(panda.equilibrium_input(x0), (5, 1))
    free = MujocoPlant(panda).simulate(x0, u, 0.02)
    assert np.abs(free.x - x0).max() < 1e-9
    limited = MujocoPlant(panda, joint_limits=True).simulate(x0, u, 0.02)
    assert limited.x[-1, 3] < x0[3] - 1e-3  # the limit pushes the joint back


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timestep": 0.0}, r"`timestep` must be a finite number > 0"),
        ({"timestep": 0.5}, r"`timestep` must be at most 0.1"),
        ({"hold": InputHold.LINEAR}, r"zero-order hold only"),
        ({"integrator": "RK4"}, r"`integrator` must be a MujocoIntegrator"),
        ({"effects": {}}, r"`effects` must be PlantEffects"),
        ({"disturbance": TorqueDisturbance(std=(1.0, 2.0, 3.0))}, r"`disturbance.std` has 3 values"),
    ],
)
def test_bad_options_are_refused(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MujocoPlant(ArmParameters.from_physical(**REPORT_ARM), **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros(3), np.zeros((2, 2)), 0.1), r"`x0` must have shape \(4,\)"),
        ((np.zeros(4), np.zeros((2, 3)), 0.1), r"`u` must have shape \(n, 2\)"),
        ((np.zeros(4), np.zeros((2, 2)), -0.1), r"`h` must be a finite number > 0"),
    ],
)
def test_bad_simulate_input_is_refused(args: tuple[object, ...], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        MujocoPlant(ArmParameters.from_physical(**REPORT_ARM)).simulate(*args)  # type: ignore[arg-type]


def test_bounds_are_not_the_plants_concern() -> None:
    # The plant applies what it is given: torques beyond the model's bounds act in full.
    params = ArmParameters.from_physical(**REPORT_ARM)
    assert isinstance(arm_model(params).bounds, Bounds)
    u = np.full((2, 2), 5000.0)
    trajectory = MujocoPlant(params).simulate(np.zeros(4), u, 0.05)
    np.testing.assert_allclose(trajectory.x, Plant(params).simulate(np.zeros(4), u, 0.05).x, atol=1e-8)
