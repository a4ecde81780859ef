"""Tests of robotmpc.control.estimators: the sensor, the measured-state estimator and the EKF."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from numpy.typing import NDArray

from robotmpc import ArmParameters, Collocation, Heun
from robotmpc.control.estimators import (
    Estimator,
    EstimatorState,
    ExtendedKalmanFilter,
    MeasuredState,
    Sensor,
)
from robotmpc.control.plant import Plant, PlantTrajectory
from robotmpc.errors import ConfigError
from robotmpc.models import OdeModel

BENCHMARK = ArmParameters.benchmark()
H = 0.1
N = 30


@pytest.fixture(scope="module")
def run() -> tuple[PlantTrajectory, NDArray[np.float64]]:
    """A 3 s plant run from near rest under gravity compensation plus sinusoidal torques."""
    x0 = np.array([-0.5, 0.3, 0.0, 0.0])
    t = H * np.arange(N)
    u = np.column_stack(
        [
            BENCHMARK.g1 * np.cos(x0[0]) + BENCHMARK.g2 * np.cos(x0[0] + x0[1]) + 60 * np.sin(2 * t),
            BENCHMARK.g2 * np.cos(x0[0] + x0[1]) + 40 * np.cos(3 * t),
        ]
    )
    trajectory = Plant(BENCHMARK).simulate(x0, u, H).raise_for_status()
    return trajectory, u


def filter_run(
    estimator: Estimator, trajectory: PlantTrajectory, u: NDArray[np.float64], ys: NDArray[np.float64]
) -> tuple[NDArray[np.float64], list[EstimatorState]]:
    """Estimates at the samples 1..N (one input interval between samples) and the states."""
    state = estimator.initial_state(ys[0])
    estimates, states = [], []
    for k in range(1, u.shape[0] + 1):
        x_hat, state = estimator.update(state, ys[k], u[k - 1 : k], H)
        estimates.append(x_hat)
        states.append(state)
    return np.array(estimates), states


def rms(error: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(error**2)))


# -- sensor ------------------------------------------------------------------------------------


def test_sensor_noise_statistics() -> None:
    std = np.array([0.1, 0.2, 0.05, 0.3])
    x = np.array([1.0, -2.0, 0.5, 3.0])
    n = 20000
    ys = Sensor(tuple(std)).measure(np.tile(x, (n, 1)), rng=np.random.default_rng(7))
    assert ys.shape == (n, 4)
    assert np.all(np.abs(ys.mean(axis=0) - x) < 5 * std / np.sqrt(n))
    np.testing.assert_allclose(ys.std(axis=0, ddof=1), std, rtol=0.03)
    # Independent components: the sample correlation is near zero.
    correlation = np.corrcoef(ys.T)
    assert np.abs(correlation - np.eye(4)).max() < 5 / np.sqrt(n)


def test_sensor_is_reproducible_by_seed() -> None:
    sensor = Sensor(0.2)
    x = np.array([0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(sensor.measure(x, 3), sensor.measure(x, np.random.default_rng(3)))
    assert not np.array_equal(sensor.measure(x, 3), sensor.measure(x, 4))
    rng = np.random.default_rng(3)
    assert not np.array_equal(sensor.measure(x, rng), sensor.measure(x, rng))


def test_zero_noise_sensor_is_exact() -> None:
    x = np.array([-5.0, -4.0, 0.123456789, 1e-9])
    np.testing.assert_array_equal(Sensor(0.0).measure(x, 1), x)
    np.testing.assert_array_equal(Sensor().measure(np.tile(x, (3, 1)), 1), np.tile(x, (3, 1)))


def test_sensor_shares_random_numbers_across_noise_levels() -> None:
    x = np.zeros(4)
    small = Sensor(0.1).measure(x, 9)
    large = Sensor(0.2).measure(x, 9)
    np.testing.assert_allclose(large, 2 * small, rtol=1e-15)


def test_sensor_broadcasts_scalar_and_gives_covariance() -> None:
    sensor = Sensor(0.2)
    assert sensor.noise_std == 0.2 and sensor.size is None  # kept as given: any state count
    np.testing.assert_array_equal(sensor.std_for(4), [0.2] * 4)
    np.testing.assert_allclose(sensor.covariance_for(4), 0.04 * np.eye(4))
    np.testing.assert_allclose(sensor.covariance_for(3), 0.04 * np.eye(3))
    fixed = Sensor([0.1, 0.2, 0.3])
    assert fixed.noise_std == (0.1, 0.2, 0.3) and fixed.size == 3
    np.testing.assert_allclose(fixed.covariance_for(3), np.diag([0.01, 0.04, 0.09]))
    with pytest.raises(
        ConfigError, match=r"`noise_std` has 3 values, one per state, but the model has 4 states"
    ):
        fixed.covariance_for(4)
    # A scalar sensor measures a state of any length, with the draws of the broadcast sequence.
    x = np.array([1.0, 2.0, 3.0])
    assert sensor.measure(x, 5).shape == (3,)
    np.testing.assert_array_equal(sensor.measure(x, 5), Sensor((0.2, 0.2, 0.2)).measure(x, 5))


@pytest.mark.parametrize(
    ("noise_std", "match"),
    [
        (-0.1, r"`noise_std` must be >= 0"),
        (float("nan"), r"components of `noise_std` must be finite"),
        ((0.1, -0.2, 0.3), r"`noise_std` must be >= 0"),
        ((), r"`noise_std` must be a number or a non-empty sequence of numbers"),
        ("0.1", r"`noise_std` must be a number or a sequence of numbers"),
        (None, r"`noise_std` must be a number or a sequence of numbers"),
    ],
)
def test_sensor_rejects_bad_std(noise_std: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        Sensor(noise_std)  # type: ignore[arg-type]


def test_sensor_rejects_bad_state_and_seed() -> None:
    four = Sensor((0.1,) * 4)
    with pytest.raises(
        ConfigError, match=r"`noise_std` has 4 values, one per state, but the model has 5 states"
    ):
        four.measure(np.zeros(5), 1)
    with pytest.raises(
        ConfigError, match=r"`noise_std` has 4 values, one per state, but the model has 3 states"
    ):
        four.measure(np.zeros((2, 3)), 1)
    with pytest.raises(ConfigError, match=r"`x` must have shape \(n,\), got \(2, 3, 1\)"):
        Sensor(0.1).measure(np.zeros((2, 3, 1)), 1)
    with pytest.raises(ConfigError, match=r"components of `x` must be finite"):
        Sensor(0.1).measure([0.0, 0.0, np.nan, 0.0], 1)
    with pytest.raises(ConfigError, match=r"`rng` must be a numpy Generator"):
        Sensor(0.1).measure(np.zeros(4), 1.5)  # type: ignore[arg-type]


# -- measured state ------------------------------------------------------------------------------


def test_measured_state_with_exact_sensor_is_the_state(
    run: tuple[PlantTrajectory, NDArray[np.float64]],
) -> None:
    trajectory, u = run
    estimator = MeasuredState()
    assert isinstance(estimator, Estimator)
    ys = Sensor(0.0).measure(trajectory.x, 0)
    estimates, states = filter_run(estimator, trajectory, u, ys)
    np.testing.assert_array_equal(estimates, trajectory.x[1:])
    assert all(state.covariance is None for state in states)


def test_estimator_state_is_read_only() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])
    state = MeasuredState().initial_state(y)
    y[0] = 99.0  # the state holds its own copy
    assert state.x_hat[0] == 1.0
    with pytest.raises(ValueError, match="read-only"):
        state.x_hat[0] = 5.0
    x_hat, _ = MeasuredState().update(state, y, np.zeros((1, 2)), H)
    x_hat[1] = -1.0  # the returned estimate is the caller's to change
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.x_hat = y  # type: ignore[misc]


# -- extended Kalman filter -------------------------------------------------------------------------


def test_ekf_beats_the_raw_measurement(run: tuple[PlantTrajectory, NDArray[np.float64]]) -> None:
    trajectory, u = run
    ekf = ExtendedKalmanFilter(BENCHMARK, process_noise_std=1e-2, measurement_noise_std=0.05)
    assert isinstance(ekf, Estimator)
    truth = trajectory.x[1:]
    for seed in range(3):
        ys = Sensor(0.05).measure(trajectory.x, np.random.default_rng(seed))
        estimates, states = filter_run(ekf, trajectory, u, ys)
        ekf_rms = rms(estimates - truth)
        measured_rms = rms(ys[1:] - truth)
        assert 0.04 < measured_rms < 0.06
        assert ekf_rms < 0.5 * measured_rms
        for state in states:
            p = state.covariance
            assert p is not None
            np.testing.assert_array_equal(p, p.T)
            assert np.linalg.eigvalsh(p).min() > 0


def test_ekf_with_mismatched_model_runs(run: tuple[PlantTrajectory, NDArray[np.float64]]) -> None:
    trajectory, u = run
    ekf = ExtendedKalmanFilter(ArmParameters.mismatched(), process_noise_std=0.05, measurement_noise_std=0.05)
    ys = Sensor(0.05).measure(trajectory.x, 11)
    estimates, states = filter_run(ekf, trajectory, u, ys)
    assert np.all(np.isfinite(estimates))
    assert all(s.covariance is not None and np.all(np.isfinite(s.covariance)) for s in states)
    assert rms(estimates - trajectory.x[1:]) < rms(ys[1:] - trajectory.x[1:])


def test_ekf_prediction_follows_the_plant() -> None:
    x0 = np.array([-5.0, -4.0, 0.5, -0.3])
    u = np.array([[300.0, -50.0], [250.0, 0.0], [-100.0, 80.0]])
    exact = Plant(BENCHMARK).simulate(x0, u, H).x_final
    ekf = ExtendedKalmanFilter(BENCHMARK, 0.0, 0.05)
    predicted = ekf.predict(ekf.initial_state(x0), u, H)
    np.testing.assert_allclose(predicted.x_hat, exact, atol=1e-5)  # RK4, 4 substeps of 25 ms


def test_ekf_covariance_propagation_uses_the_step_jacobian() -> None:
    x0 = np.array([-1.0, 0.5, 0.3, -0.2])
    u = np.array([[200.0, 100.0]])
    sigma = np.array([0.1, 0.2, 0.3, 0.4])
    ekf = ExtendedKalmanFilter(BENCHMARK, 0.0, 0.05, initial_std=tuple(sigma))
    predicted = ekf.predict(ekf.initial_state(x0), u, H)
    eps = 1e-6
    columns = []
    for e in np.eye(4):
        plus = ekf.predict(ekf.initial_state(x0 + eps * e), u, H).x_hat
        minus = ekf.predict(ekf.initial_state(x0 - eps * e), u, H).x_hat
        columns.append((plus - minus) / (2 * eps))
    F = np.column_stack(columns)
    assert predicted.covariance is not None
    np.testing.assert_allclose(predicted.covariance, F @ np.diag(sigma**2) @ F.T, rtol=1e-6, atol=1e-10)
    # Process noise adds diag(process_noise_std^2) h per interval of h seconds.
    noisy = ExtendedKalmanFilter(BENCHMARK, 0.2, 0.05, initial_std=tuple(sigma))
    added = noisy.predict(noisy.initial_state(x0), u, H).covariance
    assert added is not None and predicted.covariance is not None
    np.testing.assert_allclose(added - predicted.covariance, 0.04 * H * np.eye(4), rtol=1e-9, atol=1e-15)


def test_ekf_gain_limits() -> None:
    prior = np.array([0.0, 0.0, 0.0, 0.0])
    y = np.array([0.1, -0.2, 0.3, -0.4])
    trusting = ExtendedKalmanFilter(BENCHMARK, 0.0, 1e-4, initial_std=1e3)
    np.testing.assert_allclose(trusting.correct(trusting.initial_state(prior), y).x_hat, y, atol=1e-9)
    sceptic = ExtendedKalmanFilter(BENCHMARK, 0.0, 1e3, initial_std=1e-4)
    np.testing.assert_allclose(sceptic.correct(sceptic.initial_state(prior), y).x_hat, prior, atol=1e-9)
    # Equal prior and measurement variance: the estimate is the midpoint, the variance halves.
    even = ExtendedKalmanFilter(BENCHMARK, 0.0, 0.1, initial_std=0.1)
    corrected = even.correct(even.initial_state(prior), y)
    np.testing.assert_allclose(corrected.x_hat, y / 2, rtol=1e-12)
    assert corrected.covariance is not None
    np.testing.assert_allclose(corrected.covariance, 0.005 * np.eye(4), rtol=1e-12)


def test_ekf_has_no_hidden_state(run: tuple[PlantTrajectory, NDArray[np.float64]]) -> None:
    trajectory, u = run
    ekf = ExtendedKalmanFilter(BENCHMARK, 1e-2, 0.05)
    before = dataclasses.replace(ekf)
    ys = Sensor(0.05).measure(trajectory.x, 5)
    state = ekf.initial_state(ys[0])
    first = ekf.update(state, ys[1], u[:1], H)
    filter_run(ekf, trajectory, u, ys)  # another run in between
    again = ekf.update(state, ys[1], u[:1], H)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1].covariance, again[1].covariance)
    np.testing.assert_array_equal(state.x_hat, ys[0])
    assert ekf == before
    # No input since the last sample: a pure correction.
    x_hat, _ = ekf.update(state, ys[0], np.zeros((0, 2)), H)
    np.testing.assert_allclose(x_hat, ys[0], rtol=0, atol=1e-15)


def test_ekf_accepts_other_explicit_integrators() -> None:
    x0 = np.array([-5.0, -4.0, 0.0, 0.0])
    u = np.array([[300.0, -50.0]])
    exact = Plant(BENCHMARK).simulate(x0, u, H).x_final
    heun = ExtendedKalmanFilter(BENCHMARK, 0.0, 0.05, integrator=Heun(substeps=20))
    np.testing.assert_allclose(heun.predict(heun.initial_state(x0), u, H).x_hat, exact, atol=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"model": "benchmark"},
            r"`model` must be a model \(TwoLinkArm, OdeModel, ...\) or ArmParameters, got str",
        ),
        ({"process_noise_std": -1.0}, r"`process_noise_std` must be >= 0"),
        ({"process_noise_std": (0.1, 0.1)}, r"`process_noise_std` must be a scalar or have shape \(4,\)"),
        ({"measurement_noise_std": 0.0}, r"`measurement_noise_std` must be > 0"),
        ({"measurement_noise_std": float("inf")}, r"components of `measurement_noise_std` must be finite"),
        ({"initial_std": (1.0, 1.0, 0.0, 1.0)}, r"`initial_std` must be > 0"),
        ({"initial_std": "wide"}, r"`initial_std` must be a number or 4 numbers"),
        ({"integrator": "rk4"}, r"`integrator` must be an Integrator, got str"),
        ({"integrator": Collocation()}, r"`integrator` must be an explicit scheme .*got Collocation"),
    ],
)
def test_ekf_rejects_bad_options(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"model": BENCHMARK, "process_noise_std": 0.01, "measurement_noise_std": 0.05}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        ExtendedKalmanFilter(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize("estimator", [MeasuredState(), ExtendedKalmanFilter(BENCHMARK, 0.01, 0.05)])
def test_update_rejects_bad_input(estimator: Estimator) -> None:
    state = estimator.initial_state(np.zeros(4))
    if isinstance(estimator, ExtendedKalmanFilter):  # MeasuredState takes any first length
        with pytest.raises(ConfigError, match=r"`y0` must have shape \(4,\), got \(2,\)"):
            estimator.initial_state(np.zeros(2))
    else:
        with pytest.raises(ConfigError, match=r"`y0` must have shape \(n,\), got \(2, 2\)"):
            estimator.initial_state(np.zeros((2, 2)))
    with pytest.raises(ConfigError, match=r"`y` must have shape \(4,\), got \(3,\)"):
        estimator.update(state, np.zeros(3), np.zeros((1, 2)), H)
    with pytest.raises(ConfigError, match=r"components of `y` must be finite"):
        estimator.update(state, [0.0, np.inf, 0.0, 0.0], np.zeros((1, 2)), H)
    with pytest.raises(ConfigError, match=r"`u_applied` must have shape \(m, (2|nu)\), got \(2,\)"):
        estimator.update(state, np.zeros(4), np.zeros(2), H)
    with pytest.raises(ConfigError, match=r"components of `u_applied` must be finite"):
        estimator.update(state, np.zeros(4), [[0.0, np.nan]], H)
    with pytest.raises(ConfigError, match=r"`h` must be a finite number > 0, got 0.0"):
        estimator.update(state, np.zeros(4), np.zeros((1, 2)), 0.0)
    with pytest.raises(ConfigError, match=r"`state` must be an EstimatorState, got dict"):
        estimator.update({}, np.zeros(4), np.zeros((1, 2)), H)  # type: ignore[arg-type]


def test_ekf_needs_a_covariance() -> None:
    ekf = ExtendedKalmanFilter(BENCHMARK, 0.01, 0.05)
    with pytest.raises(ConfigError, match=r"`state` has no 4x4 covariance; make it with `initial_state`"):
        ekf.update(MeasuredState().initial_state(np.zeros(4)), np.zeros(4), np.zeros((1, 2)), H)


def test_estimator_state_validates_shapes() -> None:
    with pytest.raises(ConfigError, match=r"`x_hat` must have shape \(n,\), got \(2, 2\)"):
        EstimatorState(x_hat=np.zeros((2, 2)))
    assert EstimatorState(x_hat=np.zeros(3), covariance=np.eye(3)).covariance.shape == (3, 3)  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match=r"`covariance` must have shape \(3, 3\), got \(4, 4\)"):
        EstimatorState(x_hat=np.zeros(3), covariance=np.eye(4))
    with pytest.raises(ConfigError, match=r"`covariance` must have shape \(4, 4\), got \(4,\)"):
        EstimatorState(x_hat=np.zeros(4), covariance=np.ones(4))


# -- a model of another dimension ---------------------------------------------------------------


def motor_pendulum() -> OdeModel:
    """Three states (angle, rate, motor current), one input (voltage): a pendulum on a DC motor.

    dtheta = omega, domega = -a sin theta - b omega + k i, di = (-r i - k omega + u) / L.
    """
    a, b, k, r, inductance = 9.81, 0.2, 1.0, 2.0, 0.5
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    xdot = ca.vertcat(
        x[1], -a * ca.sin(x[0]) - b * x[1] + k * x[2], (-r * x[2] - k * x[1] + u[0]) / inductance
    )
    return OdeModel.from_expression(
        x, u, xdot, name="motor-pendulum", x_names=("theta", "omega", "i"), u_names=("v",)
    )


@pytest.fixture(scope="module")
def motor_run() -> tuple[OdeModel, PlantTrajectory, NDArray[np.float64]]:
    """5 s of the motor pendulum from theta = 0.5 rad under a sinusoidal voltage (h = 0.05 s)."""
    model = motor_pendulum()
    t = 0.05 * np.arange(100)
    u = (2.0 * np.sin(1.5 * t))[:, None]
    trajectory = Plant(model).simulate(np.array([0.5, 0.0, 0.0]), u, 0.05).raise_for_status()
    return model, trajectory, u


def test_ekf_converges_on_a_three_state_model(
    motor_run: tuple[OdeModel, PlantTrajectory, NDArray[np.float64]],
) -> None:
    model, trajectory, u = motor_run
    ekf = ExtendedKalmanFilter(model, process_noise_std=1e-3, measurement_noise_std=0.05)
    assert (ekf.nx, ekf.nu) == (3, 1) and ekf.R.shape == (3, 3)
    sensor = Sensor((0.05, 0.05, 0.05))
    ys = sensor.measure(trajectory.x, 21)
    truth = trajectory.x
    # A wrong first estimate with a wide covariance: the filter must pull it in.
    state = EstimatorState(x_hat=truth[0] + np.array([0.4, -0.6, 0.3]), covariance=0.25 * np.eye(3))
    errors, traces = [state.x_hat - truth[0]], [float(np.trace(state.covariance))]
    for k in range(1, u.shape[0] + 1):
        x_hat, state = ekf.update(state, ys[k], u[k - 1 : k], 0.05)
        assert state.covariance is not None
        errors.append(x_hat - truth[k])
        traces.append(float(np.trace(state.covariance)))
    error = np.array(errors)
    late = error[50:]  # the last 2.5 s
    assert np.linalg.norm(error[0]) > 0.7
    assert rms(late) < 0.2 * rms(ys[50:] - truth[50:])  # far better than the raw measurement
    assert np.linalg.norm(error[-1]) < 0.02
    assert traces[-1] < traces[0] / 100  # the covariance shrinks from its wide start


def test_ekf_prediction_follows_the_plant_of_a_three_state_model(
    motor_run: tuple[OdeModel, PlantTrajectory, NDArray[np.float64]],
) -> None:
    model, trajectory, u = motor_run
    ekf = ExtendedKalmanFilter(model, 0.0, 0.05)
    predicted = ekf.predict(ekf.initial_state(trajectory.x[0]), u[:20], 0.05)
    np.testing.assert_allclose(predicted.x_hat, trajectory.x[20], atol=1e-6)  # RK4, 4 substeps


def test_three_state_ekf_and_sensor_reject_wrong_lengths() -> None:
    model = motor_pendulum()
    with pytest.raises(
        ConfigError, match=r"`process_noise_std` must be a scalar or have shape \(3,\), got \(4,\)"
    ):
        ExtendedKalmanFilter(model, (0.1,) * 4, 0.05)
    with pytest.raises(ConfigError, match=r"`measurement_noise_std` must be a scalar or have shape \(3,\)"):
        ExtendedKalmanFilter(model, 0.1, (0.05, 0.05))
    ekf = ExtendedKalmanFilter(model, 0.01, 0.05)
    state = ekf.initial_state(np.zeros(3))
    with pytest.raises(ConfigError, match=r"`y0` must have shape \(3,\), got \(4,\)"):
        ekf.initial_state(np.zeros(4))
    with pytest.raises(ConfigError, match=r"`y` must have shape \(3,\), got \(4,\)"):
        ekf.update(state, np.zeros(4), np.zeros((1, 1)), H)
    with pytest.raises(ConfigError, match=r"`u_applied` must have shape \(m, 1\), got \(1, 2\)"):
        ekf.update(state, np.zeros(3), np.zeros((1, 2)), H)
    arm_state = ExtendedKalmanFilter(BENCHMARK, 0.01, 0.05).initial_state(np.zeros(4))
    with pytest.raises(ConfigError, match=r"`state` holds 4 states, the model has 3"):
        ekf.update(arm_state, np.zeros(3), np.zeros((1, 1)), H)
    with pytest.raises(
        ConfigError, match=r"`noise_std` has 4 values, one per state, but the model has 3 states"
    ):
        Sensor((0.05,) * 4).measure(np.zeros(3), 1)
