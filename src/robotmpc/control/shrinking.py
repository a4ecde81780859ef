"""Closed-loop shrinking-horizon NMPC: estimator, OCP solver and plant (report section 3b).

At every sampling time t_k = k delta the controller solves the fixed-end-time problem from
the estimate over [t_k, tf]; the OCP interval h stays fixed, so the number of intervals
falls as the horizon shrinks. The plant receives the plan's own inputs over
[t_k, t_k + delta) (delta / h of them) under zero-order hold. Open loop is delta = tf.

``simulate_closed_loop`` is a function with explicit state: it owns the loop, the
controller object only holds its solvers (one per horizon length, built once and reused
across steps and runs).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.control.backends import (
    ControllerBackend,
    HorizonSolver,
    PerHorizonIpopt,
    PinnedEngine,
    PinnedFatrop,
    PinnedIpopt,
    PinnedSqp,
    TailSolver,
)
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.errors import ConfigError
from robotmpc.ocp.obstacles import free_optimum_guess
from robotmpc.ocp.problems import (
    ExactTerminal,
    SoftTerminal,
    TerminalCondition,
)
from robotmpc.ocp.results import OcpResult
from robotmpc.ocp.solver import InitialGuess, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

__all__ = [
    "ShrinkingHorizonMpc",
    "pinned_engine",
]

logger = logging.getLogger(__name__)


class ShrinkingHorizonMpc:
    """The controller: a solver per horizon length, built on first use and kept.

    With a pinned backend (the default) all horizon lengths share one pinned NLP and its
    solver (``robotmpc.control.backends``); ``solver(intervals)`` then returns a light view of it.
    ``build_time_s`` is the time spent building solvers, compile time included. ``prepare``
    solves the first step's problem once before any loop, so that every run's first step is
    warm-started (``preparation_time_s``, reported apart).
    """

    def __init__(self, settings: ShrinkingHorizonSettings) -> None:
        self.settings = settings
        self.backend: ControllerBackend = settings.resolved_backend()
        self._solvers: dict[tuple[int, bool], HorizonSolver] = {}
        self._engines: dict[bool, PinnedEngine] = {}
        self._prepared: OcpResult | None = None  # per-horizon backend: the first step's guess
        self.prepared_start: tuple[float, ...] | None = None
        self.build_time_s = 0.0
        self.preparation_time_s = 0.0

    def _engine(self, fallback: bool) -> PinnedEngine:
        engine = self._engines.get(fallback)
        if engine is None:
            s = self.settings
            backend = self.backend
            assert not isinstance(backend, PerHorizonIpopt)
            terminal = SoftTerminal(s.fallback_weight or 0.0) if fallback else None
            engine = self._engines[fallback] = pinned_engine(s, backend, terminal)
            self.build_time_s += engine.build_time_s
        return engine

    def solver(self, intervals: int, *, fallback: bool = False) -> HorizonSolver:
        """The solver of the tail problem with ``intervals`` intervals (soft if ``fallback``)."""
        key = (intervals, fallback)
        if key not in self._solvers:
            s = self.settings
            t0 = s.tf - intervals * s.h
            terminal = SoftTerminal(s.fallback_weight or 0.0) if fallback else None
            problem = s.problem(intervals, t0=max(0.0, t0), terminal=terminal)
            solver: HorizonSolver
            if isinstance(self.backend, PerHorizonIpopt):
                solver = OcpSolver(problem, MultipleShooting(s.integrator), s.ipopt)
                self.build_time_s += solver.build_time_s
            else:
                solver = TailSolver(self._engine(fallback), problem)
            self._solvers[key] = solver
        return self._solvers[key]

    def prebuild(self) -> None:
        """Build every solver a run needs, so that no step pays a build."""
        s = self.settings
        can_fall_back = isinstance(s.terminal, ExactTerminal) and s.fallback_weight is not None
        for k in range(s.steps):
            intervals = s.intervals_total - k * s.intervals_per_step
            if can_fall_back:
                self.solver(intervals, fallback=True)
            if not (can_fall_back and intervals * s.model.nu < s.model.nx):
                self.solver(intervals)

    def prepare(self, x0: ArrayLike | None = None, guess: InitialGuess | None = None) -> float:
        """Solve the first step's problem once, before any loop, from a nominal start.

        The solution is kept with the controller as the warm start of every run's first
        step: that step still solves the problem from its own estimate, by SQP (or the warm
        solver) from the prepared solution, and cold as without preparation when that does
        not converge. Builds the solvers first (``prebuild``). Returns the seconds spent
        preparing, also in ``preparation_time_s`` (not in ``build_time_s``).

        Parameters
        ----------
        x0: the nominal start state (nx,), in the model's units; default the settings' problem start
            (the report's).
        guess: where that solve starts (default the straight line from x0 to the target); with
            obstacles, say, a plan that goes around them.
        """
        self.prebuild()
        started = time.perf_counter()
        self._prepare(x0, guess)
        self.preparation_time_s = time.perf_counter() - started
        return self.preparation_time_s

    def _prepare(self, x0: ArrayLike | None, guess: InitialGuess | None) -> OcpResult:
        """``prepare``'s solve (after ``prebuild``); its result, kept when it converged."""
        s = self.settings
        start = s.nominal_start(x0)
        weight = s.terminal_weight_at(0.0)
        if isinstance(self.backend, PerHorizonIpopt):
            result = self.solver(s.intervals_total).solve(start, terminal_weight=weight, initial_guess=guess)
            self._prepared = result if result.success else None
        else:
            target = np.asarray(s.x_target)
            result = self._engine(False).prepare(
                start, target, 0.0 if weight is None else weight, guess=guess
            )
        self.prepared_start = tuple(float(v) for v in start)
        return result

    def prepare_past_obstacles(
        self, x0: ArrayLike | None = None, *, on_retry: Callable[[OcpResult], None] | None = None
    ) -> OcpResult:
        """``prepare`` (from the straight line) and, when that solve fails and the settings have
        path constraints (obstacles), ``prepare`` again from the optimum without them (IPOPT
        with the settings' integrator and options, ``free_optimum_guess``), as
        ``solve_past_obstacles`` does; ``on_retry`` gets the failed result. From the straight
        line through an obstacle the prepared solve can end infeasible, and the loop's first
        step cold from there too, and warm from it every later one. Returns the last prepared
        solve's result (kept only when it converged); ``preparation_time_s`` covers both."""
        s = self.settings
        self.prebuild()
        started = time.perf_counter()
        result = self._prepare(x0, None)
        if not result.success and s.constraints:
            if on_retry is not None:
                on_retry(result)
            start = tuple(float(v) for v in s.nominal_start(x0))
            problem = replace(s.problem(s.intervals_total, t0=0.0), x0=start)
            free = free_optimum_guess(problem, MultipleShooting(s.integrator), s.ipopt)
            if free is not None:
                result = self._prepare(x0, free)
        self.preparation_time_s = time.perf_counter() - started
        return result

    def _guess(
        self, previous: OcpResult | None, x_hat: NDArray[np.float64], intervals: int
    ) -> InitialGuess | OcpResult | None:
        if previous is not None and not isinstance(self.backend, PerHorizonIpopt):
            return previous  # the pinned NLP keeps absolute stage indices: no shift needed
        return _shifted_guess(previous, self.settings.intervals_per_step, x_hat, intervals)

    def plan(
        self,
        step: int,
        x_hat: NDArray[np.float64],
        previous: OcpResult | None,
        theta: NDArray[np.float64] | None = None,
    ) -> tuple[OcpResult, bool, float | None]:
        """Solve at sampling step ``step`` from the estimate (and the model parameters' estimate
        theta, (n_theta,), for a ``ParametricModel``; None: nominal); returns (plan,
        used_fallback, weight)."""
        s = self.settings
        intervals = s.intervals_total - step * s.intervals_per_step
        tk = step * s.delta
        guess = self._guess(previous, x_hat, intervals)
        weight = s.terminal_weight_at(tk)
        can_fall_back = isinstance(s.terminal, ExactTerminal) and s.fallback_weight is not None
        # With fewer inputs than terminal conditions the exact terminal state is out of reach.
        if can_fall_back and intervals * s.model.nu < s.model.nx:
            return (
                self.solver(intervals, fallback=True).solve(x_hat, initial_guess=guess, theta=theta),
                True,
                s.fallback_weight,
            )
        if step == 0 and previous is None and self._prepared is not None:
            guess = self._prepared  # (pinned backends keep theirs in the engine)
        result = self.solver(intervals).solve(x_hat, terminal_weight=weight, initial_guess=guess, theta=theta)
        if not result.success and guess is not None and guess is self._prepared:
            logger.info("step 0 from the prepared solution failed (%s): cold", result.solver_status)
            retry = self.solver(intervals).solve(x_hat, terminal_weight=weight, theta=theta)
            result = replace(retry, solve_time_s=retry.solve_time_s + result.solve_time_s)
        if not result.success and can_fall_back:
            logger.info("step %d: exact terminal failed (%s), soft fallback", step, result.solver_status)
            result = self.solver(intervals, fallback=True).solve(x_hat, initial_guess=guess, theta=theta)
            return result, True, s.fallback_weight
        return result, False, weight


def _shifted_guess(
    previous: OcpResult | None, shift: int, x_hat: NDArray[np.float64], intervals: int
) -> InitialGuess | None:
    """The previous plan shifted by one control interval, starting at the estimate."""
    if previous is None or previous.u.shape[0] != intervals + shift:
        return None
    x = previous.x[shift:].copy()
    x[0] = x_hat
    return InitialGuess(x=x, u=previous.u[shift:].copy())


def pinned_engine(
    settings: ShrinkingHorizonSettings,
    backend: PinnedIpopt | PinnedFatrop | PinnedSqp,
    terminal: TerminalCondition | None = None,
) -> PinnedEngine:
    """The engine of the settings' full problem (t0 = 0) with the given terminal condition."""
    if not isinstance(backend, (PinnedIpopt, PinnedFatrop, PinnedSqp)):
        raise ConfigError(f"`backend` must be a pinned backend, got {type(backend).__name__}")
    problem = settings.problem(settings.intervals_total, t0=0.0, terminal=terminal)
    return PinnedEngine(problem, settings.integrator, backend)
