"""Path constraints on the states (StateConstraint): held at the nodes and at intermediate
points, checked on the plan replayed by an accurate integrator."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from robotmpc.errors import ConfigError
from robotmpc.models.integrators import RK4
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, MinimumTimeProblem, SoftTerminal, StateConstraint
from robotmpc.ocp.solver import OcpSolver
from robotmpc.ocp.sqp import SqpEngine
from robotmpc.ocp.tail_solvers import PinnedNlpSolver
from robotmpc.ocp.transcription import transcribe_pinned

ARM = arm_model(ArmParameters.benchmark())
X = ca.SX.sym("x", 4)
T = ca.SX.sym("t")
LIMIT = 3.77  # rad/s on dq1; the unconstrained optimum reaches the 4.71 rad/s bound


def _speed_limit(intermediate: int = 0) -> StateConstraint:
    return StateConstraint(ca.Function("c", [X, T], [LIMIT**2 - X[2] ** 2]), intermediate=intermediate)


def _dense_peak(result, h: float) -> float:
    """max |dq1| of the plan replayed interval by interval at 1e-10."""
    peak = 0.0
    for k in range(result.u.shape[0]):
        sol = solve_ivp(
            lambda _t, x, u=result.u[k]: ARM.state_derivative(x, u),
            (0.0, h),
            result.x[k],
            rtol=1e-10,
            atol=1e-10,
            max_step=h / 40,
        )
        peak = max(peak, float(np.abs(sol.y[2]).max()))
    return peak


def test_the_constraint_holds_at_the_nodes_and_intermediate_points_tighten_it_between():
    free = OcpSolver(FixedTimeProblem(model=ARM)).solve()
    assert np.abs(free.x[:, 2]).max() > LIMIT + 0.5
    peaks = {}
    for intermediate in (0, 3):
        problem = FixedTimeProblem(model=ARM, constraints=(_speed_limit(intermediate),))
        result = OcpSolver(problem).solve()
        assert result.success
        assert np.abs(result.x[:, 2]).max() <= LIMIT + 1e-6
        assert result.cost > free.cost
        peaks[intermediate] = _dense_peak(result, problem.h) - LIMIT
    # Between nodes the motion overshoots the limit without intermediate points (measured
    # 6.7e-3 rad/s), and by RK4's own error only with three (measured 2.7e-4).
    assert peaks[0] > 3e-3
    assert peaks[3] < peaks[0] / 10


def test_a_moving_limit_and_minimum_time():
    moving = StateConstraint(ca.Function("c", [X, T], [X[1] + 4.2 - 0.1 * T]), lower=0.0)
    problem = FixedTimeProblem(model=ARM, constraints=(moving,))
    result = OcpSolver(problem).solve()
    assert result.success
    assert np.all(result.x[1:, 1] + 4.2 - 0.1 * result.t[1:] >= -1e-7)
    fast = OcpSolver(MinimumTimeProblem(model=ARM, R=0.0)).solve()
    slow = OcpSolver(MinimumTimeProblem(model=ARM, R=0.0, constraints=(_speed_limit(),))).solve()
    assert fast.success and slow.success
    assert slow.tf > fast.tf
    assert np.abs(slow.x[:, 2]).max() <= LIMIT + 1e-6


def test_the_pinned_tail_drops_the_constraints_of_elapsed_stages():
    problem = FixedTimeProblem(model=ARM, terminal=SoftTerminal(1e7), constraints=(_speed_limit(1),))
    nlp = transcribe_pinned(problem, RK4())
    assert nlp.constraint_rows.size == (problem.N - 1 + problem.N + 1) * 1  # nodes 1..N, 1 per interval
    _, _, lbg, _ = nlp.bounds(5)
    dropped = nlp.constraint_rows[nlp.constraint_positions <= 5]
    kept = nlp.constraint_rows[nlp.constraint_positions > 5]
    assert np.all(np.isinf(lbg[dropped])) and np.all(lbg[kept] == 0.0)
    # A tail from a state beyond the limit (elapsed nodes hold it) still solves.
    x0 = np.array([-4.0, -3.5, 3.9, 1.0])
    solver = PinnedNlpSolver(nlp, IpoptOptions())
    raw = solver.solve(
        nlp.parameters(x0, np.asarray(problem.x_target), 1e7, 5),
        5,
        nlp.default_guess(x0, np.asarray(problem.x_target), 5),
    )
    assert raw.status.success
    with pytest.raises(ConfigError, match="does not take path constraints"):
        SqpEngine(nlp)


def test_bad_constraints_are_refused_by_name():
    with pytest.raises(ConfigError, match="must be a CasADi Function"):
        StateConstraint(lambda x, t: x)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="intermediate"):
        StateConstraint(ca.Function("c", [X, T], [X[0]]), intermediate=-1)
    with pytest.raises(ConfigError, match="takes x of 3 states, the model has 4"):
        FixedTimeProblem(
            model=ARM, constraints=(StateConstraint(ca.Function("c", [ca.SX.sym("y", 3), T], [T])),)
        )
    with pytest.raises(ConfigError, match="`constraints` must be a tuple of StateConstraint"):
        FixedTimeProblem(model=ARM, constraints=("x",))  # type: ignore[arg-type]
