"""Typed results of optimal-control solves."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import InfeasibleProblemError, SolveFailedError
from robotmpc.models.base import Variables

__all__ = ["InitialGuess", "OcpResult", "SolveStatus", "WarmStart"]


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
class InitialGuess:
    """A guess for the solver: states (N+1, nx), inputs (N, nu), end time (minimum time only)."""

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    tf: float | None = None

    @classmethod
    def linear(
        cls, x0: NDArray[np.float64], x_target: NDArray[np.float64], N: int, nu: int, tf: float | None = None
    ) -> InitialGuess:
        """States interpolated linearly from x0 to x_target over N intervals, zero input."""
        fraction = np.linspace(0.0, 1.0, N + 1)[:, None]
        x = x0[None, :] + fraction * (x_target - x0)[None, :]
        return cls(x=x, u=np.zeros((N, nu)), tf=tf)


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
    x: states at the grid points, shape (N+1, nx).
    u: piecewise-constant inputs, shape (N, nu); u[k] acts on [t[k], t[k+1]).
    iterations: solver iterations.
    solve_time_s: wall time of the solve call.
    terminal_error: x(tf) - x_target, signed, shape (nx,).
    stats: the solver's statistics (timings, return status, iteration count).
    variables: the model's state and input names and units (``names`` gives generic ones
        when this is None).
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
    variables: Variables | None = field(default=None, repr=False)

    @property
    def names(self) -> Variables:
        """Names and units of the states and inputs (generic x1.., u1.. when not known)."""
        if self.variables is not None:
            return self.variables
        return Variables.generic(self.x.shape[1], self.u.shape[1])

    @property
    def success(self) -> bool:
        return self.status.success

    @property
    def x_final(self) -> NDArray[np.float64]:
        """The state at tf, shape (nx,)."""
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

    def peak_times(self) -> tuple[float, ...]:
        """Times (s) at which each joint speed |dq_i| peaks on the grid, for an arm (x = [q, dq]);
        () when the result does not know its model to be an arm."""
        nq = self.names.nq
        if nq is None:
            return ()
        return tuple(float(self.t[np.argmax(np.abs(self.x[:, nq + i]))]) for i in range(nq))
