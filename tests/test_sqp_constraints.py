"""The compiled SQP with path constraints (``ConstrainedSqpEngine``) against IPOPT on the same
pinned NLP, in a shrinking-horizon closed loop, and its warm-started iteration counts."""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca
import numpy as np
import pytest

from robotmpc.control.backends import PinnedIpopt, PinnedSqp
from robotmpc.control.loop import simulate_closed_loop
from robotmpc.control.plant import Plant
from robotmpc.control.rti import RealTimeIterationMpc
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.bounds import Bounds
from robotmpc.models.integrators import RK4
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal, StateConstraint
from robotmpc.ocp.sqp import ChainedJacobian, GaussNewton, InverseDynamicsDerivatives, SqpEngine, SqpOptions
from robotmpc.ocp.sqp.constrained import ConstrainedSqpEngine, sqp_engine
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned

ARM = arm_model(ArmParameters.benchmark())
MISMATCHED = arm_model(ArmParameters.mismatched())
WEIGHT = 1e7
LIMIT = 3.77  # rad/s on dq1; the unconstrained optimum reaches the 4.71 rad/s bound


def _arm_constraints() -> tuple[StateConstraint, ...]:
    """|dq1| <= LIMIT (active), q2 >= -4.2 + 0.1 t (time-dependent), q1 >= -20 (never
    active), with one point inside each interval."""
    x, t = ca.SX.sym("x", ARM.nx), ca.SX.sym("t")
    rows = ca.vertcat(LIMIT**2 - x[2] ** 2, x[1] + 4.2 - 0.1 * t, x[0] + 20.0)
    return (StateConstraint(ca.Function("c", [x, t], [rows]), intermediate=1),)


def _pendulum_problem() -> FixedTimeProblem:
    """The URDF double pendulum from upright to (0.8, -0.6) rad with dq1 <= 2 rad/s and its
    tip above a rising plane z >= 0.10 + 0.005 t m (both active near the end)."""
    model = load("double_pendulum")
    x, t = ca.SX.sym("x", model.nx), ca.SX.sym("t")
    tip = model.frame_function(model.tip)(x[: model.nq])[0]
    rows = ca.vertcat(2.0 - x[2], tip[2] - 0.10 - 0.005 * t)
    bounds = Bounds.symmetric(u_max=(1.0, 1.0), x_max=(np.inf, np.inf, 3.0, 3.0))
    constraint = StateConstraint(ca.Function("c", [x, t], [rows]), names=("speed", "plane"))
    return FixedTimeProblem(
        model=model, tf=2.0, N=20, R=1.0, terminal=SoftTerminal(1e4), bounds=bounds, constraints=(constraint,)
    )


@pytest.fixture(scope="module")
def arm_case():
    problem = FixedTimeProblem(model=ARM, terminal=SoftTerminal(WEIGHT), constraints=_arm_constraints())
    nlp = transcribe_pinned(problem, RK4())
    return nlp, ConstrainedSqpEngine(nlp, SqpOptions(step_tol=1e-9)), WEIGHT


@pytest.fixture(scope="module")
def pendulum_case():
    nlp = transcribe_pinned(_pendulum_problem(), RK4())
    return nlp, ConstrainedSqpEngine(nlp, SqpOptions(step_tol=1e-9)), 1e4


def _warm_start(nlp, raw, x0, first):
    """The nearby solution with the elapsed nodes and the start at x0, elapsed inputs 0."""
    w0 = raw.w.copy()
    for k in range(first + 1):
        w0[nlp.layout.x_index(k)] = x0
    for k in range(first):
        w0[nlp.layout.u_index(k)] = 0.0
    return w0


def _compare(nlp, engine, weight, first, shift):
    """SQP from IPOPT's solution at a shifted start against IPOPT at the start itself."""
    target = np.asarray(nlp.problem.x_target)
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12, acceptable_tol=1e-12))
    start = np.asarray(nlp.problem.x0, dtype=float)
    if first:  # a start on the nominal solution's node `first`
        nominal = ipopt.solve(
            nlp.parameters(start, target, weight, 0), 0, nlp.default_guess(start, target, 0)
        )
        start = nlp.layout.unpack(nominal.w)[0][first]
    nearby = ipopt.solve(
        nlp.parameters(start + shift, target, weight, first),
        first,
        nlp.default_guess(start + shift, target, first),
    )
    reference = ipopt.solve(
        nlp.parameters(start, target, weight, first), first, nearby.w, nearby.lam_w, nearby.lam_g
    )
    assert nearby.status.success and reference.status.success
    outcome = engine.solve(
        start,
        target,
        weight,
        first,
        _warm_start(nlp, nearby, start, first),
        engine.multipliers_from_nlp(nearby.lam_g),
        nearby.lam_w,
    )
    assert outcome.converged, outcome
    scale = max(1.0, float(np.abs(reference.w).max()))
    np.testing.assert_allclose(outcome.w, reference.w, rtol=0, atol=1e-6 * scale)
    lam_w, lam_g = engine.nlp_multipliers(outcome.lam_gap, outcome.lam_w)
    lam_scale = max(1.0, float(np.abs(reference.lam_g).max()))
    np.testing.assert_allclose(lam_g, reference.lam_g, rtol=0, atol=1e-5 * lam_scale)
    np.testing.assert_allclose(lam_w, reference.lam_w, rtol=0, atol=1e-5 * lam_scale)
    return outcome, reference


@pytest.mark.parametrize(("first", "limited"), [(0, True), (6, True), (15, False)])
def test_the_constrained_sqp_meets_ipopt_on_the_two_link_arm(arm_case, first, limited):
    """Tails from the start, while the speed limit holds the motion, and after it."""
    nlp, engine, weight = arm_case
    outcome, reference = _compare(nlp, engine, weight, first, np.array([0.02, -0.02, 0.05, 0.0]))
    rows = nlp.constraint_rows
    _, _, lbg, _ = nlp.bounds(first)
    g = np.asarray(
        ca.Function("g", [nlp.w, nlp.p], [nlp.g])(
            reference.w, nlp.parameters(reference.w[:4], np.asarray(nlp.problem.x_target), weight, first)
        )
    ).ravel()
    active = rows[np.isfinite(lbg[rows]) & (g[rows] - lbg[rows] < 1e-7)]
    assert (active.size > 0) is limited
    assert outcome.active_rows == active.size
    # The never-active row (q1 >= -20) has a zero multiplier, the elapsed rows too.
    lam_g = engine.nlp_multipliers(outcome.lam_gap, outcome.lam_w)[1]
    inactive = rows[~np.isin(rows, active)]
    assert np.all(lam_g[inactive] == 0.0)


@pytest.mark.parametrize("first", [0, 8])
def test_the_constrained_sqp_meets_ipopt_on_a_urdf_pendulum(pendulum_case, first):
    nlp, engine, weight = pendulum_case
    outcome, _ = _compare(nlp, engine, weight, first, np.array([0.01, -0.01, 0.02, 0.0]))
    nu = outcome.lam_gap[nlp.nx * nlp.N :]  # rows per node: speed, rising plane
    assert np.any(nu[0::2] < 0) and np.any(nu[1::2] < 0)  # both hold the solution


def test_rows_inside_intervals_by_the_chained_jacobian_meet_ipopt():
    """Gauss-Newton with the Jacobian chained over RK4's stages (the many-joint arms' choice):
    the rows inside an interval by the variational equation, two points per interval."""
    problem = _pendulum_problem()
    constraint = dataclasses.replace(problem.constraints[0], intermediate=2)
    nlp = transcribe_pinned(dataclasses.replace(problem, constraints=(constraint,)), RK4())
    linearization = GaussNewton(ChainedJacobian(RK4(), InverseDynamicsDerivatives()))
    engine = ConstrainedSqpEngine(nlp, SqpOptions(step_tol=1e-9, linearization=linearization, frozen_steps=8))
    flat = ConstrainedSqpEngine(nlp, SqpOptions(compile=False))
    w = 0.1 * np.random.default_rng(3).standard_normal(nlp.layout.size)
    p = nlp.parameters(np.zeros(nlp.nx), np.zeros(nlp.nx), 1.0, 0)
    for rows in (engine.rows, flat.rows):
        rows.set_parameters(p)
        rows.evaluate(w)
    np.testing.assert_allclose(
        engine.rows.jacobian.toarray(), flat.rows.jacobian.toarray(), rtol=0, atol=1e-10
    )
    outcome, _ = _compare(nlp, engine, 1e4, 0, np.array([0.01, -0.01, 0.02, 0.0]))
    assert outcome.active_rows > 0 and outcome.frozen_steps > 0


def _full_curvature(nlp, w, p, nu):
    """The stage and end blocks of the Hessian of nu' g_rows over w, by CasADi on the NLP's
    own expressions (the reference for ``RowCurvature``)."""
    rows = [int(r) for r in nlp.constraint_rows]
    weights = ca.SX.sym("nu", len(rows))
    hessian = ca.hessian(ca.dot(weights, nlp.g[rows]), nlp.w)[0]
    full = np.asarray(ca.Function("H", [nlp.w, nlp.p, weights], [hessian])(w, p, nu))
    nz, N = nlp.nx + nlp.nu, nlp.N
    return [full[k * nz : (k + 1) * nz, k * nz : (k + 1) * nz] for k in range(N)], full[N * nz :, N * nz :]


@pytest.mark.parametrize("active", ["few", "all"])
def test_the_rows_curvature_is_the_hessian_of_the_nlp_rows(arm_case, active):
    """``RowCurvature`` (a compiled function per kind of point, called where nu != 0) equals
    the Hessian of nu' c over w taken on the whole NLP, inside the intervals (exact through
    the RK4 step) and at the nodes, for a few active rows and for all of them."""
    nlp, engine, _ = arm_case
    rng = np.random.default_rng(7)
    w = 0.3 * rng.standard_normal(nlp.layout.size)
    p = nlp.parameters(np.asarray(nlp.problem.x0, dtype=float), np.asarray(nlp.problem.x_target), WEIGHT, 0)
    nu = -rng.uniform(0.5, 2.0, engine.rows.count)
    if active == "few":
        nu[rng.permutation(nu.size)[5:]] = 0.0
    curvature = engine.rows.curvature
    curvature.set_parameters(p)
    curvature.evaluate(w, nu)
    stages, end = _full_curvature(nlp, w, p, nu)
    nz, nx = nlp.nx + nlp.nu, nlp.nx
    scale = max(1.0, max(float(np.abs(block).max()) for block in stages))
    for k, expected in enumerate(stages):
        block = curvature.H_stages[k * nz * nz : (k + 1) * nz * nz].reshape(nz, nz).T
        np.testing.assert_allclose(block, expected, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(curvature.H_end.reshape(nx, nx).T, end, rtol=0, atol=1e-10 * scale)
    assert any(np.abs(block).max() > 0 for block in stages)  # the rows do curve


def test_a_solve_may_take_its_own_iteration_limit(arm_case):
    """``max_iter`` of a solve (the cold solve's ``cold_max_iter``) overrides the options'."""
    with pytest.raises(ConfigError, match="cold_max_iter"):
        SqpOptions(cold_max_iter=0)
    nlp, engine, weight = arm_case
    x0, target = np.asarray(nlp.problem.x0, dtype=float), np.asarray(nlp.problem.x_target)
    shifted = x0 + np.array([0.01, -0.01, 0.02, 0.0])
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12, acceptable_tol=1e-12))
    nearby = ipopt.solve(nlp.parameters(shifted, target, weight, 0), 0, nlp.default_guess(shifted, target, 0))
    guess, dual = _warm_start(nlp, nearby, x0, 0), engine.multipliers_from_nlp(nearby.lam_g)
    short = engine.solve(x0, target, weight, 0, guess, dual, nearby.lam_w, max_iter=1)
    full = engine.solve(x0, target, weight, 0, guess, dual, nearby.lam_w)
    assert short.iterations == 1 and not short.converged
    assert full.converged and full.iterations > 1


def test_the_engine_is_chosen_by_the_problem(arm_case):
    nlp, engine, _ = arm_case
    assert isinstance(engine, SqpEngine) and engine.compiled
    with pytest.raises(ConfigError, match="does not take path constraints"):
        SqpEngine(nlp)
    plain = transcribe_pinned(FixedTimeProblem(model=ARM, terminal=SoftTerminal(WEIGHT)), RK4())
    assert type(sqp_engine(plain)) is SqpEngine
    assert engine.dual_size == nlp.nx * nlp.N + nlp.constraint_rows.size


def _speed_limited_settings(**changes) -> ShrinkingHorizonSettings:
    x, t = ca.SX.sym("x", ARM.nx), ca.SX.sym("t")
    limit = StateConstraint(ca.Function("c", [x, t], [LIMIT**2 - x[2] ** 2]), intermediate=1)
    base = {"model": ARM, "h": 0.1, "delta": 0.1, "terminal": SoftTerminal(WEIGHT), "constraints": (limit,)}
    return ShrinkingHorizonSettings(**{**base, **changes})


def test_a_closed_loop_with_a_speed_limit_stays_feasible_and_warm_steps_are_short():
    free = ShrinkingHorizonMpc(_speed_limited_settings(constraints=()))
    free_plan, _, _ = free.plan(0, np.asarray(ARM.default_start), None)
    assert np.abs(free_plan.x[:, 2]).max() > LIMIT + 0.5  # the unconstrained plan violates it

    settings = _speed_limited_settings()
    controller = ShrinkingHorizonMpc(settings)
    assert isinstance(controller.backend, PinnedSqp)
    result = simulate_closed_loop(controller, Plant(ARM))
    assert not any(step.failed for step in result.steps)
    for plan in result.plans:
        assert np.abs(plan.x[1:, 2]).max() <= LIMIT + 1e-7
    assert np.abs(result.x[:, 2]).max() <= LIMIT + 1e-3  # the plant (RK45) between RK4's nodes
    warm = result.steps[1:]
    assert all("SQP converged" in step.solver_status for step in warm)
    cold = result.steps[0].iterations  # IPOPT's cold first step
    assert max(step.iterations for step in warm) * 4 <= cold

    ipopt = ShrinkingHorizonMpc(_speed_limited_settings(backend=PinnedIpopt()))
    reference = simulate_closed_loop(ipopt, Plant(ARM))
    np.testing.assert_allclose(result.u, reference.u, rtol=0, atol=1e-4 * np.abs(reference.u).max())


def _prepared_qp(controller: RealTimeIterationMpc, first: int) -> dict[str, Any]:
    """The QP the real-time iteration prepared for the tail from ``first`` (its engine's last
    linearisation) as plain data: H, grad, A, gap, the variable bounds, and the rows that
    apply (c, J, lower; ``applies`` marks them among all rows)."""
    engine = controller.iteration.sqp
    rows = engine.rows
    lower = rows.lower(first)
    applies = np.isfinite(lower)
    lbw, ubw = engine.qp_bounds(first)
    return {
        "qp": engine.qp_data(),
        "c": rows.values[applies].copy(),
        "J": rows.jacobian[applies].tocsc(),
        "lower": lower[applies],
        "lbw": lbw,
        "ubw": ubw,
        "applies": applies,
    }


def _qp_by_ipopt(data: dict[str, Any], w: np.ndarray, x0: np.ndarray) -> dict[str, np.ndarray]:
    """min 1/2 dw' H dw + grad' dw  s.t.  A dw = -gap, c + J dw >= lower, lbw <= w + dw <= ubw
    and w[:nx] + dw[:nx] = x0, by IPOPT (H is convex on the dynamics only, not a convex QP
    solver's input): dw and the multipliers in CasADi's signs (lam_a: [gaps; rows])."""
    qp, nx = data["qp"], x0.size
    dw = ca.MX.sym("dw", w.size)
    H, A, J = (ca.DM(m) for m in (qp.H, qp.A, data["J"]))
    cost = 0.5 * ca.dot(dw, ca.mtimes(H, dw)) + ca.dot(ca.DM(qp.grad), dw)
    lbx, ubx = data["lbw"] - w, data["ubw"] - w
    lbx[:nx] = ubx[:nx] = x0 - w[:nx]
    rows = data["c"].size
    options = {"tol": 1e-13, "bound_relax_factor": 0.0, "print_level": 0, "hessian_constant": "yes"}
    problem = {"x": dw, "f": cost, "g": ca.vertcat(ca.mtimes(A, dw), ca.mtimes(J, dw))}
    solver = ca.nlpsol("qp", "ipopt", problem, {"print_time": False, "ipopt": options})
    solution = solver(
        x0=0.0,
        lbx=lbx,
        ubx=ubx,
        lbg=np.concatenate([-qp.gap, data["lower"] - data["c"]]),
        ubg=np.concatenate([-qp.gap, np.full(rows, np.inf)]),
    )
    assert solver.stats()["success"]
    return {
        key: np.asarray(solution[name]).ravel()
        for key, name in (("dw", "x"), ("lam_a", "lam_g"), ("lam_x", "lam_x"))
    }


@pytest.mark.parametrize("torque_limit", [None, 650.0], ids=["speed-limit", "speed-limit-and-torque-bound"])
def test_the_rti_feedback_is_the_prepared_qp_at_the_estimate(torque_limit):
    """The real-time iteration with path constraints: its feedback at an estimate x_hat off
    the predicted state is the exact solution of the prepared QP (the rows linearised, their
    curvature in H, the bounds) at x_hat, by IPOPT on the same QP data, primal and dual,
    both when the affine law of the prepared working set holds and when the active set
    changes (the rows' QP on the prepared factorisation), each off x_pred. With |u| <= 650 N m
    a torque bound is held with the rows."""
    bounds = (
        {} if torque_limit is None else {"bounds": Bounds.arm(u_max=(torque_limit,) * 2, dq_max=(4.71,) * 2)}
    )
    settings = _speed_limited_settings(**bounds)
    controller = RealTimeIterationMpc(settings)
    controller.prepare()
    nlp, engine = controller.engine.nlp, controller.iteration.sqp
    nx, n_gap, first = nlp.nx, nlp.nx * nlp.N, settings.intervals_per_step
    start = np.asarray(ARM.default_start, dtype=float)
    kinds, bound_held = set(), False
    for shift in (0.0, 0.01, 0.1, 0.3):
        # (the third: the torque bound leaves the active set, the rows' slack stays >= 0)
        for direction in ([0.0, 0.0, 1.0, 0.0], [0.3, -0.2, -1.0, 0.5], [0.56, 0.43, 0.14, 0.69]):
            plan0, _, _ = controller.plan(0, start, None)
            data = _prepared_qp(controller, first)
            w = plan0.warm_start.w
            x_hat = nlp.layout.unpack(w)[0][first] + shift * np.array(direction)
            plan1, _, _ = controller.plan(1, x_hat, plan0)
            assert plan1.solver_status.startswith("RTI feedback") and plan1.stats["active_rows"] > 0
            if shift:
                kinds.add(plan1.stats["feedback"])
            reference = _qp_by_ipopt(data, w, x_hat)
            dw = plan1.warm_start.w - w
            np.testing.assert_allclose(dw, reference["dw"], rtol=0, atol=1e-8 * np.abs(reference["dw"]).max())
            dual = engine.multipliers_from_nlp(plan1.warm_start.lam_g)  # [lambda; nu]
            lam_w = plan1.warm_start.lam_w
            scale = 1e-9 * np.abs(reference["lam_a"]).max()
            np.testing.assert_allclose(dual[:n_gap], reference["lam_a"][:n_gap], rtol=0, atol=scale)
            nu = dual[n_gap:]
            np.testing.assert_allclose(nu[data["applies"]], reference["lam_a"][n_gap:], rtol=0, atol=scale)
            assert np.all(nu[~data["applies"]] == 0.0)
            np.testing.assert_allclose(lam_w[nx:], reference["lam_x"][nx:], rtol=0, atol=scale)
            bound_held |= bool(np.any(lam_w[nx:] != 0.0))
    assert kinds == {"affine", "qp"}
    assert bound_held is (torque_limit is not None)


def _disc_obstacle(centre: np.ndarray, radius: float) -> StateConstraint:
    """(q1, q2) outside a disc: |q - centre| - radius >= 0 (rad), at the nodes and one point
    inside each interval."""
    x, t = ca.SX.sym("x", ARM.nx), ca.SX.sym("t")
    distance = ca.sqrt((x[0] - centre[0]) ** 2 + (x[1] - centre[1]) ** 2) - radius
    return StateConstraint(ca.Function("disc", [x, t], [distance]), intermediate=1)


def test_an_rti_loop_passes_an_obstacle_as_the_converged_loop_does():
    """The benchmark's closed loop (the controller on the mismatched model) past an obstacle in
    joint space, a disc of 0.3 rad the free loop cuts 0.1 rad into: the real-time iteration
    keeps its plans outside the disc at every node (the linearised rows of a convex obstacle
    are conservative), its plant as close to the disc as the converged controller's, and
    ends at the converged loop's terminal state."""
    base = ShrinkingHorizonSettings(model=MISMATCHED, tf=3.0, h=0.1, delta=0.1, terminal=SoftTerminal(WEIGHT))
    free = simulate_closed_loop(ShrinkingHorizonMpc(base), Plant(ARM))
    mid = len(free.x) // 2
    direction = free.x[mid + 1, :2] - free.x[mid - 1, :2]
    radius = 0.3
    centre = free.x[mid, :2] + (radius - 0.1) * np.array([-direction[1], direction[0]]) / np.linalg.norm(
        direction
    )

    def margin(x):
        return float(np.min(np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1]) - radius))

    assert margin(free.x) < -0.09
    settings = dataclasses.replace(base, constraints=(_disc_obstacle(centre, radius),))
    rti = simulate_closed_loop(RealTimeIterationMpc(settings), Plant(ARM))
    converged = simulate_closed_loop(ShrinkingHorizonMpc(settings), Plant(ARM))
    assert rti.failures == 0 and converged.failures == 0
    plans = rti.plans[1:]
    assert all(plan.solver_status.startswith("RTI feedback") for plan in plans)
    assert {plan.stats["feedback"] for plan in plans} == {"affine", "qp"}
    assert sum(plan.stats["active_rows"] > 0 for plan in plans) >= 5  # the disc binds
    assert min(margin(plan.x[1:]) for plan in rti.plans) >= -1e-6
    assert margin(rti.x) == pytest.approx(margin(converged.x), abs=5e-4)
    np.testing.assert_allclose(rti.x[-1], converged.x[-1], rtol=0, atol=1e-3)


def test_fatrop_takes_the_rows_in_its_stage_order(arm_case):
    """fatrop's structure detection refuses the transcription's row order (path rows before
    the dynamics); ``fatrop_stage_order`` gives it g per stage as [gap; the stage's rows] and
    the structure, and fatrop then solves the constrained problem as IPOPT does."""
    from robotmpc.ocp.nlpsol import FatropOptions
    from robotmpc.ocp.tail_solvers import fatrop_stage_order

    nlp, _, weight = arm_case
    order, stages = fatrop_stage_order(nlp)
    assert sorted(order.tolist()) == list(range(nlp.g.numel()))  # a permutation
    nx, N = nlp.nx, nlp.N
    assert stages.nx == (nx,) * (N + 1) and stages.nu == (nlp.nu,) * N + (0,)
    # per stage: its gap first (stage 0 holds the start's pin and its rows inside interval 0)
    starts = np.cumsum([0] + [nx * (k < N) + stages.ng[k] for k in range(N + 1)])
    for k in range(N):
        np.testing.assert_array_equal(order[starts[k] : starts[k] + nx], nlp.gap_rows[k * nx : (k + 1) * nx])
    assert sum(stages.ng) == nlp.g.numel() - N * nx
    x0, target = np.asarray(nlp.problem.x0, dtype=float), np.asarray(nlp.problem.x_target)
    p = nlp.parameters(x0, target, weight, 0)
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12, acceptable_tol=1e-12))
    reference = ipopt.solve(p, 0, nlp.default_guess(x0, target, 0))
    shifted = x0 + np.array([0.01, -0.01, 0.02, 0.0])
    nearby = ipopt.solve(nlp.parameters(shifted, target, weight, 0), 0, nlp.default_guess(shifted, target, 0))
    fatrop = PinnedNlpSolver(nlp, FatropOptions(tol=1e-10)).solve(p, 0, nearby.w, nearby.lam_w, nearby.lam_g)
    assert fatrop.status.success, fatrop.solver_status
    assert np.any(np.abs(reference.lam_g[nlp.constraint_rows]) > 1e-3)  # a row holds the solution
    scale = max(1.0, float(np.abs(reference.w).max()))
    np.testing.assert_allclose(fatrop.w, reference.w, rtol=0, atol=1e-8 * scale)
    lam_scale = max(1.0, float(np.abs(reference.lam_g).max()))
    np.testing.assert_allclose(fatrop.lam_g, reference.lam_g, rtol=0, atol=1e-8 * lam_scale)
