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

import enum
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.estimators import Estimator, EstimatorState, MeasuredState, Sensor
from robotmpc.fast_mpc import (
    BACKEND_TYPES,
    ControllerBackend,
    HorizonSolver,
    PerHorizonIpopt,
    PinnedEngine,
    TailSolver,
    default_backend,
    pinned_engine,
)
from robotmpc.integrators import RK4, Integrator
from robotmpc.model import N_INPUTS, N_STATES, ArmParameters
from robotmpc.plant import Plant, RngLike, as_generator
from robotmpc.problems import GRID_TOL as _GRID_TOL
from robotmpc.problems import (
    REPORT_START,
    REPORT_TARGET,
    Bounds,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    SoftTerminal,
    TerminalCondition,
    _vector,
    grid_count,
    whole_multiple,
)
from robotmpc.results import OcpResult, SolveStatus
from robotmpc.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.transcription import MultipleShooting
from robotmpc.validation import positive_number

__all__ = [
    "ClosedLoopResult",
    "ClosedLoopScenario",
    "Controller",
    "EstimatorKind",
    "MpcStep",
    "PlantIntegrator",
    "ShrinkingHorizonMpc",
    "ShrinkingHorizonSettings",
    "TerminalWeightSchedule",
    "run_scenario",
    "simulate_closed_loop",
]

logger = logging.getLogger(__name__)


class TerminalWeightSchedule(enum.Enum):
    """How the soft terminal weight changes with the sampling time t_k."""

    FIXED = "fixed"
    """w(t_k) = w."""
    SHRINKING = "shrinking"
    """w(t_k) = (tf - t_k) / tf * w (the report's section 3d)."""


@dataclass(frozen=True)
class ShrinkingHorizonSettings:
    """The shrinking-horizon controller: its model, horizon, cost and sampling.

    Parameters
    ----------
    params: the controller's model of the arm (may differ from the plant's).
    tf: the fixed end time, s.
    h: the OCP interval, s; tf must be a multiple of h.
    delta: the control (and measurement) interval, s; a multiple of h, at most tf.
    R: diagonal of the input weight.
    terminal: ``SoftTerminal(w)`` (the report's closed loop uses w = 1e7) or ``ExactTerminal()``.
    schedule: fixed or shrinking terminal weight (soft terminal only).
    fallback_weight: with an exact terminal, the soft weight of a second solve when the
        exact one fails (None: no fallback; the step then counts as failed).
    ipopt: IPOPT's options for the per-horizon backend and for cold starts.
    backend: how the tail problems are solved (``robotmpc.fast_mpc``); None picks
        ``default_backend(settings)``: the compiled SQP on one pinned NLP where it applies.
    """

    params: ArmParameters = field(default_factory=ArmParameters.benchmark)
    x_target: tuple[float, ...] = REPORT_TARGET
    tf: float = 3.0
    h: float = 0.1
    delta: float = 0.2
    R: tuple[float, float] = (10.0, 10.0)
    terminal: TerminalCondition = field(default_factory=lambda: SoftTerminal(1e7))
    schedule: TerminalWeightSchedule = TerminalWeightSchedule.FIXED
    fallback_weight: float | None = None
    bounds: Bounds = field(default_factory=Bounds)
    guide: GuidingConstraints | None = None
    integrator: Integrator = field(default_factory=RK4)
    ipopt: IpoptOptions = field(default_factory=IpoptOptions)
    backend: ControllerBackend | None = None

    def __post_init__(self) -> None:
        for name in ("tf", "h", "delta"):
            object.__setattr__(self, name, positive_number(getattr(self, name), name, unit="s"))
        if self.h > self.tf:
            raise ConfigError(f"`h` must be at most tf = {self.tf:g} s, got {self.h:g}")
        if whole_multiple(self.tf, self.h) is None:
            raise ConfigError(f"`tf` = {self.tf:g} s must be a multiple of `h` = {self.h:g} s")
        if self.delta > self.tf * (1 + _GRID_TOL):
            raise ConfigError(f"`delta` must be at most tf = {self.tf:g} s, got {self.delta:g}")
        if whole_multiple(self.delta, self.h) is None:
            raise ConfigError(f"`delta` = {self.delta:g} s must be a multiple of `h` = {self.h:g} s")
        if not isinstance(self.terminal, (ExactTerminal, SoftTerminal)):
            raise ConfigError("`terminal` must be ExactTerminal() or SoftTerminal(weight)")
        if not isinstance(self.schedule, TerminalWeightSchedule):
            raise ConfigError(f"`schedule` must be a TerminalWeightSchedule, got {self.schedule!r}")
        if self.fallback_weight is not None and not (
            math.isfinite(self.fallback_weight) and self.fallback_weight >= 0
        ):
            raise ConfigError(f"`fallback_weight` must be a finite number >= 0, got {self.fallback_weight}")
        if self.backend is not None and not isinstance(self.backend, BACKEND_TYPES):
            raise ConfigError(
                "`backend` must be one of " + ", ".join(t.__name__ for t in BACKEND_TYPES) + " or None"
            )
        object.__setattr__(self, "x_target", _vector(self.x_target, N_STATES, "x_target"))
        # Validate the rest through the problem record once.
        self.problem(self.intervals_total, t0=0.0)

    def resolved_backend(self) -> ControllerBackend:
        """``backend``, or the default one for these settings."""
        return self.backend if self.backend is not None else default_backend(self)

    @property
    def intervals_total(self) -> int:
        """tf / h."""
        return grid_count(self.tf, self.h)

    @property
    def intervals_per_step(self) -> int:
        """delta / h: how many planned inputs the plant receives per step."""
        return grid_count(self.delta, self.h)

    @property
    def steps(self) -> int:
        """Number of sampling times: ceil(tf / delta)."""
        return math.ceil(self.intervals_total / self.intervals_per_step)

    def terminal_weight_at(self, tk: float) -> float | None:
        """The soft terminal weight at sampling time tk (None for an exact terminal)."""
        if not isinstance(self.terminal, SoftTerminal):
            return None
        if self.schedule is TerminalWeightSchedule.SHRINKING:
            return (self.tf - tk) / self.tf * self.terminal.weight
        return self.terminal.weight

    def problem(
        self, intervals: int, *, t0: float, terminal: TerminalCondition | None = None
    ) -> FixedTimeProblem:
        """The tail problem over [t0, tf] with the given number of intervals."""
        return FixedTimeProblem(
            params=self.params,
            x0=REPORT_START,
            x_target=self.x_target,
            tf=self.tf,
            N=intervals,
            R=self.R,
            terminal=terminal or self.terminal,
            bounds=self.bounds,
            guide=self.guide,
            t0=t0,
        )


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


class ShrinkingHorizonMpc:
    """The controller: a solver per horizon length, built on first use and kept.

    With a pinned backend (the default) all horizon lengths share one pinned NLP and its
    solver (``robotmpc.fast_mpc``); ``solver(intervals)`` then returns a light view of it.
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
            if not (can_fall_back and intervals * N_INPUTS < N_STATES):
                self.solver(intervals)

    def prepare(self, x0: ArrayLike | None = None) -> float:
        """Solve the first step's problem once, before any loop, from a nominal start.

        The solution is kept with the controller as the warm start of every run's first
        step: that step still solves the problem from its own estimate, by SQP (or the warm
        solver) from the prepared solution, and cold as without preparation when that does
        not converge. Builds the solvers first (``prebuild``). Returns the seconds spent
        preparing, also in ``preparation_time_s`` (not in ``build_time_s``).

        Parameters
        ----------
        x0: the nominal start state (4,), rad and rad/s; default the settings' problem start
            (the report's).
        """
        s = self.settings
        self.prebuild()
        problem = s.problem(s.intervals_total, t0=0.0)
        start = np.asarray(_vector(problem.x0 if x0 is None else x0, N_STATES, "x0"))
        started = time.perf_counter()
        weight = s.terminal_weight_at(0.0)
        if isinstance(self.backend, PerHorizonIpopt):
            result = self.solver(s.intervals_total).solve(start, terminal_weight=weight)
            self._prepared = result if result.success else None
        else:
            self._engine(False).prepare(start, np.asarray(s.x_target), 0.0 if weight is None else weight)
        self.prepared_start = tuple(float(v) for v in start)
        self.preparation_time_s = time.perf_counter() - started
        return self.preparation_time_s

    def _guess(
        self, previous: OcpResult | None, x_hat: NDArray[np.float64], intervals: int
    ) -> InitialGuess | OcpResult | None:
        if previous is not None and not isinstance(self.backend, PerHorizonIpopt):
            return previous  # the pinned NLP keeps absolute stage indices: no shift needed
        return _shifted_guess(previous, self.settings.intervals_per_step, x_hat, intervals)

    def plan(
        self, step: int, x_hat: NDArray[np.float64], previous: OcpResult | None
    ) -> tuple[OcpResult, bool, float | None]:
        """Solve at sampling step ``step`` from the estimate; returns (plan, used_fallback, weight)."""
        s = self.settings
        intervals = s.intervals_total - step * s.intervals_per_step
        tk = step * s.delta
        guess = self._guess(previous, x_hat, intervals)
        weight = s.terminal_weight_at(tk)
        can_fall_back = isinstance(s.terminal, ExactTerminal) and s.fallback_weight is not None
        # With fewer inputs than terminal conditions the exact terminal state is out of reach.
        if can_fall_back and intervals * N_INPUTS < N_STATES:
            return (
                self.solver(intervals, fallback=True).solve(x_hat, initial_guess=guess),
                True,
                s.fallback_weight,
            )
        if step == 0 and previous is None and self._prepared is not None:
            guess = self._prepared  # (pinned backends keep theirs in the engine)
        result = self.solver(intervals).solve(x_hat, terminal_weight=weight, initial_guess=guess)
        if not result.success and guess is not None and guess is self._prepared:
            logger.info("step 0 from the prepared solution failed (%s): cold", result.solver_status)
            retry = self.solver(intervals).solve(x_hat, terminal_weight=weight)
            result = replace(retry, solve_time_s=retry.solve_time_s + result.solve_time_s)
        if not result.success and can_fall_back:
            logger.info("step %d: exact terminal failed (%s), soft fallback", step, result.solver_status)
            result = self.solver(intervals, fallback=True).solve(x_hat, initial_guess=guess)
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
        ``ShrinkingHorizonMpc``, ``robotmpc.rti.RealTimeIterationMpc`` or anything with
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


class PlantIntegrator(enum.Enum):
    """How a scenario's plant is integrated."""

    RK45 = "rk45"
    """SciPy's solve_ivp RK45 at rtol = atol = 1e-10 (the reference)."""
    COMPILED_RK4 = "compiled-rk4"
    """Compiled fixed-step RK4 with 1 ms steps (agrees with the reference to ~1e-9, much faster)."""


class EstimatorKind(enum.Enum):
    """Which estimator a scenario uses."""

    EXACT = "exact"
    """The true state (a noise-free sensor)."""
    NOISY = "noisy"
    """The noisy measurement itself (the report's scheme)."""
    EKF = "ekf"
    """An extended Kalman filter on the controller's model."""


@dataclass(frozen=True)
class ClosedLoopScenario:
    """Everything one closed-loop run needs: controller settings, the true arm, noise, seed.

    ``noise_std`` (4 values, rad and rad/s) is the sensor's standard deviation; it must be
    zero for the exact estimator. ``disturbance_std`` (2 values, N m) is additive torque noise
    on the plant. ``seed`` drives both.
    """

    settings: ShrinkingHorizonSettings = field(default_factory=ShrinkingHorizonSettings)
    plant_params: ArmParameters = field(default_factory=ArmParameters.benchmark)
    x0: tuple[float, ...] = REPORT_START
    estimator: EstimatorKind = EstimatorKind.EXACT
    noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    ekf_process_std: float = 0.05
    disturbance_std: tuple[float, ...] = (0.0, 0.0)
    seed: int | None = 0
    plant_integrator: PlantIntegrator = PlantIntegrator.RK45

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0", _vector(self.x0, N_STATES, "x0"))
        if not isinstance(self.plant_integrator, PlantIntegrator):
            raise ConfigError(
                f"`plant_integrator` must be one of {', '.join(k.value for k in PlantIntegrator)}, "
                f"got {self.plant_integrator!r}"
            )
        noise = _vector(
            np.broadcast_to(np.asarray(self.noise_std, dtype=float), (N_STATES,)), N_STATES, "noise_std"
        )
        disturbance = _vector(
            np.broadcast_to(np.asarray(self.disturbance_std, dtype=float), (N_INPUTS,)),
            N_INPUTS,
            "disturbance_std",
        )
        if min(noise) < 0:
            raise ConfigError(f"`noise_std` must be >= 0, got {list(noise)}")
        if min(disturbance) < 0:
            raise ConfigError(f"`disturbance_std` must be >= 0, got {list(disturbance)}")
        object.__setattr__(self, "noise_std", noise)
        object.__setattr__(self, "disturbance_std", disturbance)
        if not isinstance(self.estimator, EstimatorKind):
            raise ConfigError(f"`estimator` must be one of {', '.join(k.value for k in EstimatorKind)}")
        if self.estimator is EstimatorKind.EXACT and max(noise) > 0:
            raise ConfigError("`noise_std` > 0 needs the `noisy` or `ekf` estimator, not `exact`")
        if self.estimator is EstimatorKind.EKF and min(noise) <= 0:
            raise ConfigError("the `ekf` estimator needs `noise_std` > 0 on every state")
        if not (math.isfinite(self.ekf_process_std) and self.ekf_process_std >= 0):
            raise ConfigError(f"`ekf_process_std` must be a finite number >= 0, got {self.ekf_process_std}")
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0
        ):
            raise ConfigError(f"`seed` must be an integer >= 0 or None, got {self.seed!r}")

    def plant(self) -> Plant:
        from robotmpc.plant import CompiledRK4, TorqueDisturbance

        disturbance = TorqueDisturbance(self.disturbance_std) if max(self.disturbance_std) > 0 else None
        if self.plant_integrator is PlantIntegrator.COMPILED_RK4:
            return Plant(self.plant_params, disturbance=disturbance, method=CompiledRK4())
        return Plant(self.plant_params, disturbance=disturbance)

    def sensor(self) -> Sensor:
        return Sensor(self.noise_std)

    def estimator_object(self) -> Estimator:
        if self.estimator is EstimatorKind.EKF:
            from robotmpc.estimators import ExtendedKalmanFilter

            return ExtendedKalmanFilter(
                self.settings.params,
                process_noise_std=self.ekf_process_std,
                measurement_noise_std=self.noise_std,
            )
        return MeasuredState()


def run_scenario(
    scenario: ClosedLoopScenario,
    controller: Controller | None = None,
    *,
    on_step: Callable[[MpcStep], None] | None = None,
    prepare: bool = False,
) -> ClosedLoopResult:
    """Run one scenario; pass a controller built from the same settings to reuse its solvers.

    ``prepare``: prepare the controller for the scenario's (noise-free) start first, unless
    it already is (``ShrinkingHorizonMpc.prepare``): the first step is then warm-started
    from the solution at that start, which depends on the scenario only, so repeated runs
    (other seeds) reuse it and give the same results in any order.
    """
    if controller is None:
        controller = ShrinkingHorizonMpc(scenario.settings)
    elif controller.settings != scenario.settings:
        raise ConfigError("`controller` was built from other settings than the scenario's")
    if prepare:
        prepare_for = getattr(controller, "prepare", None)
        if prepare_for is None:
            raise ConfigError(f"`prepare`: a {type(controller).__name__} cannot be prepared")
        if getattr(controller, "prepared_start", None) != tuple(scenario.x0):
            prepare_for(scenario.x0)
    return simulate_closed_loop(
        controller,
        scenario.plant(),
        scenario.x0,
        estimator=scenario.estimator_object(),
        sensor=scenario.sensor(),
        rng=scenario.seed,
        on_step=on_step,
    )
