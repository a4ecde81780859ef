"""Tests of robotmpc.control.effects: each Table 1 effect, as the MuJoCo plant applies it,
against a fact derived by hand (a payload's gravity torque m g r, a free rotor's velocity
under a known torque, a spring-coupled rotor's closed-form motion, ...)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from robotmpc import ArmParameters
from robotmpc.control.effects import (
    ActuatorLag,
    Elasticity,
    EncoderSensor,
    Impact,
    JointFriction,
    Payload,
    PlantEffects,
    SensorEffects,
    TipLoad,
    TorqueDelay,
    TorqueError,
    Wind,
)
from robotmpc.control.mujoco_plant import MujocoPlant
from robotmpc.errors import ConfigError
from robotmpc.models.arms import BodyInertia, Chain, ChainJoint, Frame, Placement, RobotArm

G = 9.81
MASS, RADIUS = 2.0, 0.5  # the rotor's point mass and its distance from the axis
SPIN_INERTIA = MASS * RADIUS**2  # about the axis (the writer adds 1e-12 kg m^2)


def rotor(gravity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RobotArm:
    """One hinge about z carrying a point mass at (RADIUS, 0, 0); the tip frame is there."""
    joint = ChainJoint(
        "spin",
        "revolute",
        -1,
        Placement(),
        (0.0, 0.0, 1.0),
        BodyInertia(MASS, (RADIUS, 0.0, 0.0)),
    )
    chain = Chain(
        "rotor", (joint,), (Frame("tip", 0, Placement(translation=(RADIUS, 0.0, 0.0))),), gravity, "tip"
    )
    return RobotArm(chain, home=(0.0,))


def physical() -> ArmParameters:
    return ArmParameters.from_physical(m1=10.0, m2=8.0, m3=2.0, J1=0.8, J2=0.5, l1=1.0, l2=0.8)


def gravity_torque(p: ArmParameters, q: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([p.g1 * math.cos(q[0]) + p.g2 * math.cos(q[0] + q[1]), p.g2 * math.cos(q[0] + q[1])])


def tip_jacobian(q: NDArray[np.float64], l1: float, l2: float) -> NDArray[np.float64]:
    """d(tip)/dq of the planar arm in the x-z plane, (3, 2), q1 from the horizontal."""
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [0.0, 0.0], [l1 * c1 + l2 * c12, l2 * c12]])


def spin(effects: PlantEffects, torques: NDArray[np.float64], h: float = 1e-3, **kwargs: object):
    plant = MujocoPlant(rotor(), effects=effects)
    return plant.simulate(np.zeros(2), torques.reshape(-1, 1), h, samples_per_interval=1, **kwargs)  # type: ignore[arg-type]


REST = np.array([0.4, -0.9, 0.0, 0.0])


# -- records and TOML ----------------------------------------------------------------------------

ALL_TABLES = """
[effects.payload]
mass = 1.5
com = [0.0, 0.0, 0.05]
inertia = [0.01, 0.01, 0.015]

[effects.friction]
viscous = 0.2
coulomb = [0.5, 0.4, 0.3, 0.3, 0.2, 0.2, 0.1]

[effects.load]
force = [0.0, 0.0, -5.0]
std = 1.0
interval = 0.5

[effects.elasticity]
stiffness = 5000.0
rotor_inertia = 0.2
damping = 5.0

[effects.delay]
steps = 2

[effects.lag]
time_constant = 0.004

[effects.torque]
gain_error = -0.05
noise_std = 0.1

[effects.wind]
std = 0.5
correlation_time = 0.2

[effects.impact]
time = 0.05
duration = 0.01
force = [10.0, 0.0, 0.0]

[effects.sensor]
noise_std = 1e-3
position_step = 1e-4
"""


def test_every_table_loads_and_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "effects.toml"
    path.write_text(ALL_TABLES)
    effects = PlantEffects.from_toml(path)
    assert effects.active == (
        "payload",
        "friction",
        "load",
        "elasticity",
        "delay",
        "lag",
        "torque",
        "wind",
        "impact",
        "sensor",
    )
    assert effects.payload == Payload(1.5, (0.0, 0.0, 0.05), ((0.01, 0, 0), (0, 0.01, 0), (0, 0, 0.015)))
    assert effects.friction is not None and effects.friction.coulomb == (0.5, 0.4, 0.3, 0.3, 0.2, 0.2, 0.1)
    assert PlantEffects.from_mapping(effects.to_mapping()) == effects
    assert PlantEffects().active == ()


def test_all_effects_together_on_panda(tmp_path: Path) -> None:
    from robotmpc.models.arms import load_arm

    path = tmp_path / "effects.toml"
    path.write_text(ALL_TABLES)
    arm = load_arm("panda")
    plant = MujocoPlant(arm, effects=PlantEffects.from_toml(path))
    x0 = np.array(arm.default_start)
    u = np.tile(arm.equilibrium_input(x0), (10, 1))
    trajectory = plant.simulate(x0, u, 0.01, rng=4)
    assert trajectory.success
    assert np.all(np.isfinite(trajectory.x))
    assert np.abs(trajectory.x[-1] - x0).max() > 1e-4  # the effects move the arm off its rest
    assert np.abs(trajectory.tip_force_steps[50:60, 0]).min() > 9.0  # the impact, 0.05 to 0.06 s


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[effects.payload]\nmas = 1.0", r"unknown key `effects.payload.mas`; did you mean `mass`"),
        ("[effects.wnid]\nstd = 1.0", r"unknown effect `effects.wnid`; did you mean `wind`"),
        ("[effects.payload]\nmass = -1.0", r"`effects.payload.mass` must be a finite number > 0"),
        (
            "[effects.payload]\nmass = 1.0\ninertia = [1.0, 0.1, 0.1]",
            r"`effects.payload.inertia` is not a rigid",
        ),
        ("[effects.payload]\nmass = 1.0\ninertia = [-1.0, 0.1, 0.1]", r"positive semidefinite"),
        ("[effects.friction]\ncoulomb = -0.1", r"`effects.friction.coulomb` must be a finite number >= 0"),
        ("[effects.friction]\nviscous = []", r"`effects.friction.viscous` must be a number or a non-empty"),
        ("[effects.load]\nstd = [1.0, 2.0]", r"`effects.load.std` must be one value or three"),
        ("[effects.load]\nforce = [1.0, 2.0]", r"`effects.load.force` must be three finite numbers"),
        (
            "[effects.elasticity]\nstiffness = 0.0\nrotor_inertia = 1.0",
            r"`effects.elasticity.stiffness` must be",
        ),
        ("[effects.delay]\nsteps = 0", r"`effects.delay.steps` must be an integer >= 1"),
        ("[effects.delay]\nsteps = 1.5", r"`effects.delay.steps` must be an integer"),
        ("[effects.lag]\ntime_constant = 0.0", r"`effects.lag.time_constant` must be a finite number > 0"),
        ("[effects.torque]\ngain_error = -1.0", r"`effects.torque.gain_error` must be a finite number > -1"),
        ("[effects.wind]\nstd = 1.0\ncorrelation_time = -1.0", r"`effects.wind.correlation_time`"),
        ("[effects.impact]\ntime = 0.1\nduration = 0.0\nforce = [1, 0, 0]", r"`effects.impact.duration`"),
        ("[effects.sensor]\nposition_step = -1e-3", r"`effects.sensor.position_step` must be"),
        ("[effects.delay]\nsteps = true", r"`effects.delay.steps` must be an integer"),
        ("delay = 1", r"unknown key `delay`"),
    ],
)
def test_bad_tables_are_refused_naming_the_field(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "effects.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        PlantEffects.from_toml(path)


def test_per_joint_counts_are_checked_against_the_arm() -> None:
    with pytest.raises(
        ConfigError, match=r"`effects.friction.viscous` has 3 values but the arm has 1 joints"
    ):
        MujocoPlant(rotor(), effects=PlantEffects(friction=JointFriction(viscous=(0.1, 0.2, 0.3))))
    with pytest.raises(ConfigError, match=r"`effects.elasticity.stiffness`: the rotor's frequency"):
        MujocoPlant(rotor(), effects=PlantEffects(elasticity=Elasticity(stiffness=1e9, rotor_inertia=1e-3)))


# -- the mechanical effects -----------------------------------------------------------------------


def test_payload_changes_gravity_torque_by_m_g_r() -> None:
    p = physical()
    l1, l2 = p.lengths or (1.0, 1.0)
    mass, offset = 3.0, 0.1  # the payload's centre 0.1 m beyond the tip, along link 2
    effects = PlantEffects(payload=Payload(mass, com=(offset, 0.0, 0.0)))
    q = REST[:2]
    c1, c12 = math.cos(q[0]), math.cos(q[0] + q[1])
    extra = mass * G * np.array([l1 * c1 + (l2 + offset) * c12, (l2 + offset) * c12])
    held = MujocoPlant(p, effects=effects).simulate(REST, np.tile(gravity_torque(p, q) + extra, (5, 1)), 0.05)
    assert np.abs(held.x - REST).max() < 1e-9
    unaware = MujocoPlant(p, effects=effects).simulate(REST, np.tile(gravity_torque(p, q), (5, 1)), 0.05)
    assert np.abs(unaware.x[-1] - REST).max() > 1e-2


def test_payload_inertia_and_offset_add_to_the_rotors_inertia() -> None:
    mass, offset, own = 1.0, 0.2, 0.03  # kg, m along the tip frame's x, kg m^2 about z
    effects = PlantEffects(payload=Payload(mass, com=(offset, 0.0, 0.0), inertia=(0.03, 0.03, own)))
    torque, duration = 2.0, 0.2
    trajectory = spin(effects, np.full(200, torque))
    inertia = SPIN_INERTIA + own + mass * (RADIUS + offset) ** 2
    assert trajectory.x[-1, 1] == pytest.approx(torque * duration / inertia, rel=1e-9)


def test_viscous_friction_decays_velocity_exponentially() -> None:
    b, w0 = 0.3, 2.0
    plant = MujocoPlant(rotor(), effects=PlantEffects(friction=JointFriction(viscous=b)))
    trajectory = plant.simulate(np.array([0.0, w0]), np.zeros((500, 1)), 1e-3, samples_per_interval=1)
    expected = w0 * np.exp(-b * trajectory.t / SPIN_INERTIA)
    np.testing.assert_allclose(trajectory.x[:, 1], expected, rtol=1e-9)


def test_coulomb_friction_holds_below_its_level_and_subtracts_above() -> None:
    level = 1.0
    effects = PlantEffects(friction=JointFriction(coulomb=level))
    held = spin(effects, np.full(1000, 0.5 * level))
    assert np.abs(held.x[:, 0]).max() < 1e-6  # 1 s under half the friction torque
    torque = 3.0
    sliding = spin(effects, np.full(500, torque))
    assert sliding.x[-1, 1] == pytest.approx((torque - level) * 0.5 / SPIN_INERTIA, rel=1e-6)


def test_constant_tip_load_is_held_by_g_minus_j_transpose_f() -> None:
    p = physical()
    l1, l2 = p.lengths or (1.0, 1.0)
    force = (20.0, 7.0, -30.0)  # the y part pushes against the hinges' axes: no torque
    plant = MujocoPlant(p, effects=PlantEffects(load=TipLoad(force=force)))
    q = REST[:2]
    hold = gravity_torque(p, q) - tip_jacobian(q, l1, l2).T @ np.array(force)
    trajectory = plant.simulate(REST, np.tile(hold, (5, 1)), 0.05)
    assert np.abs(trajectory.x - REST).max() < 1e-9
    np.testing.assert_array_equal(trajectory.tip_force_steps, np.tile(force, (250, 1)))


def test_random_tip_load_is_seeded_and_redrawn_every_interval() -> None:
    effects = PlantEffects(load=TipLoad(force=(1.0, 0.0, 0.0), std=(2.0, 0.0, 0.5), interval=0.1))
    plant = MujocoPlant(rotor(), effects=effects)
    a = plant.simulate(np.zeros(2), np.zeros((3, 1)), 0.1, rng=7)
    b = plant.simulate(np.zeros(2), np.zeros((3, 1)), 0.1, rng=7)
    np.testing.assert_array_equal(a.tip_force_steps, b.tip_force_steps)
    forces = a.tip_force_steps
    levels = forces[::100]
    assert len({tuple(f) for f in levels}) == 3  # a new draw at 0, 0.1 and 0.2 s
    for k in range(3):
        np.testing.assert_array_equal(forces[100 * k : 100 * (k + 1)], np.tile(levels[k], (100, 1)))
    assert np.all(forces[:, 1] == 0.0)  # the y part has std 0
    draws = np.array(
        [plant.simulate(np.zeros(2), np.zeros((1, 1)), 1e-3, rng=s).tip_force_steps[0] for s in range(400)]
    )
    np.testing.assert_allclose(draws.mean(axis=0), [1.0, 0.0, 0.0], atol=0.3)
    np.testing.assert_allclose(draws.std(axis=0), [2.0, 0.0, 0.5], rtol=0.12)


def test_series_elasticity_follows_the_two_mass_solution() -> None:
    stiffness, rotor_inertia, torque = 200.0, 0.05, 1.0
    effects = PlantEffects(elasticity=Elasticity(stiffness=stiffness, rotor_inertia=rotor_inertia))
    trajectory = MujocoPlant(rotor(), effects=effects).simulate(np.zeros(2), np.full((50, 1), torque), 0.01)
    b, j = rotor_inertia, SPIN_INERTIA
    omega = math.sqrt(stiffness * (b + j) / (b * j))
    deflection = torque * j / (stiffness * (b + j))
    t = trajectory.t
    # The centre of mass of rotor and link accelerates freely; the spring oscillates about its
    # static deflection (Spong's reduced model), so the link lags the centre by b / (b + j) of it.
    link = torque * t**2 / (2 * (b + j)) - b / (b + j) * deflection * (1 - np.cos(omega * t))
    np.testing.assert_allclose(trajectory.x[:, 0], link, rtol=0, atol=1e-7)
    rigid = torque * t**2 / (2 * j)
    assert np.abs(trajectory.x[:, 0] - rigid).max() > 1e-2


def test_elastic_arm_starts_at_its_static_deflection() -> None:
    p = physical()
    effects = PlantEffects(elasticity=Elasticity(stiffness=4000.0, rotor_inertia=0.5, damping=2.0))
    plant = MujocoPlant(p, effects=effects)
    trajectory = plant.simulate(REST, np.tile(gravity_torque(p, REST[:2]), (6, 1)), 0.05)
    assert np.abs(trajectory.x - REST).max() < 1e-9


# -- the torque loop ---------------------------------------------------------------------------------


def test_delay_of_k_steps_shifts_the_response_by_k_steps() -> None:
    k = 7
    u = np.random.default_rng(2).uniform(-1.0, 1.0, 300)
    delayed = spin(PlantEffects(delay=TorqueDelay(k)), u)
    shifted = spin(PlantEffects(), np.concatenate([np.full(k, u[0]), u[:-k]]))
    np.testing.assert_array_equal(delayed.x, shifted.x)
    np.testing.assert_array_equal(delayed.u_steps[:, 0], np.concatenate([np.full(k, u[0]), u[:-k]]))


def test_first_order_lag_matches_the_analytic_ramp() -> None:
    lag, torque = 0.02, 1.5
    u = np.concatenate([[0.0], np.full(200, torque)])  # at rest, then a step at t = 1 ms
    trajectory = spin(PlantEffects(lag=ActuatorLag(lag)), u)
    s = np.clip(trajectory.t - 1e-3, 0.0, None)
    velocity = torque / SPIN_INERTIA * (s - lag * (1 - np.exp(-s / lag)))
    np.testing.assert_allclose(trajectory.x[:, 1], velocity, rtol=1e-9, atol=1e-12)
    assert trajectory.x[-1, 1] < torque * s[-1] / SPIN_INERTIA - 0.9 * lag * torque / SPIN_INERTIA


def test_gain_error_scales_the_torque() -> None:
    torque, error = 2.0, -0.1
    trajectory = spin(PlantEffects(torque=TorqueError(gain_error=error)), np.full(100, torque))
    assert trajectory.x[-1, 1] == pytest.approx((1 + error) * torque * 0.1 / SPIN_INERTIA, rel=1e-12)
    np.testing.assert_allclose(trajectory.u_applied, (1 + error) * torque, rtol=1e-15)


def test_torque_noise_has_its_std_and_acts_on_the_joint() -> None:
    std, torque = 0.3, 1.0
    trajectory = spin(PlantEffects(torque=TorqueError(noise_std=std)), np.full(5000, torque), rng=3)
    noise = trajectory.u_steps[:, 0] - torque
    assert abs(noise.mean()) < 4 * std / math.sqrt(noise.size)
    assert noise.std() == pytest.approx(std, rel=0.05)
    # What moved the joint is the noisy torque: its impulse over the inertia.
    assert trajectory.x[-1, 1] == pytest.approx(trajectory.u_steps.sum() * 1e-3 / SPIN_INERTIA, rel=1e-9)
    again = spin(PlantEffects(torque=TorqueError(noise_std=std)), np.full(5000, torque), rng=3)
    np.testing.assert_array_equal(again.x, trajectory.x)


def test_wind_is_a_seeded_ornstein_uhlenbeck_torque() -> None:
    std, correlation = 0.5, 0.02
    effects = PlantEffects(wind=Wind(std=std, correlation_time=correlation))
    trajectory = spin(effects, np.zeros(20_000), rng=5)
    wind = trajectory.wind_steps[:, 0]
    assert wind.std() == pytest.approx(std, rel=0.12)
    lag = round(correlation / 1e-3)
    r = np.corrcoef(wind[:-lag], wind[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.12)
    assert trajectory.x[-1, 1] == pytest.approx(wind.sum() * 1e-3 / SPIN_INERTIA, rel=1e-9)
    other = spin(effects, np.zeros(100), rng=6)
    assert not np.array_equal(other.wind_steps[:, 0], wind[:100])


# -- impact and sensor --------------------------------------------------------------------------------


def test_impact_changes_the_tip_momentum_by_its_impulse() -> None:
    force, duration, start = (5.0, 10.0, 0.0), 0.0047, 0.0503  # not on the 1 ms step grid
    effects = PlantEffects(impact=Impact(time=start, duration=duration, force=force))
    trajectory = spin(effects, np.zeros(100))
    assert trajectory.tip_force_steps.sum(axis=0) * 1e-3 == pytest.approx(
        np.array(force) * duration, rel=1e-12
    )
    before = trajectory.x[50]  # t = 0.05 s
    after = trajectory.x[-1]
    assert np.all(before == 0.0)
    # The point mass's tangential momentum m r dq gains the tangential impulse (y at q ~ 0);
    # the radial part (x) goes into the hinge.
    assert MASS * RADIUS * after[1] == pytest.approx(force[1] * duration, rel=1e-3)


def test_encoder_sensor_quantises_positions_and_adds_noise() -> None:
    step = 1e-3
    sensor = SensorEffects(noise_std=0.01, position_step=step).sensor(nq=2)
    assert isinstance(sensor, EncoderSensor)
    x = np.array([0.12345, -0.98765, 0.5, -0.25])
    rng = np.random.default_rng(1)
    ys = np.array([sensor.measure(x, rng) for _ in range(2000)])
    counts = ys[:, :2] / step
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    assert ys[:, 2:].std(axis=0) == pytest.approx([0.01, 0.01], rel=0.08)
    exact = SensorEffects(position_step=step).sensor(nq=2).measure(x, 0)
    np.testing.assert_allclose(exact[:2], [0.123, -0.988], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(exact[2:], x[2:])
    cov = sensor.covariance_for(4)
    np.testing.assert_allclose(np.diag(cov), [1e-4 + step**2 / 12] * 2 + [1e-4] * 2)
    assert isinstance(PlantEffects().sensor_for(2).measure(x, 0), np.ndarray)
