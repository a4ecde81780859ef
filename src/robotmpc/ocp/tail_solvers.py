"""The solvers of the pinned shrinking-horizon NLP (``MultipleShooting(pinned=True)``).

``PinnedNlpSolver`` runs IPOPT or fatrop on it, built once (``nlpsol``); ``tail_result`` turns
a solution of the full NLP into the tail problem's ``OcpResult``. ``PinnedNlp`` and
``transcribe_pinned`` live in ``robotmpc.ocp.transcription`` (re-exported here).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.base import Variables
from robotmpc.ocp.nlpsol import (
    STATUS_MESSAGES,
    FatropOptions,
    IpoptOptions,
    StageStructure,
    build_nlpsol,
    classify,
    plain_stats,
)
from robotmpc.ocp.problems import SoftTerminal
from robotmpc.ocp.results import OcpResult, SolveStatus, WarmStart
from robotmpc.ocp.transcription import PinnedNlp, transcribe_pinned

__all__ = ["FatropOptions", "PinnedNlp", "PinnedNlpSolver", "tail_result", "transcribe_pinned"]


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
    message: str = ""
    """The solver's outcome in words (``classify``'s); empty: the status's standard message."""


class PinnedNlpSolver:
    """IPOPT or fatrop on the pinned NLP, built once (``nlpsol``)."""

    def __init__(self, nlp: PinnedNlp, options: IpoptOptions | FatropOptions) -> None:
        self.nlp = nlp
        self.options = options
        started = time.perf_counter()
        # fatrop with path constraints: g in its stage order and the structure given (its
        # detection refuses the transcription's order, the rows before the dynamics)
        stages: StageStructure | None = None
        self._order: NDArray[np.intp] | slice = slice(None)
        g, equality = nlp.g, list(nlp.equality)
        if isinstance(options, FatropOptions) and nlp.constraint_rows.size:
            order, stages = fatrop_stage_order(nlp)
            g, equality, self._order = g[[int(r) for r in order]], [equality[r] for r in order], order
        problem = {"x": nlp.w, "p": nlp.p, "f": nlp.objective, "g": g}
        self._solver, self.name = build_nlpsol("pinned_ocp", problem, options, equality, stages)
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
        order = self._order
        args: dict[str, Any] = {
            "x0": w0,
            "p": p,
            "lbx": lbw,
            "ubx": ubw,
            "lbg": lbg[order],
            "ubg": ubg[order],
        }
        if lam_w0 is not None and lam_g0 is not None:
            args["lam_x0"] = lam_w0
            args["lam_g0"] = np.asarray(lam_g0, dtype=float)[order]
        started = time.perf_counter()
        solution = self._solver(**args)
        solve_time = time.perf_counter() - started
        stats = dict(self._solver.stats())
        status, solver_status, message = classify(stats, self.name)
        lam_g = np.empty(lbg.size)
        lam_g[order] = np.asarray(solution["lam_g"]).ravel()
        return RawSolution(
            w=np.asarray(solution["x"]).ravel(),
            lam_w=np.asarray(solution["lam_x"]).ravel(),
            lam_g=lam_g,
            status=status,
            solver_status=solver_status,
            iterations=int(stats.get("iter_count", 0)),
            solve_time_s=solve_time,
            stats=plain_stats(stats),
            message=message,
        )


def fatrop_stage_order(nlp: PinnedNlp) -> tuple[NDArray[np.intp], StageStructure]:
    """The rows of the pinned NLP's g in fatrop's stage order (per stage k: the gap
    x_{k+1} - F_k, then the rows that depend on stage k's x_k and u_k alone, in their order)
    and its ``StageStructure``; ``ConfigError`` for a row that couples two stages."""
    nx, nu, N = nlp.nx, nlp.nu, nlp.N
    nz = nx + nu
    jacobian_t = ca.jacobian_sparsity(nlp.g, nlp.w).T  # column r: the variables of row r
    colind, variables = jacobian_t.colind(), jacobian_t.row()
    gaps = {int(r): k for k, r in enumerate(nlp.gap_rows)}
    per_stage: list[list[int]] = [[] for _ in range(N + 1)]
    for r in range(nlp.g.numel()):
        if r in gaps:
            continue
        used = variables[colind[r] : colind[r + 1]]
        stage = min(used) // nz if used else 0
        if used and max(used) // nz != stage:
            raise ConfigError(
                f"fatrop takes no constraint row coupling two stages (row {r} of the pinned NLP)"
            )
        per_stage[stage].append(r)
    gap_rows = np.asarray(nlp.gap_rows, dtype=np.intp).reshape(N, nx)
    order = [int(r) for k in range(N + 1) for r in ([*gap_rows[k]] if k < N else []) + per_stage[k]]
    stages = StageStructure(
        nx=(nx,) * (N + 1), nu=(nu,) * N + (0,), ng=tuple(len(rows) for rows in per_stage)
    )
    return np.asarray(order, dtype=np.intp), stages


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
        terminal = float(weight * error @ problem.terminal.matrix(nlp.nx) @ error)
    return OcpResult(
        status=raw.status,
        message=message
        or raw.message
        or STATUS_MESSAGES.get(raw.status, f"the solver failed ({raw.solver_status})"),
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
        variables=Variables.of(problem.model),
        model_name=problem.model.name,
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
