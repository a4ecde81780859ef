"""The optimal-control solver: built once from a problem, called many times with numbers."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import is_number, nonnegative_number, positive_number, real_array
from robotmpc.errors import ConfigError
from robotmpc.models.base import Variables
from robotmpc.ocp.nlpsol import FatropOptions, IpoptOptions, build_nlpsol, classify, plain_stats
from robotmpc.ocp.problems import FixedTimeProblem, MinimumTimeProblem, OcpProblem, SoftTerminal, _vector
from robotmpc.ocp.results import InitialGuess, OcpResult, WarmStart
from robotmpc.ocp.transcription import MultipleShooting, ParametricNlp, transcribe

__all__ = ["InitialGuess", "IpoptOptions", "OcpSolver"]

logger = logging.getLogger(__name__)


class OcpSolver:
    """An NLP solver for one problem and transcription, built once.

    ``solve`` may be called any number of times with another start state, target or
    terminal weight; the problem itself never changes.
    """

    def __init__(
        self,
        problem: OcpProblem,
        transcription: MultipleShooting | None = None,
        options: IpoptOptions | None = None,
    ) -> None:
        if not isinstance(problem, (FixedTimeProblem, MinimumTimeProblem)):
            raise ConfigError(
                f"`problem` must be a FixedTimeProblem or MinimumTimeProblem, got {type(problem).__name__}"
            )
        if transcription is not None and not isinstance(transcription, MultipleShooting):
            raise ConfigError(
                f"`transcription` must be MultipleShooting or None, got {type(transcription).__name__}"
            )
        if options is not None and not isinstance(options, (IpoptOptions, FatropOptions)):
            raise ConfigError(
                f"`options` must be IpoptOptions, FatropOptions or None, got {type(options).__name__}"
            )
        self.problem = problem
        self.transcription = transcription or MultipleShooting()
        self.options = options or IpoptOptions()
        self.nlp: ParametricNlp = transcribe(problem, self.transcription)
        started = time.perf_counter()
        nlp = {"x": self.nlp.w, "p": self.nlp.p, "f": self.nlp.objective, "g": self.nlp.g}
        self._solver, _ = build_nlpsol("ocp", nlp, self.options)
        self.build_time_s = time.perf_counter() - started

    # -- guesses ---------------------------------------------------------------------------

    def default_guess(self, x0: NDArray[np.float64], x_target: NDArray[np.float64]) -> InitialGuess:
        """States interpolated linearly from x0 to the target, zero input."""
        tf = self.problem.tf_guess if isinstance(self.problem, MinimumTimeProblem) else None
        return InitialGuess.linear(x0, x_target, self.problem.N, self.problem.model.nu, tf)

    def _initial_vector(self, guess: InitialGuess) -> NDArray[np.float64]:
        """The decision vector of a guess; a ``ConfigError`` naming the guess's field when it
        has the wrong shape or a non-finite entry (the solver would only stop on it)."""
        if not isinstance(guess, InitialGuess):
            raise ConfigError(
                f"`initial_guess` must be an InitialGuess, an OcpResult or None, got {type(guess).__name__}"
            )
        layout = self.nlp.layout
        N = self.problem.N
        x = real_array(guess.x, "initial_guess.x")
        u = real_array(guess.u, "initial_guess.u")
        nx, nu = layout.nx, layout.nu
        if x.shape != (N + 1, nx):
            raise ConfigError(f"initial guess `x` must have shape ({N + 1}, {nx}), got {x.shape}")
        if u.shape != (N, nu):
            raise ConfigError(f"initial guess `u` must have shape ({N}, {nu}), got {u.shape}")
        for name, values in (("x", x), ("u", u)):
            if not np.all(np.isfinite(values)):
                raise ConfigError(f"all components of initial guess `{name}` must be finite")
        z = None
        if layout.n_extra and self.nlp.extra_guess is not None:
            z = np.array([np.asarray(self.nlp.extra_guess(x[k], x[k + 1])).ravel() for k in range(N)])
        tf = guess.tf
        if layout.free_time and tf is None:
            assert isinstance(self.problem, MinimumTimeProblem)
            tf = self.problem.tf_guess
        elif tf is not None and layout.free_time:
            tf = positive_number(tf, "initial_guess.tf", unit="s")
        return layout.pack(x, u, z, tf)

    # -- solving ---------------------------------------------------------------------------

    def solve(
        self,
        x0: ArrayLike | None = None,
        *,
        x_target: ArrayLike | None = None,
        terminal_weight: float | None = None,
        initial_guess: InitialGuess | OcpResult | None = None,
        theta: ArrayLike | None = None,
        t_start: float | None = None,
    ) -> OcpResult:
        """Solve from x0 (the problem's own when omitted).

        Parameters
        ----------
        x0: start state, shape (nx,).
        x_target: target state, shape (nx,).
        terminal_weight: the soft terminal weight w (ignored for an exact terminal).
        initial_guess: an ``InitialGuess``, or a previous ``OcpResult`` of this solver to
            warm-start from (primal and dual).
        theta: the model's parameters (n_theta,) for a ``ParametricModel`` (None: nominal).
        t_start: the absolute time of node 0 in s (None: the problem's t0); node k is at
            t_start + k h. Only time-dependent path constraints (a moving obstacle) read it:
            a receding horizon posed on [0, T] passes the sampling time t_k. The result's
            ``t`` starts at it.
        """
        problem = self.problem
        nx = problem.model.nx
        x0_vec = np.asarray(_vector(problem.x0 if x0 is None else x0, nx, "x0"))
        target = np.asarray(_vector(problem.x_target if x_target is None else x_target, nx, "x_target"))
        weight = self._terminal_weight(terminal_weight)
        time_origin = self._start_time(t_start)
        args: dict[str, Any] = {
            "p": self.nlp.parameter_values(x0_vec, target, weight, t_start=time_origin, theta=theta),
            "lbx": self.nlp.lbw,
            "ubx": self.nlp.ubw,
            "lbg": self.nlp.lbg,
            "ubg": self.nlp.ubg,
        }
        if isinstance(initial_guess, OcpResult):
            start = initial_guess.warm_start
            if start is None or start.w.shape != (self.nlp.layout.size,):
                raise ConfigError("`initial_guess` is a result of another problem size; pass an InitialGuess")
            args["x0"] = start.w
            args["lam_x0"] = start.lam_w
            args["lam_g0"] = start.lam_g
        else:
            guess = initial_guess or self.default_guess(x0_vec, target)
            args["x0"] = self._initial_vector(guess)

        started = time.perf_counter()
        solution = self._solver(**args)
        solve_time = time.perf_counter() - started
        stats = dict(self._solver.stats())
        return self._result(solution, stats, solve_time, args["p"], target, time_origin)

    def _start_time(self, value: float | None) -> float:
        if value is None:
            return float(self.problem.t0)
        if not is_number(value) or not math.isfinite(float(value)):
            raise ConfigError(f"`t_start` must be a finite time in s, got {value!r}")
        return float(value)

    def _terminal_weight(self, value: float | None) -> float:
        terminal = self.problem.terminal
        if value is None:
            return terminal.weight if isinstance(terminal, SoftTerminal) else 0.0
        if not is_number(value):
            raise ConfigError(f"`terminal_weight` must be a finite number >= 0, got {value!r}")
        return nonnegative_number(value, "terminal_weight")

    def _result(
        self,
        solution: Mapping[str, Any],
        stats: dict[str, Any],
        solve_time: float,
        p: NDArray[np.float64],
        target: NDArray[np.float64],
        t_start: float,
    ) -> OcpResult:
        layout = self.nlp.layout
        w = np.asarray(solution["x"]).ravel()
        x, u, _, tf_free = layout.unpack(w)
        stage, terminal = (float(v) for v in self.nlp.cost_parts(w, p))
        problem = self.problem
        if tf_free is not None:
            tf = tf_free
            t: NDArray[np.float64] = t_start + np.linspace(0.0, tf, problem.N + 1)
        else:
            assert not isinstance(problem, MinimumTimeProblem)
            tf = problem.tf + (t_start - problem.t0)
            t = t_start + problem.h * np.arange(problem.N + 1, dtype=float)
        status, solver_status, message = classify(stats)
        if not status.success:
            logger.info("OCP solve ended with %s (%s)", status.value, solver_status)
        return OcpResult(
            status=status,
            message=message,
            solver_status=solver_status,
            cost=float(solution["f"]),
            stage_cost=stage,
            terminal_cost=terminal,
            tf=tf,
            t=t,
            x=x,
            u=u,
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=solve_time,
            terminal_error=x[-1] - target,
            stats=plain_stats(stats),
            variables=Variables.of(problem.model),
            model_name=problem.model.name,
            warm_start=WarmStart(
                w=w,
                lam_w=np.asarray(solution["lam_x"]).ravel(),
                lam_g=np.asarray(solution["lam_g"]).ravel(),
            ),
        )
