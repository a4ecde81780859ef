"""Typed results of optimal-control solves."""

from __future__ import annotations

import enum
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robotmpc._export import (
    Column,
    error_number,
    number,
    padded,
    record_repr,
    text_table,
    write_csv,
    write_parquet,
)
from robotmpc._export import shape as shape_text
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
        x = np.asarray(x0[None, :] + fraction * (x_target - x0)[None, :], dtype=np.float64)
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
    model_name: the model's name (None when not known); not compared by ``==``.

    ``repr`` is one line (model, status, cost, tf, N, the largest terminal error, shapes);
    ``summary()`` a short table with units; ``to_csv`` and ``to_parquet`` write the
    trajectory (one row per grid point).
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
    model_name: str | None = field(default=None, compare=False)

    def __repr__(self) -> str:
        items = [f"model={self.model_name!r}"] if self.model_name is not None else []
        items += [
            f"status={self.status.value}",
            f"cost={number(self.cost)}",
            f"tf={number(self.tf)} s",
            f"N={self.u.shape[0]}",
            f"terminal_error_max={error_number(abs_max(self.terminal_error))}",
            f"iterations={self.iterations}",
            f"x {shape_text(self.x)}",
            f"u {shape_text(self.u)}",
        ]
        return record_repr(type(self).__name__, items)

    def summary(self) -> str:
        """A short text: the status, the key figures with units, and per state its start,
        end and terminal error, per input its range."""
        names = self.names
        model = f" of model {self.model_name!r}" if self.model_name is not None else ""
        head = f"{type(self).__name__}{model}: {self.status.value}"
        figures = [
            ("cost", number(self.cost), ""),
            ("stage cost", number(self.stage_cost), ""),
            ("terminal cost", number(self.terminal_cost), ""),
            ("end time tf", number(self.tf), "s"),
            ("intervals N", number(self.u.shape[0]), ""),
            ("max |x(tf) - x_target|", error_number(abs_max(self.terminal_error)), "(state units)"),
            ("iterations", number(self.iterations), ""),
            ("solve time", number(self.solve_time_s, 3), "s"),
        ]
        parts = [
            f"{head} ({self.message})" if self.message else head,
            text_table(("quantity", "value", "unit"), figures),
            state_table(names, self.x[0], self.x[-1], self.terminal_error),
            input_table(names, self.u),
        ]
        return "\n".join(parts)

    def _columns(self) -> list[Column]:
        """t, every state, every input (NaN at the last grid point): one row per grid point."""
        names = self.names
        rows = max(self.t.shape[0], self.x.shape[0], self.u.shape[0] + 1)
        columns = [Column("t", "s", padded(self.t, rows), description="time")]
        columns += state_columns(names, self.x, rows)
        columns += input_columns(names, self.u, rows)
        return columns

    def _metadata(self) -> dict[str, Any]:
        record = {k: v for k, v in self.to_dict().items() if k not in ("t", "x", "u")}
        return {"record": type(self).__name__, "model": self.model_name, **record}

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the trajectory as CSV: header ``t [s]``, each state and input by name with its
        unit (``q1 [rad]``, ``u1 [N m]``), then one row per grid point (N+1 rows); the inputs
        are ``nan`` at the last point (u[k] acts on [t[k], t[k+1])). Written atomically;
        returns the path. ``ConfigError`` for a path that cannot be a ``.csv`` file,
        ``OutputError`` when writing fails."""
        return write_csv(path, self._columns(), "the trajectory")

    def to_parquet(self, path: str | os.PathLike[str]) -> Path:
        """Write the trajectory as Parquet: the columns and rows of ``to_csv`` (NaN inputs at
        the last point), each field's metadata with its ``name``, ``unit`` and ``description``,
        the schema's metadata ``robotmpc`` the scalars of ``to_dict`` as JSON. Written
        atomically; returns the path."""
        return write_parquet(path, self._columns(), self._metadata(), "the trajectory")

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


# -- text and tables shared by the result records (OcpResult here; the closed loops in control) --


def abs_max(values: NDArray[np.float64]) -> float:
    """max |values| (NaN for an empty array or any NaN entry)."""
    array = np.abs(np.asarray(values, dtype=float))
    return float(np.max(array)) if array.size else float("nan")


def state_table(
    names: Variables, start: NDArray[np.float64], end: NDArray[np.float64], error: NDArray[np.float64]
) -> str:
    """Per state: its unit, start value, end value and terminal error x_end - x_target."""
    rows = [
        (name, unit or "-", number(start[i]), number(end[i]), error_number(error[i]))
        for i, (name, unit) in enumerate(zip(names.x_names, names.x_units, strict=True))
    ]
    return text_table(("state", "unit", "start", "end", "end - target"), rows)


def input_table(names: Variables, u: NDArray[np.float64]) -> str:
    """Per input: its unit and its smallest and largest value over the run."""
    rows = [
        (
            name,
            unit or "-",
            number(np.min(u[:, j]) if u.shape[0] else None),
            number(np.max(u[:, j]) if u.shape[0] else None),
        )
        for j, (name, unit) in enumerate(zip(names.u_names, names.u_units, strict=True))
    ]
    return text_table(("input", "unit", "min", "max"), rows)


def state_columns(
    names: Variables, x: NDArray[np.float64], rows: int, suffix: str = "", what: str = ""
) -> list[Column]:
    """One column per state (``q1``, or ``q1{suffix}``), NaN-padded to ``rows``."""
    x = np.asarray(x, dtype=float).reshape(-1, names.nx)
    return [
        Column(f"{name}{suffix}", unit, padded(x[:, i], rows), description=f"{what or 'state'} {name}")
        for i, (name, unit) in enumerate(zip(names.x_names, names.x_units, strict=True))
    ]


def input_columns(
    names: Variables, u: NDArray[np.float64], rows: int, suffix: str = "", what: str = ""
) -> list[Column]:
    """One column per input (``u1``, or ``u1{suffix}``), NaN-padded to ``rows`` (so NaN at the
    last grid point, where no input acts)."""
    u = np.asarray(u, dtype=float).reshape(-1, names.nu)
    return [
        Column(
            f"{name}{suffix}",
            unit,
            padded(u[:, j], rows),
            description=f"{what or 'input'} {name}, held on [t, t + h)",
        )
        for j, (name, unit) in enumerate(zip(names.u_names, names.u_units, strict=True))
    ]
