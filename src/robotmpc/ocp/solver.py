"""The optimal-control solver: built once from a problem, called many times with numbers."""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.ocp.problems import MinimumTimeProblem, OcpProblem, SoftTerminal, _vector
from robotmpc.ocp.results import OcpResult, SolveStatus, WarmStart
from robotmpc.ocp.transcription import MultipleShooting, ParametricNlp, transcribe

__all__ = ["InitialGuess", "IpoptOptions", "OcpSolver"]

logger = logging.getLogger(__name__)

# IPOPT's return statuses, classified.
_IPOPT_STATUS = {
    "Solve_Succeeded": SolveStatus.SOLVED,
    "Solved_To_Acceptable_Level": SolveStatus.ACCEPTABLE,
    "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
    "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITERATIONS,
    "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITERATIONS,
}
_IPOPT_MESSAGES = {
    SolveStatus.SOLVED: "solved to tolerance",
    SolveStatus.ACCEPTABLE: "solved to the acceptable tolerance",
    SolveStatus.INFEASIBLE: "infeasible: no input sequence meets the constraints "
    "(for an exact terminal state: is tf above the minimum time?)",
    SolveStatus.MAX_ITERATIONS: "stopped at the iteration or time limit before converging",
}


@dataclass(frozen=True)
class IpoptOptions:
    """Options of IPOPT as robotmpc uses it.

    ``extra`` passes further IPOPT options by their IPOPT name (e.g. ``{"mu_init": 1e-2}``);
    CasADi rejects unknown names, and robotmpc reports that as a ``ConfigError``.
    """

    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    max_iter: int = 3000
    max_wall_time_s: float | None = None
    print_level: int = 0
    linear_solver: str = "mumps"
    warm_start: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __hash__(self) -> int:
        # ``extra`` is a mapping; hash its items so that settings holding options can key caches.
        fields = (self.tol, self.acceptable_tol, self.max_iter, self.max_wall_time_s, self.print_level)
        return hash((*fields, self.linear_solver, self.warm_start, tuple(sorted(self.extra.items()))))

    def __post_init__(self) -> None:
        if not (self.tol > 0 and self.acceptable_tol > 0):
            raise ConfigError("IPOPT `tol` and `acceptable_tol` must be > 0")
        if not isinstance(self.max_iter, int) or self.max_iter < 0:
            raise ConfigError(f"IPOPT `max_iter` must be an integer >= 0, got {self.max_iter!r}")
        if not 0 <= self.print_level <= 12:
            raise ConfigError(f"IPOPT `print_level` must be in 0..12, got {self.print_level}")

    def to_casadi(self) -> dict[str, Any]:
        """The nlpsol option dictionary (the one place that spells IPOPT option names)."""
        ipopt: dict[str, Any] = {
            "tol": self.tol,
            "acceptable_tol": self.acceptable_tol,
            "max_iter": self.max_iter,
            "print_level": self.print_level,
            "linear_solver": self.linear_solver,
            "sb": "yes",
        }
        if self.max_wall_time_s is not None:
            ipopt["max_wall_time"] = float(self.max_wall_time_s)
        if self.warm_start:
            ipopt.update(
                warm_start_init_point="yes",
                warm_start_bound_push=1e-9,
                warm_start_mult_bound_push=1e-9,
                mu_init=1e-6,
            )
        ipopt.update(self.extra)
        return {"ipopt": ipopt, "print_time": self.print_level > 0, "error_on_fail": False}


@dataclass(frozen=True)
class InitialGuess:
    """A guess for the solver: states (N+1, 4), inputs (N, 2), end time (minimum time only)."""

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    tf: float | None = None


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
        self.problem = problem
        self.transcription = transcription or MultipleShooting()
        self.options = options or IpoptOptions()
        self.nlp: ParametricNlp = transcribe(problem, self.transcription)
        started = time.perf_counter()
        try:
            self._solver = ca.nlpsol(
                "ocp",
                "ipopt",
                {"x": self.nlp.w, "p": self.nlp.p, "f": self.nlp.objective, "g": self.nlp.g},
                self.options.to_casadi(),
            )
        except RuntimeError as exc:
            raise ConfigError(f"IPOPT rejected the solver options: {_first_line(exc)}") from None
        self.build_time_s = time.perf_counter() - started

    # -- guesses ---------------------------------------------------------------------------

    def default_guess(self, x0: NDArray[np.float64], x_target: NDArray[np.float64]) -> InitialGuess:
        """States interpolated linearly from x0 to the target, zero input."""
        N = self.problem.N
        fraction = np.linspace(0.0, 1.0, N + 1)[:, None]
        x = x0[None, :] + fraction * (x_target - x0)[None, :]
        tf = self.problem.tf_guess if isinstance(self.problem, MinimumTimeProblem) else None
        return InitialGuess(x=x, u=np.zeros((N, 2)), tf=tf)

    def _initial_vector(self, guess: InitialGuess) -> NDArray[np.float64]:
        layout = self.nlp.layout
        N = self.problem.N
        x = np.asarray(guess.x, dtype=float)
        u = np.asarray(guess.u, dtype=float)
        if x.shape != (N + 1, 4):
            raise ConfigError(f"initial guess `x` must have shape ({N + 1}, 4), got {x.shape}")
        if u.shape != (N, 2):
            raise ConfigError(f"initial guess `u` must have shape ({N}, 2), got {u.shape}")
        z = None
        if layout.n_extra and self.nlp.extra_guess is not None:
            z = np.array([np.asarray(self.nlp.extra_guess(x[k], x[k + 1])).ravel() for k in range(N)])
        tf = guess.tf
        if layout.free_time and tf is None:
            assert isinstance(self.problem, MinimumTimeProblem)
            tf = self.problem.tf_guess
        return layout.pack(x, u, z, tf)

    # -- solving ---------------------------------------------------------------------------

    def solve(
        self,
        x0: ArrayLike | None = None,
        *,
        x_target: ArrayLike | None = None,
        terminal_weight: float | None = None,
        initial_guess: InitialGuess | OcpResult | None = None,
    ) -> OcpResult:
        """Solve from x0 (the problem's own when omitted).

        Parameters
        ----------
        x0: start state, shape (4,).
        x_target: target state, shape (4,).
        terminal_weight: the soft terminal weight w (ignored for an exact terminal).
        initial_guess: an ``InitialGuess``, or a previous ``OcpResult`` of this solver to
            warm-start from (primal and dual).
        """
        problem = self.problem
        x0_vec = np.asarray(_vector(problem.x0 if x0 is None else x0, 4, "x0"))
        target = np.asarray(_vector(problem.x_target if x_target is None else x_target, 4, "x_target"))
        weight = self._terminal_weight(terminal_weight)
        args: dict[str, Any] = {
            "p": np.concatenate([x0_vec, target, [weight]]),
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
        return self._result(solution, stats, solve_time, args["p"], target)

    def _terminal_weight(self, value: float | None) -> float:
        terminal = self.problem.terminal
        if value is None:
            return terminal.weight if isinstance(terminal, SoftTerminal) else 0.0
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ConfigError(f"`terminal_weight` must be a finite number >= 0, got {value!r}")
        return float(value)

    def _result(
        self,
        solution: Mapping[str, Any],
        stats: dict[str, Any],
        solve_time: float,
        p: NDArray[np.float64],
        target: NDArray[np.float64],
    ) -> OcpResult:
        layout = self.nlp.layout
        w = np.asarray(solution["x"]).ravel()
        x, u, _, tf_free = layout.unpack(w)
        stage, terminal = (float(v) for v in self.nlp.cost_parts(w, p))
        problem = self.problem
        if tf_free is not None:
            tf = tf_free
            t: NDArray[np.float64] = np.linspace(0.0, tf, problem.N + 1)
        else:
            assert not isinstance(problem, MinimumTimeProblem)
            tf = problem.tf
            t = problem.t0 + problem.h * np.arange(problem.N + 1, dtype=float)
        solver_status = str(stats.get("return_status", "unknown"))
        status = _IPOPT_STATUS.get(solver_status)
        if status is None:
            status = SolveStatus.SOLVED if stats.get("success") else SolveStatus.FAILED
        message = _IPOPT_MESSAGES.get(status, f"the solver failed ({solver_status})")
        if status is SolveStatus.FAILED and "Restoration" in solver_status:
            message = "the solver failed in its restoration phase: the problem is probably infeasible"
            status = SolveStatus.INFEASIBLE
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
            stats={key: value for key, value in stats.items() if _is_plain(value)},
            warm_start=WarmStart(
                w=w,
                lam_w=np.asarray(solution["lam_x"]).ravel(),
                lam_g=np.asarray(solution["lam_g"]).ravel(),
            ),
        )


def _is_plain(value: Any) -> bool:
    return isinstance(value, (bool, int, float, str))


def _first_line(exc: BaseException) -> str:
    """The solver's own words, without CasADi's source-file prefix."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[-1] if lines else type(exc).__name__
    return re.sub(r"^.*?\.(?:cpp|hpp):\d+:\s*", "", text)
