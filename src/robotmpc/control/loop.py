"""The one closed-loop driver (sense, plan, fall back, apply, simulate, record) and the
shrinking-horizon loop on it.

``drive_loop`` runs any ``LoopPolicy``: the shrinking horizon's (``simulate_closed_loop``)
and the receding horizon's (``robotmpc.control.receding.run_receding_horizon``).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._export import (
    Column,
    Kind,
    error_number,
    number,
    record_repr,
    sample_rows,
    text_table,
    write_csv,
    write_parquet,
)
from robotmpc._export import shape as shape_text
from robotmpc._validation import positive_number
from robotmpc.control.estimators import Estimator, EstimatorState, MeasuredState, Sensor
from robotmpc.control.plant import PlantLike, PlantWithRuns, RngLike, as_generator
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.errors import ConfigError
from robotmpc.models.base import Variables
from robotmpc.models.parametric import model_parameters
from robotmpc.ocp.problems import (
    SoftTerminal,
    _vector,
)
from robotmpc.ocp.results import (
    OcpResult,
    SolveStatus,
    abs_max,
    input_columns,
    input_table,
    state_columns,
    state_table,
)

__all__ = [
    "BOUND_TOL",
    "PREDICTION_TOL",
    "ClosedLoopResult",
    "Controller",
    "Decision",
    "LoopOutcome",
    "LoopPolicy",
    "LoopTrace",
    "MpcStep",
    "StepRecord",
    "drive_loop",
    "simulate_closed_loop",
]

logger = logging.getLogger(__name__)

BOUND_TOL = 2e-2
"""How far the plant's states on the OCP grid may leave the state bounds, as a fraction of
each bound's magnitude (at least 1 state unit: 0.05 rad/s past a 2.61 rad/s joint-speed
limit), before the loop counts as failed (``ClosedLoopResult.outcome`` ``bounds_left``). The
plans hold the bounds at their nodes, so the plant there is off them by the integrator's error
and the model's mismatch over one sample: the report's mismatched arm under offset-free NMPC
goes 0.4 % past its 4.71 rad/s, while an untold 0.3 kg takes the two-joint arm 32 % past.
Between the nodes no plan bounds the states: how far the plant's dense path leaves them is
recorded (``path_bound_excess``), not judged."""

PREDICTION_TOL = 1.0
"""How far the state the plant reaches at a sample may lie from the state the plan applied
predicted there (max |difference|, in the states' units) before the loop counts as failed
(``outcome`` ``prediction_off``): the controller's model no longer describes what its inputs
do (a wrong or non-finite plan, a diverging loop). The deliberate model errors of the tests
and studies (unknown payloads, 10 % lighter links, Table 1's effects) put the plant up to
0.95 from a sample's prediction while the feedback still brings it to its target; the
Panda's loop on non-finite plans (issue 25) was 5 off within 0.3 s and 50 at the end."""


@dataclass(frozen=True)
class StepRecord:
    """What every loop records of one sample's solve: the sample's index and time t (s), the
    solver's status, its own status text, iterations and solve time (s)."""

    index: int
    t: float
    status: SolveStatus
    solver_status: str
    iterations: int
    solve_time_s: float

    @property
    def failed(self) -> bool:
        return not self.status.success


@dataclass(frozen=True)
class MpcStep(StepRecord):
    """One sampling step of the loop.

    ``applied_previous`` is True when the solve failed and the plant received the rest of
    the previous plan instead.
    """

    terminal_weight: float | None
    used_fallback: bool
    applied_previous: bool


class LoopOutcome:
    """The properties every closed-loop result derives from its ``settings`` (with the
    controller's ``model``), ``steps``, states ``x`` (n+1, nx) and ``plant_ok`` (a mixin)."""

    settings: Any
    steps: tuple[StepRecord, ...]
    x: NDArray[np.float64]
    plant_ok: bool

    @property
    def x_final(self) -> NDArray[np.float64]:
        """The state at the end of the run, (nx,)."""
        return self.x[-1]

    @property
    def failures(self) -> int:
        """Number of steps whose solve did not succeed."""
        return sum(step.failed for step in self.steps)

    @property
    def variables(self) -> Variables:
        """Names and units of the controller model's states and inputs."""
        return Variables.of(self.settings.model)

    @property
    def failure_reasons(self) -> tuple[str, ...]:
        """Why the loop failed, one line each (empty when it did not): the plant integration,
        the failed solves, and (for results that check themselves) the plant's path off the
        state bounds and the plans' predictions off the plant."""
        reasons = []
        if not self.plant_ok:
            reasons.append(f"plant integration failed: {getattr(self, 'plant_message', '')}")
        if self.failures:
            count = len(self.steps)
            reasons.append(f"{self.failures} of {count} {'solve' if count == 1 else 'solves'} failed")
        return tuple(reasons)

    @property
    def outcome(self) -> str:
        """``ok``; ``plant_failed`` when the plant integration failed; ``solve_failures`` when
        a step's solve found no (feasible) plan."""
        if not self.plant_ok:
            return "plant_failed"
        return "solve_failures" if self.failures else "ok"


class Controller(Protocol):
    """What ``simulate_closed_loop`` needs of a controller."""

    settings: ShrinkingHorizonSettings

    def plan(
        self,
        step: int,
        x_hat: NDArray[np.float64],
        previous: OcpResult | None,
        theta: NDArray[np.float64] | None = None,
    ) -> tuple[OcpResult, bool, float | None]:
        """The plan at sampling step ``step`` from the estimate x_hat (nx,) and the model
        parameters' estimate theta (n_theta,; passed only by estimators of parameters)."""


@dataclass(frozen=True)
class ClosedLoopResult(LoopOutcome):
    """A closed-loop run.

    Attributes
    ----------
    t: the OCP grid 0, h, ..., tf, shape (n+1,), s.
    x: true states on it, shape (n+1, nx).
    u: inputs the controller commanded, shape (n, nu) (piecewise constant).
    u_plant: inputs the plant received (disturbance included), shape (n, nu).
    t_dense, x_dense: the true trajectory between the grid points, for plots.
    t_samples: sampling times, shape (K,); y and x_hat the measurements and estimates there.
    plans: every step's optimal plan (for the report's figure 10).
    steps: per-step solver records.
    theta_hat, theta_std: with an estimator of model parameters (offset-free or adaptive
        NMPC), their estimate at each sampling time and its standard deviation, (K, n_theta)
        in the parameters' units (``settings.model.parameters``); (0, 0) otherwise.
    terminal_error: x(tf) - x_target, signed, shape (nx,).
    energy: integral of u'Ru dt of the commanded input (the report's "energy").
    plant_ok: False when the plant integration failed (the run then stops early).
    predicted, reached: per step (K, nx), the state the applied plan predicted at the next
        sample (its node there) and the state the plant reached there (the measured state
        without the sensor's noise); ``prediction_error`` (K,) their max |difference|.
    bound_excess: per step (K,), how far the plant's states on the OCP grid left the state
        bounds over the step (the nodes where the plans hold them), as a fraction of the bound's
        magnitude (at least 1 state unit; 0 inside); ``path_bound_excess`` the same along its
        dense path (between the nodes too).
    bound_tol, prediction_tol: the loop's own checks (``BOUND_TOL``, ``PREDICTION_TOL``):
        beyond either the outcome is ``bounds_left`` or ``prediction_off``.

    ``repr`` is one line (model, status, steps, failures, tf, the largest terminal error,
    shapes); ``summary()`` a short table with units; ``to_csv`` and ``to_parquet`` write the
    run (one row per OCP grid point, the per-step records on the sampling rows).
    """

    settings: ShrinkingHorizonSettings
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    u_plant: NDArray[np.float64]
    t_dense: NDArray[np.float64]
    x_dense: NDArray[np.float64]
    t_samples: NDArray[np.float64]
    y: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    plans: tuple[OcpResult, ...]
    steps: tuple[MpcStep, ...]
    terminal_error: NDArray[np.float64]
    energy: float
    plant_ok: bool = True
    plant_message: str = ""
    theta_hat: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    theta_std: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    predicted: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    reached: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    bound_excess: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    path_bound_excess: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    bound_tol: float = BOUND_TOL
    prediction_tol: float = PREDICTION_TOL

    @property
    def solve_times(self) -> NDArray[np.float64]:
        return np.array([step.solve_time_s for step in self.steps])

    @property
    def prediction_error(self) -> NDArray[np.float64]:
        """Per step, max |reached - predicted| at the next sample (K,), in the states' units
        (inf where the plan's prediction is not finite)."""
        if not self.predicted.size:
            return np.zeros(0)
        error = np.abs(self.reached - self.predicted)
        return np.asarray(np.nan_to_num(error, nan=np.inf).max(axis=1), dtype=float)

    @property
    def max_prediction_error(self) -> float:
        """The largest prediction error over the run (0 without steps)."""
        return float(np.max(self.prediction_error, initial=0.0))

    @property
    def max_bound_excess(self) -> float:
        """How far the plant's states on the OCP grid left the state bounds at worst, as a
        fraction of the bound (0 inside)."""
        return float(np.max(self.bound_excess, initial=0.0))

    @property
    def max_path_bound_excess(self) -> float:
        """How far the plant's dense path left the state bounds at worst (0 inside)."""
        return float(np.max(self.path_bound_excess, initial=0.0))

    @property
    def left_bounds(self) -> bool:
        """True when the plant's states on the OCP grid left the state bounds by more than
        ``bound_tol`` (or were not finite)."""
        return not self.max_bound_excess <= self.bound_tol

    @property
    def mispredicted(self) -> bool:
        """True when the plant reached a sample farther than ``prediction_tol`` from its plan's
        prediction."""
        return not self.max_prediction_error <= self.prediction_tol

    @property
    def failure_reasons(self) -> tuple[str, ...]:
        reasons = list(super().failure_reasons)
        excess = self.max_bound_excess
        if self.left_bounds:
            k = int(np.argmax(np.nan_to_num(self.bound_excess, nan=np.inf)))
            reasons.append(
                f"the plant left the state bounds by {excess:.3g} of a bound on the OCP grid "
                f"(tolerance {self.bound_tol:g}) in the step at t = {self.t_samples[k]:.3g} s"
            )
        error = self.max_prediction_error
        if self.mispredicted:
            k = int(np.argmax(self.prediction_error))
            reasons.append(
                f"the plant reached a state {error:.3g} from the plan's prediction (tolerance "
                f"{self.prediction_tol:g}) at the sample after t = {self.t_samples[k]:.3g} s"
            )
        return tuple(reasons)

    @property
    def outcome(self) -> str:
        """``ok``; ``plant_failed`` when the plant integration failed; ``solve_failures`` when
        a step's solve found no (feasible) plan; ``bounds_left`` when the plant's path left the
        state bounds by more than ``bound_tol``; ``prediction_off`` when the plant reached a
        state farther than ``prediction_tol`` from its plan's prediction."""
        base = super().outcome
        if base != "ok":
            return base
        if self.left_bounds:
            return "bounds_left"
        if self.mispredicted:
            return "prediction_off"
        return "ok"

    def input_variation(self, last_seconds: float = 1.0) -> NDArray[np.float64]:
        """Total variation of each commanded input over the last ``last_seconds``, shape (nu,).

        The report's "trembling": sum of |u[k+1] - u[k]| over the intervals in the window.
        """
        start = self.t[-1] - last_seconds - 1e-9
        window = self.u[self.t[:-1] >= start]
        return (
            np.sum(np.abs(np.diff(window, axis=0)), axis=0) if len(window) > 1 else np.zeros(self.u.shape[1])
        )

    def max_plan_deviation(self) -> float:
        """Largest |difference| of consecutive plans' inputs on their common interval (input units).

        Without noise or mismatch the principle of optimality makes the plans coincide
        (the report's figure 10), so this is near zero.
        """
        shift = self.settings.intervals_per_step
        worst = 0.0
        for earlier, later in zip(self.plans, self.plans[1:], strict=False):
            common = earlier.u[shift:]
            if common.shape == later.u.shape and common.size:
                worst = max(worst, float(np.max(np.abs(common - later.u))))
        return worst

    def __repr__(self) -> str:
        s = self.settings
        items = [
            f"model={s.model.name!r}",
            f"status={self.outcome}",
            f"steps={len(self.steps)}",
            f"failures={self.failures}",
            f"tf={number(s.tf)} s",
            f"delta={number(s.delta)} s",
            f"terminal_error_max={error_number(abs_max(self.terminal_error))}",
            f"energy={number(self.energy)}",
            f"x {shape_text(self.x)}",
            f"u {shape_text(self.u)}",
        ]
        return record_repr(type(self).__name__, items)

    def _terminal_text(self) -> str:
        s = self.settings
        if isinstance(s.terminal, SoftTerminal):
            return f"soft, w = {number(s.terminal.weight)}, {s.schedule.value}"
        fallback = "" if s.fallback_weight is None else f", soft retry w = {number(s.fallback_weight)}"
        return f"exact{fallback}"

    def summary(self) -> str:
        """A short text: the outcome, the key figures with units, and per state its start,
        end and terminal error, per commanded input its range."""
        s, times = self.settings, self.solve_times
        head = f"{type(self).__name__} of model {s.model.name!r}: {self.outcome}"
        reasons = self.failure_reasons
        if reasons:
            head += f" ({'; '.join(reasons)})"
        figures = [
            ("end time tf", number(s.tf), "s"),
            ("OCP interval h", number(s.h), "s"),
            ("sampling interval delta", number(s.delta), "s"),
            ("terminal", self._terminal_text(), ""),
            ("steps", number(len(self.steps)), ""),
            ("failed solves", number(self.failures), ""),
            ("fallback solves", number(sum(step.used_fallback for step in self.steps)), ""),
            ("max |x(tf) - x_target|", error_number(abs_max(self.terminal_error)), "(state units)"),
            ("max |prediction error|", error_number(self.max_prediction_error), "(state units)"),
            ("max state bound excess, grid", error_number(self.max_bound_excess), "(of a bound)"),
            ("max state bound excess, path", error_number(self.max_path_bound_excess), "(of a bound)"),
            ("energy, integral of u'Ru dt", number(self.energy), ""),
            ("solve time, median", number(float(np.median(times)) if times.size else None, 3), "s"),
            ("solve time, max", number(float(np.max(times)) if times.size else None, 3), "s"),
        ]
        names = self.variables
        parts = [
            head,
            text_table(("quantity", "value", "unit"), figures),
            state_table(names, self.x[0], self.x[-1], self.terminal_error),
            input_table(names, self.u),
        ]
        return "\n".join(parts)

    def _columns(self) -> list[Column]:
        """One row per OCP grid point: t, the plant's states, the commanded and the received
        inputs (NaN at the last point); on the sampling rows the measurement, the estimate
        and the step's solver record (NaN or empty on the other rows)."""
        names, h = self.variables, self.settings.h
        rows = max(self.x.shape[0], self.u.shape[0] + 1)
        t = np.concatenate([self.t, h * np.arange(self.t.shape[0], rows)])[:rows]
        ts = self.t_samples

        def at_samples(values: list[Any], kind: Kind = "float") -> Any:
            return sample_rows(ts, h, rows, values, kind)

        steps = self.steps
        columns = [Column("t", "s", t, description="time")]
        columns += state_columns(names, self.x, rows, what="plant state")
        columns += input_columns(names, self.u, rows, what="commanded input")
        columns += input_columns(names, self.u_plant, rows, "_plant", "input the plant received")
        columns.append(
            Column("sample", "", at_samples(list(range(ts.shape[0])), "int"), "int", "sample index k")
        )
        for label, data, what in (("_measured", self.y, "measured"), ("_estimate", self.x_hat, "estimated")):
            for i, (name, unit) in enumerate(zip(names.x_names, names.x_units, strict=True)):
                values = list(np.asarray(data, dtype=float).reshape(-1, names.nx)[:, i])
                columns.append(
                    Column(f"{name}{label}", unit, at_samples(values), description=f"{what} {name}")
                )
        columns += [
            Column(
                "status",
                "",
                at_samples([st.status.value for st in steps], "str"),
                "str",
                "the solve's outcome",
            ),
            Column(
                "solver_status",
                "",
                at_samples([st.solver_status for st in steps], "str"),
                "str",
                "the solver's status",
            ),
            Column(
                "iterations",
                "",
                at_samples([st.iterations for st in steps], "int"),
                "int",
                "solver iterations",
            ),
            Column(
                "solve_time",
                "s",
                at_samples([st.solve_time_s for st in steps]),
                description="wall time of the step's solve",
            ),
            Column(
                "terminal_weight",
                "",
                at_samples([st.terminal_weight for st in steps]),
                description="the soft terminal weight (NaN: exact)",
            ),
            Column(
                "used_fallback",
                "",
                at_samples([st.used_fallback for st in steps], "bool"),
                "bool",
                "the soft retry was used",
            ),
            Column(
                "applied_previous",
                "",
                at_samples([st.applied_previous for st in steps], "bool"),
                "bool",
                "the previous plan was applied",
            ),
        ]
        return columns

    def _metadata(self) -> dict[str, Any]:
        arrays = ("t", "x", "u", "t_samples", "x_hat", "step_records")
        record = {k: v for k, v in self.to_dict().items() if k not in arrays}
        s = self.settings
        settings = {"tf": s.tf, "h": s.h, "delta": s.delta, "terminal": self._terminal_text()}
        return {"record": type(self).__name__, "model": s.model.name, "settings": settings, **record}

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the run as CSV, one row per OCP grid point (t = 0, h, ..., tf):

        ``t [s]``; the plant's states by name with unit (``q1 [rad]``, ...); the commanded
        inputs (``u1 [N m]``) and those the plant received (``u1_plant [N m]``), ``nan`` at
        the last point; then, on the rows of the sampling times (every delta / h rows) and
        ``nan`` or empty on the others: ``sample`` (k), the measurement (``q1_measured``) and
        the estimate (``q1_estimate``) the controller planned from, and the step's record:
        ``status``, ``solver_status``, ``iterations``, ``solve_time [s]``,
        ``terminal_weight`` (``nan`` for an exact terminal), ``used_fallback``,
        ``applied_previous`` (True/False). Written atomically; returns the path.
        ``ConfigError`` for a path that cannot be a ``.csv`` file, ``OutputError`` when
        writing fails."""
        return write_csv(path, self._columns(), "the closed-loop run")

    def to_parquet(self, path: str | os.PathLike[str]) -> Path:
        """Write the run as Parquet: the columns and rows of ``to_csv`` (nulls where the CSV
        has empty cells), each field's metadata with its ``name``, ``unit`` and
        ``description``, the schema's metadata ``robotmpc`` the run's scalars (settings,
        terminal error, energy, failures, solve times) as JSON. Written atomically."""
        return write_parquet(path, self._columns(), self._metadata(), "the closed-loop run")

    def to_dict(self, *, include_plans: bool = False) -> dict[str, Any]:
        """A JSON-ready record."""
        times = self.solve_times
        record: dict[str, Any] = {
            "terminal_error": self.terminal_error.tolist(),
            "x_final": self.x_final.tolist(),
            "energy": self.energy,
            "steps": len(self.steps),
            "failures": self.failures,
            "plant_ok": self.plant_ok,
            "outcome": self.outcome,
            "failure_reasons": list(self.failure_reasons),
            "max_prediction_error": self.max_prediction_error,
            "max_bound_excess": self.max_bound_excess,
            "max_path_bound_excess": self.max_path_bound_excess,
            "prediction_tol": self.prediction_tol,
            "bound_tol": self.bound_tol,
            "solve_time_s": {
                "median": float(np.median(times)) if len(times) else None,
                "max": float(np.max(times)) if len(times) else None,
                "total": float(np.sum(times)),
            },
            "input_variation_last_1s": self.input_variation().tolist(),
            "max_plan_deviation": self.max_plan_deviation(),
            "t": self.t.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "t_samples": self.t_samples.tolist(),
            "x_hat": self.x_hat.tolist(),
            "step_records": [
                {
                    "t": step.t,
                    "status": step.status.value,
                    "solver_status": step.solver_status,
                    "iterations": step.iterations,
                    "solve_time_s": step.solve_time_s,
                    "terminal_weight": step.terminal_weight,
                    "used_fallback": step.used_fallback,
                    "applied_previous": step.applied_previous,
                    "predicted_next": _row(self.predicted, k),
                    "reached_next": _row(self.reached, k),
                    "prediction_error": _entry(self.prediction_error, k),
                    "bound_excess": _entry(self.bound_excess, k),
                    "path_bound_excess": _entry(self.path_bound_excess, k),
                }
                for k, step in enumerate(self.steps)
            ],
        }
        if self.theta_hat.size:
            parameters = model_parameters(self.settings.model)
            record["parameters"] = {
                "names": list(parameters.names),
                "units": list(parameters.units),
                "nominal": list(parameters.nominal),
                "estimate": self.theta_hat.tolist(),
                "std": self.theta_std.tolist(),
            }
        if include_plans:
            record["plans"] = [{"t": plan.t.tolist(), "u": plan.u.tolist()} for plan in self.plans]
        return record


def _row(values: NDArray[np.float64], k: int) -> list[float | None] | None:
    """Row k of (K, n) values as JSON (None for a missing row, null for a non-finite entry)."""
    if k >= values.shape[0]:
        return None
    return [float(v) if np.isfinite(v) else None for v in values[k]]


def _entry(values: NDArray[np.float64], k: int) -> float | None:
    if k >= values.shape[0] or not np.isfinite(values[k]):
        return None
    return float(values[k])


@dataclass(frozen=True)
class Decision:
    """What a loop policy decides at one sample.

    ``plan`` is the solver's result; ``segment`` (count, nu) the inputs the plant receives
    until the next sample (zero-order hold on the OCP grid); ``record`` the policy's own
    record of the step (``MpcStep`` for the shrinking horizon); ``predicted`` (nx,) the state
    the applied plan predicts at the next sample (None: the policy does not say).
    """

    plan: OcpResult
    segment: NDArray[np.float64]
    record: Any
    predicted: NDArray[np.float64] | None = None


class LoopPolicy(Protocol):
    """One horizon's way through a sample: plan from the estimate, fall back, choose inputs."""

    def decide(
        self, k: int, t: float, x_hat: NDArray[np.float64], theta: NDArray[np.float64] | None = None
    ) -> Decision:
        """Plan at sample k (time t, s) from the estimate x_hat (nx,) and, with an estimator
        of model parameters, their estimate theta (n_theta,)."""

    def advance(self, decision: Decision, x_next: NDArray[np.float64]) -> None:
        """After the plant moved: update what the next sample starts from."""


@dataclass(frozen=True)
class LoopTrace:
    """What ``drive_loop`` saw: the true states on the OCP grid ``x`` (n+1, nx), the commanded
    inputs ``u`` (n, nu) and those the plant received ``u_plant``, the dense trajectory, the
    sampling times with measurements ``y`` and estimates ``x_hat``, the parameter estimates
    ``theta_hat`` and their standard deviations ``theta_std`` ((K, n_theta); n_theta = 0
    without an estimator of parameters), every decision, and each sample's grid states
    (``sample_states``, (count+1, nx) each); per step the state its decision predicted at the
    next sample (``predicted``, (K, nx), NaN where it does not say), the state the plant
    reached there (``reached``) and how far the plant's states on the grid and along its dense
    path left the state bounds over the step (``bound_excess``, ``path_bound_excess``, (K,);
    0 without bounds)."""

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    u_plant: NDArray[np.float64]
    t_dense: NDArray[np.float64]
    x_dense: NDArray[np.float64]
    t_samples: NDArray[np.float64]
    y: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    decisions: tuple[Decision, ...]
    sample_states: tuple[NDArray[np.float64], ...]
    plant_ok: bool
    plant_message: str
    theta_hat: NDArray[np.float64]
    theta_std: NDArray[np.float64]
    predicted: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    reached: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    bound_excess: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    path_bound_excess: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))


def _bound_excess(
    x: NDArray[np.float64], bounds: tuple[NDArray[np.float64], NDArray[np.float64]] | None
) -> float:
    """How far the states x (m, nx) leave the box (lower, upper) at worst, as a fraction of the
    bound they pass (its magnitude, at least 1 state unit; 0 inside, inf for a non-finite
    state)."""
    if not np.all(np.isfinite(x)):
        return math.inf
    if bounds is None or not x.size:
        return 0.0
    lower, upper = bounds
    with np.errstate(invalid="ignore"):
        below = (lower - x) / np.maximum(np.abs(lower), 1.0)
        above = (x - upper) / np.maximum(np.abs(upper), 1.0)
        excess = np.maximum(below, above)
    return float(np.max(np.nan_to_num(excess, nan=0.0), initial=0.0))


def _parameter_estimate(state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The estimator state's model-parameter estimate (n_theta,) and its standard deviations
    (``EstimatorState.theta_std``; NaN without a covariance); (0,) arrays without ``theta``."""
    if state.theta is None:
        return np.zeros(0), np.zeros(0)
    std = state.theta_std
    return np.array(state.theta), np.full(state.n_theta, np.nan) if std is None else std


def drive_loop(
    policy: LoopPolicy,
    plant: PlantLike,
    x0: NDArray[np.float64],
    *,
    samples: int,
    h: float,
    delta: float,
    nu: int,
    estimator: Estimator | None = None,
    sensor: Sensor | None = None,
    rng: RngLike = None,
    on_step: Callable[[Any], None] | None = None,
    x_bounds: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
) -> LoopTrace:
    """The one closed-loop driver: at each of ``samples`` sampling times k delta, sense the
    true state, estimate, let the policy plan (and fall back), apply its inputs to the plant
    over the OCP interval h, record; stop early when the plant fails.

    Each step also records the state its decision predicted at the next sample, the state the
    plant reached there, and how far the plant's grid states and its dense path left
    ``x_bounds`` ((x_min, x_max), (nx,) each; None: not checked).

    The plant is any ``PlantLike``; of a ``PlantWithRuns`` the loop starts one run at x0
    (``plant.start``) and simulates that run, each call from the end of the last.
    ``rng`` seeds the sensor and the plant's disturbance (SPEC 7): the same seed, the same run.
    ``on_step`` receives each decision's record after the plant moved.
    """
    estimator = estimator or MeasuredState()
    sensor = sensor or Sensor(0.0)
    generator = as_generator(rng)
    x_true = np.asarray(x0, dtype=float)
    run = plant.start(x_true, generator) if isinstance(plant, PlantWithRuns) else plant
    xs = [x_true]
    dense_t: list[NDArray[np.float64]] = [np.array([0.0])]
    dense_x: list[NDArray[np.float64]] = [x_true[None, :]]
    commanded: list[NDArray[np.float64]] = []
    received: list[NDArray[np.float64]] = []
    times, measurements, estimates, per_sample = [], [], [], []
    parameters: list[NDArray[np.float64]] = []
    parameter_stds: list[NDArray[np.float64]] = []
    decisions: list[Decision] = []
    predicted: list[NDArray[np.float64]] = []
    reached: list[NDArray[np.float64]] = []
    excesses: list[float] = []
    path_excesses: list[float] = []
    state: EstimatorState | None = None
    last_segment = np.zeros((0, nu))
    plant_ok, plant_message = True, ""
    for k in range(samples):
        tk = k * delta
        y = sensor.measure(x_true, generator)
        if state is None:
            state = estimator.initial_state(y)
            x_hat = np.array(state.x_hat)
        else:
            x_hat, state = estimator.update(state, y, last_segment, h)
        theta_hat, theta_std = _parameter_estimate(state)
        parameters.append(theta_hat)
        parameter_stds.append(theta_std)
        if theta_hat.size:
            decision = policy.decide(k, tk, np.asarray(x_hat, dtype=float), theta_hat)
        else:
            decision = policy.decide(k, tk, np.asarray(x_hat, dtype=float))
        decisions.append(decision)
        times.append(tk)
        measurements.append(y)
        estimates.append(np.asarray(x_hat, dtype=float))
        trajectory = run.simulate(x_true, decision.segment, h, t0=tk, rng=generator)
        commanded.append(decision.segment)
        received.append(trajectory.u_applied)
        per_sample.append(trajectory.x)
        xs.extend(trajectory.x[1:])
        dense_t.append(trajectory.t_dense[1:])
        dense_x.append(trajectory.x_dense[1:])
        nx = x_true.shape[0]
        predicted.append(
            np.full(nx, np.nan) if decision.predicted is None else np.asarray(decision.predicted)
        )
        reached.append(np.asarray(trajectory.x[-1], dtype=float))
        excesses.append(_bound_excess(trajectory.x[1:], x_bounds))
        path_excesses.append(max(excesses[-1], _bound_excess(trajectory.x_dense, x_bounds)))
        last_segment = decision.segment  # the estimator knows what was commanded, not the disturbance
        if on_step is not None:
            on_step(decision.record)
        if not trajectory.success:
            plant_ok, plant_message = False, trajectory.message
            logger.warning("plant integration failed at t=%.3f s: %s", tk, trajectory.message)
            break
        x_true = trajectory.x[-1]
        policy.advance(decision, x_true)
    return LoopTrace(
        x=np.array(xs),
        u=np.concatenate(commanded) if commanded else np.zeros((0, nu)),
        u_plant=np.concatenate(received) if received else np.zeros((0, nu)),
        t_dense=np.concatenate(dense_t),
        x_dense=np.concatenate(dense_x),
        t_samples=np.array(times),
        y=np.array(measurements),
        x_hat=np.array(estimates),
        decisions=tuple(decisions),
        sample_states=tuple(per_sample),
        plant_ok=plant_ok,
        plant_message=plant_message,
        theta_hat=np.array(parameters) if parameters else np.zeros((0, 0)),
        theta_std=np.array(parameter_stds) if parameter_stds else np.zeros((0, 0)),
        predicted=np.array(predicted) if predicted else np.zeros((0, x_true.shape[0])),
        reached=np.array(reached) if reached else np.zeros((0, x_true.shape[0])),
        bound_excess=np.array(excesses, dtype=float),
        path_bound_excess=np.array(path_excesses, dtype=float),
    )


class _ShrinkingPolicy:
    """The shrinking horizon's step: plan from the estimate; when a solve fails, keep applying
    the rest of the last successful plan (the first plan is applied even if it failed)."""

    def __init__(self, controller: Controller) -> None:
        self.controller = controller
        self.settings = controller.settings
        self.active: OcpResult | None = None  # the plan the plant currently follows
        self.offset = 0  # intervals of `active` already applied
        self.previous: OcpResult | None = None  # the latest successful plan, for warm starts

    def decide(
        self, k: int, t: float, x_hat: NDArray[np.float64], theta: NDArray[np.float64] | None = None
    ) -> Decision:
        s = self.settings
        if theta is None:
            plan, used_fallback, weight = self.controller.plan(k, x_hat, self.previous)
        else:
            plan, used_fallback, weight = self.controller.plan(k, x_hat, self.previous, theta)
        count = min(s.intervals_per_step, s.intervals_total - k * s.intervals_per_step)
        applied_previous = not plan.success and self.active is not None
        if applied_previous:
            logger.warning(
                "step %d at t=%.3f s: solve failed (%s), previous plan kept", k, t, plan.solver_status
            )
        else:
            if not plan.success:
                logger.warning("step %d at t=%.3f s: first solve failed (%s)", k, t, plan.solver_status)
            self.active, self.offset = plan, 0
        self.previous = plan if plan.success else self.previous
        assert self.active is not None
        segment = self.active.u[self.offset : self.offset + count]
        states = self.active.x
        end = self.offset + segment.shape[0]
        predicted = states[end] if end < states.shape[0] else None
        if not np.all(np.isfinite(segment)):
            logger.warning("step %d at t=%.3f s: the plan's inputs are not finite; zero input applied", k, t)
            segment = np.zeros((count, s.model.nu))
            predicted = None
        self.offset += count
        record = MpcStep(
            index=k,
            t=t,
            status=plan.status,
            solver_status=plan.solver_status,
            iterations=plan.iterations,
            solve_time_s=plan.solve_time_s,
            terminal_weight=weight,
            used_fallback=used_fallback,
            applied_previous=applied_previous,
        )
        return Decision(plan, np.clip(segment, *s.bounds.u_arrays()), record, predicted)

    def advance(self, decision: Decision, x_next: NDArray[np.float64]) -> None:
        return None


def simulate_closed_loop(
    controller: Controller,
    plant: PlantLike,
    x0: ArrayLike | None = None,
    *,
    estimator: Estimator | None = None,
    sensor: Sensor | None = None,
    rng: RngLike = None,
    on_step: Callable[[MpcStep], None] | None = None,
    bound_tol: float = BOUND_TOL,
    prediction_tol: float = PREDICTION_TOL,
) -> ClosedLoopResult:
    """Run the shrinking-horizon loop from the true start state x0 (nx,; default the model's) to tf.

    Parameters
    ----------
    controller: the NMPC controller (its solvers are reused across calls): a
        ``ShrinkingHorizonMpc``, ``robotmpc.control.rti.RealTimeIterationMpc`` or anything with
        ``settings`` and ``plan(step, x_hat, previous)``.
    plant: the true system: a ``Plant``, a ``robotmpc.control.mujoco_plant.MujocoPlant`` or
        any ``PlantLike``.
    x0: the true initial state, in the model's units.
    estimator: turns measurements into estimates (default: the measurement itself).
    sensor: the measurement noise (default: none).
    rng: seed of the sensor and disturbance noise (SPEC 7); the same seed, the same run.
    on_step: called after every step (progress reporting).
    bound_tol, prediction_tol: the loop's checks of itself (``BOUND_TOL``,
        ``PREDICTION_TOL``): the run fails when the plant's path leaves the settings' state
        bounds by more, or reaches a sample farther from the plan's prediction.
    """
    tolerances = (positive_number(bound_tol, "bound_tol"), positive_number(prediction_tol, "prediction_tol"))
    settings = controller.settings
    model = settings.model
    start = model.default_start if x0 is None else x0
    if start is None:
        raise ConfigError(f"`x0` is required: model `{model.name}` has no default start")
    x_true = np.asarray(_vector(start, model.nx, "x0"))
    trace = drive_loop(
        _ShrinkingPolicy(controller),
        plant,
        x_true,
        samples=settings.steps,
        h=settings.h,
        delta=settings.delta,
        nu=model.nu,
        estimator=estimator,
        sensor=sensor,
        rng=rng,
        on_step=on_step,
        x_bounds=settings.bounds.x_arrays(),
    )
    h, u = settings.h, trace.u
    energy = float(h * np.einsum("ki,ij,kj->", u, np.diag(settings.R), u))
    return ClosedLoopResult(
        settings=settings,
        t=h * np.arange(trace.x.shape[0], dtype=float),
        x=trace.x,
        u=u,
        u_plant=trace.u_plant,
        t_dense=trace.t_dense,
        x_dense=trace.x_dense,
        t_samples=trace.t_samples,
        y=trace.y,
        x_hat=trace.x_hat,
        plans=tuple(d.plan for d in trace.decisions),
        steps=tuple(d.record for d in trace.decisions),
        terminal_error=trace.x[-1] - np.asarray(settings.x_target),
        energy=energy,
        plant_ok=trace.plant_ok,
        plant_message=trace.plant_message,
        theta_hat=trace.theta_hat,
        theta_std=trace.theta_std,
        predicted=trace.predicted,
        reached=trace.reached,
        bound_excess=trace.bound_excess,
        path_bound_excess=trace.path_bound_excess,
        bound_tol=tolerances[0],
        prediction_tol=tolerances[1],
    )
