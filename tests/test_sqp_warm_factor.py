"""The SQP engine's steps on a stored factorisation across solves (``frozen_start``) and the
controller's cold start by SQP (``cold_start``), on the two-joint arm of example-robot-data.

Checked: a factorisation of an earlier tail with its newly elapsed stages pinned
(``pin_stages``) is the later tail's factorisation wherever the later tail's steps read it; a
shrinking-horizon sequence of solves that starts each solve on the last factorisation ends at
the points of solves that linearise afresh, with no linearisation after the first; a cold
problem solved by SQP is IPOPT's solution and builds no IPOPT, and an SQP that does not
converge cold hands the problem to IPOPT.
"""

from __future__ import annotations

import numpy as np
import pytest

import robotmpc.ocp.tail_solvers as tail_solvers
from robotmpc.control.arm_options import arm_sqp_options
from robotmpc.control.backends import PinnedEngine, PinnedSqp
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.integrators import ExplicitEuler
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal
from robotmpc.ocp.sqp import ChainedJacobian, GaussNewton, InverseDynamicsDerivatives, SqpEngine, SqpOptions
from robotmpc.ocp.sqp.functions import factor_size, pin_stages
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned

WEIGHT = 1e4


def _problem(tf: float = 3.0, N: int = 10) -> FixedTimeProblem:
    """A move of the two-joint arm that meets no bound (3 s)."""
    return FixedTimeProblem(model=load("twodofs"), tf=tf, N=N, R=1.0, terminal=SoftTerminal(WEIGHT))


def _options(**changes) -> SqpOptions:
    linearization = GaussNewton(ChainedJacobian(ExplicitEuler(), InverseDynamicsDerivatives()))
    base = {"linearization": linearization, "compile": False, "frozen_steps": 8, "max_iter": 50}
    base.update(changes)
    return SqpOptions(**base)


@pytest.fixture(scope="module")
def setting():
    problem = _problem()
    nlp = transcribe_pinned(problem, ExplicitEuler())
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12))
    solution = ipopt.solve(nlp.parameters(x0, target, WEIGHT, 0), 0, nlp.default_guess(x0, target, 0))
    assert solution.status.name == "SOLVED", solution.solver_status
    return nlp, x0, target, solution


def _pieces(packed: np.ndarray, nx: int, nu: int, N: int) -> dict[str, np.ndarray]:
    """The packed factorisation's pieces: (N, size) arrays per stage and H_0's blocks."""
    per_stage = factor_size(nx, nu)
    stages = packed[: N * per_stage].reshape(N, per_stage)
    bounds = np.cumsum([0, nx * nx, nx * nu, nx * nx, nu * nu, nu * nx])
    names = ("A", "B", "P_next", "R_inv", "S")
    pieces = {name: stages[:, bounds[i] : bounds[i + 1]] for i, name in enumerate(names)}
    pieces["H0"] = packed[N * per_stage :]
    return pieces


def test_a_pinned_earlier_factorisation_is_the_later_tails_where_it_is_read(setting):
    """Factorised at the same point for the tails from 0 and from 4, the first with stages
    0..3 pinned: A, B, S of every stage, H_0, and everything of the live stages agree."""
    nlp, x0, target, solution = setting
    engine = SqpEngine(nlp, _options())
    lam = engine.multipliers_from_nlp(solution.lam_g)
    w = solution.w.copy()
    nx, nu, N, later = nlp.nx, nlp.nu, nlp.N, 4
    engine.linearize(w, lam, engine.parameters(target, WEIGHT, 0), x0)
    earlier = engine.factor.copy()
    pin_stages(earlier, nx, nu, N, range(0, later))
    engine.linearize(w, lam, engine.parameters(target, WEIGHT, later), x0)
    fresh = _pieces(engine.factor.copy(), nx, nu, N)
    pinned = _pieces(earlier, nx, nu, N)
    for name in ("A", "B", "S", "H0"):
        np.testing.assert_array_equal(pinned[name], fresh[name], err_msg=name)
    for name in ("P_next", "R_inv"):
        np.testing.assert_allclose(
            pinned[name][later:], fresh[name][later:], rtol=1e-12, atol=0, err_msg=name
        )
    np.testing.assert_array_equal(fresh["A"][0], np.eye(nx).ravel())  # (the check is not vacuous)
    assert np.abs(_pieces(engine.factor, nx, nu, N)["B"][later:]).max() > 0


def _shrinking_solves(engine: SqpEngine, setting, offsets: list[np.ndarray]) -> list:
    """Solves from interval k = 0, 1, ... at the previous solution's state of node k plus
    ``offsets[k]``, each warm-started from the previous solution as the controller does
    (elapsed nodes at the measured state, elapsed inputs 0)."""
    nlp, _, target, solution = setting
    layout = nlp.layout
    w, lam = solution.w.copy(), engine.multipliers_from_nlp(solution.lam_g)
    outcomes = []
    for first, offset in enumerate(offsets):
        x_first = w[layout.x_index(first)] + offset
        w0 = w.copy()
        for k in range(first + 1):
            w0[layout.x_index(k)] = x_first
        for k in range(first):
            w0[layout.u_index(k)] = 0.0
        outcome = engine.solve(x_first, target, WEIGHT, first, w0, lam)
        assert outcome.converged, (first, outcome)
        outcomes.append(outcome)
        w, lam = outcome.w, outcome.lam_gap
    return outcomes


def test_solves_started_on_the_last_factorisation_end_at_the_same_points(setting):
    """A shrinking-horizon sequence (a small disturbance at each step): with ``frozen_start``
    the later solves start on the last factorisation and linearise less (most not at all)
    than solves that linearise afresh, and they end at the same points to well within the
    step tolerance (both at 1e-9)."""
    nlp = setting[0]
    rng = np.random.default_rng(3)
    offsets = [0.005 * rng.standard_normal(nlp.nx) for _ in range(5)]
    changes = {"step_tol": 1e-9, "frozen_steps": 30}
    fresh = _shrinking_solves(SqpEngine(nlp, _options(frozen_start=False, **changes)), setting, offsets)
    reused = _shrinking_solves(SqpEngine(nlp, _options(**changes)), setting, offsets)

    def linearisations(outcomes):
        return [o.iterations - o.frozen_steps for o in outcomes]

    assert min(linearisations(fresh)) >= 1  # each linearised at least once
    assert sum(linearisations(reused[1:])) < sum(linearisations(fresh[1:]))
    assert sum(n == 0 for n in linearisations(reused[1:])) >= 2
    for a, b in zip(fresh, reused, strict=True):
        np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-8 * np.abs(a.w).max())
        assert max(a.gap_norm, b.gap_norm) < 1e-10


def test_a_cold_problem_is_solved_by_sqp_when_it_converges(setting, monkeypatch):
    """``cold_start``: the prepared (cold) solve is the SQP's from the interpolated guess, the
    same point as IPOPT's (within the SQP's step tolerance), and no IPOPT is built; with one
    iteration allowed the SQP does not converge and IPOPT solves it (its time included)."""
    _, x0, target, solution = setting
    built: list[str] = []
    build = tail_solvers.build_nlpsol

    def counting(name, nlp_, options, equality=None, stages=None):
        built.append(name)
        return build(name, nlp_, options, equality, stages)

    monkeypatch.setattr(tail_solvers, "build_nlpsol", counting)
    problem = _problem()
    engine = PinnedEngine(problem, ExplicitEuler(), PinnedSqp(sqp=_options(cold_start=True)))
    cold = engine.prepare(x0, target, WEIGHT)
    assert cold.success and cold.solver_status.startswith("SQP converged")
    assert engine.built_solvers == () and built == []
    assert cold.warm_start is not None
    np.testing.assert_allclose(cold.warm_start.w, solution.w, rtol=0, atol=SqpOptions().step_tol)

    limited = PinnedEngine(problem, ExplicitEuler(), PinnedSqp(sqp=_options(cold_start=True, max_iter=1)))
    fallback = limited.prepare(x0, target, WEIGHT)
    assert (
        fallback.success and fallback.stats["sqp_fallback_to_ipopt"] and not fallback.stats["sqp_converged"]
    )
    assert limited.built_solvers == ("cold",) and fallback.solve_time_s > 0
    assert fallback.solver_status == "Solve_Succeeded"  # IPOPT's own status

    # cold_max_iter: the cold solve's own limit, above max_iter: the SQP solves it again
    own = _options(cold_start=True, max_iter=1, cold_max_iter=50)
    allowed = PinnedEngine(problem, ExplicitEuler(), PinnedSqp(sqp=own))
    again = allowed.prepare(x0, target, WEIGHT)
    assert again.success and again.solver_status.startswith("SQP converged") and again.iterations > 1
    assert allowed.built_solvers == ()
    np.testing.assert_allclose(again.warm_start.w, solution.w, rtol=0, atol=SqpOptions().step_tol)


def test_the_arm_options_start_cold_problems_by_sqp_and_the_flags_are_checked():
    options = arm_sqp_options(ExplicitEuler())
    assert options.cold_start and options.frozen_start and options.frozen_steps > 0
    assert not SqpOptions().cold_start  # the two-link controller keeps IPOPT's cold solves
    for flag in ("cold_start", "frozen_start"):
        with pytest.raises(ConfigError, match=f"SQP `{flag}` must be a bool"):
            SqpOptions(**{flag: 1})


# -- honest verdicts (issue 25) -------------------------------------------------------------
# Honest SQP verdicts (issue 25): a solve counts as converged only when the KKT residuals of
# the problem it was given, evaluated afresh at its end point, are within the tolerances.
#
# The Panda's default loop once reported "SQP converged" at every step after its first while
# its plans were NaN (and the plant got zero torque): the cold SQP attempt of the first step
# diverged and left a non-finite factorisation, the next solve started on it (``frozen_start``),
# and the compiled checks' max ignores NaN. Here the same sequence on the two-joint arm.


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
