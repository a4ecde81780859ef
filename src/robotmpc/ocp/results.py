"""Typed results of optimal-control solves."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import InfeasibleProblemError, SolveFailedError

__all__ = ["OcpResult", "SolveStatus", "WarmStart"]


class SolveStatus(enum.Enum):
    """robotmpc's classification of a solver's outcome."""

    SOLVED = "solved"
    ACCEPTABLE = "acceptable"
    INFEASIBLE = "infeasible"
    MAX_ITERATIONS = "max_iterations"
    FAILED = "failed"

    @property
    def success(self) -> bool:
        """True for a usable solution (converged, or to the acceptable tolerance)."""
        return self in (SolveStatus.SOLVED, SolveStatus.ACCEPTABLE)


@dataclass(frozen=True)
class WarmStart:
    """The solver's raw primal and dual vectors, to start the next solve from (opaque)."""

    w: NDArray[np.float64]
    lam_w: NDArray[np.float64]
    lam_g: NDArray[np.float64]


@dataclass(frozen=True)
class OcpResult:
    """The solution of one optimal-control problem.

    Attributes
    ----------
    status: the outcome; ``message`` says it in words, ``solver_status`` in the solver's.
    cost: objective value = stage_cost + terminal_cost (+ tf for minimum time).
    stage_cost: integral of u'Ru (over t for fixed-time, over tau for minimum-time problems).
    terminal_cost: weight * e' P e for a soft terminal, else 0.
    tf: end time in s.
    t: time grid, shape (N+1,), s.
    x: states at the grid points, shape (N+1, 4).
    u: piecewise-constant inputs, shape (N, 2), N m; u[k] acts on [t[k], t[k+1]).
    iterations: solver iterations.
    solve_time_s: wall time of the solve call.
    terminal_error: x(tf) - x_target, signed, shape (4,).
    stats: the solver's statistics (timings, return status, iteration count).
    """

    status: SolveStatus
    message: str
    solver_status: str
    cost: float
    stage_cost: float
    terminal_cost: float
    tf: float
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    iterations: int
    solve_time_s: float
    terminal_error: NDArray[np.float64]
    stats: Mapping[str, Any] = field(default_factory=dict)
    warm_start: WarmStart | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        return self.status.success

    @property
    def x_final(self) -> NDArray[np.float64]:
        """The state at tf, shape (4,)."""
        return self.x[-1]

    def raise_for_status(self) -> OcpResult:
        """Return self if the solve succeeded, else raise ``SolveFailedError``."""
        if self.success:
            return self
        error = InfeasibleProblemError if self.status is SolveStatus.INFEASIBLE else SolveFailedError
        raise error(self.message, status=self.status.name, solver_status=self.solver_status)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record (lists and plain numbers)."""
        return {
            "status": self.status.value,
            "message": self.message,
            "solver_status": self.solver_status,
            "cost": self.cost,
            "stage_cost": self.stage_cost,
            "terminal_cost": self.terminal_cost,
            "tf": self.tf,
            "iterations": self.iterations,
            "solve_time_s": self.solve_time_s,
            "x_final": self.x_final.tolist(),
            "terminal_error": self.terminal_error.tolist(),
            "t": self.t.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
        }

    def peak_times(self) -> tuple[float, float]:
        """Times (s) at which |dq1| and |dq2| peak on the grid."""
        return float(self.t[np.argmax(np.abs(self.x[:, 2]))]), float(self.t[np.argmax(np.abs(self.x[:, 3]))])

    def joint_order(self) -> str:
        """Which local optimum this is, by the criterion of the report's guiding constraints.

        ``"joint2-later"`` when joint 1 is the faster one early on (mean of dq1 - dq2 over
        t < tf/6 is >= 0), else ``"joint2-earlier"``.
        """
        early = self.t < self.t[0] + (self.tf - self.t[0]) / 6
        lead = float(np.mean(self.x[early, 2] - self.x[early, 3]))
        return "joint2-later" if lead >= 0 else "joint2-earlier"
