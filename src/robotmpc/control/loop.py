"""The closed-loop driver: sense, plan, fall back, apply, simulate, record."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.control.estimators import Estimator, EstimatorState, MeasuredState, Sensor
from robotmpc.control.plant import Plant, RngLike, as_generator
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.models.two_link import N_INPUTS, N_STATES
from robotmpc.ocp.problems import (
    REPORT_START,
    _vector,
)
from robotmpc.ocp.results import OcpResult, SolveStatus

__all__ = [
    "ClosedLoopResult",
    "Controller",
    "MpcStep",
    "simulate_closed_loop",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class MpcStep:
    """One sampling step of the loop.

    ``applied_previous`` is True when the solve failed and the plant received the rest of
    the previous plan instead.
    """

    index: int
    t: float
    status: SolveStatus
    solver_status: str
    iterations: int
    solve_time_s: float
    terminal_weight: float | None
    used_fallback: bool
    applied_previous: bool

    @property
    def failed(self) -> bool:
        return not self.status.success


class Controller(Protocol):
    """What ``simulate_closed_loop`` needs of a controller."""

    settings: ShrinkingHorizonSettings

    def plan(
        self, step: int, x_hat: NDArray[np.float64], previous: OcpResult | None
    ) -> tuple[OcpResult, bool, float | None]: ...


@dataclass(frozen=True)
class ClosedLoopResult:
    """A closed-loop run.

    Attributes
    ----------
    t: the OCP grid 0, h, ..., tf, shape (n+1,), s.
    x: true states on it, shape (n+1, 4).
    u: inputs the controller commanded, shape (n, 2), N m (piecewise constant).
    u_plant: inputs the plant received (disturbance included), shape (n, 2).
    t_dense, x_dense: the true trajectory between the grid points, for plots.
    t_samples: sampling times, shape (K,); y and x_hat the measurements and estimates there.
    plans: every step's optimal plan (for the report's figure 10).
    steps: per-step solver records.
    terminal_error: x(tf) - x_target, signed, shape (4,).
    energy: integral of u'Ru dt of the commanded input (the report's "energy"), N^2 m^2 s.
    plant_ok: False when the plant integration failed (the run then stops early).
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

    @property
    def x_final(self) -> NDArray[np.float64]:
        return self.x[-1]

    @property
    def failures(self) -> int:
        """Number of steps whose solve did not succeed."""
        return sum(step.failed for step in self.steps)

    @property
    def solve_times(self) -> NDArray[np.float64]:
        return np.array([step.solve_time_s for step in self.steps])

    def input_variation(self, last_seconds: float = 1.0) -> NDArray[np.float64]:
        """Total variation of each commanded input over the last ``last_seconds``, shape (2,), N m.

        The report's "trembling": sum of |u[k+1] - u[k]| over the intervals in the window.
        """
        start = self.t[-1] - last_seconds - 1e-9
        window = self.u[self.t[:-1] >= start]
        return np.sum(np.abs(np.diff(window, axis=0)), axis=0) if len(window) > 1 else np.zeros(2)

    def max_plan_deviation(self) -> float:
        """Largest |difference| of consecutive plans' inputs on their common interval, N m.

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
                }
                for step in self.steps
            ],
        }
        if include_plans:
            record["plans"] = [{"t": plan.t.tolist(), "u": plan.u.tolist()} for plan in self.plans]
        return record


def simulate_closed_loop(
    controller: Controller,
    plant: Plant,
    x0: ArrayLike = REPORT_START,
    *,
    estimator: Estimator | None = None,
    sensor: Sensor | None = None,
    rng: RngLike = None,
    on_step: Callable[[MpcStep], None] | None = None,
) -> ClosedLoopResult:
    """Run the shrinking-horizon loop from the true start state x0 (4,) to tf.

    Parameters
    ----------
    controller: the NMPC controller (its solvers are reused across calls): a
        ``ShrinkingHorizonMpc``, ``robotmpc.control.rti.RealTimeIterationMpc`` or anything with
        ``settings`` and ``plan(step, x_hat, previous)``.
    plant: the true arm.
    x0: the true initial state, rad and rad/s.
    estimator: turns measurements into estimates (default: the measurement itself).
    sensor: the measurement noise (default: none).
    rng: seed of the sensor and disturbance noise (SPEC 7); the same seed, the same run.
    on_step: called after every step (progress reporting).
    """
    settings = controller.settings
    estimator = estimator or MeasuredState()
    sensor = sensor or Sensor(0.0)
    generator = as_generator(rng)
    x_true = np.asarray(_vector(x0, N_STATES, "x0"))
    h, m = settings.h, settings.intervals_per_step

    xs = [x_true]
    dense_t: list[NDArray[np.float64]] = [np.array([0.0])]
    dense_x: list[NDArray[np.float64]] = [x_true[None, :]]
    commanded: list[NDArray[np.float64]] = []
    received: list[NDArray[np.float64]] = []
    samples, measurements, estimates = [], [], []
    plans: list[OcpResult] = []
    steps: list[MpcStep] = []
    active: OcpResult | None = None  # the plan the plant currently follows
    offset = 0  # intervals of `active` already applied
    previous: OcpResult | None = None  # the latest plan, successful or not, for warm starts
    state: EstimatorState | None = None
    last_segment = np.zeros((0, N_INPUTS))
    plant_ok, plant_message = True, ""

    for k in range(settings.steps):
        tk = k * settings.delta
        y = sensor.measure(x_true, generator)
        if state is None:
            state = estimator.initial_state(y)
            x_hat = np.array(state.x_hat)
        else:
            x_hat, state = estimator.update(state, y, last_segment, h)
        plan, used_fallback, weight = controller.plan(k, np.asarray(x_hat, dtype=float), previous)
        remaining = settings.intervals_total - k * m
        count = min(m, remaining)
        if plan.success or active is None:
            if not plan.success:
                logger.warning("step %d at t=%.3f s: first solve failed (%s)", k, tk, plan.solver_status)
            active, offset = plan, 0
            applied_previous = False
        else:
            logger.warning(
                "step %d at t=%.3f s: solve failed (%s), previous plan kept", k, tk, plan.solver_status
            )
            applied_previous = True
        previous = plan if plan.success else previous
        segment = active.u[offset : offset + count]
        if not np.all(np.isfinite(segment)):
            segment = np.zeros((count, N_INPUTS))
        segment = np.clip(segment, -np.asarray(settings.bounds.u_max), np.asarray(settings.bounds.u_max))
        offset += count
        plans.append(plan)
        record = MpcStep(
            index=k,
            t=tk,
            status=plan.status,
            solver_status=plan.solver_status,
            iterations=plan.iterations,
            solve_time_s=plan.solve_time_s,
            terminal_weight=weight,
            used_fallback=used_fallback,
            applied_previous=applied_previous,
        )
        steps.append(record)
        samples.append(tk)
        measurements.append(y)
        estimates.append(np.asarray(x_hat, dtype=float))
        trajectory = plant.simulate(x_true, segment, h, t0=tk, rng=generator)
        commanded.append(segment)
        received.append(trajectory.u_applied)
        xs.extend(trajectory.x[1:])
        dense_t.append(trajectory.t_dense[1:])
        dense_x.append(trajectory.x_dense[1:])
        last_segment = segment  # the estimator knows what was commanded, not the disturbance
        if on_step is not None:
            on_step(record)
        if not trajectory.success:
            plant_ok, plant_message = False, trajectory.message
            logger.warning("plant integration failed at t=%.3f s: %s", tk, trajectory.message)
            break
        x_true = trajectory.x[-1]

    x = np.array(xs)
    u = np.concatenate(commanded) if commanded else np.zeros((0, N_INPUTS))
    t = h * np.arange(x.shape[0], dtype=float)
    r = np.diag(settings.R)
    energy = float(h * np.einsum("ki,ij,kj->", u, r, u))
    return ClosedLoopResult(
        settings=settings,
        t=t,
        x=x,
        u=u,
        u_plant=np.concatenate(received) if received else np.zeros((0, N_INPUTS)),
        t_dense=np.concatenate(dense_t),
        x_dense=np.concatenate(dense_x),
        t_samples=np.array(samples),
        y=np.array(measurements),
        x_hat=np.array(estimates),
        plans=tuple(plans),
        steps=tuple(steps),
        terminal_error=x[-1] - np.asarray(settings.x_target),
        energy=energy,
        plant_ok=plant_ok,
        plant_message=plant_message,
    )
