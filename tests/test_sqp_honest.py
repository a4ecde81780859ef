"""Honest SQP verdicts (issue 25): a solve counts as converged only when the KKT residuals of
the problem it was given, evaluated afresh at its end point, are within the tolerances.

The Panda's default loop once reported "SQP converged" at every step after its first while
its plans were NaN (and the plant got zero torque): the cold SQP attempt of the first step
diverged and left a non-finite factorisation, the next solve started on it (``frozen_start``),
and the compiled checks' max ignores NaN. Here the same sequence on the two-joint arm.
"""

from __future__ import annotations

import numpy as np
import pytest

from robotmpc.models import load
from robotmpc.models.integrators import ExplicitEuler
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal
from robotmpc.ocp.sqp import ChainedJacobian, GaussNewton, InverseDynamicsDerivatives, SqpEngine, SqpOptions
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned

WEIGHT = 1e4


def _options(**changes) -> SqpOptions:
    linearization = GaussNewton(ChainedJacobian(ExplicitEuler(), InverseDynamicsDerivatives()))
    base = {"linearization": linearization, "compile": False, "frozen_steps": 8, "max_iter": 50}
    base.update(changes)
    return SqpOptions(**base)


@pytest.fixture(scope="module")
def setting():
    problem = FixedTimeProblem(model=load("twodofs"), tf=3.0, N=10, R=1.0, terminal=SoftTerminal(WEIGHT))
    nlp = transcribe_pinned(problem, ExplicitEuler())
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12))
    solution = ipopt.solve(nlp.parameters(x0, target, WEIGHT, 0), 0, nlp.default_guess(x0, target, 0))
    assert solution.status.name == "SOLVED", solution.solver_status
    return nlp, x0, target, solution


def _warm_tail(nlp, solution, first: int) -> tuple[np.ndarray, np.ndarray]:
    """The solution as the controller warm-starts the tail from ``first`` (its own state there)."""
    layout = nlp.layout
    x_first = solution.w[layout.x_index(first)].copy()
    w0 = solution.w.copy()
    for k in range(first + 1):
        w0[layout.x_index(k)] = x_first
    for k in range(first):
        w0[layout.u_index(k)] = 0.0
    return x_first, w0


def _far_start(nlp, x0: np.ndarray, value: float) -> np.ndarray:
    """A start far from any solution: every entry ``value`` but the pinned start state."""
    w = np.full(nlp.layout.size, value)
    w[: nlp.nx] = x0
    return w


@pytest.mark.parametrize("value", [1e10, np.nan], ids=["overflowing", "nan"])
def test_a_solve_after_a_diverged_one_is_not_converged_on_its_non_finite_factorisation(setting, value):
    """A cold solve that diverges (its iterates overflow, or start non-finite) leaves a
    non-finite factorisation; the next solve, warm from IPOPT's solution of a later tail, must
    not start on it and report NaN converged (as it did): it converges to IPOPT's point,
    finite and within the tolerances evaluated afresh."""
    nlp, x0, target, solution = setting
    engine = SqpEngine(nlp, _options())
    lam = engine.multipliers_from_nlp(solution.lam_g)
    diverged = engine.solve(x0, target, WEIGHT, 0, _far_start(nlp, x0, value), np.zeros_like(lam))
    assert not diverged.converged
    x_first, w0 = _warm_tail(nlp, solution, 2)
    outcome = engine.solve(x_first, target, WEIGHT, 2, w0, lam)
    assert np.all(np.isfinite(outcome.w))
    assert outcome.converged, outcome
    assert outcome.gap_norm <= engine.options.gap_tol
    assert outcome.stationarity <= engine.options.stationarity_tol
    assert outcome.bound_violation <= engine.options.gap_tol
    # IPOPT's point (tol 1e-12) of the same tail, to the SQP's step tolerance
    np.testing.assert_allclose(outcome.w, w0, atol=engine.options.step_tol)
