"""Tests of robotmpc.control.adaptation (the EKF on [x, theta]) and of its figure.

The convergence tests simulate the true arm with the project's plant (RK45 at 1e-10) under a
seeded, piecewise-constant random torque, measure the state exactly, and run the filter on
a model whose parameters are wrong (or lack an offset or a payload).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from robotmpc import ArmParameters, Collocation
from robotmpc.control.adaptation import AugmentedKalmanFilter, parameter_history, parameter_scale
from robotmpc.control.estimators import EstimatorState, ExtendedKalmanFilter, Sensor
from robotmpc.control.plant import Plant
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.parametric import ParametricModel, TipPayload, TwoLinkCoefficients
from robotmpc.models.two_link import arm_model
from robotmpc.reports.estimate_figures import plot_parameter_estimates

TRUE = ArmParameters.benchmark()
H = 0.02  # s, the sampling and hold interval
X0 = np.array([-0.5, 0.3, 0.0, 0.0])


@dataclasses.dataclass(frozen=True)
class Run:
    """A filter run: estimates at the samples 0..K and the states."""

    t: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    states: list[EstimatorState]

    @property
    def theta(self) -> NDArray[np.float64]:
        return parameter_history(self.states)[0]

    @property
    def theta_std(self) -> NDArray[np.float64]:
        return parameter_history(self.states)[1]


def random_torques(
    seconds: float, amplitude: float, nu: int, offset: NDArray[np.float64], seed: int, hold: int = 10
) -> NDArray[np.float64]:
    """``offset`` plus uniform torques in +-amplitude, each held for ``hold`` samples, (K, nu)."""
    n = round(seconds / H)
    steps = np.random.default_rng(seed).uniform(-amplitude, amplitude, size=(n // hold + 1, nu))
    return offset + np.repeat(steps, hold, axis=0)[:n]


def filter_run(
    estimator: AugmentedKalmanFilter | ExtendedKalmanFilter, ys: NDArray[np.float64], u: NDArray[np.float64]
) -> Run:
    state = estimator.initial_state(ys[0])
    estimates, states = [np.array(state.x_hat)], [state]
    for k in range(1, u.shape[0] + 1):
        x_hat, state = estimator.update(state, ys[k], u[k - 1 : k], H)
        estimates.append(x_hat)
        states.append(state)
    return Run(H * np.arange(u.shape[0] + 1), np.array(estimates), states)


def gravity_torque(x: NDArray[np.float64]) -> NDArray[np.float64]:
    q1, q2 = x[0], x[1]
    return np.array([TRUE.g1 * np.cos(q1) + TRUE.g2 * np.cos(q1 + q2), TRUE.g2 * np.cos(q1 + q2)])


def settled_at(relative_error: NDArray[np.float64], tolerance: float = 0.01) -> int | None:
    """The first sample from which the error stays below ``tolerance``."""
    inside = relative_error < tolerance
    for k in range(inside.shape[0]):
        if inside[k:].all():
            return k
    return None


# -- the state ----------------------------------------------------------------------------------


def test_estimator_state_with_theta_checks_and_splits_its_covariance() -> None:
    covariance = np.diag([1.0, 4.0, 9.0, 16.0, 25.0])
    state = EstimatorState(x_hat=np.zeros(3), covariance=covariance, theta=[1.0, 2.0])
    assert state.n_theta == 2
    np.testing.assert_array_equal(state.x_std, [1.0, 2.0, 3.0])  # type: ignore[arg-type]
    np.testing.assert_array_equal(state.theta_std, [4.0, 5.0])  # type: ignore[arg-type]
    assert state.theta is not None and not state.theta.flags.writeable
    with pytest.raises(ConfigError, match=r"`covariance` must have shape \(5, 5\), got \(3, 3\)"):
        EstimatorState(x_hat=np.zeros(3), covariance=np.eye(3), theta=[1.0, 2.0])
    with pytest.raises(ConfigError, match=r"components of `theta` must be finite"):
        EstimatorState(x_hat=np.zeros(3), theta=[np.nan])
    plain = EstimatorState(x_hat=np.zeros(3), covariance=np.eye(3))
    assert plain.n_theta == 0 and plain.theta_std is None and plain.x_std is not None


# -- the filter without anything to learn equals the EKF --------------------------------------------


@pytest.mark.parametrize(
    "parametric",
    [
        lambda base: ParametricModel(base, TwoLinkCoefficients(("b1", "b2"))),
        lambda base: ParametricModel(base, input_offset=True),
    ],
    ids=["coefficients", "offset"],
)
def test_with_frozen_parameters_the_state_estimate_is_the_ekfs(parametric) -> None:  # type: ignore[no-untyped-def]
    base = arm_model(ArmParameters.mismatched())
    u = gravity_torque(X0) + random_torques(1.0, 100.0, 2, np.zeros(2), seed=3)
    xs = Plant(TRUE).simulate(X0, u, H).raise_for_status().x
    ys = Sensor(0.01).measure(xs, rng=5)
    plain = filter_run(ExtendedKalmanFilter(base, 0.05, 0.01), ys, u)
    augmented = filter_run(
        AugmentedKalmanFilter(parametric(base), 0.05, 0.01, parameter_std=0.0, initial_parameter_std=1e-12),
        ys,
        u,
    )
    np.testing.assert_allclose(augmented.x_hat, plain.x_hat, rtol=1e-9, atol=1e-12)
    last = augmented.states[-1]
    assert plain.states[-1].covariance is not None and last.covariance is not None
    np.testing.assert_allclose(last.covariance[:4, :4], plain.states[-1].covariance, rtol=1e-8, atol=1e-16)
    np.testing.assert_allclose(
        augmented.theta, np.tile(parametric(base).parameters.nominal, (51, 1)), atol=1e-9
    )


def test_the_prediction_jacobian_covers_the_parameters() -> None:
    model = ParametricModel(
        arm_model(ArmParameters.mismatched()), TwoLinkCoefficients(("b1", "b2")), input_offset=True
    )
    akf = AugmentedKalmanFilter(model, 0.01, 0.01)
    z = np.array([0.3, -0.4, 0.5, 0.2, 190.0, 48.0, 10.0, -5.0])
    u = np.array([300.0, 100.0])
    z_next, F = (np.asarray(v, dtype=float) for v in akf._transition(z, u, H))
    assert np.allclose(z_next.ravel()[4:], z[4:])  # the parameters do not move in a prediction
    for j in range(8):
        step = 1e-6 * max(1.0, abs(z[j]))
        dz = np.zeros(8)
        dz[j] = step
        plus = np.asarray(akf._transition(z + dz, u, H)[0]).ravel()
        minus = np.asarray(akf._transition(z - dz, u, H)[0]).ravel()
        np.testing.assert_allclose(F[:, j], (plus - minus) / (2 * step), rtol=1e-5, atol=1e-9)


# -- convergence on noise-free runs ---------------------------------------------------------------


def test_adaptive_estimate_converges_to_the_true_b1_b2() -> None:
    # The model starts 10 % low (b1 = 180, b2 = 45); the measurements are exact, the filter
    # assumes 1e-4 of noise. Measured: within 1 % from sample 94 (1.9 s) on, 3.5e-4 at 4 s.
    u = gravity_torque(X0) + random_torques(4.0, 300.0, 2, np.zeros(2), seed=0)
    xs = Plant(TRUE).simulate(X0, u, H).raise_for_status().x
    model = ParametricModel(arm_model(ArmParameters.mismatched()), TwoLinkCoefficients(("b1", "b2")))
    run = filter_run(AugmentedKalmanFilter(model, 1e-4, 1e-4), xs, u)
    error = np.abs(run.theta / [TRUE.b1, TRUE.b2] - 1)
    assert error[0].min() > 0.09  # the nominal is 10 % off
    settled = settled_at(error.max(axis=1))
    assert settled is not None and run.t[settled] <= 3.0
    assert np.all(run.theta_std[-1] < 0.2 * run.theta_std[0])  # the motion made them observable


def test_input_offset_converges_to_the_added_torque() -> None:
    # A constant torque the model lacks; offset-free estimation recovers it (the model is
    # otherwise exact, so d is one linear unknown per joint: within 1 % from the first sample).
    d = np.array([40.0, -25.0])
    u = gravity_torque(X0) + random_torques(1.0, 300.0, 2, np.zeros(2), seed=1)
    xs = Plant(TRUE).simulate(X0, u + d, H).raise_for_status().x
    model = ParametricModel(arm_model(TRUE), input_offset=True)
    run = filter_run(AugmentedKalmanFilter(model, 1e-4, 1e-4), xs, u)
    assert model.parameters.names == ("d:u1", "d:u2")
    np.testing.assert_allclose(run.theta[0], 0.0)
    np.testing.assert_allclose(run.theta[-1], d, rtol=1e-3)
    settled = settled_at(np.abs(run.theta / d - 1).max(axis=1))
    assert settled is not None and settled <= 5


def test_payload_mass_and_observable_centre_of_mass_converge_on_a_urdf_arm() -> None:
    # The double pendulum swings in the y-z plane (both axes along x): a point mass moved
    # along x changes nothing, so com x keeps its prior while mass, com y and com z converge.
    # Measured: the mass within 1 % from sample 55 (1.1 s) on, com y and z to 2e-6 m at 3 s.
    arm = load("double_pendulum")
    mass, com = 0.1, np.array([0.0, 0.01, 0.05])
    x0 = np.array([np.pi, 0.0, 0.0, 0.0])  # hanging at rest
    u = random_torques(3.0, 0.05, 2, np.zeros(2), seed=0)
    xs = Plant(arm.with_payload(mass, com)).simulate(x0, u, H).raise_for_status().x
    akf = AugmentedKalmanFilter(ParametricModel(arm, TipPayload()), 1e-4, 1e-3)
    run = filter_run(akf, xs, u)
    assert akf.parameters.names == ("payload mass", "payload com x", "payload com y", "payload com z")
    np.testing.assert_allclose(run.theta[0], 0.0)  # the nominal: no payload
    settled = settled_at(np.abs(run.theta[:, 0] / mass - 1))
    assert settled is not None and run.t[settled] <= 2.0
    np.testing.assert_allclose(run.theta[-1, 2:], com[1:], atol=2e-4)  # m
    # Along x nothing is learnt: the estimate stays, the variance grows by the random walk alone.
    walk = np.asarray(akf.parameter_std)[1] ** 2 * run.t[-1]
    assert run.theta[-1, 1] == 0.0
    assert run.theta_std[-1, 1] ** 2 == pytest.approx(run.theta_std[0, 1] ** 2 + walk, rel=1e-9)
    assert np.all(run.theta_std[-1, [0, 2, 3]] < 0.02 * run.theta_std[0, [0, 2, 3]])


# -- clipping and defaults ---------------------------------------------------------------------------


def test_a_correction_below_the_parameters_lower_limit_is_clipped() -> None:
    model = ParametricModel(load("double_pendulum"), TipPayload(mass=0.1, estimate_com=False))
    akf = AugmentedKalmanFilter(model, 0.01, 0.01)
    covariance = np.eye(5)
    covariance[0, 4] = covariance[4, 0] = 0.5  # q1 and the mass are correlated
    state = EstimatorState(x_hat=np.zeros(4), covariance=covariance, theta=[0.1])
    corrected = akf.correct(state, [-2.0, 0.0, 0.0, 0.0])
    assert corrected.theta is not None and corrected.theta[0] == 0.0  # 0.1 - 0.5 * 2 / (1 + 1e-4) < 0
    assert corrected.x_hat[0] == pytest.approx(-2.0 / (1 + 1e-4))


def test_defaults_are_shares_of_each_parameters_scale() -> None:
    two_link = ParametricModel(
        arm_model(ArmParameters.mismatched()), TwoLinkCoefficients(("b1", "b2")), input_offset=True
    )
    assert two_link.base.bounds.u_max[0] < np.inf
    np.testing.assert_allclose(
        parameter_scale(two_link), [180.0, 45.0, *(0.1 * np.asarray(two_link.base.bounds.u_max))]
    )
    akf = AugmentedKalmanFilter(two_link, 0.01, 0.01)
    np.testing.assert_allclose(akf.initial_parameter_std, 0.5 * parameter_scale(two_link))  # type: ignore[arg-type]
    shares = np.array([0.01, 0.01, 0.1, 0.1])  # offsets follow faster (OFFSET_DRIFT_SHARE)
    np.testing.assert_allclose(akf.parameter_std, shares * parameter_scale(two_link))  # type: ignore[arg-type]
    payload = ParametricModel(load("double_pendulum"), TipPayload())
    np.testing.assert_allclose(parameter_scale(payload), [1.0, 0.1, 0.1, 0.1])  # kg, m (nominal 0)
    state = AugmentedKalmanFilter(payload, 0.01, 0.01).initial_state(np.zeros(4))
    assert state.covariance is not None and state.covariance.shape == (8, 8)
    np.testing.assert_allclose(state.theta_std, [0.5, 0.05, 0.05, 0.05])  # type: ignore[arg-type]


# -- bad input -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"model": arm_model(TRUE)},
            r"`model` must be a ParametricModel .*got TwoLinkArm `.*ExtendedKalmanFilter",
        ),
        ({"model": TRUE}, r"`model` must be a ParametricModel .*got ArmParameters"),
        (
            {"parameter_std": (0.1, 0.1, 0.1)},
            r"`parameter_std` must be a scalar or have shape \(2,\).*b1, b2",
        ),
        ({"parameter_std": -1.0}, r"`parameter_std` must be >= 0"),
        ({"initial_parameter_std": 0.0}, r"`initial_parameter_std` must be > 0"),
        ({"initial_parameter_std": "wide"}, r"`initial_parameter_std` must be a number or 2 numbers"),
        ({"process_noise_std": (0.1, 0.1)}, r"`process_noise_std` must be a scalar or have shape \(4,\)"),
        ({"measurement_noise_std": 0.0}, r"`measurement_noise_std` must be > 0"),
        ({"initial_std": float("nan")}, r"components of `initial_std` must be finite"),
        ({"integrator": Collocation()}, r"`integrator` must be an explicit scheme .*got Collocation"),
        ({"integrator": "rk4"}, r"`integrator` must be an Integrator, got str"),
    ],
)
def test_bad_options_are_refused_by_name(kwargs: dict[str, object], match: str) -> None:
    model = ParametricModel(arm_model(ArmParameters.mismatched()), TwoLinkCoefficients(("b1", "b2")))
    args: dict[str, object] = {"model": model, "process_noise_std": 0.01, "measurement_noise_std": 0.01}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        AugmentedKalmanFilter(**args)  # type: ignore[arg-type]


def test_states_of_the_wrong_kind_are_refused() -> None:
    base = arm_model(TRUE)
    akf = AugmentedKalmanFilter(ParametricModel(base, input_offset=True), 0.01, 0.01)
    ekf = ExtendedKalmanFilter(base, 0.01, 0.01)
    with pytest.raises(ConfigError, match=r"`state` has no 6x6 covariance"):
        akf.update(EstimatorState(x_hat=np.zeros(4)), np.zeros(4), np.zeros((1, 2)), H)
    with pytest.raises(ConfigError, match=r"`state` holds no theta, the model has 2 \(d:u1, d:u2\)"):
        akf.update(EstimatorState(x_hat=np.zeros(4), covariance=np.eye(4)), np.zeros(4), np.zeros((1, 2)), H)
    with pytest.raises(ConfigError, match=r"`state` holds parameters theta; this filter estimates x alone"):
        ekf.update(akf.initial_state(np.zeros(4)), np.zeros(4), np.zeros((1, 2)), H)
    with pytest.raises(ConfigError, match=r"`y0` must have shape \(4,\)"):
        akf.initial_state(np.zeros(6))
    with pytest.raises(ConfigError, match=r"`u_applied` must have shape \(m, 2\)"):
        akf.update(akf.initial_state(np.zeros(4)), np.zeros(4), np.zeros(2), H)
    with pytest.raises(ConfigError, match=r"`states\[0\]` holds no parameter estimate"):
        parameter_history([EstimatorState(x_hat=np.zeros(4))])


# -- the figure ----------------------------------------------------------------------------------------


def test_parameter_figure_has_a_panel_per_parameter_and_writes_a_png(tmp_path: Path) -> None:
    model = ParametricModel(
        arm_model(ArmParameters.mismatched()), TwoLinkCoefficients(("b1", "b2")), input_offset=True
    )
    t = np.linspace(0.0, 2.0, 41)
    theta = np.column_stack([180 + 20 * (1 - np.exp(-t)), 45 + 5 * (1 - np.exp(-t)), 10 * t, -5 * t])
    std = np.column_stack([90 * np.exp(-2 * t)] * 4)
    path = tmp_path / "figures" / "parameters.png"
    fig = plot_parameter_estimates(
        t, theta, std, model.parameters, truth=[200.0, 50.0, 20.0, np.nan], title="estimates", path=path
    )
    assert path.stat().st_size > 5000
    axes = fig.axes
    assert len(axes) == 4
    assert axes[0].get_ylabel() == "b1 (kg m$^2$)" and axes[2].get_ylabel() == "d:u1 (N m)"
    assert axes[-1].get_xlabel() == "time (s)"
    dashed = [[line for line in ax.get_lines() if line.get_linestyle() == "--"] for ax in axes]
    assert [len(lines) for lines in dashed] == [1, 1, 1, 0]  # no truth for the last one
    assert dashed[0][0].get_ydata()[0] == 200.0
    assert all(len(ax.collections) == 1 for ax in axes)  # the +-2 std bands
    assert [text.get_text() for text in fig.legends[0].get_texts()] == ["estimate", "±2 std", "true value"]
    band = axes[0].collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx(theta[0, 0] + 2 * std[0, 0]) and band.min() >= 0.0
    with pytest.raises(ConfigError, match=r"`theta_hat` must have shape \(41, 4\)"):
        plot_parameter_estimates(t, theta[:, :2], None, model.parameters)
    with pytest.raises(ConfigError, match=r"`truth` must be 4 finite numbers"):
        plot_parameter_estimates(t, theta, None, model.parameters, truth=[1.0])
