"""Receding-horizon NMPC on real arms under gravity: a forced equilibrium (x_f, u_s = g(q_f)),
the EKF in the loop, and the terminal design (Hautus test) on so100."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from robotmpc import ConfigError
from robotmpc.control.estimators import ExtendedKalmanFilter, Sensor
from robotmpc.control.plant import Plant
from robotmpc.control.receding import (
    DECREASE_RTOL,
    DeviationInputModel,
    RecedingHorizonMpc,
    RecedingHorizonSettings,
    run_receding_horizon,
)
from robotmpc.control.terminal import (
    CONTROLLABILITY_RTOL,
    TerminalDesign,
    check_controllable,
    design_terminal,
    linearize,
    sample_check,
)
from robotmpc.models import Bounds
from robotmpc.models.arms.loading import load_arm

# The double pendulum's URDF gives no effort or velocity limits; the design needs finite ones.
PENDULUM_BOUNDS = Bounds.arm((5.0, 5.0), (6.0, 6.0))
ARM_Q = (1e3, 1e3, 1e2, 1e2)  # 1e3 per joint angle, 1e2 per joint velocity (the CLI's default)


@pytest.fixture(scope="module")
def pendulum():
    """The double pendulum in its vertical plane: from rest at q = 0 to q_f = (0.8, -0.6)."""
    return load_arm("double_pendulum")


@pytest.fixture(scope="module")
def ingredients(pendulum):
    design = TerminalDesign(model=pendulum, Q=ARM_Q, bounds=PENDULUM_BOUNDS, directions=2000, starts=2)
    return design_terminal(design)


@pytest.fixture(scope="module")
def controller(ingredients):
    return RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=1.5, h=0.05, delta=0.05))


@pytest.fixture(scope="module")
def nominal_run(controller, pendulum):
    return run_receding_horizon(controller, Plant(pendulum), pendulum.default_start, duration=3.0)


def _gravity(arm, q):
    return np.asarray(arm.gravity(q), dtype=float).ravel()


def test_the_target_is_a_forced_equilibrium(pendulum, ingredients, controller):
    """q_f is held by gravity's torque u_s = g(q_f) != 0, and v = u - u_s = 0 holds it in the OCP."""
    x_f, u_s = ingredients.x_target, ingredients.u_target
    np.testing.assert_allclose(u_s, _gravity(pendulum, x_f[:2]), rtol=1e-9)
    assert np.min(np.abs(u_s)) > 0.05  # N m: far from the zero the former refusal required
    # The forward dynamics (ABA) at rest with u_s accelerate nothing; with u = 0 they do.
    assert np.max(np.abs(pendulum.state_derivative(x_f, u_s))) < 1e-9
    assert np.max(np.abs(pendulum.state_derivative(x_f, np.zeros(2)))) > 1.0
    shifted = DeviationInputModel(pendulum, tuple(u_s))
    assert np.max(np.abs(shifted.state_derivative(x_f, np.zeros(2)))) < 1e-9
    np.testing.assert_allclose(shifted.equilibrium_input(x_f), 0.0, atol=1e-9)
    assert shifted.bounds.u_max == pendulum.bounds.u_max  # the URDF's: none
    problem = controller.settings.problem()
    assert isinstance(problem.model, DeviationInputModel) and problem.model.name == pendulum.name
    np.testing.assert_allclose(problem.bounds.u_max, 5.0 - u_s)
    np.testing.assert_allclose(problem.bounds.u_min, -5.0 - u_s)


def test_the_ocp_penalises_the_deviation_from_the_holding_torque(controller, nominal_run, ingredients):
    """The solver's own objective is h (u - u_s)'R(u - u_s) + the state trapezoid + e'Pe."""
    plan = nominal_run.plans[0]
    settings = controller.settings
    assert settings.stage_cost(plan.x, plan.u) + plan.terminal_cost == pytest.approx(plan.cost, rel=1e-9)
    e = plan.x[-1] - ingredients.x_target
    assert plan.terminal_cost == pytest.approx(float(e @ ingredients.P @ e), rel=1e-9)
    du = plan.u - ingredients.u_target
    inputs = 0.05 * 10.0 * float(np.sum(du * du))
    nodes = np.einsum(
        "ki,ij,kj->k", plan.x - ingredients.x_target, np.diag(ARM_Q), plan.x - ingredients.x_target
    )
    trapezoid = 0.05 * (np.sum(nodes) - 0.5 * (nodes[0] + nodes[-1]))
    assert plan.stage_cost == pytest.approx(inputs + trapezoid, rel=1e-9)
    # Holding the target at rest with u_s costs nothing.
    at_rest = np.tile(ingredients.x_target, (3, 1))
    assert settings.stage_cost(at_rest, np.tile(ingredients.u_target, (2, 1))) == 0.0


def test_nominal_loop_reaches_the_target_and_the_value_falls(nominal_run, ingredients):
    """From rest at q = 0 the loop enters Omega_alpha and stays; V_k - V_k+1 >= l_k to DECREASE_RTOL."""
    r = nominal_run
    assert r.outcome == "ok" and r.failures == 0 and len(r.steps) == 60
    assert r.entered_index is not None and r.stays_inside
    assert 1.5 < r.entered_time < 3.0  # the first plan ends on the boundary of Omega_alpha at T = 1.5 s
    # Measured: max |x(3 s) - x_f| = 2.6e-4 (rad and rad/s); the terminal set's half axes are 9e-4 rad.
    assert np.max(np.abs(r.error_final)) < 1e-3
    assert r.levels[-1] < 0.1 * ingredients.alpha
    # The applied torque tends to the one that holds the arm: gravity at q_f.
    np.testing.assert_allclose(r.u[-1], ingredients.u_target, atol=2e-3)
    assert np.all(np.diff(r.values) < 0)
    assert r.value_decreasing and np.all(r.relative_margins >= -DECREASE_RTOL)
    np.testing.assert_allclose(r.decrease_margins, r.values[:-1] - r.values[1:] - r.stage_costs[:-1])
    for plan in r.plans:  # every plan ends in Omega_alpha and keeps the torque and velocity bounds
        assert ingredients.level(plan.x[-1]) <= ingredients.alpha * (1 + 1e-6)
        assert np.max(np.abs(plan.u)) <= 5.0 + 1e-6 and np.max(np.abs(plan.x[1:, 2:])) <= 6.0 + 1e-6


def test_the_loop_with_the_ekf_reaches_the_target(controller, pendulum, tmp_path):
    """Noisy angles and velocities (sigma = 1e-3), the EKF on the controller's model: the arm
    settles at q_f within the noise, and the filter beats the raw measurement."""
    sigma = 1e-3
    ekf = ExtendedKalmanFilter(pendulum, process_noise_std=1e-3, measurement_noise_std=sigma)
    r = run_receding_horizon(
        controller,
        Plant(pendulum),
        pendulum.default_start,
        duration=3.0,
        estimator=ekf,
        sensor=Sensor(sigma),
        rng=1,
    )
    assert r.outcome == "ok" and r.failures == 0
    q_f = np.asarray(pendulum.default_target)[:2]
    # Measured (seeds 0 to 3): |q(3 s) - q_f| <= 3.4e-4 rad, max over the last second 1.7e-3 rad.
    assert np.max(np.abs(r.x[-1, :2] - q_f)) < 2e-3
    assert np.max(np.abs(r.x[-20:, :2] - q_f)) < 5e-3
    assert r.values[-1] < 1e-5 * r.values[0]
    # The solves started from the EKF's estimates; its angle error is below the sensor's.
    at_samples = r.x[:: controller.settings.intervals_per_step][: r.x_hat.shape[0]]
    rms_estimate = np.sqrt(np.mean((r.x_hat - at_samples)[:, :2] ** 2))
    rms_measured = np.sqrt(np.mean((r.y - at_samples)[:, :2] ** 2))
    assert 0.5 * sigma < rms_measured < 2 * sigma and rms_estimate < 0.5 * rms_measured
    header = r.to_csv(tmp_path / "ekf.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    assert any(name.startswith(f"{pendulum.x_names[0]}_estimate") for name in header)


# -- so100: the terminal design on a real arm -------------------------------------------------------


@pytest.fixture(scope="module")
def so100():
    return load_arm("so100")


def test_terminal_design_succeeds_on_so100(so100):
    nq = so100.nq
    design = TerminalDesign(model=so100, Q=(1e3,) * nq + (1e2,) * nq, directions=2000, starts=2)
    ingredients = design_terminal(design)
    lin = ingredients.linearization
    assert ingredients.controllability_rank == 2 * nq
    # The arm is held against gravity at its target.
    np.testing.assert_allclose(lin.u_target, _gravity(so100, lin.x_target[:nq]), rtol=1e-9, atol=1e-12)
    assert np.max(np.abs(lin.u_target)) > 0.1
    # The Krylov matrix [B, AB, ..., A^9 B] is too ill-conditioned to decide at 1e-9 (its
    # singular values span more than 9 decades), while the Hautus matrices are far from singular.
    b = lin.B / np.linalg.norm(lin.B, axis=0)
    krylov = np.hstack([np.linalg.matrix_power(lin.A, k) @ b for k in range(2 * nq)])
    s = np.linalg.svd(krylov, compute_uv=False)
    assert s[-1] / s[0] < CONTROLLABILITY_RTOL
    for lam in np.linalg.eigvals(lin.A):
        hautus = np.linalg.svd(np.hstack([lin.A - lam * np.eye(2 * nq), b]), compute_uv=False)
        assert hautus[-1] / hautus[0] > 1e4 * CONTROLLABILITY_RTOL
    # Chen and Allgower's ingredients, cross-checked by sampling.
    assert 0 < ingredients.alpha <= ingredients.alpha_1 and ingredients.ratio_max <= ingredients.kappa
    assert ingredients.lyapunov_residual < 1e-9
    check = sample_check(ingredients, 4000, rng=3)
    assert check.ok and check.level_rate_max < 0 and check.decrease_margin_min >= 0


def test_the_hautus_test_finds_a_hidden_uncontrollable_mode(so100):
    """so100's linearisation with one more, unactuated mode at -3 1/s, the states rotated."""
    lin = linearize(so100)
    n = lin.A.shape[0]
    a = scipy.linalg.block_diag(lin.A, [[-3.0]])
    b = np.vstack([lin.B, np.zeros((1, lin.B.shape[1]))])
    rotation, _ = np.linalg.qr(np.random.default_rng(5).standard_normal((n + 1, n + 1)))
    with pytest.raises(
        ConfigError, match=rf"rank \[A - lam I, B\] = {n} < {n + 1} .*eigenvalue\(s\) of A: -3 "
    ):
        check_controllable(rotation @ a @ rotation.T, rotation @ b)
    assert check_controllable(rotation[:n, :n] @ lin.A @ rotation[:n, :n].T, rotation[:n, :n] @ lin.B) == n
    with pytest.raises(ConfigError, match=r"`rtol` must be a number in \(0, 1\), got 2"):
        check_controllable(lin.A, lin.B, rtol=2)


@pytest.mark.slow
def test_receding_horizon_on_so100_decreases_the_value(so100):
    """Five joints under gravity, T = 1 s: every solve feasible, V falls by at least l_k (about 30 s)."""
    nq = so100.nq
    ingredients = design_terminal(
        TerminalDesign(model=so100, Q=(1e3,) * nq + (1e2,) * nq, directions=2000, starts=2)
    )
    controller = RecedingHorizonMpc(RecedingHorizonSettings(ingredients, horizon=1.0, h=0.05, delta=0.05))
    r = run_receding_horizon(controller, Plant(so100), so100.default_start, duration=0.5)
    assert r.failures == 0 and r.value_decreasing
    assert r.values[-1] < 0.2 * r.values[0]
