"""Receding-horizon NMPC with Chen and Allgower's terminal cost and region (report section 3e).

Unlike the shrinking-horizon loop of ``robotmpc.control.shrinking`` (fixed end time 3 s), this
controller regulates at the target without an end time: at every sampling time t_k it
solves, from the state (estimate) x(t_k), the fixed-horizon problem

    min  sum_j h (u_j - u_s)'R(u_j - u_s) + trapezoid of (x - x_f)'Q(x - x_f) over [t_k, t_k + T]
         + (x(t_k + T) - x_f)' P (x(t_k + T) - x_f)
    s.t. the model's dynamics (multiple shooting), its bounds (for the arm |u| <= u_max,
         |dq| <= dq_max), (x(t_k + T) - x_f)' P (x(t_k + T) - x_f) <= alpha

with P, alpha from ``robotmpc.control.terminal.design_terminal``, applies the first delta / h
inputs and repeats. One ``OcpSolver`` is built for the problem and called at every sample,
warm-started from the previous plan shifted by one sample and extended by the linear
feedback u = u_s + K (x - x_f) (the candidate of the stability proof).

The target is a forced equilibrium (x_f, u_s), u_s = ``model.equilibrium_input(x_f)``: for an
arm under gravity u_s = g(q_f), the torque that holds it still (the two-link benchmark's
upright target needs u_s = 0 up to rounding, ~6e-14 N m). The stage cost penalises the
deviation u - u_s, not u: with u'Ru an arm held against gravity would pay u_s'Ru_s > 0 per
second forever, no value could fall by the stage cost at every sample, and the minimiser
would trade state error for torque. With the deviation the stage cost is
F(x, u) = (x - x_f)'Q(x - x_f) + (u - u_s)'R(u - u_s), zero exactly at (x_f, u_s) and, with
Q > 0, bounded below by a class-K function of |x - x_f|; that is the F of the terminal design
(its Lyapunov inequality d/dt e'Pe <= -F(x, u_s + K e) on Omega_alpha), so Chen and Allgower's
argument goes through unchanged: the candidate (the shifted plan, then u_s + K e) is
feasible and its cost bounds V_{k+1} <= V_k - l_k. The OCP is solved in the deviation
input v = u - u_s (``DeviationInputModel``: dx/dt = f(x, u_s + v), bounds shifted by u_s),
so that the solver's u'Ru term is this cost; everything the controller returns (plans,
applied inputs, guesses) is in the model's own input u.

The stability proof's inequality, checked along every run: in the nominal case the optimal
value falls from one sample to the next by at least the stage cost accrued in between,

    V(x_k) - V(x_{k+1}) >= l_k,

where l_k is the stage cost of the applied inputs measured as the OCP measures it:
h (u_j - u_s)'R(u_j - u_s) per interval plus the trapezoid rule (h / 2)(e_j'Q e_j + e_{j+1}'Q e_{j+1}) on the plant's
states at the grid points. ``RecedingHorizonResult.decrease_margins`` holds
V_k - V_{k+1} - l_k. It is not exactly >= 0: the OCP is a discretisation (RK4 with step h,
inputs held over h, the terminal inequality of the continuous-time design used on a
sampled-data tail), the plant integrates with RK45 to 1e-10, and IPOPT stops at its
tolerance. ``DECREASE_RTOL`` states the tolerance the tests allow, relative to V_k.

With an estimator (``run_receding_horizon(..., estimator=ExtendedKalmanFilter(...),
sensor=Sensor(...))``) every solve starts from the estimate; the inequality is then the
nominal one perturbed by the estimation error, and l_k is still measured on the plant's
true states.

Path constraints (``RecedingHorizonSettings.constraints``, e.g. an obstacle's distance
d(q, t) >= margin) hold in every solve at the nodes after the start and at their intermediate
points. The problem is posed on [0, T], but its time is a parameter of the NLP: the solve at
t_k passes t_start = t_k, so node j sees a moving obstacle where it is at t_k + j h. A plan
that does not keep them at its nodes (to ``CONSTRAINT_TOL``) counts as not feasible. With an
obstacle in the way the terminal set's argument is no longer the whole story (the shifted
candidate's feedback tail knows nothing of the obstacle), so the loop guarantees only what
each solve does: the plan keeps the margin at its points; the plant's motion between them is
measured afterwards (``clearance`` of ``t_dense``, ``x_dense``).

Every shape comes from the terminal design's model (any ``Model``: nx states, nu inputs).
``region_of_attraction`` maps, over a grid of rest states (q1, q2, 0, 0) of an arm (for more
joints: the first two joints on the grid, the others at the target's angles, all at rest),
whether the controller's problem is feasible there (the set from which the nominal closed loop is
guaranteed to converge); the grid runs in parallel processes, each point from the same
cold guess, so the map does not depend on the number of workers.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
import time
import uuid
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._cache import worker_cache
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
from robotmpc._random import RngLike
from robotmpc._validation import finite_vector as _vector
from robotmpc._validation import time_span, within_limit
from robotmpc.control.estimators import Estimator, Sensor
from robotmpc.control.loop import Decision, LoopOutcome, StepRecord, drive_loop
from robotmpc.control.plant import PlantLike
from robotmpc.control.terminal import TerminalIngredients
from robotmpc.errors import ConfigError
from robotmpc.models.base import BaseModelNames, Model, Variables, batched_call, inverse_dynamics
from robotmpc.models.bounds import Bounds
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.parametric import ParametricModel
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import GRID_TOL as _GRID_TOL
from robotmpc.ocp.problems import (
    ExactTerminal,
    FixedTimeProblem,
    StateConstraint,
    checked_constraints,
    grid_count,
    whole_multiple,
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
from robotmpc.ocp.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

__all__ = [
    "CONSTRAINT_TOL",
    "DECREASE_RTOL",
    "DeviationInputModel",
    "RecedingHorizonMpc",
    "RecedingHorizonResult",
    "RecedingHorizonSettings",
    "RecedingStep",
    "RegionOfAttraction",
    "constraints_hold",
    "region_of_attraction",
    "rest_to_rest_guess",
    "run_receding_horizon",
]

logger = logging.getLogger(__name__)

DECREASE_RTOL = 1e-3
"""Tolerance of the value decrease, relative to V_k: V_k - V_{k+1} - l_k >= -DECREASE_RTOL V_k.

Measured from the report's start (T = 3 s, h = 0.1 s, RK4, plant RK45 at 1e-10): the worst
margin is -2.4e-4 V_k with one RK4 step per interval, -2.3e-6 V_k with two, and >= 0 when
the plant is the OCP's own discretisation; the deficit is RK4's error against the plant.
"""

_LEVEL_RTOL = 1e-6  # x(T) counts as inside Omega_alpha up to IPOPT's constraint tolerance

CONSTRAINT_TOL = 1e-6
"""How far below its margin a plan's node may keep a path constraint and still count as
feasible, in the constraint's units (m for an obstacle distance): IPOPT's constraint tolerance."""


@dataclass(frozen=True, eq=False)
class DeviationInputModel(BaseModelNames):
    """A model with the input v = u - u_s in place of u: dx/dt = f(x, u_s + v).

    The receding-horizon OCP is posed on it, so that the solver's input penalty v'Rv is the
    deviation (u - u_s)'R(u - u_s) of the stage cost (see the module docstring). Names,
    units, joint count, start, target and guide expression are the base model's; the input
    bounds are the base's shifted by -u_s (v = 0 holds the base model still at x_f).

    Parameters
    ----------
    base: the model (nx states, nu inputs).
    offset: u_s, shape (nu,), in the base model's input units (N m for an arm).
    """

    base: Model
    offset: tuple[float, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.base, Model):
            raise ConfigError(f"`base` must be a Model, got {type(self.base).__name__}")
        object.__setattr__(self, "offset", _vector(self.offset, self.base.nu, "offset"))

    @functools.cached_property
    def ode(self) -> Any:
        """dx/dt = f(x, u_s + v) as a CasADi ``Function`` (x[nx], v[nu]) -> dx/dt[nx]."""
        x = ca.SX.sym("x", self.base.nx)
        v = ca.SX.sym("u", self.base.nu)
        xdot = self.base.ode(x, v + ca.DM(self.offset))
        return ca.Function("f", [x, v], [xdot], ["x", "u"], ["xdot"])

    @property
    def bounds(self) -> Bounds:
        """The base model's bounds with the input box shifted by -u_s."""
        return shifted_bounds(self.base.bounds, self.offset)

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Numeric dx/dt for x (nx,) or (n, nx) and v (nu,) or (n, nu)."""
        return batched_call(self.ode, x, u)

    def equilibrium_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """The deviation input that holds the base model at rest at x: its u minus u_s, (nu,)."""
        return np.asarray(self.base.equilibrium_input(x), dtype=float) - np.asarray(self.offset)

    def guide_expression(self, x: Any) -> Any | None:
        """The base model's guide expression (it depends on the state only)."""
        return self.base.guide_expression(x)


def shifted_bounds(bounds: Bounds, offset: ArrayLike) -> Bounds:
    """``bounds`` with the input box moved by -offset (nu,): u_min - offset <= v <= u_max - offset."""
    shift = np.asarray(offset, dtype=float)
    return Bounds(
        tuple(float(v) for v in np.asarray(bounds.u_min) - shift),
        tuple(float(v) for v in np.asarray(bounds.u_max) - shift),
        bounds.x_min,
        bounds.x_max,
    )


@dataclass(frozen=True, eq=False)
class RecedingHorizonSettings:
    """The receding-horizon controller.

    Parameters
    ----------
    terminal: the terminal ingredients (model, target x_f and its holding input u_s, Q, R,
        bounds, P, alpha); any steady state of the model, u_s = 0 or not (an arm held
        against gravity).
    horizon: the prediction horizon T, s; a multiple of h.
    h: the OCP interval, s.
    delta: the sampling interval, s; a multiple of h, at most T.
    integrator: the transcription's integrator.
    ipopt: IPOPT's options.
    constraints: path constraints of every solve (``StateConstraint``, e.g.
        ``robotmpc.ocp.obstacles.obstacle_constraint``), each taking the model's nx states;
        their time is absolute: the solve at t_k evaluates node j at t_k + j h, so a moving
        obstacle moves along the loop. A plan that violates them at a node counts as not
        feasible (the loop then applies the shifted candidate).
    """

    terminal: TerminalIngredients
    horizon: float = 3.0
    h: float = 0.1
    delta: float = 0.1
    integrator: Integrator = field(default_factory=RK4)
    ipopt: IpoptOptions = field(default_factory=IpoptOptions)
    constraints: tuple[StateConstraint, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.terminal, TerminalIngredients):
            raise ConfigError(
                f"`terminal` must be TerminalIngredients (design_terminal(...)), got {type(self.terminal).__name__}"
            )
        for name in ("horizon", "h", "delta"):
            object.__setattr__(self, name, time_span(getattr(self, name), name))
        ratio = self.horizon / self.h  # refused before any work
        within_limit(round(ratio) if math.isfinite(ratio) else ratio, "intervals", "horizon / h")
        if whole_multiple(self.horizon, self.h) is None:
            raise ConfigError(f"`horizon` = {self.horizon:g} s must be a multiple of `h` = {self.h:g} s")
        if whole_multiple(self.delta, self.h) is None:
            raise ConfigError(f"`delta` = {self.delta:g} s must be a multiple of `h` = {self.h:g} s")
        if self.delta > self.horizon * (1 + _GRID_TOL):
            raise ConfigError(f"`delta` must be at most the horizon {self.horizon:g} s, got {self.delta:g}")
        if not isinstance(self.integrator, Integrator):
            raise ConfigError(f"`integrator` must be an Integrator, got {type(self.integrator).__name__}")
        if isinstance(self.terminal.design.model, ParametricModel):
            raise ConfigError(
                "the receding horizon does not take a model with estimated parameters yet "
                "(offset-free and adaptive NMPC run with the shrinking horizon)"
            )
        object.__setattr__(
            self,
            "constraints",
            checked_constraints(self.constraints, self.model.nx, "RecedingHorizonSettings constraints"),
        )
        _check_target_clear(self.constraints, np.asarray(self.terminal.x_target, dtype=float))

    @property
    def N(self) -> int:
        """Intervals in the horizon, T / h."""
        return grid_count(self.horizon, self.h)

    @property
    def intervals_per_step(self) -> int:
        """delta / h."""
        return grid_count(self.delta, self.h)

    @property
    def model(self) -> Model:
        """The controller's model (the terminal design's)."""
        return self.terminal.design.model

    @property
    def input_offset(self) -> NDArray[np.float64]:
        """u_s, the input that holds the model at the target, shape (nu,) (N m for an arm)."""
        return np.asarray(self.terminal.u_target, dtype=float)

    def problem(self, x0: ArrayLike | None = None) -> FixedTimeProblem:
        """The OCP solved at every sample (over [0, T]; only x0 changes between samples).

        It is posed in the deviation input v = u - u_s (its model a ``DeviationInputModel``
        of the design's, its input bounds shifted by -u_s), so its input penalty is
        (u - u_s)'R(u - u_s); ``RecedingHorizonMpc.plan`` converts to and from u.
        ``x0`` defaults to the model's start, else its target (the solver takes the state
        at every solve).
        """
        design = self.terminal.design
        model = design.model
        if x0 is None:
            x0 = model.default_start if model.default_start is not None else design.x_target
        offset = tuple(float(v) for v in self.input_offset)
        return FixedTimeProblem(
            model=DeviationInputModel(model, offset),
            x0=tuple(np.asarray(x0, dtype=float)),
            x_target=design.x_target,
            tf=self.horizon,
            N=self.N,
            R=design.R,
            terminal=self.terminal.terminal_cost,
            bounds=shifted_bounds(design.bounds, offset),
            Q=design.Q,
            terminal_set=self.terminal.terminal_set,
            constraints=self.constraints,
        )

    def deviation_guess(self, guess: InitialGuess | OcpResult | None) -> InitialGuess | OcpResult | None:
        """A guess in u (an ``InitialGuess``) moved to the OCP's input v = u - u_s.

        An ``OcpResult`` passes unchanged: the solver warm-starts from its own decision
        vector (in v for results of this controller's problem); None stays None.
        """
        if isinstance(guess, InitialGuess):
            u = np.asarray(guess.u, dtype=float) - self.input_offset
            return dataclasses.replace(guess, u=u)
        return guess

    def stage_cost(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> float:
        """The OCP's stage cost of inputs u (n, nu) held over h from the states x (n+1, nx):
        h sum (u_j - u_s)'R(u_j - u_s) plus the trapezoid of (x - x_f)'Q(x - x_f)."""
        design = self.terminal.design
        e = x - np.asarray(design.x_target)
        du = np.asarray(u, dtype=float) - self.input_offset
        nodes = np.einsum("ki,ij,kj->k", e, design.Q_matrix, e)
        inputs = np.einsum("ki,ij,kj->", du, design.R_matrix, du)
        return float(self.h * inputs + self.h * (np.sum(nodes) - 0.5 * (nodes[0] + nodes[-1])))


def _check_target_clear(constraints: tuple[StateConstraint, ...], x_target: NDArray[np.float64]) -> None:
    """A ``ConfigError`` when a constraint's row that does not depend on time (a static
    obstacle) fails at the target x_f: the loop regulates there, so no plan could end near it."""
    for c in constraints:
        moving = np.zeros(c.size, dtype=bool)
        rows, _ = c.function.sparsity_jac(1, 0).get_triplet()
        moving[np.asarray(rows, dtype=int)] = True
        values = np.asarray(c.function(x_target, 0.0), dtype=float).ravel()
        for i in np.flatnonzero(~moving & (values < np.asarray(c.margins) - CONSTRAINT_TOL)):
            raise ConfigError(
                f"RecedingHorizonSettings `constraints`: the target keeps {values[i]:.4g} from `{c.names[i]}`, "
                f"less than its margin {c.margins[i]:g} (a static obstacle at the target: no plan can end there)"
            )


def constraints_hold(constraints: Sequence[StateConstraint], t: ArrayLike, x: ArrayLike) -> bool:
    """True when every constraint holds, c(x_j, t_j) >= margin - ``CONSTRAINT_TOL``, at the
    nodes j >= 1 of a plan (states x (N+1, nx) at the absolute times t (N+1,), s); node 0 is the
    measured state, which no solve can move."""
    times = np.asarray(t, dtype=float).ravel()
    states = np.atleast_2d(np.asarray(x, dtype=float))
    for c in constraints:
        lower = np.asarray(c.margins) - CONSTRAINT_TOL
        for tj, xj in zip(times[1:], states[1:], strict=True):
            if np.any(np.asarray(c.function(xj, tj), dtype=float).ravel() < lower):
                return False
    return True


def _solve_in_u(
    solver: OcpSolver,
    settings: RecedingHorizonSettings,
    x: ArrayLike,
    guess: InitialGuess | OcpResult | None,
    t: float = 0.0,
) -> OcpResult:
    """Solve the deviation-input OCP from x at the absolute time t (s) with a guess in u; the
    result's inputs in u, its times t + j h."""
    result = solver.solve(x, initial_guess=settings.deviation_guess(guess), t_start=t)
    return dataclasses.replace(result, u=result.u + settings.input_offset)


def _joint_count(model: Model, what: str) -> int:
    """The model's joint count nq; a ``ConfigError`` naming ``what`` for a non-arm model."""
    nq = model.nq
    if nq is None or 2 * nq != model.nx:
        raise ConfigError(
            f"{what} needs an arm (state [q, dq] with nq joints); model `{model.name}` is none (nq = {nq})"
        )
    return int(nq)


def rest_to_rest_guess(settings: RecedingHorizonSettings, x0: ArrayLike) -> InitialGuess:
    """A dynamically consistent guess from the rest state x0 to the target over the horizon.

    For an arm (``model.nq`` joints, x = [q, dq]; ``ConfigError`` for other models): the
    angles follow the smoothstep q0 + (q_f - q0)(3 s^2 - 2 s^3), s = t / T, with its
    velocities; the inputs are the inverse dynamics along it at the interval starts (the
    model's ``inverse`` when it has one, as the two-link arm does, else a Gauss-Newton solve
    of f(x, u) = (dq, ddq) on ``model.ode``), clipped to the bounds. x0's velocities are kept
    in the first state only.
    """
    design = settings.terminal.design
    model = design.model
    nq = _joint_count(model, "`rest_to_rest_guess`")
    start = np.asarray(_vector(x0, model.nx, "x0"))
    target = np.asarray(design.x_target)
    T, N = settings.horizon, settings.N
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    dq_total = (target - start)[None, :nq]
    q = start[None, :nq] + dq_total * (3 * s**2 - 2 * s**3)
    dq = dq_total * (6 * s - 6 * s**2) / T
    ddq = dq_total * (6 - 12 * s) / T**2
    x = np.hstack([q, dq])
    x[0] = start
    u = inverse_dynamics(model, x[:N], ddq[:N])
    u_min, u_max = design.bounds.u_arrays()
    return InitialGuess(x=x, u=np.clip(u, u_min, u_max))


class RecedingHorizonMpc:
    """The controller: one OCP solver, built once, and the warm-start rules.

    It holds no run state: ``run_receding_horizon`` owns the loop.
    """

    def __init__(self, settings: RecedingHorizonSettings) -> None:
        self.settings = settings
        self.solver = OcpSolver(settings.problem(), MultipleShooting(settings.integrator), settings.ipopt)
        self.build_time_s = self.solver.build_time_s
        self._step = settings.integrator.step_function(settings.model.ode, settings.h)
        self._open_loop: OcpSolver | None = None

    def plan(self, x: ArrayLike, guess: InitialGuess | OcpResult | None = None, t: float = 0.0) -> OcpResult:
        """Solve from the state x (nx,) at the absolute time t (s: the path constraints see
        node j at t + j h, and the plan's ``t`` starts there); ``guess`` None is the solver's
        cold guess.

        ``guess`` is in the model's input u (an ``InitialGuess``), or an ``OcpResult`` of this
        controller (warm start from its decision vector). The plan's ``u`` (N, nu) is in u;
        its ``cost``, ``stage_cost`` and ``terminal_cost`` are the OCP's (the input part
        h (u - u_s)'R(u - u_s)), so ``cost`` is the value V of the stability argument.
        """
        return _solve_in_u(self.solver, self.settings, x, guess, t)

    def feasible_plan(self, result: OcpResult) -> bool:
        """True for a successful solve whose end state lies in Omega_alpha (to 1e-6 relative)
        and whose nodes keep the path constraints (``constraints_hold`` at the plan's times)."""
        ing = self.settings.terminal
        if not (result.success and float(ing.level(result.x[-1])) <= ing.alpha * (1 + _LEVEL_RTOL)):
            return False
        return constraints_hold(self.settings.constraints, result.t, result.x)

    def tail(self, x: NDArray[np.float64], count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``count`` intervals of the linear feedback from x: states (count+1, nx), inputs (count, nu)."""
        ing = self.settings.terminal
        u_min, u_max = ing.design.bounds.u_arrays()
        states, inputs = [np.asarray(x, dtype=float)], []
        for _ in range(count):
            u = np.clip(ing.feedback(states[-1]), u_min, u_max)
            inputs.append(u)
            states.append(np.asarray(self._step(states[-1], u), dtype=float).ravel())
        return np.array(states), np.array(inputs).reshape(count, self.settings.model.nu)

    def shifted_guess(self, previous: OcpResult | InitialGuess, x: NDArray[np.float64]) -> InitialGuess:
        """The previous plan shifted by one sample, extended by the linear feedback, from x."""
        m = self.settings.intervals_per_step
        tail_x, tail_u = self.tail(previous.x[-1], m)
        states = np.vstack([previous.x[m:], tail_x[1:]])
        states[0] = x
        return InitialGuess(x=states, u=np.vstack([previous.u[m:], tail_u]))

    def open_loop_guess(self, x: ArrayLike) -> InitialGuess | None:
        """The exact-terminal (rest-to-rest) solution over the same horizon, as a guess.

        Its solver is built on first use; None when that problem fails too.
        """
        if self._open_loop is None:
            s = self.settings
            exact = FixedTimeProblem(
                model=s.model,
                x_target=s.terminal.design.x_target,
                tf=s.horizon,
                N=s.N,
                R=s.terminal.design.R,
                terminal=ExactTerminal(),
                bounds=s.terminal.design.bounds,
            )
            self._open_loop = OcpSolver(exact, MultipleShooting(s.integrator), s.ipopt)
        result = self._open_loop.solve(x)
        return InitialGuess(x=result.x, u=result.u) if result.success else None


@dataclass(frozen=True)
class RecedingStep(StepRecord):
    """One sample of the loop.

    ``value`` is the optimal value V_k (NaN when no feasible plan was found); ``retried`` says
    the solve needed a second guess; ``applied_candidate`` that no solve succeeded and the
    plant received the previous plan's shifted candidate instead.
    """

    value: float
    terminal_level: float
    retried: bool
    applied_candidate: bool


@dataclass(frozen=True, eq=False)
class RecedingHorizonResult(LoopOutcome):
    """A receding-horizon closed loop.

    Attributes
    ----------
    settings: the controller's settings.
    t: the OCP grid 0, h, ..., n h, shape (n+1,), s; x the plant's states there, (n+1, nx).
    u: the applied inputs, (n, nu), u[j] held on [t[j], t[j+1]).
    t_samples: sampling times, (K,); values the optimal values V_k there, (K,).
    stage_costs: l_k, the stage cost accrued over each sample as the OCP measures it, (K,).
    decrease_margins: V_k - V_{k+1} - l_k, (K-1,); >= 0 in exact arithmetic (see the module).
    levels: (x - x_f)'P(x - x_f) of the plant's state at the samples, (K,).
    entered_index: the first sample inside Omega_alpha (None if never).
    steps: per-sample solver records.
    plant_ok, plant_message: the plant integration's outcome.
    y: the measurements at the samples, (K, nx); x_hat the estimates every solve started
        from, (K, nx) (both the plant's state without sensor noise and estimator).
    t_dense, x_dense: the plant's true trajectory between the grid points, (n_dense,) s and
        (n_dense, nx) (what ``robotmpc.ocp.obstacles.clearance`` measures); None when not kept.

    ``repr`` is one line (model, status, steps, failures, horizon, entry into Omega_alpha, the
    largest final error, shapes); ``summary()`` a short table with units; ``to_csv`` and
    ``to_parquet`` write the run (one row per OCP grid point, the per-sample records on the
    sampling rows).
    """

    settings: RecedingHorizonSettings
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    t_samples: NDArray[np.float64]
    values: NDArray[np.float64]
    stage_costs: NDArray[np.float64]
    decrease_margins: NDArray[np.float64]
    levels: NDArray[np.float64]
    entered_index: int | None
    steps: tuple[RecedingStep, ...]
    plans: tuple[OcpResult, ...] = field(repr=False)
    plant_ok: bool = True
    plant_message: str = ""
    y: NDArray[np.float64] | None = field(default=None, repr=False)
    x_hat: NDArray[np.float64] | None = field(default=None, repr=False)
    t_dense: NDArray[np.float64] | None = field(default=None, repr=False)
    x_dense: NDArray[np.float64] | None = field(default=None, repr=False)

    @property
    def entered_time(self) -> float | None:
        """The first sampling time at which the state is in Omega_alpha, s (None if never)."""
        return None if self.entered_index is None else float(self.t_samples[self.entered_index])

    @property
    def stays_inside(self) -> bool:
        """True when the state, once in Omega_alpha, is in it at every later sample."""
        if self.entered_index is None:
            return False
        return bool(np.all(self.levels[self.entered_index :] <= self.settings.terminal.alpha))

    @property
    def relative_margins(self) -> NDArray[np.float64]:
        """decrease_margins / V_k, (K-1,)."""
        return self.decrease_margins / self.values[:-1]

    @property
    def worst_margin(self) -> float:
        """The smallest V_k - V_{k+1} - l_k (NaN for fewer than two samples)."""
        return float(np.min(self.decrease_margins)) if self.decrease_margins.size else math.nan

    @property
    def worst_relative_margin(self) -> float:
        """The smallest (V_k - V_{k+1} - l_k) / V_k."""
        return float(np.min(self.relative_margins)) if self.decrease_margins.size else math.nan

    @property
    def value_decreasing(self) -> bool:
        """True when every margin is >= -DECREASE_RTOL V_k (and every solve succeeded)."""
        return self.failures == 0 and bool(np.all(self.relative_margins >= -DECREASE_RTOL))

    @property
    def error_final(self) -> NDArray[np.float64]:
        """x(end) - x_f, signed, (nx,)."""
        return self.x_final - np.asarray(self.settings.terminal.x_target)

    def __repr__(self) -> str:
        s = self.settings
        entered = self.entered_time
        items = [
            f"model={s.model.name!r}",
            f"status={self.outcome}",
            f"steps={len(self.steps)}",
            f"failures={self.failures}",
            f"horizon={number(s.horizon)} s",
            f"delta={number(s.delta)} s",
            f"entered={'never' if entered is None else number(entered) + ' s'}",
            f"error_final_max={error_number(abs_max(self.error_final))}",
            f"x {shape_text(self.x)}",
            f"u {shape_text(self.u)}",
        ]
        return record_repr(type(self).__name__, items)

    def summary(self) -> str:
        """A short text: the outcome, the key figures with units, and per state its start,
        end and final error, per input its range."""
        s = self.settings
        times = np.array([step.solve_time_s for step in self.steps])
        entered = self.entered_time
        head = f"{type(self).__name__} of model {s.model.name!r}: {self.outcome}"
        if not self.plant_ok:
            head += f" ({self.plant_message})"
        figures = [
            ("duration", number(float(self.t[-1]) if self.t.size else None), "s"),
            ("horizon T", number(s.horizon), "s"),
            ("OCP interval h", number(s.h), "s"),
            ("sampling interval delta", number(s.delta), "s"),
            ("terminal level alpha", number(s.terminal.alpha), ""),
            ("steps", number(len(self.steps)), ""),
            ("failed samples", number(self.failures), ""),
            (
                "entered Omega_alpha at",
                "never" if entered is None else number(entered),
                "" if entered is None else "s",
            ),
            ("stays inside", number(self.stays_inside), ""),
            (
                "worst decrease margin / V_k",
                number(self.worst_relative_margin, 3),
                f"(allowed >= -{DECREASE_RTOL:g})",
            ),
            ("max |x(end) - x_target|", error_number(abs_max(self.error_final)), "(state units)"),
            ("solve time, median", number(float(np.median(times)) if times.size else None, 3), "s"),
            ("solve time, max", number(float(np.max(times)) if times.size else None, 3), "s"),
        ]
        names = self.variables
        return "\n".join(
            [
                head,
                text_table(("quantity", "value", "unit"), figures),
                state_table(names, self.x[0], self.x[-1], self.error_final),
                input_table(names, self.u),
            ]
        )

    def _columns(self) -> list[Column]:
        """One row per OCP grid point: t, the plant's states, the applied inputs (NaN at the
        last point); on the sampling rows the sample's value, stage cost, decrease margin,
        level and solver record (NaN or empty on the other rows)."""
        names, h = self.variables, self.settings.h
        rows = max(self.x.shape[0], self.u.shape[0] + 1)
        t = np.concatenate([self.t, h * np.arange(self.t.shape[0], rows)])[:rows]
        steps = self.steps

        def at_samples(values: Sequence[Any], kind: Kind = "float") -> Any:
            return sample_rows(self.t_samples, h, rows, values, kind)

        def sample_column(
            name: str, values: Sequence[Any], kind: Kind, description: str, unit: str = ""
        ) -> Column:
            return Column(name, unit, at_samples(values, kind), kind, description)

        columns = [Column("t", "s", t, description="time")]
        columns += state_columns(names, self.x, rows, what="plant state")
        columns += input_columns(names, self.u, rows, what="applied input")
        columns += [
            sample_column("sample", list(range(len(steps))), "int", "sample index k"),
            sample_column("value", list(self.values), "float", "optimal value V_k (NaN: no feasible plan)"),
            sample_column(
                "stage_cost", list(self.stage_costs), "float", "stage cost l_k accrued until the next sample"
            ),
            sample_column("decrease_margin", list(self.decrease_margins), "float", "V_k - V_k+1 - l_k"),
            sample_column("level", list(self.levels), "float", "(x - x_f)'P(x - x_f) of the plant's state"),
        ]
        if self.x_hat is not None:
            estimates = np.asarray(self.x_hat, dtype=float).reshape(-1, names.nx)
            columns += [
                sample_column(f"{name}_estimate", list(estimates[:, i]), "float", f"estimated {name}", unit)
                for i, (name, unit) in enumerate(zip(names.x_names, names.x_units, strict=True))
            ]
        columns += [
            sample_column("status", [st.status.value for st in steps], "str", "the solve's outcome"),
            sample_column("solver_status", [st.solver_status for st in steps], "str", "the solver's status"),
            sample_column("iterations", [st.iterations for st in steps], "int", "solver iterations"),
            sample_column(
                "solve_time",
                [st.solve_time_s for st in steps],
                "float",
                "wall time of the sample's solves",
                "s",
            ),
            sample_column(
                "terminal_level",
                [st.terminal_level for st in steps],
                "float",
                "level of the plan's end state",
            ),
            sample_column("retried", [st.retried for st in steps], "bool", "the solve needed a second guess"),
            sample_column(
                "applied_candidate",
                [st.applied_candidate for st in steps],
                "bool",
                "the shifted candidate was applied",
            ),
        ]
        return columns

    def _metadata(self) -> dict[str, Any]:
        arrays = (
            "t_samples",
            "values",
            "stage_costs",
            "decrease_margins",
            "levels",
            "t",
            "x",
            "u",
            "x_hat",
            "step_records",
        )
        record = {k: v for k, v in self.to_dict().items() if k not in arrays}
        return {"record": type(self).__name__, "model": self.settings.model.name, **record}

    def to_csv(self, path: str | os.PathLike[str]) -> Path:
        """Write the run as CSV, one row per OCP grid point: ``t [s]``; the plant's states by
        name with unit (``q1 [rad]``, ...); the applied inputs (``u1 [N m]``), ``nan`` at the
        last point; then, on the rows of the sampling times and ``nan`` or empty on the
        others: ``sample``, ``value`` (V_k), ``stage_cost`` (l_k), ``decrease_margin``
        (V_k - V_k+1 - l_k, ``nan`` at the last sample), ``level``, the estimates
        ``q1_estimate [rad]`` ... (the state each solve started from), ``status``,
        ``solver_status``, ``iterations``, ``solve_time [s]``, ``terminal_level``,
        ``retried``, ``applied_candidate``. Written atomically; returns the path.
        ``ConfigError`` for a path that cannot be a ``.csv`` file, ``OutputError`` when
        writing fails."""
        return write_csv(path, self._columns(), "the receding-horizon run")

    def to_parquet(self, path: str | os.PathLike[str]) -> Path:
        """Write the run as Parquet: the columns and rows of ``to_csv`` (nulls where the CSV
        has empty cells), each field's metadata with its ``name``, ``unit`` and
        ``description``, the schema's metadata ``robotmpc`` the run's scalars as JSON."""
        return write_parquet(path, self._columns(), self._metadata(), "the receding-horizon run")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record."""
        times = np.array([step.solve_time_s for step in self.steps])
        return {
            "horizon": self.settings.horizon,
            "h": self.settings.h,
            "delta": self.settings.delta,
            "alpha": self.settings.terminal.alpha,
            "steps": len(self.steps),
            "failures": self.failures,
            "entered_time": self.entered_time,
            "stays_inside": self.stays_inside,
            "worst_margin": self.worst_margin,
            "worst_relative_margin": self.worst_relative_margin,
            "decrease_rtol": DECREASE_RTOL,
            "value_decreasing": self.value_decreasing,
            "x_final": self.x_final.tolist(),
            "error_final": (self.x_final - self.settings.terminal.x_target).tolist(),
            "u_target": self.settings.input_offset.tolist(),
            "solve_time_s": {
                "median": float(np.median(times)) if times.size else None,
                "max": float(np.max(times)) if times.size else None,
                "total": float(np.sum(times)),
            },
            "plant_ok": self.plant_ok,
            "t_samples": self.t_samples.tolist(),
            "values": self.values.tolist(),
            "stage_costs": self.stage_costs.tolist(),
            "decrease_margins": self.decrease_margins.tolist(),
            "levels": self.levels.tolist(),
            "t": self.t.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "x_hat": None if self.x_hat is None else self.x_hat.tolist(),
            "step_records": [
                {
                    "t": s.t,
                    "status": s.status.value,
                    "iterations": s.iterations,
                    "solve_time_s": s.solve_time_s,
                    "value": s.value,
                    "terminal_level": s.terminal_level,
                    "retried": s.retried,
                    "applied_candidate": s.applied_candidate,
                }
                for s in self.steps
            ],
        }


def run_receding_horizon(
    controller: RecedingHorizonMpc,
    plant: PlantLike,
    x0: ArrayLike | None = None,
    *,
    duration: float = 5.0,
    initial_guess: InitialGuess | OcpResult | None = None,
    estimator: Estimator | None = None,
    sensor: Sensor | None = None,
    rng: RngLike = None,
    on_step: Callable[[RecedingStep], None] | None = None,
) -> RecedingHorizonResult:
    """Run the receding-horizon loop from x0 (nx,) for ``duration`` s.

    By default the controller sees the plant's state (nominal state feedback, the case of the
    stability argument); with ``sensor`` and ``estimator`` it plans from the estimate.

    Parameters
    ----------
    controller: the controller (its solver is reused across samples and runs).
    plant: the simulated system, any ``PlantLike`` (its model may differ from the controller's,
        not its shapes).
    x0: the initial state; None for the controller's model's default start.
    duration: how long to regulate, s (rounded up to whole samples).
    initial_guess: the first solve's guess; None tries the solver's cold guess, then the
        exact-terminal (rest-to-rest) solution over the horizon.
    estimator: turns measurements into the state the OCP starts from (default: the
        measurement itself), e.g. an ``ExtendedKalmanFilter`` on the controller's model; it
        is told the inputs commanded since the previous sample.
    sensor: the measurement noise (default: none).
    rng: seed of the sensor and plant noise (SPEC 7); the same seed, the same run.
    on_step: called after every sample.

    A solve that fails from the shifted guess is retried cold; if that fails too, the plant
    receives the previous plan's shifted candidate (the proof's feasible sequence) and the
    step counts as failed.
    """
    s = controller.settings
    model = s.model
    if x0 is None:
        if model.default_start is None:
            raise ConfigError(f"`x0` is required: model `{model.name}` has no default start")
        x0 = model.default_start
    x = np.asarray(_vector(x0, model.nx, "x0"))
    plant_shape = (getattr(plant, "nx", model.nx), getattr(plant, "nu", model.nu))
    if plant_shape != (model.nx, model.nu):
        raise ConfigError(
            f"`plant` has {plant_shape[0]} states and {plant_shape[1]} inputs; the controller's model "
            f"has {model.nx} and {model.nu}"
        )
    total = time_span(duration, "duration")
    samples = max(1, math.ceil(total / s.delta - _GRID_TOL))
    within_limit(samples, "steps", "duration / delta")
    policy = _RecedingPolicy(controller, initial_guess)
    trace = drive_loop(
        policy,
        plant,
        x,
        samples=samples,
        h=s.h,
        delta=s.delta,
        nu=model.nu,
        estimator=estimator,
        sensor=sensor,
        rng=rng,
        on_step=on_step,
    )
    steps = tuple(d.record for d in trace.decisions)
    values = np.array([step.value for step in steps])
    stage_costs = np.array(
        [s.stage_cost(xs, d.segment) for xs, d in zip(trace.sample_states, trace.decisions, strict=True)]
    )
    margins = values[:-1] - values[1:] - stage_costs[:-1]
    levels = np.array([float(s.terminal.level(xs[0])) for xs in trace.sample_states])
    inside = np.flatnonzero(levels <= s.terminal.alpha)
    return RecedingHorizonResult(
        settings=s,
        t=s.h * np.arange(trace.x.shape[0], dtype=float),
        x=trace.x,
        u=trace.u,
        t_samples=trace.t_samples,
        values=values,
        stage_costs=stage_costs,
        decrease_margins=margins,
        levels=levels,
        entered_index=int(inside[0]) if inside.size else None,
        steps=steps,
        plans=tuple(d.plan for d in trace.decisions),
        plant_ok=trace.plant_ok,
        plant_message=trace.plant_message,
        y=trace.y,
        x_hat=trace.x_hat,
        t_dense=trace.t_dense,
        x_dense=trace.x_dense,
    )


class _RecedingPolicy:
    """The receding horizon's step: solve from the shifted previous plan; retry cold (or from
    the rest-to-rest guess at the first sample); when no feasible plan is found, apply the
    previous plan's shifted candidate (the proof's feasible sequence)."""

    def __init__(
        self, controller: RecedingHorizonMpc, initial_guess: InitialGuess | OcpResult | None
    ) -> None:
        self.controller = controller
        self.initial_guess = initial_guess
        self.previous: OcpResult | None = None
        self.candidate: InitialGuess | None = None

    def decide(
        self, k: int, t: float, x_hat: NDArray[np.float64], theta: NDArray[np.float64] | None = None
    ) -> Decision:
        if theta is not None:
            raise ConfigError("the receding horizon takes no estimator of model parameters")
        controller, s = self.controller, self.controller.settings
        ing, m = s.terminal, s.intervals_per_step
        started = time.perf_counter()
        guess = self.candidate if self.previous is not None else self.initial_guess
        plan = controller.plan(x_hat, guess, t)
        retried = not controller.feasible_plan(plan)
        if retried:
            first = self.previous is None and self.initial_guess is None
            logger.info("sample %d: solve failed (%s), retrying", k, plan.solver_status)
            plan = controller.plan(x_hat, controller.open_loop_guess(x_hat) if first else None, t)
        feasible = controller.feasible_plan(plan)
        if feasible:
            segment = plan.u[:m]
            self.previous = plan
        elif self.candidate is not None:
            logger.warning("sample %d at t = %.3f s: no feasible plan, applying the shifted candidate", k, t)
            segment = self.candidate.u[:m]
        else:
            logger.warning("sample %d at t = %.3f s: no feasible plan from the start state", k, t)
            segment = np.clip(plan.u[:m], *ing.design.bounds.u_arrays())
        record = RecedingStep(
            index=k,
            t=t,
            status=plan.status if feasible or not plan.success else SolveStatus.INFEASIBLE,
            solver_status=plan.solver_status,
            iterations=plan.iterations,
            solve_time_s=time.perf_counter() - started,
            value=plan.cost if feasible else math.nan,
            terminal_level=float(ing.level(plan.x[-1])),
            retried=retried,
            applied_candidate=not feasible and self.candidate is not None,
        )
        return Decision(plan, segment, record)

    def advance(self, decision: Decision, x_next: NDArray[np.float64]) -> None:
        """The next sample's guess: this plan (or, after a failure, the candidate) shifted."""
        if math.isfinite(decision.record.value):
            self.candidate = self.controller.shifted_guess(decision.plan, x_next)
        elif self.candidate is not None:
            self.candidate = self.controller.shifted_guess(self.candidate, x_next)


# -- region of attraction ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RegionOfAttraction:
    """Feasibility of the controller's problem over a grid of rest states of an arm: joints 1
    and 2 at the grid's angles q1, q2 (rad), every velocity zero.

    For an arm of more joints the grid moves the first two joints; the others stay at the
    target's angles, every velocity zero.

    Attributes
    ----------
    q1: grid of q1, (n1,), rad; q2: grid of q2, (n2,), rad.
    feasible: (n2, n1) bool, [i, j] for (q1[j], q2[i]): the OCP with horizon T was solved
        and its end state lies in Omega_alpha.
    values: optimal values V_T (NaN where not feasible), (n2, n1).
    status: the last solve's outcome per point, (n2, n1) of ``SolveStatus`` values
        (``infeasible``: IPOPT declared it; ``max_iterations``: stopped without a verdict).
    iterations: IPOPT iterations of the last solve, (n2, n1).
    horizon: T, s; alpha the terminal level.
    wall_time_s: wall time of the whole map; workers the processes used.
    """

    q1: NDArray[np.float64]
    q2: NDArray[np.float64]
    feasible: NDArray[np.bool_]
    values: NDArray[np.float64]
    status: NDArray[np.str_]
    iterations: NDArray[np.int64]
    horizon: float
    alpha: float
    wall_time_s: float
    workers: int
    variables: Variables = field(default_factory=lambda: Variables.of(arm_model(ArmParameters.benchmark())))
    """The model's state and input names and units (for the map's axes)."""

    @property
    def count(self) -> int:
        """Feasible grid points."""
        return int(np.sum(self.feasible))

    @property
    def size(self) -> int:
        return int(self.feasible.size)

    def to_dict(self) -> dict[str, Any]:
        return {
            "q1": self.q1.tolist(),
            "q2": self.q2.tolist(),
            "feasible": self.feasible.tolist(),
            "values": [[None if math.isnan(v) else v for v in row] for row in self.values.tolist()],
            "status": self.status.tolist(),
            "count": self.count,
            "size": self.size,
            "horizon": self.horizon,
            "alpha": self.alpha,
            "wall_time_s": self.wall_time_s,
            "workers": self.workers,
        }


ROA_IPOPT = IpoptOptions(max_iter=200)
"""IPOPT's options for the map: points that need more iterations count as not found."""

_Outcome = tuple[bool, float, str, int]


@dataclass(frozen=True, eq=False)
class _MapJob:
    """What every point of one map shares; ``key`` names the map in the workers' solver cache
    (one solver per worker and map, built on its first point; CasADi objects stay local)."""

    key: str
    settings: RecedingHorizonSettings
    ipopt: IpoptOptions

    def solver(self) -> OcpSolver:
        s = self.settings
        solver, _ = worker_cache("region-of-attraction", 2).get(
            self.key, lambda: OcpSolver(s.problem(), MultipleShooting(s.integrator), self.ipopt)
        )
        return solver


def _rest_state(target: NDArray[np.float64], q1: float, q2: float) -> NDArray[np.float64]:
    """The rest state with joints 1 and 2 at q1, q2, the others at the target's angles."""
    x = np.zeros_like(target)
    nq = target.shape[0] // 2
    x[:nq] = target[:nq]
    x[0], x[1] = q1, q2
    return x


def _roa_point(job: _MapJob, task: tuple[float, float, NDArray[np.float64], float]) -> _Outcome:
    q1, q2, p_matrix, alpha = task
    solver = job.solver()
    settings = job.settings
    x0 = _rest_state(np.asarray(settings.terminal.design.x_target), q1, q2)
    result = _solve_in_u(solver, settings, x0, rest_to_rest_guess(settings, x0))
    e = result.x[-1] - np.asarray(solver.problem.x_target)
    feasible = result.success and float(e @ p_matrix @ e) <= alpha * (1 + _LEVEL_RTOL)
    feasible = feasible and constraints_hold(settings.constraints, result.t, result.x)
    return feasible, result.cost if feasible else math.nan, result.status.value, result.iterations


def region_of_attraction(
    settings: RecedingHorizonSettings,
    q1: Sequence[float] | NDArray[np.float64],
    q2: Sequence[float] | NDArray[np.float64],
    *,
    workers: int | None = None,
    ipopt: IpoptOptions | None = None,
) -> RegionOfAttraction:
    """For every rest state (q1[j], q2[i], 0, 0): is the controller's problem feasible?

    The model must be an arm of at least two joints (``ConfigError`` otherwise); with more,
    joints 3.. stay at the target's angles. Every point is solved from ``rest_to_rest_guess`` (a smoothstep path to the target with
    its inverse-dynamics torques), which depends only on the point, so the map does not
    depend on the order of the points or the number of ``workers`` (default
    ``os.cpu_count()``; 1 runs in this process). A local solver can miss a feasible point
    (near the boundary, and where gravity makes the start hard, IPOPT may stop or declare
    infeasibility): the map is an inner estimate of the feasible set.

    ``ipopt`` defaults to ``ROA_IPOPT`` (at most 200 iterations per point).
    """
    if _joint_count(settings.model, "`region_of_attraction`") < 2:
        raise ConfigError(
            f"`region_of_attraction` maps a grid over two joints; model `{settings.model.name}` has one"
        )
    q1_grid = np.asarray(q1, dtype=float).ravel()
    q2_grid = np.asarray(q2, dtype=float).ravel()
    for name, grid in (("q1", q1_grid), ("q2", q2_grid)):
        if grid.size < 1 or not np.all(np.isfinite(grid)):
            raise ConfigError(f"`{name}` must be a non-empty sequence of finite angles (rad)")
    count = (os.cpu_count() or 1) if workers is None else workers
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ConfigError(f"`workers` must be an integer >= 1 or None, got {workers!r}")
    options = ipopt or ROA_IPOPT
    p_matrix = settings.terminal.P
    alpha = settings.terminal.alpha
    n2, n1 = q2_grid.size, q1_grid.size
    tasks = [(float(q1_grid[j]), float(q2_grid[i]), p_matrix, alpha) for i in range(n2) for j in range(n1)]
    count = min(count, len(tasks))
    started = time.perf_counter()
    job = _MapJob(uuid.uuid4().hex, settings, options)
    point = functools.partial(_roa_point, job)
    if count == 1:
        try:
            outcomes = [point(task) for task in tasks]
        finally:
            worker_cache("region-of-attraction", 2).discard(job.key)  # this process keeps nothing
    else:
        with ProcessPoolExecutor(max_workers=count) as pool:
            outcomes = list(pool.map(point, tasks, chunksize=max(1, len(tasks) // (4 * count))))
    shape = (n2, n1)
    return RegionOfAttraction(
        q1=q1_grid,
        q2=q2_grid,
        feasible=np.array([o[0] for o in outcomes], dtype=bool).reshape(shape),
        values=np.array([o[1] for o in outcomes], dtype=float).reshape(shape),
        status=np.array([o[2] for o in outcomes]).reshape(shape),
        iterations=np.array([o[3] for o in outcomes], dtype=np.int64).reshape(shape),
        horizon=settings.horizon,
        alpha=alpha,
        wall_time_s=time.perf_counter() - started,
        workers=count,
        variables=Variables.of(settings.model),
    )
