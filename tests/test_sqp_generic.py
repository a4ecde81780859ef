"""The compiled SQP engine on models of other dimensions than the two-link arm's.

The engine reads nx and nu from the pinned NLP; these tests run it on a 3-state, 1-input
and a 6-state, 3-input model, warm-started from IPOPT's solution of a nearby start, and
compare its converged point with IPOPT's at the start itself; the real-time iteration runs
on the 3-state model. The Riccati step's inverse of R + B' P B (a block LDL'
factorisation) is checked against numpy for several sizes.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from robotmpc.control.rti import RealTimeIterationMpc
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.models.bounds import Bounds
from robotmpc.models.integrators import RK4
from robotmpc.models.ode import OdeModel
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal
from robotmpc.ocp.sqp import SqpEngine
from robotmpc.ocp.sqp.functions import ldl_inverse
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned


def _pendulum_with_actuator() -> OdeModel:
    """nx = 3, nu = 1: a pendulum driven through a first-order actuator."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    xdot = ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - 0.1 * x[1] + x[2], 5.0 * (u[0] - x[2]))
    bounds = Bounds.symmetric(u_max=(8.0,), x_max=(np.inf, 2.5, np.inf))
    return OdeModel.from_expression(x, u, xdot, name="pendulum3", bounds=bounds)


def _coupled_chain() -> OdeModel:
    """nx = 6, nu = 3: three double integrators q_i'' = u_i - sin(q_i) + coupling."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 3)
    q, dq = x[:3], x[3:]
    ddq = [u[i] - ca.sin(q[i]) + 0.5 * ca.sin(q[(i + 1) % 3] - q[i]) - 0.05 * dq[i] ** 3 for i in range(3)]
    bounds = Bounds.symmetric(u_max=(2.0, 2.0, 2.0), x_max=(np.inf,) * 3 + (0.6, 0.6, 0.6))
    return OdeModel.from_expression(x, u, ca.vertcat(dq, *ddq), name="chain6", bounds=bounds)


CASES = {
    "nx3-nu1": (_pendulum_with_actuator, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.03, -0.05, 0.1)),
    "nx6-nu3": (
        _coupled_chain,
        (0.0,) * 6,
        (1.0, -0.8, 0.5, 0.0, 0.0, 0.0),
        (0.02, -0.03, 0.04, 0.05, -0.05, 0.0),
    ),
}


@pytest.fixture(scope="module", params=list(CASES), ids=list(CASES))
def case(request):
    build, x0, target, shift = CASES[request.param]
    model = build()
    problem = FixedTimeProblem(
        model=model, x0=x0, x_target=target, tf=3.0, N=20, R=0.1, terminal=SoftTerminal(1e4)
    )
    nlp = transcribe_pinned(problem, RK4())
    return nlp, np.asarray(problem.x0), np.asarray(problem.x_target), np.asarray(shift)


def _ipopt(nlp, solver, x0, target, first, w0=None):
    p = nlp.parameters(x0, target, 1e4, first)
    raw = solver.solve(p, first, nlp.default_guess(x0, target, first) if w0 is None else w0)
    assert raw.status.name == "SOLVED", raw.solver_status
    return raw


@pytest.mark.parametrize("first", [0, 4])
def test_sqp_converges_to_ipopts_solution_on_other_dimensions(case, first):
    nlp, x0, target, shift = case
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-10))
    nearby = _ipopt(nlp, ipopt, x0 + shift, target, first)
    reference = _ipopt(nlp, ipopt, x0, target, first)
    engine = SqpEngine(nlp)
    assert (engine.nx, engine.nu) == (nlp.nx, nlp.nu) and engine.compiled
    w0 = nearby.w.copy()
    for k in range(first + 1):  # the elapsed nodes and the start hold the start state
        w0[nlp.layout.x_index(k)] = x0
    outcome = engine.solve(
        x0, target, 1e4, first, w0, engine.multipliers_from_nlp(nearby.lam_g), nearby.lam_w
    )
    assert outcome.converged, outcome
    assert outcome.qp_calls > 0  # a bound is active: the active-set method was needed
    scale = max(1.0, float(np.abs(reference.w).max()))
    np.testing.assert_allclose(outcome.w, reference.w, rtol=0, atol=1e-6 * scale)
    lam_w, lam_g = engine.nlp_multipliers(outcome.lam_gap, outcome.lam_w)
    lam_scale = max(1.0, float(np.abs(reference.lam_g).max()))
    np.testing.assert_allclose(lam_g, reference.lam_g, rtol=0, atol=1e-5 * lam_scale)
    np.testing.assert_allclose(lam_w, reference.lam_w, rtol=0, atol=1e-5 * lam_scale)


def test_the_qp_data_and_riccati_step_of_another_dimension(case):
    """The bound-free Riccati step solves the equality-constrained QP of the sparse data, and
    its sensitivity d dw / d x0 is that QP's derivative (nx columns)."""
    nlp, x0, target, shift = case
    engine = SqpEngine(nlp)
    w = nlp.default_guess(x0 + shift, target, 0)
    lam = np.full(nlp.nx * nlp.N, 0.1)
    engine.linearize(w, lam, engine.parameters(target, 1e4, 0), x0)
    dw, lam_new, lam_x0, pivot, sensitivity = engine.riccati
    qp = engine.qp_data()
    nx = engine.nx
    assert pivot > 0 and sensitivity.shape == (engine.size, nx)
    assert qp.H.shape == (engine.size, engine.size) and qp.A.shape == (nx * nlp.N, engine.size)
    residual = qp.H @ dw + qp.grad + qp.A.T @ lam_new
    residual[:nx] += lam_x0
    assert np.abs(residual).max() < 1e-8 * max(1.0, np.abs(qp.grad).max())
    np.testing.assert_allclose(qp.A @ dw, -qp.gap, atol=1e-10)
    np.testing.assert_allclose(dw[:nx], x0 - w[:nx], atol=1e-12)
    assert np.abs(qp.A @ sensitivity).max() < 1e-10
    np.testing.assert_allclose(sensitivity[:nx], np.eye(nx), atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_ldl_inverse_and_pivots_agree_with_numpy(n):
    matrix = ca.SX.sym("M", n, n)
    inverse, pivots = ldl_inverse(matrix)
    f = ca.Function("f", [matrix], [inverse, pivots])
    assert pivots.numel() == n
    rng = np.random.default_rng(n)
    for _ in range(20):
        root = rng.standard_normal((n, n))
        spd = root @ root.T + 1e-2 * np.eye(n)
        inv, piv = (np.asarray(v) for v in f(spd))
        expected = np.linalg.inv(spd)
        np.testing.assert_allclose(inv, expected, rtol=0, atol=1e-9 * np.abs(expected).max())
        assert piv.min() > 0
        # Made indefinite (v' M v < 0 for v = root[:, 0]): some pivot is <= 0.
        indefinite = spd - 1.5 * np.linalg.eigvalsh(spd).max() * np.outer(root[:, 0], root[:, 0]) / (
            root[:, 0] @ root[:, 0]
        )
        assert np.linalg.eigvalsh(indefinite).min() < 0
        assert np.asarray(f(indefinite)[1]).min() <= 0


def test_rti_follows_the_converged_controller_on_another_dimension():
    """The real-time iteration on the 3-state, 1-input model, its start and target the
    model's: inputs within 1 % of max |u| of the converged shrinking-horizon controller's
    from the same (noisy) states, with affine and QP feedbacks (the input bound is met)."""
    model = dataclasses.replace(
        _pendulum_with_actuator(), default_start=(0.0, 0.0, 0.0), default_target=(2.0, 0.0, 0.0)
    )
    settings = ShrinkingHorizonSettings(
        model=model, tf=3.0, h=0.15, delta=0.15, R=0.1, terminal=SoftTerminal(1e4)
    )
    rti, converged = RealTimeIterationMpc(settings), ShrinkingHorizonMpc(settings)
    rng = np.random.default_rng(0)
    x = np.zeros(3)
    mine, theirs, kinds = [], [], []
    previous = (None, None)
    for step in range(settings.intervals_total):
        plan, _, _ = rti.plan(step, x, previous[0])
        reference, _, _ = converged.plan(step, x, previous[1])
        previous = (plan, reference)
        mine.append(plan.u[0])
        theirs.append(reference.u[0])
        kinds.append(plan.stats.get("feedback"))
        x = plan.x[1] + 0.01 * rng.standard_normal(3)
    scale = np.abs(theirs).max()
    np.testing.assert_allclose(mine, theirs, rtol=0, atol=1e-2 * scale)
    assert set(kinds[1:]) == {"affine", "qp"}
    assert np.isclose(np.abs(theirs).max(), 8.0)  # the input bound is active
