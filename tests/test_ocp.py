"""The optimal-control problems and their solver, checked against independent facts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotmpc import (
    RK4,
    Collocation,
    ConfigError,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    Heun,
    InfeasibleProblemError,
    InitialGuess,
    IpoptOptions,
    JointOrder,
    MinimumTimeProblem,
    MultipleShooting,
    OcpSolver,
    SoftTerminal,
    SolveStatus,
)
from robotmpc.models.two_link import joint_order
from robotmpc.ocp.problems import REPORT_START, REPORT_TARGET, Bounds

REPORT_EXACT_COST = 6.5404e6
REPORT_MIN_TIME = 2.303


@pytest.fixture(scope="module")
def exact_result():
    return OcpSolver(FixedTimeProblem()).solve()


@pytest.fixture(scope="module")
def min_time_result():
    return OcpSolver(MinimumTimeProblem()).solve()


def _rk4_defects(result, h):
    """x[k+1] - RK4(x[k], u[k]) from an independent RK4 step on the model."""
    step = RK4().step_function(FixedTimeProblem().model.ode, h)
    return np.array(
        [np.asarray(step(result.x[k], result.u[k])).ravel() - result.x[k + 1] for k in range(len(result.u))]
    )


def test_exact_terminal_meets_the_report(exact_result):
    r = exact_result
    assert r.status is SolveStatus.SOLVED
    assert r.cost <= REPORT_EXACT_COST
    assert np.max(np.abs(r.terminal_error)) < 1e-6
    assert r.x.shape == (31, 4) and r.u.shape == (30, 2) and r.t.shape == (31,)
    np.testing.assert_allclose(r.x[0], REPORT_START, atol=1e-10)
    np.testing.assert_allclose(r.t, np.linspace(0, 3, 31), atol=1e-12)


def test_solution_satisfies_the_discretised_dynamics_and_bounds(exact_result):
    r = exact_result
    assert np.max(np.abs(_rk4_defects(r, 0.1))) < 1e-8
    assert np.max(np.abs(r.u)) <= 1000 + 1e-6
    assert np.max(np.abs(r.x[:, 2:])) <= 1.5 * math.pi + 1e-6


def test_stage_cost_is_the_integral_of_uRu(exact_result):
    r = exact_result
    expected = float(np.sum(0.1 * 10.0 * np.sum(r.u**2, axis=1)))
    assert r.stage_cost == pytest.approx(expected, rel=1e-10)
    assert r.terminal_cost == 0.0
    assert r.cost == pytest.approx(r.stage_cost, rel=1e-10)


def test_transcriptions_agree():
    """Every integrator solves the same continuous problem; at N = 60 they agree closely."""
    costs = {}
    for integrator in (RK4(), Collocation(3, "legendre"), Collocation(2, "radau"), Heun(substeps=4)):
        result = OcpSolver(FixedTimeProblem(N=60), MultipleShooting(integrator)).solve()
        assert result.success, integrator
        assert np.max(np.abs(result.terminal_error)) < 1e-6
        costs[repr(integrator)] = result.cost
    values = np.array(list(costs.values()))
    assert (values.max() - values.min()) / values.min() < 2e-3, costs


def test_guided_optima_are_two_different_local_optima():
    later = OcpSolver(FixedTimeProblem(guide=GuidingConstraints(JointOrder.JOINT2_LATER))).solve()
    earlier = OcpSolver(FixedTimeProblem(guide=GuidingConstraints(JointOrder.JOINT2_EARLIER))).solve()
    assert later.success and earlier.success
    # The constraints hold at the nodes where they are imposed: t < tf/6 and t > 5tf/6.
    early = later.t < 0.5 - 1e-9
    late = later.t > 2.5 + 1e-9
    assert np.all(later.x[early, 2] - later.x[early, 3] >= -1e-8)
    assert np.all(later.x[late, 2] - later.x[late, 3] <= 1e-8)
    assert np.all(earlier.x[early, 2] - earlier.x[early, 3] <= 1e-8)
    assert joint_order(later) == "joint2-later"
    assert joint_order(earlier) == "joint2-earlier"
    # Both are optima of one problem, told apart by cost by far more than the tolerance.
    assert abs(later.cost - earlier.cost) / earlier.cost > 0.05
    assert min(later.cost, earlier.cost) <= REPORT_EXACT_COST


def test_windowed_guides_are_inactive_at_the_end_points():
    guide = GuidingConstraints(JointOrder.JOINT2_LATER, windowed=True)
    assert guide.sign_at(0.0) == 0 and guide.sign_at(1.0) == 0
    assert guide.sign_at(0.1) == 1 and guide.sign_at(0.9) == -1
    assert guide.sign_at(0.5) == 0
    result = OcpSolver(FixedTimeProblem(guide=guide)).solve()
    assert result.success and joint_order(result) == "joint2-later"


def test_soft_terminal_trades_error_for_energy():
    solver = OcpSolver(FixedTimeProblem(terminal=SoftTerminal(1e7)))
    results = {w: solver.solve(terminal_weight=w) for w in (1e6, 1e7, 1e8)}
    errors = [float(np.linalg.norm(results[w].terminal_error)) for w in (1e6, 1e7, 1e8)]
    stage = [results[w].stage_cost for w in (1e6, 1e7, 1e8)]
    assert errors[0] > errors[1] > errors[2]
    assert stage[0] < stage[1] < stage[2] < REPORT_EXACT_COST
    for w, r in results.items():
        assert r.terminal_cost == pytest.approx(w * float(r.terminal_error @ r.terminal_error), rel=1e-8)
        assert r.cost == pytest.approx(r.stage_cost + r.terminal_cost, rel=1e-10)


def test_soft_terminal_with_a_weighting_matrix():
    P = np.diag([1.0, 1.0, 0.0, 0.0])
    r = OcpSolver(FixedTimeProblem(terminal=SoftTerminal(1e7, P=P))).solve()
    e = r.terminal_error
    assert r.terminal_cost == pytest.approx(1e7 * (e[0] ** 2 + e[1] ** 2), rel=1e-8)


def test_minimum_time_meets_the_report(min_time_result):
    r = min_time_result
    assert r.success
    assert r.tf <= REPORT_MIN_TIME
    assert np.max(np.abs(r.terminal_error)) < 1e-6
    # Bang-bang on joint 1: most intervals at a bound.
    at_bound = np.mean(np.abs(r.u[:, 0]) > 0.99 * 1000)
    assert at_bound > 0.7
    h = r.tf / 30
    step = RK4().step_function(FixedTimeProblem().model.ode, h)
    defects = [np.asarray(step(r.x[k], r.u[k])).ravel() - r.x[k + 1] for k in range(30)]
    assert np.max(np.abs(defects)) < 1e-7


def test_minimum_time_is_the_feasibility_boundary_of_the_fixed_time_problem(min_time_result):
    """Just above the minimum time the exact-terminal problem is feasible; below it, not."""
    t_min = min_time_result.tf
    guess = InitialGuess(x=min_time_result.x, u=min_time_result.u)
    above = OcpSolver(FixedTimeProblem(tf=1.01 * t_min)).solve(initial_guess=guess)
    assert above.success
    below = OcpSolver(FixedTimeProblem(tf=0.95 * t_min)).solve(initial_guess=guess)
    assert below.status is SolveStatus.INFEASIBLE
    assert "infeasible" in below.message
    with pytest.raises(InfeasibleProblemError, match="infeasible") as info:
        below.raise_for_status()
    assert info.value.solver_status == below.solver_status


def test_input_regulariser_lengthens_the_minimum_time(min_time_result):
    small = OcpSolver(MinimumTimeProblem(R=(0.0, 1e-6))).solve()
    large = OcpSolver(MinimumTimeProblem(R=(0.0, 1e-4))).solve()
    assert small.success and large.success
    assert min_time_result.tf < small.tf < 1.03 * min_time_result.tf
    assert large.tf > 1.4 * min_time_result.tf
    assert small.stage_cost == pytest.approx(float(np.sum(1e-6 * small.u[:, 1] ** 2) / 30), rel=1e-8)
    # The regulariser calms joint 2's input: its total variation falls.
    assert np.sum(np.abs(np.diff(small.u[:, 1]))) < np.sum(np.abs(np.diff(min_time_result.u[:, 1])))


def test_solver_is_reusable_and_warm_starts(exact_result):
    solver = OcpSolver(FixedTimeProblem(terminal=SoftTerminal(1e7)))
    first = solver.solve()
    again = solver.solve(initial_guess=first)
    assert again.cost == pytest.approx(first.cost, rel=1e-8)
    assert again.iterations <= first.iterations
    other = solver.solve(x0=[-4.0, -3.0, 0.0, 0.0])
    assert other.success
    np.testing.assert_allclose(other.x[0], [-4.0, -3.0, 0.0, 0.0], atol=1e-10)
    assert solver.problem.x0 == REPORT_START  # the problem never changes


def test_tail_problem_obeys_the_principle_of_optimality(exact_result):
    """From the optimum's state at t = 1 s, the tail problem on [1, 3] repeats the optimum's tail."""
    r = OcpSolver(FixedTimeProblem(t0=1.0, N=20, x0=exact_result.x[10])).solve()
    np.testing.assert_allclose(r.t, np.linspace(1.0, 3.0, 21), atol=1e-12)
    assert r.success and np.max(np.abs(r.terminal_error)) < 1e-6
    np.testing.assert_allclose(r.u, exact_result.u[10:], rtol=1e-5, atol=1e-3)
    tail_cost = float(np.sum(0.1 * 10.0 * np.sum(exact_result.u[10:] ** 2, axis=1)))
    assert r.cost == pytest.approx(tail_cost, rel=1e-7)


def test_result_to_dict_is_json_ready(exact_result):
    import json

    record = json.loads(json.dumps(exact_result.to_dict()))
    for key in ("status", "cost", "stage_cost", "terminal_cost", "tf", "iterations", "solve_time_s"):
        assert key in record
    assert len(record["x"]) == 31 and len(record["u"]) == 30
    np.testing.assert_allclose(record["x_final"], REPORT_TARGET, atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"N": 0}, r"`N` must be an integer >= 1, got 0"),
        ({"N": 2.5}, r"`N` must be an integer"),
        ({"tf": 0.0}, r"`tf` must be a finite number > 0"),
        ({"tf": math.inf}, r"`tf` must be a finite number > 0"),
        ({"x0": (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)}, r"`x0` must have shape \(4,\), got \(7,\)"),
        ({"x0": (math.nan, 0.0, 0.0, 0.0)}, r"components of `x0` must be finite"),
        ({"R": (-1.0, 1.0)}, r"`R` must be >= 0"),
        ({"R": (1.0,)}, r"`R` must have shape \(2,\)"),
        ({"t0": 3.0}, r"`t0` must satisfy 0 <= t0 < tf"),
        ({"terminal": "soft"}, r"`terminal` must be"),
        ({"model": "benchmark"}, r"`model` must be a model"),
    ],
)
def test_fixed_time_problem_validation(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        FixedTimeProblem(**kwargs)


@pytest.mark.parametrize(
    ("factory", "message"),
    [
        (lambda: SoftTerminal(-1.0), r"terminal `weight` must be a finite number >= 0"),
        (
            lambda: FixedTimeProblem(terminal=SoftTerminal(1.0, P=np.eye(3))),
            r"terminal `P` must be 4x4 \(the model's nx\)",
        ),
        (lambda: SoftTerminal(1.0, P=np.ones((3, 2))), r"terminal `P` must be a finite square matrix"),
        (lambda: SoftTerminal(1.0, P=np.triu(np.ones((4, 4)))), r"terminal `P` must be symmetric"),
        (lambda: SoftTerminal(1.0, P=-np.eye(4)), r"positive semidefinite"),
        (lambda: Bounds.arm(u_max=(0.0, 1.0), dq_max=(1.0, 1.0)), r"`u_max` must be > 0"),
        (lambda: Bounds((-1.0,), (1.0,), (0.0, 0.0), (1.0, -1.0)), r"`x_min\[1\]` = 0 must be below"),
        (lambda: FixedTimeProblem(bounds=Bounds.unbounded(3, 2)), r"`bounds` bound 3 states"),
        (lambda: FixedTimeProblem(R=(1.0, 2.0, 3.0)), r"`R` must have shape \(2,\)"),
        (lambda: MinimumTimeProblem(tf_guess=30.0), r"`tf_guess` must lie in"),
        (lambda: MinimumTimeProblem(tf_min=-1.0), r"`tf_min` must be a finite number > 0"),
        (lambda: IpoptOptions(max_iter=-1), r"`max_iter` must be an integer >= 0"),
    ],
)
def test_other_validation(factory, message):
    with pytest.raises(ConfigError, match=message):
        factory()


def test_unknown_solver_option_is_a_config_error():
    with pytest.raises(ConfigError, match="No such IPOPT option: mu_inti"):
        OcpSolver(FixedTimeProblem(N=5), options=IpoptOptions(extra={"mu_inti": 1e-2}))


def test_bad_solve_arguments():
    solver = OcpSolver(FixedTimeProblem(N=5, terminal=SoftTerminal()))
    with pytest.raises(ConfigError, match=r"`x0` must have shape \(4,\), got \(3,\)"):
        solver.solve(x0=[0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="`terminal_weight` must be a finite number >= 0"):
        solver.solve(terminal_weight=-5.0)
    with pytest.raises(ConfigError, match=r"initial guess `x` must have shape \(6, 4\)"):
        solver.solve(initial_guess=InitialGuess(x=np.zeros((3, 4)), u=np.zeros((5, 2))))


def test_exact_terminal_is_default():
    assert isinstance(FixedTimeProblem().terminal, ExactTerminal)


def test_state_weight_and_terminal_set():
    """Regulation ingredients: the trapezoidal state cost and the ellipsoidal terminal constraint."""
    from robotmpc import EllipsoidalTerminalSet

    Q = np.diag([100.0, 100.0, 1.0, 1.0])
    P = np.diag([1e4, 1e4, 1e3, 1e3])
    problem = FixedTimeProblem(
        x0=(1.2, 0.3, 0.0, 0.0),
        tf=2.0,
        N=20,
        R=(1e-3, 1e-3),
        Q=Q,
        terminal=SoftTerminal(1.0, P=P),
        terminal_set=EllipsoidalTerminalSet(P, alpha=1.0),
    )
    r = OcpSolver(problem).solve()
    assert r.success
    e = r.x - np.asarray(REPORT_TARGET)
    node = np.einsum("ki,ij,kj->k", e, Q, e)
    trapezoid = 0.1 * (node[1:-1].sum() + 0.5 * (node[0] + node[-1]))
    inputs = 0.1 * 1e-3 * float(np.sum(r.u**2))
    assert r.stage_cost == pytest.approx(trapezoid + inputs, rel=1e-8)
    assert float(e[-1] @ P @ e[-1]) <= 1.0 + 1e-6
    with pytest.raises(ConfigError, match="terminal set `P` must be positive definite"):
        EllipsoidalTerminalSet(np.zeros((4, 4)), 1.0)
    with pytest.raises(ConfigError, match="`alpha` must be a finite number > 0"):
        EllipsoidalTerminalSet(np.eye(4), 0.0)
    with pytest.raises(ConfigError, match="`Q` must be positive semidefinite"):
        FixedTimeProblem(Q=-np.eye(4))
