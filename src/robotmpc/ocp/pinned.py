"""One fixed-size NLP for every step of a shrinking horizon: elapsed stages are pinned.

The shrinking-horizon controller solves, at step k, the tail of the problem over
[t_k, tf] with N - j intervals (j = k delta / h). Instead of one NLP per tail length, this
module builds the full N-interval NLP once, with a parameter ``a`` (N values, 1 or 0) that
says which intervals are active. An elapsed interval (a_i = 0) has the dynamics
x_{i+1} = x_i, so the states of all elapsed nodes equal the start state x0, and its input
only carries its cost u'Ru and settles at u = 0. The solution on the active intervals is
then the tail problem's solution; the same built solver serves every step of a run and
every run of a study, and the previous step's primal and dual solution is the next step's
warm start without any shifting (stages keep their absolute index).

The decision vector is in stage order, ``w = [x_0, u_0, x_1, u_1, ..., x_N]`` (a
``DecisionLayout`` without extra variables); the NLP parameters are
``p = [x0 (4), x_target (4), terminal weight, a (N)]``. The gap constraints are written as
``x_{i+1} - F(x_i, u_i)`` so that fatrop's structure detection accepts the problem.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.integrators import Integrator
from robotmpc.models.two_link import N_INPUTS, N_STATES, arm_model
from robotmpc.ocp.problems import ExactTerminal, FixedTimeProblem, SoftTerminal
from robotmpc.ocp.results import OcpResult, SolveStatus, WarmStart
from robotmpc.ocp.solver import _IPOPT_MESSAGES, _IPOPT_STATUS, InitialGuess, IpoptOptions, _first_line
from robotmpc.ocp.transcription import DecisionLayout

__all__ = ["FatropOptions", "PinnedNlp", "PinnedNlpSolver", "tail_result", "transcribe_pinned"]

_NP_FIXED = 2 * N_STATES + 1  # parameters before the activity mask


@dataclass(frozen=True)
class FatropOptions:
    """Options of fatrop (CasADi's structure-exploiting interior-point solver).

    ``extra`` passes further fatrop options by name; CasADi rejects unknown names.
    """

    tol: float = 1e-8
    max_iter: int = 500
    print_level: int = 0
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.tol > 0:
            raise ConfigError(f"fatrop `tol` must be > 0, got {self.tol}")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ConfigError(f"fatrop `max_iter` must be an integer >= 1, got {self.max_iter!r}")

    def to_casadi(self, equality: list[bool]) -> dict[str, Any]:
        """The nlpsol option dictionary (the one place that spells fatrop option names)."""
        fatrop: dict[str, Any] = {"tol": self.tol, "max_iter": self.max_iter, "print_level": self.print_level}
        fatrop.update(self.extra)
        return {
            "structure_detection": "auto",
            "equality": equality,
            "fatrop": fatrop,
            "print_time": False,
            "error_on_fail": False,
        }


@dataclass(frozen=True)
class PinnedNlp:
    """The fixed-size NLP with pinned elapsed stages, and its numeric bound templates.

    ``problem`` is the full problem (N intervals from t = 0). ``gap_rows`` are the rows of
    g holding x_{i+1} - F(x_i, u_i) (4 per interval, in interval order); ``guide_rows`` the
    rows dq1 - dq2 >= or <= 0 at the nodes 0..N (none without guiding constraints). The
    first 4 rows are x_0 - x0.
    """

    problem: FixedTimeProblem
    layout: DecisionLayout
    step: ca.Function
    w: Any
    p: Any
    objective: Any
    g: Any
    lbw: NDArray[np.float64]
    ubw: NDArray[np.float64]
    lbg: NDArray[np.float64]
    ubg: NDArray[np.float64]
    gap_rows: NDArray[np.intp]
    guide_rows: NDArray[np.intp]
    equality: tuple[bool, ...]

    @property
    def N(self) -> int:
        return self.problem.N

    def parameters(
        self, x0: NDArray[np.float64], x_target: NDArray[np.float64], weight: float, first: int
    ) -> NDArray[np.float64]:
        """p for a tail that starts at interval ``first`` (0 <= first < N)."""
        active = (np.arange(self.N) >= first).astype(float)
        return np.concatenate([x0, x_target, [weight], active])

    def bounds(self, first: int) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(lbw, ubw, lbg, ubg) for a tail from interval ``first``.

        The nodes 0..first hold the measured state: unbounded, as the start state of an
        ordinary transcription is, and their guiding constraints are dropped except at
        node ``first`` itself.
        """
        lbw, ubw = self.lbw.copy(), self.ubw.copy()
        for k in range(first + 1):
            index = self.layout.x_index(k)
            lbw[index] = -np.inf
            ubw[index] = np.inf
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        lbg[self.guide_rows[:first]] = -np.inf
        ubg[self.guide_rows[:first]] = np.inf
        return lbw, ubw, lbg, ubg

    def full_guess(self, x0: NDArray[np.float64], first: int, guess: InitialGuess) -> NDArray[np.float64]:
        """The full decision vector from a guess of the tail (elapsed nodes at x0, inputs 0)."""
        tail = self.N - first
        x = np.asarray(guess.x, dtype=float)
        u = np.asarray(guess.u, dtype=float)
        if x.shape != (tail + 1, N_STATES):
            raise ConfigError(f"initial guess `x` must have shape ({tail + 1}, 4), got {x.shape}")
        if u.shape != (tail, N_INPUTS):
            raise ConfigError(f"initial guess `u` must have shape ({tail}, 2), got {u.shape}")
        xs = np.vstack([np.tile(x0, (first, 1)), x])
        us = np.vstack([np.zeros((first, N_INPUTS)), u])
        return self.layout.pack(xs, us)

    def default_guess(
        self, x0: NDArray[np.float64], x_target: NDArray[np.float64], first: int
    ) -> NDArray[np.float64]:
        """States interpolated linearly from x0 to the target over the tail, zero input."""
        tail = self.N - first
        fraction = np.linspace(0.0, 1.0, tail + 1)[:, None]
        x = x0[None, :] + fraction * (x_target - x0)[None, :]
        return self.full_guess(x0, first, InitialGuess(x=x, u=np.zeros((tail, N_INPUTS))))


def transcribe_pinned(problem: FixedTimeProblem, integrator: Integrator) -> PinnedNlp:
    """Build the pinned fixed-size NLP of the full problem (t0 = 0, N intervals).

    Needs an explicit integrator (no extra variables per interval) and neither a state
    weight Q nor a terminal set; a ``ConfigError`` says which is not supported.
    """
    if not isinstance(problem, FixedTimeProblem):
        raise ConfigError("the pinned transcription needs a FixedTimeProblem")
    if problem.t0 != 0.0:
        raise ConfigError(f"the pinned transcription starts at t0 = 0, got t0 = {problem.t0}")
    if problem.Q is not None or problem.terminal_set is not None:
        raise ConfigError("the pinned transcription supports neither a state weight `Q` nor a terminal set")
    model = arm_model(problem.params)
    probe = integrator.interval(model.f, ca.SX.sym("x", N_STATES), ca.SX.sym("u", N_INPUTS), 0.1, "probe")
    if probe.variables.numel() != 0:
        raise ConfigError(
            f"the pinned transcription needs an explicit integrator, got `{integrator.name}` "
            "(use the per-horizon IPOPT backend for collocation)"
        )
    N, h = problem.N, problem.h
    step = integrator.step_function(model.f, h)
    layout = DecisionLayout(N=N, n_extra=0, free_time=False)

    p_x0 = ca.SX.sym("x0", N_STATES)
    p_target = ca.SX.sym("x_target", N_STATES)
    p_weight = ca.SX.sym("terminal_weight")
    p_active = ca.SX.sym("active", N)
    p = ca.vertcat(p_x0, p_target, p_weight, p_active)
    xs = [ca.SX.sym(f"x_{k}", N_STATES) for k in range(N + 1)]
    us = [ca.SX.sym(f"u_{k}", N_INPUTS) for k in range(N)]
    r_weight = ca.diag(ca.DM(problem.R))
    u_max = np.asarray(problem.bounds.u_max)
    dq_max = np.asarray(problem.bounds.dq_max)
    inf = np.inf

    w_parts: list[Any] = []
    lbw: list[float] = []
    ubw: list[float] = []
    # Rows in stage order (fatrop's structure detection needs it): x_0 - x0, then per node
    # its guiding constraint and the gap to the next node.
    g_parts: list[Any] = [xs[0] - p_x0]
    lbg: list[float] = [0.0] * N_STATES
    ubg: list[float] = [0.0] * N_STATES
    equality: list[bool] = [True] * N_STATES
    gap_rows: list[int] = []
    guide_rows: list[int] = []
    stage_cost: Any = 0

    def add_guide(k: int) -> None:
        if problem.guide is None:
            return  # no rows at all: fatrop's structure detection trips over state-only rows
        guide_rows.append(len(lbg))
        g_parts.append(xs[k][2] - xs[k][3])
        sign = problem.guide.sign_at(k * h / problem.tf)
        lbg.append(0.0 if sign > 0 else -inf)
        ubg.append(0.0 if sign < 0 else inf)
        equality.append(False)

    for k in range(N):
        w_parts += [xs[k], us[k]]
        x_bound = [inf, inf, inf, inf] if k == 0 else [inf, inf, *dq_max]
        lbw += [-b for b in x_bound] + list(-u_max)
        ubw += x_bound + list(u_max)
        add_guide(k)
        active = p_active[k]
        gap_rows += list(range(len(lbg), len(lbg) + N_STATES))
        g_parts.append(xs[k + 1] - (active * step(xs[k], us[k]) + (1 - active) * xs[k]))
        lbg += [0.0] * N_STATES
        ubg += [0.0] * N_STATES
        equality += [True] * N_STATES
        stage_cost += h * ca.bilin(r_weight, us[k], us[k])
    w_parts.append(xs[N])
    lbw += [-inf, -inf, *(-dq_max)]
    ubw += [inf, inf, *dq_max]
    add_guide(N)

    error = xs[N] - p_target
    if isinstance(problem.terminal, ExactTerminal):
        g_parts.append(error)
        lbg += [0.0] * N_STATES
        ubg += [0.0] * N_STATES
        equality += [True] * N_STATES
        terminal_cost: Any = ca.SX(0)
    else:
        assert isinstance(problem.terminal, SoftTerminal)
        terminal_cost = p_weight * ca.bilin(ca.DM(problem.terminal.P_matrix), error, error)

    return PinnedNlp(
        problem=problem,
        layout=layout,
        step=step,
        w=ca.vertcat(*w_parts),
        p=p,
        objective=stage_cost + terminal_cost,
        g=ca.vertcat(*g_parts),
        lbw=np.asarray(lbw, dtype=float),
        ubw=np.asarray(ubw, dtype=float),
        lbg=np.asarray(lbg, dtype=float),
        ubg=np.asarray(ubg, dtype=float),
        gap_rows=np.asarray(gap_rows, dtype=np.intp),
        guide_rows=np.asarray(guide_rows, dtype=np.intp),
        equality=tuple(equality),
    )


@dataclass(frozen=True)
class RawSolution:
    """A solver's numbers for the full pinned NLP, before they become a tail result."""

    w: NDArray[np.float64]
    lam_w: NDArray[np.float64]
    lam_g: NDArray[np.float64]
    status: SolveStatus
    solver_status: str
    iterations: int
    solve_time_s: float
    stats: dict[str, Any]


class PinnedNlpSolver:
    """IPOPT or fatrop on the pinned NLP, built once (``nlpsol``)."""

    def __init__(self, nlp: PinnedNlp, options: IpoptOptions | FatropOptions) -> None:
        self.nlp = nlp
        self.options = options
        started = time.perf_counter()
        problem = {"x": nlp.w, "p": nlp.p, "f": nlp.objective, "g": nlp.g}
        if isinstance(options, FatropOptions):
            self.name = "fatrop"
            casadi_options = options.to_casadi(list(nlp.equality))
        else:
            self.name = "ipopt"
            casadi_options = options.to_casadi()
        try:
            self._solver = ca.nlpsol("pinned_ocp", self.name, problem, casadi_options)
        except RuntimeError as exc:
            raise ConfigError(f"{self.name} rejected the solver options: {_first_line(exc)}") from None
        self.build_time_s = time.perf_counter() - started

    def solve(
        self,
        p: NDArray[np.float64],
        first: int,
        w0: NDArray[np.float64],
        lam_w0: NDArray[np.float64] | None = None,
        lam_g0: NDArray[np.float64] | None = None,
    ) -> RawSolution:
        lbw, ubw, lbg, ubg = self.nlp.bounds(first)
        args: dict[str, Any] = {"x0": w0, "p": p, "lbx": lbw, "ubx": ubw, "lbg": lbg, "ubg": ubg}
        if lam_w0 is not None and lam_g0 is not None:
            args["lam_x0"] = lam_w0
            args["lam_g0"] = lam_g0
        started = time.perf_counter()
        solution = self._solver(**args)
        solve_time = time.perf_counter() - started
        stats = dict(self._solver.stats())
        if self.name == "ipopt":
            solver_status = str(stats.get("return_status", "unknown"))
            status = _IPOPT_STATUS.get(solver_status)
            if status is None:
                status = SolveStatus.SOLVED if stats.get("success") else SolveStatus.FAILED
        else:
            solver_status = str(stats.get("unified_return_status", stats.get("return_status", "unknown")))
            status = SolveStatus.SOLVED if stats.get("success") else SolveStatus.FAILED
        return RawSolution(
            w=np.asarray(solution["x"]).ravel(),
            lam_w=np.asarray(solution["lam_x"]).ravel(),
            lam_g=np.asarray(solution["lam_g"]).ravel(),
            status=status,
            solver_status=solver_status,
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=solve_time,
            stats={key: value for key, value in stats.items() if isinstance(value, (bool, int, float, str))},
        )


def tail_result(
    nlp: PinnedNlp,
    raw: RawSolution,
    first: int,
    x_target: NDArray[np.float64],
    weight: float,
    *,
    message: str | None = None,
) -> OcpResult:
    """The tail problem's result (intervals first..N-1) from the full pinned solution.

    The warm start keeps the full vectors, so that the next step starts from them as they are.
    """
    problem = nlp.problem
    x_all, u_all, _, _ = nlp.layout.unpack(raw.w)
    x, u = x_all[first:], u_all[first:]
    h = problem.h
    r = np.asarray(problem.R)
    stage = float(h * np.sum(u * u * r[None, :]))
    error = x[-1] - x_target
    terminal = 0.0
    if isinstance(problem.terminal, SoftTerminal):
        terminal = float(weight * error @ problem.terminal.P_matrix @ error)
    return OcpResult(
        status=raw.status,
        message=message or _IPOPT_MESSAGES.get(raw.status, f"the solver failed ({raw.solver_status})"),
        solver_status=raw.solver_status,
        cost=stage + terminal,
        stage_cost=stage,
        terminal_cost=terminal,
        tf=problem.tf,
        t=h * np.arange(first, problem.N + 1, dtype=float),
        x=x,
        u=u,
        iterations=raw.iterations,
        solve_time_s=raw.solve_time_s,
        terminal_error=error,
        stats=raw.stats,
        warm_start=WarmStart(w=raw.w, lam_w=raw.lam_w, lam_g=raw.lam_g),
    )


def check_first(nlp: PinnedNlp, first: int) -> int:
    """``first`` validated as an interval index of the pinned NLP."""
    if isinstance(first, bool) or not isinstance(first, (int, np.integer)) or not 0 <= first < nlp.N:
        raise ConfigError(f"`first` must be an integer in 0..{nlp.N - 1}, got {first!r}")
    return int(first)


def finite_weight(value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise ConfigError(f"`terminal_weight` must be a finite number >= 0, got {value!r}")
    return float(value)
