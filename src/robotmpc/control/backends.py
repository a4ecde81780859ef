"""Fast converged backends of the shrinking-horizon controller, on one pinned NLP.

A backend is a typed record that says how ``ShrinkingHorizonMpc`` solves its tail problems:

- ``PerHorizonIpopt`` -- one IPOPT solver per horizon length (robotmpc's original
  controller, with ``settings.ipopt``); supports every problem, collocation included.
- ``PinnedIpopt`` -- IPOPT on the pinned fixed-size NLP (``robotmpc.ocp.tail_solvers``): one solver
  for every step and run, warm-started with the previous step's primal and dual solution.
- ``PinnedFatrop`` -- fatrop (structure-exploiting interior point) on the pinned NLP.
- ``PinnedSqp`` -- full-step exact-Hessian SQP (``robotmpc.ocp.sqp``: compiled QP data, Riccati
  steps, an active-set method on the Riccati factorisation for active bounds, qrqp when that
  cannot) from the previous step's solution, to convergence; IPOPT on the pinned NLP for the
  cold first step (with ``SqpOptions.cold_start``, the arms' choice, the SQP from the
  interpolated guess first, IPOPT only when it does not converge) and whenever SQP does not
  converge within its iteration limit (these IPOPT solvers are built on first use, not with
  the controller).

``PinnedEngine.prepare`` solves the first step's problem once from a nominal start before
any loop; a run's first step then solves from its own estimate by SQP (or the warm solver)
from that solution instead of cold (and cold, as without it, if that does not converge).

``default_backend`` (what ``ShrinkingHorizonSettings.resolved_backend`` uses) is ``PinnedSqp`` where it applies (soft terminal, no guiding
constraints, explicit integrator) and ``PinnedIpopt`` elsewhere (``PerHorizonIpopt`` for
collocation). ``PinnedEngine`` is the shared solver behind the per-horizon ``TailSolver``
views that ``ShrinkingHorizonMpc.solver(intervals)`` hands out.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.models.integrators import Integrator
from robotmpc.ocp.nlpsol import FatropOptions, IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, OcpProblem, SoftTerminal, TerminalCondition, _vector
from robotmpc.ocp.results import OcpResult, SolveStatus
from robotmpc.ocp.solver import InitialGuess
from robotmpc.ocp.sqp import SqpEngine, SqpOptions, SqpOutcome
from robotmpc.ocp.sqp.constrained import sqp_engine
from robotmpc.ocp.tail_solvers import (
    PinnedNlp,
    PinnedNlpSolver,
    RawSolution,
    check_first,
    finite_weight,
    tail_result,
    transcribe_pinned,
)

__all__ = [
    "ControllerBackend",
    "HorizonSolver",
    "PerHorizonIpopt",
    "PinnedEngine",
    "PinnedFatrop",
    "PinnedIpopt",
    "PinnedSqp",
    "TailSolver",
    "default_backend",
]

logger = logging.getLogger(__name__)


def _warm_ipopt() -> IpoptOptions:
    return IpoptOptions(warm_start=True)


@dataclass(frozen=True)
class PerHorizonIpopt:
    """One IPOPT ``OcpSolver`` per horizon length, with the settings' ``ipopt`` options."""


@dataclass(frozen=True)
class PinnedIpopt:
    """IPOPT on the pinned NLP: ``cold`` options without a previous solution, ``warm`` with one."""

    cold: IpoptOptions = field(default_factory=IpoptOptions)
    warm: IpoptOptions = field(default_factory=_warm_ipopt)


@dataclass(frozen=True)
class PinnedFatrop:
    """fatrop on the pinned NLP (its structure detected by CasADi) from a previous solution;
    the cold first solve is IPOPT's (fatrop often stops short from the interpolated guess)."""

    options: FatropOptions = field(default_factory=FatropOptions)


@dataclass(frozen=True)
class PinnedSqp:
    """SQP to convergence from the previous solution (``sqp``: exact Hessian by default);
    IPOPT when cold (unless ``sqp.cold_start``) or not converged."""

    sqp: SqpOptions = field(default_factory=SqpOptions)
    ipopt: PinnedIpopt = field(default_factory=PinnedIpopt)


ControllerBackend = PerHorizonIpopt | PinnedIpopt | PinnedFatrop | PinnedSqp
BACKEND_TYPES = (PerHorizonIpopt, PinnedIpopt, PinnedFatrop, PinnedSqp)


def default_backend(
    integrator: Integrator, terminal: TerminalCondition, guided: bool, ipopt: IpoptOptions
) -> ControllerBackend:
    """The fastest converged backend for an integrator, terminal condition and guidance.

    Collocation needs the per-horizon IPOPT solvers; the compiled SQP needs a soft terminal
    and no guiding constraints; IPOPT on the pinned NLP takes the rest.
    """
    if not integrator.is_explicit:
        return PerHorizonIpopt()
    if isinstance(terminal, SoftTerminal) and not guided:
        return PinnedSqp(ipopt=PinnedIpopt(cold=ipopt))
    return PinnedIpopt(cold=ipopt)


class HorizonSolver(Protocol):
    """What ``ShrinkingHorizonMpc.plan`` needs of the solver of one horizon length."""

    build_time_s: float

    @property
    def problem(self) -> OcpProblem:
        """The tail problem this solver solves."""

    def solve(
        self,
        x0: ArrayLike | None = None,
        *,
        x_target: ArrayLike | None = None,
        terminal_weight: float | None = None,
        initial_guess: InitialGuess | OcpResult | None = None,
        theta: ArrayLike | None = None,
    ) -> OcpResult: ...


class PinnedEngine:
    """The solvers of one pinned NLP (one terminal condition), built once.

    ``solve`` takes the tail's first interval; a previous result of this engine (any step)
    is a warm start as it is.

    With ``PinnedSqp`` the engine builds only the SQP; its IPOPT solvers (the cold one, and
    the warm one for an SQP solve that does not converge) are built on first use and kept,
    their seconds in ``fallback_build_time_s``, apart from the engine's own ``build_time_s``
    (``built_solvers`` says which exist). The cold solves are IPOPT's unless the SQP options
    say ``cold_start`` (then the SQP's when it converges from the interpolated guess), so
    ``prepare`` (or an unprepared first step) builds the cold one only when it is needed; a
    loop whose SQP solves all converge never builds the warm one.
    """

    def __init__(
        self,
        problem: FixedTimeProblem,
        integrator: Integrator,
        backend: PinnedIpopt | PinnedFatrop | PinnedSqp,
    ) -> None:
        started = time.perf_counter()
        self.problem = problem
        self.backend = backend
        self.nlp: PinnedNlp = transcribe_pinned(problem, integrator)
        ipopt = backend.ipopt if isinstance(backend, PinnedSqp) else backend
        self.compile_time_s = 0.0
        self._sqp: SqpEngine | None = None
        self._cold_options: IpoptOptions
        self._warm_options: IpoptOptions | FatropOptions
        if isinstance(ipopt, PinnedIpopt):
            self._cold_options, self._warm_options = ipopt.cold, ipopt.warm
        else:
            assert isinstance(backend, PinnedFatrop)
            # fatrop from the interpolated cold guess often stops short: IPOPT starts the run.
            self._cold_options, self._warm_options = IpoptOptions(), backend.options
        self._cold_solver: PinnedNlpSolver | None = None
        self._warm_solver: PinnedNlpSolver | None = None
        if isinstance(backend, PinnedSqp):
            self._sqp = sqp_engine(self.nlp, backend.sqp)  # (with path constraints: ConstrainedSqpEngine)
            self.compile_time_s = self._sqp.compile_time_s
        else:  # the backend's own solvers: built with the engine
            self._cold_solver = PinnedNlpSolver(self.nlp, self._cold_options)
            self._warm_solver = PinnedNlpSolver(self.nlp, self._warm_options)
        self._prepared: tuple[OcpResult, NDArray[np.float64], float] | None = None
        self.fallback_build_time_s = 0.0
        self.build_time_s = time.perf_counter() - started

    @property
    def _cold(self) -> PinnedNlpSolver:
        """IPOPT for solves without a previous solution of this engine; with ``PinnedSqp``
        built on first use (a run's first step or ``prepare``), kept after."""
        if self._cold_solver is None:
            self._cold_solver = self._build_fallback("cold", self._cold_options)
        return self._cold_solver

    @property
    def _warm(self) -> PinnedNlpSolver:
        """The warm solver (IPOPT or fatrop); with ``PinnedSqp`` built on the first SQP
        solve that does not converge, kept after."""
        if self._warm_solver is None:
            self._warm_solver = self._build_fallback("warm", self._warm_options)
        return self._warm_solver

    def _build_fallback(self, role: str, options: IpoptOptions | FatropOptions) -> PinnedNlpSolver:
        """The ``PinnedSqp`` fallback solver of ``role``, built inside a solve: its seconds go
        to ``fallback_build_time_s`` (not to the solve's time, nor to ``build_time_s``)."""
        solver = PinnedNlpSolver(self.nlp, options)
        self.fallback_build_time_s += solver.build_time_s
        logger.info("built the %s %s solver on first use (%.2f s)", role, solver.name, solver.build_time_s)
        return solver

    @property
    def built_solvers(self) -> tuple[str, ...]:
        """The NLP solvers built so far: "cold", "warm" (``PinnedSqp`` builds them on first use)."""
        built = (("cold", self._cold_solver), ("warm", self._warm_solver))
        return tuple(role for role, solver in built if solver is not None)

    def prepare(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        theta: ArrayLike | None = None,
        guess: InitialGuess | None = None,
    ) -> OcpResult:
        """Solve the full problem (first = 0) from a nominal start, cold (from ``guess``, default
        the straight line), and keep the solution as the warm start of every later first step
        without one (``solve(start=None)`` at ``first = 0`` with the same target and weight):
        that step then solves the problem from its own start state by SQP (or the warm solver)
        from the prepared solution, and cold, as unprepared, if that does not converge (with
        fatrop the first step stays IPOPT's cold solve: fatrop from the prepared solution is
        slower). Returns the prepared solution."""
        self._prepared = None
        target = np.array(x_target, dtype=float)
        weight = finite_weight(weight)
        result = self.solve(np.asarray(x0, dtype=float), target, weight, 0, guess, theta)
        if result.success:
            self._prepared = (result, target, weight)
        return result

    @property
    def prepared(self) -> OcpResult | None:
        """The prepared solution, if any."""
        return None if self._prepared is None else self._prepared[0]

    def _prepared_for(self, first: int, x_target: NDArray[np.float64], weight: float) -> OcpResult | None:
        if self._prepared is None or first != 0 or isinstance(self.backend, PinnedFatrop):
            return None  # (fatrop from the prepared solution is slower than IPOPT cold)
        result, target, prepared_weight = self._prepared
        if prepared_weight != weight or not np.array_equal(target, x_target):
            return None
        return result

    @property
    def sqp(self) -> SqpEngine | None:
        return self._sqp

    def solve(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        start: OcpResult | InitialGuess | None = None,
        theta: ArrayLike | None = None,
    ) -> OcpResult:
        """Solve the tail from interval ``first`` at the measured state x0, with the model's
        parameters theta (n_theta,; None: nominal)."""
        nlp = self.nlp
        first = check_first(nlp, first)
        weight = finite_weight(weight)
        p = nlp.parameters(x0, x_target, weight, first, theta)
        prepared = self._prepared_for(first, x_target, weight) if start is None else None
        if prepared is not None:
            attempt = self._solve_warm(
                x0, x_target, weight, first, prepared, p, cold_fallback=True, theta=theta
            )
            if attempt.success:
                return attempt
            logger.info("the first step from the prepared solution failed (%s): cold", attempt.solver_status)
            w0 = nlp.default_guess(x0, x_target, first)
            cold = self._solve_cold(x0, x_target, weight, first, w0, p, theta)
            return replace(cold, solve_time_s=cold.solve_time_s + attempt.solve_time_s)
        warm = start.warm_start if isinstance(start, OcpResult) else None
        if warm is not None and warm.w.shape != (nlp.layout.size,):
            warm = None  # a result of another solver: use its trajectory only
            assert isinstance(start, OcpResult)
            start = InitialGuess(x=start.x, u=start.u) if start.u.shape[0] == nlp.N - first else None
        if warm is None:
            if isinstance(start, InitialGuess):
                w0 = nlp.full_guess(x0, first, start)
            else:
                w0 = nlp.default_guess(x0, x_target, first)
            return self._solve_cold(x0, x_target, weight, first, w0, p, theta)
        assert isinstance(start, OcpResult)
        return self._solve_warm(x0, x_target, weight, first, start, p, cold_fallback=False, theta=theta)

    def _result(
        self,
        raw: RawSolution,
        first: int,
        x_target: NDArray[np.float64],
        weight: float,
        message: str | None = None,
    ) -> OcpResult:
        return tail_result(self.nlp, raw, first, x_target, weight, message=message)

    def _solve_cold(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        w0: NDArray[np.float64],
        p: NDArray[np.float64],
        theta: ArrayLike | None = None,
    ) -> OcpResult:
        """Without a previous solution, from the guess w0: by SQP (zero multipliers) when its
        options say ``cold_start`` and it converges, else by the cold IPOPT (built on first
        use); the time of an unconverged SQP attempt is added to IPOPT's."""
        sqp = self._sqp
        if sqp is None or not sqp.options.cold_start:
            return self._result(self._cold.solve(p, first, w0), first, x_target, weight)
        outcome = sqp.solve(
            x0,
            x_target,
            weight,
            first,
            w0,
            np.zeros(self.nlp.nx * self.nlp.N),
            theta=theta,
            max_iter=sqp.options.cold_max_iter,
        )
        if outcome.converged:
            return self._result(
                self._sqp_solution(outcome, fallback=False), first, x_target, weight, message=_SQP_SOLVED
            )
        logger.info(
            "cold SQP did not converge in %d iterations (step %.2e, gap %.2e): IPOPT",
            outcome.iterations,
            outcome.step_norm,
            outcome.gap_norm,
        )
        raw = self._cold.solve(p, first, w0)
        return self._result(_after_sqp(raw, outcome), first, x_target, weight)

    def _sqp_solution(self, outcome: SqpOutcome, *, fallback: bool) -> RawSolution:
        """A converged SQP outcome as the pinned NLP's solution."""
        sqp = self._sqp
        assert sqp is not None
        lam_w, lam_g = sqp.nlp_multipliers(outcome.lam_gap, outcome.lam_w)
        return RawSolution(
            w=outcome.w,
            lam_w=lam_w,
            lam_g=lam_g,
            status=SolveStatus.SOLVED,
            solver_status=_sqp_status(outcome, sqp.options.qp_solver.value),
            iterations=outcome.iterations,
            solve_time_s=outcome.solve_time_s,
            stats=_sqp_stats(outcome, fallback=fallback),
        )

    def _solve_warm(
        self,
        x0: NDArray[np.float64],
        x_target: NDArray[np.float64],
        weight: float,
        first: int,
        start: OcpResult,
        p: NDArray[np.float64],
        *,
        cold_fallback: bool,
        theta: ArrayLike | None = None,
    ) -> OcpResult:
        """From a previous (or prepared) solution of this engine; when SQP does not converge,
        the warm solver from the same point, or (``cold_fallback``) a failed result."""
        nlp = self.nlp
        warm = start.warm_start
        assert warm is not None
        w0 = np.array(warm.w, dtype=float)
        for k in range(first + 1):  # the elapsed nodes and the start hold the measured state
            w0[nlp.layout.x_index(k)] = x0
        for k in range(first):  # and the elapsed inputs are 0 at the solution
            w0[nlp.layout.u_index(k)] = 0.0
        if warm.lam_g.shape != nlp.lbg.shape:  # from the engine of the other terminal condition
            raw = self._cold.solve(p, first, w0)
            return self._result(raw, first, x_target, weight)
        if self._sqp is not None:
            sqp = self._sqp
            outcome = sqp.solve(
                x0, x_target, weight, first, w0, sqp.multipliers_from_nlp(warm.lam_g), warm.lam_w, theta
            )
            if outcome.converged:
                raw = self._sqp_solution(outcome, fallback=False)
                return self._result(raw, first, x_target, weight, message=_SQP_SOLVED)
            if cold_fallback:
                return _unconverged(outcome, start)
            logger.info(
                "SQP did not converge in %d iterations (step %.2e, gap %.2e): IPOPT",
                outcome.iterations,
                outcome.step_norm,
                outcome.gap_norm,
            )
            raw = self._warm.solve(p, first, w0, warm.lam_w, warm.lam_g)
            return self._result(_after_sqp(raw, outcome), first, x_target, weight)
        raw = self._warm.solve(p, first, w0, warm.lam_w, warm.lam_g)
        return self._result(raw, first, x_target, weight)


_SQP_SOLVED = "solved to tolerance (SQP)"


def _after_sqp(raw: RawSolution, outcome: SqpOutcome) -> RawSolution:
    """An IPOPT solution after an unconverged SQP attempt: both times and iterations."""
    return replace(
        raw,
        solve_time_s=raw.solve_time_s + outcome.solve_time_s,
        iterations=raw.iterations + outcome.iterations,
        stats={**raw.stats, **_sqp_stats(outcome, fallback=True)},
    )


def _unconverged(outcome: Any, start: OcpResult) -> OcpResult:
    """A failed result for an SQP solve that did not converge (the caller solves again)."""
    return replace(
        start,
        status=SolveStatus.FAILED,
        message="SQP did not converge",
        solver_status="SQP not converged",
        solve_time_s=outcome.solve_time_s,
        stats=_sqp_stats(outcome, fallback=False),
    )


def _sqp_status(outcome: Any, qp_solver: str) -> str:
    """How the QPs of a converged SQP solve were solved, for ``solver_status``."""
    if outcome.qp_solver_calls:
        return f"SQP converged ({qp_solver} in {outcome.qp_solver_calls} of {outcome.iterations} QPs)"
    if outcome.qp_calls:
        return "SQP converged (active-set Riccati)"
    return "SQP converged (Riccati)"


def _sqp_stats(outcome: Any, *, fallback: bool) -> dict[str, Any]:
    return {
        "sqp_iterations": outcome.iterations,
        "sqp_qp_solver_calls": outcome.qp_calls,
        "sqp_conic_qp_calls": outcome.qp_solver_calls,
        "sqp_converged": outcome.converged,
        "sqp_fallback_to_ipopt": fallback,
        "sqp_step_norm": outcome.step_norm,
        "sqp_gap_norm": outcome.gap_norm,
        "sqp_active_rows": getattr(outcome, "active_rows", 0),
    }


class TailSolver:
    """The solver of one horizon length: a view of a shared ``PinnedEngine``.

    Its ``solve`` has the signature of ``OcpSolver.solve``; ``problem`` is the tail problem
    (``intervals`` intervals over [tf - intervals h, tf]).
    """

    def __init__(self, engine: PinnedEngine, problem: FixedTimeProblem) -> None:
        self.engine = engine
        self.problem = problem
        self.first = engine.nlp.N - problem.N
        self.build_time_s = 0.0

    def solve(
        self,
        x0: ArrayLike | None = None,
        *,
        x_target: ArrayLike | None = None,
        terminal_weight: float | None = None,
        initial_guess: InitialGuess | OcpResult | None = None,
        theta: ArrayLike | None = None,
    ) -> OcpResult:
        problem = self.problem
        nx = problem.model.nx
        x0_vec = np.asarray(_vector(problem.x0 if x0 is None else x0, nx, "x0"))
        target = np.asarray(_vector(problem.x_target if x_target is None else x_target, nx, "x_target"))
        terminal = problem.terminal
        if terminal_weight is None:
            weight = terminal.weight if isinstance(terminal, SoftTerminal) else 0.0
        else:
            weight = finite_weight(terminal_weight)
        return self.engine.solve(x0_vec, target, weight, self.first, initial_guess, theta)
