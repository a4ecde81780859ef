"""Chen and Allgower's terminal ingredients: every claim checked against an independent oracle."""

from __future__ import annotations

import json
import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from robotmpc import ArmParameters, ConfigError
from robotmpc.cli import main
from robotmpc.control.terminal import (
    DEFAULT_Q,
    TerminalDesign,
    check_controllable,
    design_terminal,
    linearize,
    sample_check,
)
from robotmpc.models import Bounds, OdeModel
from robotmpc.models.two_link import arm_model
from robotmpc.ocp.problems import REPORT_TARGET

BENCHMARK = ArmParameters.benchmark()
XF = np.asarray(REPORT_TARGET)


@pytest.fixture(scope="module")
def ingredients():
    return design_terminal()


@pytest.fixture(scope="module")
def check(ingredients):
    return sample_check(ingredients, 20000, rng=1)


def _f(x, u):
    return np.asarray(arm_model(BENCHMARK).f(x, u), dtype=float).ravel()


# -- 1. linearisation -----------------------------------------------------------------------------


def test_linearization_matches_finite_differences_and_u_s_is_zero():
    lin = linearize(BENCHMARK)
    # g(q_f) = (g1 cos(pi/2) + g2 cos(pi/2), g2 cos(pi/2)) = 0, to rounding.
    assert np.max(np.abs(lin.u_target)) < 1e-10
    assert np.max(np.abs(_f(XF, lin.u_target))) < 1e-12
    step = 1e-6
    a_fd = np.column_stack(
        [(_f(XF + step * d, lin.u_target) - _f(XF - step * d, lin.u_target)) / (2 * step) for d in np.eye(4)]
    )
    b_fd = np.column_stack(
        [(_f(XF, lin.u_target + step * d) - _f(XF, lin.u_target - step * d)) / (2 * step) for d in np.eye(2)]
    )
    np.testing.assert_allclose(lin.A, a_fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(lin.B, b_fd, rtol=1e-6, atol=1e-12)
    # Lower block of B is the inverse mass matrix at q2 = 0.
    mass = np.array([[200.0 + 50.0, 23.5 + 25.0], [23.5 + 25.0, 122.5]])
    np.testing.assert_allclose(lin.B[2:], np.linalg.inv(mass), rtol=1e-12)
    # The upright arm is an inverted double pendulum: two unstable modes.
    assert np.sum(lin.eigenvalues.real > 0) == 2


def test_linearization_needs_a_steady_state():
    with pytest.raises(
        ConfigError, match=r"`x_target` must be a steady state: the arm is at rest only with dq = 0"
    ):
        linearize(BENCHMARK, (math.pi / 2, 0.0, 1.0, 0.0))


def test_controllability_test_names_rank_and_mode():
    assert check_controllable(linearize(BENCHMARK).A, linearize(BENCHMARK).B) == 4
    a = np.diag([1.0, -2.0])
    b = np.array([[1.0], [0.0]])  # the mode at -2 is not reached by the input
    with pytest.raises(ConfigError, match=r"not controllable: rank .* = 1 < 2 .*eigenvalue\(s\) of A: -2"):
        check_controllable(a, b)


# -- 2. terminal ingredients -----------------------------------------------------------------------


def test_lqr_gain_solves_the_riccati_equation(ingredients):
    lin = ingredients.linearization
    q, r = ingredients.Q, ingredients.R
    x = scipy.linalg.solve_continuous_are(lin.A, lin.B, q, r)
    np.testing.assert_allclose(ingredients.K, -np.linalg.solve(r, lin.B.T @ x), rtol=1e-9)
    np.testing.assert_allclose(ingredients.Q, np.diag(DEFAULT_Q))
    closed = np.linalg.eigvals(lin.A + lin.B @ ingredients.K)
    assert ingredients.kappa_max == pytest.approx(-np.max(closed.real), rel=1e-12)
    assert 0 <= ingredients.kappa < ingredients.kappa_max


def test_lyapunov_residual_at_machine_precision_and_p_positive_definite(ingredients):
    lin, P = ingredients.linearization, ingredients.P
    a_k = lin.A + lin.B @ ingredients.K + ingredients.kappa * np.eye(4)
    q_star = ingredients.Q + ingredients.K.T @ ingredients.R @ ingredients.K
    residual = np.linalg.norm(a_k.T @ P + P @ a_k + q_star) / np.linalg.norm(q_star)
    assert residual < 1e-12
    assert ingredients.lyapunov_residual < 1e-12
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0


def test_alpha_1_is_where_the_linear_feedback_meets_a_bound(ingredients):
    """On the level alpha_1 the feedback touches its limiting bound and never exceeds any."""
    rng = np.random.default_rng(3)
    z = rng.standard_normal((40000, 4))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    e = math.sqrt(ingredients.alpha_1) * z @ np.linalg.inv(np.linalg.cholesky(ingredients.P))
    u = ingredients.feedback(XF + e)
    bounds = arm_model(BENCHMARK).bounds  # |u| <= 1000 N m, |dq| <= 3 pi / 2 rad/s, q free
    assert bounds == Bounds.arm(u_max=(1000.0, 1000.0), dq_max=(1.5 * math.pi, 1.5 * math.pi))
    fractions = np.concatenate([np.abs(u) / bounds.u_max[0], np.abs(e[:, 2:]) / bounds.x_max[2]], axis=1)
    assert fractions.max() <= 1.0 + 1e-12
    limiting = ("u1", "u2", "dq1", "dq2").index(ingredients.alpha_1_limited_by)
    assert fractions[:, limiting].max() > 0.99  # the sampled boundary comes close to the bound


def test_alpha_is_limited_by_the_nonlinearity_and_tight(ingredients, check):
    assert 0 < ingredients.alpha < ingredients.alpha_1
    assert ingredients.limited_by_nonlinearity
    assert ingredients.ratio_max <= ingredients.kappa
    assert ingredients.ratio_above is not None and ingredients.ratio_above > ingredients.kappa
    # Just outside Omega_alpha the sampling finds the condition broken: alpha is not conservative.
    assert check.ratio_max_outside is not None and check.ratio_max_outside > ingredients.kappa


def test_sampling_inside_omega_alpha_keeps_bounds_and_decreases_the_level(ingredients, check):
    assert check.n_samples == 20000 and check.violations == 0 and check.ok
    assert check.ratio_max <= ingredients.kappa
    # The optimisation found the worst case: no sampled point beats it.
    assert check.ratio_max <= ingredients.ratio_max + 1e-9
    assert check.level_rate_max < 0  # d/dt e'Pe < 0 everywhere sampled
    assert check.decrease_margin_min >= 0  # d/dt e'Pe <= -F(x, u_s + K e)
    assert check.input_max <= 1 and check.velocity_max <= 1


def test_sampling_is_seeded(ingredients):
    first = sample_check(ingredients, 2000, rng=7)
    second = sample_check(ingredients, 2000, rng=7)
    assert first == second
    assert sample_check(ingredients, 2000, rng=8).ratio_max != first.ratio_max


def test_nonlinear_closed_loop_from_the_boundary_stays_in_omega_alpha(ingredients):
    """Simulated under u = u_s + K e, e'Pe falls at least by the accrued stage cost."""
    rng = np.random.default_rng(11)
    whiten = np.linalg.inv(np.linalg.cholesky(ingredients.P))
    q, r = ingredients.Q, ingredients.R
    for _ in range(5):
        z = rng.standard_normal(4)
        e0 = math.sqrt(ingredients.alpha) * (z / np.linalg.norm(z)) @ whiten

        def rhs(_t, y):
            x, u = y[:4], ingredients.feedback(y[:4])
            e = x - XF
            return np.concatenate(
                [_f(x, u), [e @ q @ e + (u - ingredients.u_target) @ r @ (u - ingredients.u_target)]]
            )

        sol = solve_ivp(
            rhs, (0.0, 3.0), np.concatenate([XF + e0, [0.0]]), rtol=1e-10, atol=1e-12, dense_output=True
        )
        levels = np.array([ingredients.level(x) for x in sol.y[:4].T])
        assert levels[0] == pytest.approx(ingredients.alpha, rel=1e-9)
        assert np.all(np.diff(levels) < 0)
        # Integrated: V_f(x(0)) - V_f(x(t)) >= integral of F.
        assert np.all(levels[0] - levels - sol.y[4] >= -1e-9 * ingredients.alpha)


def test_design_validates_q_kappa_r_and_the_steady_state():
    with pytest.raises(ConfigError, match=r"`Q` must be positive definite.*A2"):
        TerminalDesign(Q=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"`R` must be > 0"):
        TerminalDesign(R=(10.0, 0.0))
    with pytest.raises(
        ConfigError, match=r"`kappa` must satisfy 0 <= kappa < -max Re eig\(A \+ BK\) = 1\.28"
    ):
        design_terminal(TerminalDesign(kappa=5.0))
    # The horizontal arm needs |u_1| = g1 + g2 = 1030 N m > 1000: assumption A1 fails.
    with pytest.raises(ConfigError, match=r"steady state is not inside the bounds: \|u1\| = 1030.1 >= 1000"):
        design_terminal(TerminalDesign(x_target=(0.0, 0.0, 0.0, 0.0)))


# -- command line ------------------------------------------------------------------------------------


def test_cli_json_has_the_ingredients(capsys):
    code = main(["stability", "--json", "--samples", "2000"])
    record = json.loads(capsys.readouterr().out)
    assert code == 0
    assert {"A", "B", "K", "P", "Q", "R", "kappa", "alpha_1", "alpha", "x_target", "u_target"} <= set(record)
    A, B, K, P = (np.asarray(record[k]) for k in ("A", "B", "K", "P"))
    assert A.shape == (4, 4) and B.shape == (4, 2) and K.shape == (2, 4) and P.shape == (4, 4)
    # u = u_s + K (x - x_f) stabilises: A + BK is Hurwitz, with the reported kappa below its bound.
    assert np.max(np.linalg.eigvals(A + B @ K).real) < -record["kappa"]
    assert record["x_target"] == pytest.approx(list(REPORT_TARGET))
    assert record["alpha"] <= record["alpha_1"]
    assert record["sample_check"]["violations"] == 0


def test_cli_text_report(capsys):
    assert main(["stability", "--samples", "2000", "--kappa", "0.5", "--Q", "100"]) == 0
    out = capsys.readouterr().out
    assert "kappa            0.5 1/s" in out
    for label in ("K (LQR", "Lyapunov resid.", "alpha_1", "sampling check", "A2"):
        assert label in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--Q", "-1"], "argument --Q: must be one or more comma-separated numbers >= 0"),
        (["--Q", "1,2,3"], "`Q` must be"),
        (["--Q", "0"], "`Q` must be positive definite"),
        (["--kappa", "5"], "0 <= kappa < -max Re eig(A + BK) = 1.28"),
        (["--R", "10,0"], "`R` must be > 0"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(capsys, argv, message):
    assert main(["stability", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1


# -- a model of another dimension: a planar three-link arm (6 states, 3 inputs) ------------------

LENGTHS = (1.0, 0.8, 0.6)  # m
MASSES = (2.0, 1.5, 1.0)  # kg, at the links' ends
INERTIAS = (0.1, 0.08, 0.05)  # kg m^2, about the links' ends
GRAVITY = 9.81
UPRIGHT = (math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0)
THREE_LINK_BOUNDS = Bounds.arm(u_max=(150.0, 80.0, 30.0), dq_max=(3.0, 3.0, 3.0))
THREE_LINK_Q = (100.0, 100.0, 100.0, 10.0, 10.0, 10.0)


def three_link_arm(*, nq: int | None = 3) -> OdeModel:
    """A planar three-link arm from its Lagrangian (angles relative, q1 from the horizontal).

    Point masses at the link ends plus rotational inertias; M(q) is the Hessian of the kinetic
    energy in dq, the Coriolis torques d/dt(M dq) - dT/dq, gravity the gradient of V.
    """
    q, dq, u = ca.SX.sym("q", 3), ca.SX.sym("dq", 3), ca.SX.sym("u", 3)
    angles = ca.cumsum(q)
    px = py = kinetic = potential = 0
    for i in range(3):
        px = px + LENGTHS[i] * ca.cos(angles[i])
        py = py + LENGTHS[i] * ca.sin(angles[i])
        vx, vy, w = ca.jtimes(px, q, dq), ca.jtimes(py, q, dq), ca.jtimes(angles[i], q, dq)
        kinetic += 0.5 * MASSES[i] * (vx**2 + vy**2) + 0.5 * INERTIAS[i] * w**2
        potential += MASSES[i] * GRAVITY * py
    mass = ca.hessian(kinetic, dq)[0]
    coriolis = ca.jtimes(ca.mtimes(mass, dq), q, dq) - ca.gradient(kinetic, q)
    ddq = ca.solve(mass, u - coriolis - ca.gradient(potential, q))
    return OdeModel.from_expression(
        ca.vertcat(q, dq),
        u,
        ca.vertcat(dq, ddq),
        name="three-link",
        x_names=("q1", "q2", "q3", "dq1", "dq2", "dq3"),
        u_names=("u1", "u2", "u3"),
        nq=nq,
        bounds=THREE_LINK_BOUNDS,
        default_target=UPRIGHT,
    )


@pytest.fixture(scope="module")
def three_link():
    model = three_link_arm()
    ingredients = design_terminal(TerminalDesign(model=model, Q=THREE_LINK_Q, R=1.0, directions=4000))
    return model, ingredients


def test_three_link_linearization_matches_finite_differences(three_link):
    model, ingredients = three_link
    lin = ingredients.linearization
    assert lin.A.shape == (6, 6) and lin.B.shape == (6, 3)
    np.testing.assert_allclose(lin.u_target, 0.0, atol=1e-10)  # upright: no gravity torque
    xf = np.asarray(UPRIGHT)
    step = 1e-6
    a_fd = np.column_stack(
        [
            (
                model.state_derivative(xf + step * d, lin.u_target)
                - model.state_derivative(xf - step * d, lin.u_target)
            )
            / (2 * step)
            for d in np.eye(6)
        ]
    )
    b_fd = np.column_stack(
        [
            (
                model.state_derivative(xf, lin.u_target + step * d)
                - model.state_derivative(xf, lin.u_target - step * d)
            )
            / (2 * step)
            for d in np.eye(3)
        ]
    )
    np.testing.assert_allclose(lin.A, a_fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(lin.B, b_fd, rtol=1e-6, atol=1e-10)
    # An inverted triple pendulum: three unstable modes.
    assert np.sum(lin.eigenvalues.real > 0) == 3
    assert ingredients.controllability_rank == 6


def test_three_link_lqr_and_lyapunov_residuals(three_link):
    _, ingredients = three_link
    lin, K, X, P = ingredients.linearization, ingredients.K, ingredients.riccati, ingredients.P
    q, r = ingredients.Q, ingredients.R
    assert K.shape == (3, 6) and P.shape == (6, 6)
    np.testing.assert_allclose(q, np.diag(THREE_LINK_Q))
    np.testing.assert_allclose(r, np.eye(3))
    # The continuous-time algebraic Riccati equation and the LQR gain, checked directly.
    care = lin.A.T @ X + X @ lin.A - X @ lin.B @ np.linalg.solve(r, lin.B.T @ X) + q
    assert np.linalg.norm(care) / np.linalg.norm(q) < 1e-9
    np.testing.assert_allclose(K, -np.linalg.solve(r, lin.B.T @ X), rtol=1e-12)
    closed = np.linalg.eigvals(lin.A + lin.B @ K)
    assert ingredients.kappa_max == pytest.approx(-np.max(closed.real), rel=1e-12)
    assert 0 < ingredients.kappa < ingredients.kappa_max
    a_k = lin.A + lin.B @ K + ingredients.kappa * np.eye(6)
    q_star = q + K.T @ r @ K
    assert np.linalg.norm(a_k.T @ P + P @ a_k + q_star) / np.linalg.norm(q_star) < 1e-12
    assert ingredients.lyapunov_residual < 1e-12
    assert np.linalg.eigvalsh(P).min() > 0


def test_three_link_alpha_1_meets_a_bound_and_the_sampling_check_passes(three_link):
    _, ingredients = three_link
    assert ingredients.alpha_1_limited_by in ("u1", "u2", "u3", "dq1", "dq2", "dq3")
    assert 0 < ingredients.alpha <= ingredients.alpha_1
    # On the level alpha_1 the feedback touches the limiting bound and exceeds none.
    rng = np.random.default_rng(5)
    z = rng.standard_normal((40000, 6))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    e = math.sqrt(ingredients.alpha_1) * z @ np.linalg.inv(np.linalg.cholesky(ingredients.P))
    u = ingredients.feedback(np.asarray(UPRIGHT) + e)
    fractions = np.concatenate(
        [np.abs(u) / THREE_LINK_BOUNDS.u_max, np.abs(e[:, 3:]) / THREE_LINK_BOUNDS.x_max[3:]], axis=1
    )
    assert fractions.max() <= 1.0 + 1e-12
    limiting = ("u1", "u2", "u3", "dq1", "dq2", "dq3").index(ingredients.alpha_1_limited_by)
    assert fractions[:, limiting].max() > 0.97
    check = sample_check(ingredients, 4000, rng=0)
    assert check.n_samples == 4000 and check.ok
    assert check.ratio_max <= ingredients.kappa
    assert check.ratio_max <= ingredients.ratio_max + 1e-9  # the optimisation found the worst case
    assert check.level_rate_max < 0 and check.decrease_margin_min >= 0
    assert check.input_max <= 1 and check.state_max == check.velocity_max <= 1


def test_three_link_closed_loop_from_the_boundary_stays_in_omega_alpha(three_link):
    model, ingredients = three_link
    rng = np.random.default_rng(2)
    whiten = np.linalg.inv(np.linalg.cholesky(ingredients.P))
    for _ in range(3):
        z = rng.standard_normal(6)
        e0 = math.sqrt(ingredients.alpha) * (z / np.linalg.norm(z)) @ whiten
        sol = solve_ivp(
            lambda _t, x: model.state_derivative(x, ingredients.feedback(x)),
            (0.0, 2.0),
            np.asarray(UPRIGHT) + e0,
            rtol=1e-10,
            atol=1e-12,
        )
        levels = np.array([ingredients.level(x) for x in sol.y.T])
        assert levels[0] == pytest.approx(ingredients.alpha, rel=1e-9)
        assert np.all(np.diff(levels) < 0)


def test_three_link_design_validates_against_the_model():
    model = three_link_arm()
    with pytest.raises(ConfigError, match=r"`Q` is required for model `three-link`"):
        TerminalDesign(model=model)
    with pytest.raises(ConfigError, match=r"`Q` must be 6 finite numbers \(a diagonal\) or a 6x6 matrix"):
        TerminalDesign(model=model, Q=DEFAULT_Q)
    with pytest.raises(ConfigError, match=r"`R` must have shape \(3,\), got \(2,\)"):
        TerminalDesign(model=model, Q=THREE_LINK_Q, R=(1.0, 1.0))
    with pytest.raises(ConfigError, match=r"`x_target` must have shape \(6,\), got \(4,\)"):
        TerminalDesign(model=model, Q=THREE_LINK_Q, x_target=REPORT_TARGET)
    with pytest.raises(ConfigError, match=r"`bounds` bound 4 states and 2 inputs; the model has 6 and 3"):
        TerminalDesign(model=model, Q=THREE_LINK_Q, bounds=arm_model(BENCHMARK).bounds)
    with pytest.raises(ConfigError, match=r"`bounds` bound no input and no state"):
        design_terminal(TerminalDesign(model=model, Q=THREE_LINK_Q, bounds=Bounds.unbounded(6, 3)))
    with pytest.raises(ConfigError, match=r"`x_target` must be a steady state: .*no equilibrium"):
        linearize(model, (math.pi / 2, 0.0, 0.0, 1.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match=r"`model` must be a model"):
        linearize("three-link")  # type: ignore[arg-type]
    # One-sided bounds: the steady state must lie inside, measured from the finite side.
    one_sided = Bounds((0.5, -math.inf, -math.inf), (math.inf,) * 3, (-math.inf,) * 6, (math.inf,) * 6)
    with pytest.raises(
        ConfigError, match=r"steady state is not inside the bounds: u1 = 0 outside \(0.5, inf\)"
    ):
        design_terminal(TerminalDesign(model=model, Q=THREE_LINK_Q, bounds=one_sided))
