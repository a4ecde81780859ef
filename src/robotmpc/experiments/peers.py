"""Peers of robotmpc's controllers for ``robotmpc bench``: other people's ways of solving the
same closed loop, timed per step in the same run.

- ``OptiBaseline`` -- a plain CasADi ``Opti`` + IPOPT script as a typical user writes it (one
  Opti per horizon length, built before the loop; RK4 multiple shooting written out on the
  controller model's ODE; IPOPT's defaults but printing; the shifted previous solution as the
  guess). The bench's ``baseline`` mode, to which every ratio refers.
- ``CrocoddylBoxFddp`` -- crocoddyl's box-constrained feasibility-driven DDP
  (``SolverBoxFDDP``) on the same horizon, step, cost and input bounds (crocoddyl bounds
  inputs only: the velocity bounds are not posed), with the arm's URDF loaded by Pinocchio
  and the same locked joints; one shooting problem per horizon length, built before the
  loop, warm-started from the shifted previous solution. Optional: ``pip install
  'robotmpc[peers]'``; without it the peer reports "not installed".

Every peer plans from the same estimates and its inputs drive the same plant as the modes.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc.control.plant import Plant
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.models.base import Model

__all__ = [
    "CROCODDYL_REQUIREMENT",
    "CrocoddylBoxFddp",
    "OptiBaseline",
    "PeerOutcome",
    "missing_modules",
]

CROCODDYL_REQUIREMENT = "crocoddyl>=3.2.1,<4"
"""The ``robotmpc[peers]`` requirement (crocoddyl brings Pinocchio and pins example-robot-data)."""

Vector = NDArray[np.float64]
PeerOutcome = tuple[list[float], Vector, float]
"""(per-step solve times in s, final true state, wall time of the loop incl. the plant in s)."""


def missing_modules(*names: str) -> list[str]:
    """The modules of ``names`` that cannot be imported here (not installed)."""
    return [name for name in names if importlib.util.find_spec(name) is None]


def _bounded(opti: ca.Opti, expression: Any, low: float, high: float) -> None:
    """low <= expression <= high, leaving out infinite sides (a free component adds nothing)."""
    if math.isfinite(low) and math.isfinite(high):
        opti.subject_to(opti.bounded(low, expression, high))
    elif math.isfinite(low):
        opti.subject_to(expression >= low)
    elif math.isfinite(high):
        opti.subject_to(expression <= high)


def _shrinking_loop(
    settings: ShrinkingHorizonSettings,
    x0: Sequence[float],
    solve: Callable[[int, Vector, tuple[Vector, Vector] | None], tuple[Vector, Vector]],
    advance: Callable[[Vector, Vector], Vector],
) -> PeerOutcome:
    """The shrinking-horizon loop of a peer: at step k, ``solve(n, x, previous)`` (timed)
    returns the plan's states (nx, n + 1) and inputs (nu, n) over the n remaining intervals,
    and ``advance(x, u)`` moves the true state over one interval under the input u."""
    s = settings
    m = s.intervals_per_step
    started = time.perf_counter()
    x = np.asarray(x0, dtype=float)
    times: list[float] = []
    previous: tuple[Vector, Vector] | None = None
    for k in range(s.steps):
        n = s.intervals_total - k * m
        t = time.perf_counter()
        xs, us = solve(n, x, previous)
        times.append(time.perf_counter() - t)
        previous = (xs, us)
        for j in range(min(m, n)):
            x = advance(x, us[:, j])
    return times, x, time.perf_counter() - started


class OptiBaseline:
    """A shrinking-horizon loop as a typical CasADi user writes it (the bench's baseline).

    One ``casadi.Opti`` per horizon length, built before the loop; RK4 written out on the
    controller model's ODE; IPOPT with default options except printing and ``tol`` 1e-8;
    the shifted previous solution as the (primal) guess. ``expand`` turns the MX graph into SX
    first, as CasADi's examples advise for small models (the two-link arm); for a 7-joint arm
    that expansion builds the exact Hessian of 30 RK4 steps symbolically (about 34 million
    SX instructions, a minute per horizon length), so arms keep CasADi's default, off.

    The plant: ``plant(x, u)`` moves the true state over one interval, or by default
    ``solve_ivp`` RK45 at 1e-10 on ``plant_model``'s ODE with a Python right-hand side.
    """

    def __init__(
        self,
        settings: ShrinkingHorizonSettings,
        plant_model: Model,
        *,
        expand: bool = True,
        plant: Plant | None = None,
    ) -> None:
        started = time.perf_counter()
        self.settings = settings
        self.plant_model = plant_model
        self.expand = expand
        self._plant = plant
        model = settings.model
        f = model.ode
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        h = settings.h
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        self.F = ca.Function("F", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        self.problems: dict[int, tuple[ca.Opti, Any, Any, Any, Any]] = {}
        for k in range(settings.steps):
            n = settings.intervals_total - k * settings.intervals_per_step
            self.problems[n] = self._build(n)
        self.build_time_s = time.perf_counter() - started

    def _build(self, n: int) -> tuple[ca.Opti, Any, Any, Any, Any]:
        s = self.settings
        nx, nu, h = s.model.nx, s.model.nu, s.h
        opti = ca.Opti()
        X = opti.variable(nx, n + 1)
        U = opti.variable(nu, n)
        X0 = opti.parameter(nx)
        W = opti.parameter()
        cost: Any = 0
        for k in range(n):
            r = np.atleast_1d(s.R)
            terms = [r[i] * U[i, k] ** 2 for i in range(nu)]
            cost += s.h * sum(terms[1:], terms[0])
            opti.subject_to(X[:, k + 1] == self.F(X[:, k], U[:, k]))
        target = ca.DM(s.x_target)
        opti.minimize(cost + W * ca.sumsqr(X[:, n] - target))
        opti.subject_to(X[:, 0] == X0)
        for i in range(nu):
            _bounded(opti, U[i, :], s.bounds.u_min[i], s.bounds.u_max[i])
        for i in range(nx):  # the start node is the measurement: never bounded
            _bounded(opti, X[i, 1:], s.bounds.x_min[i], s.bounds.x_max[i])
        start = (s.intervals_total - n) * h  # the tail's absolute start time
        for c in s.constraints:  # path constraints at the nodes after the start
            for k in range(1, n + 1):
                opti.subject_to(c.function(X[:, k], start + k * h) >= ca.DM(c.margins))
        opti.solver(
            "ipopt",
            {"print_time": False, "expand": self.expand},
            {"print_level": 0, "sb": "yes", "tol": 1e-8},
        )
        return opti, X, U, X0, W

    def _solve(self, n: int, x: Vector, previous: tuple[Vector, Vector] | None) -> tuple[Vector, Vector]:
        s = self.settings
        nx, nu = s.model.nx, s.model.nu
        m = s.intervals_per_step
        opti, X, U, X0, W = self.problems[n]
        k = (s.intervals_total - n) // m
        opti.set_value(X0, x)
        opti.set_value(W, float(s.terminal_weight_at(k * s.delta) or 0.0))
        if previous is None:
            fraction = np.linspace(0, 1, n + 1)
            opti.set_initial(X, x[:, None] + fraction[None, :] * (np.asarray(s.x_target) - x)[:, None])
            opti.set_initial(U, np.zeros((nu, n)))
        else:
            opti.set_initial(X, previous[0][:, m:])
            opti.set_initial(U, previous[1][:, m:])
        solution = opti.solve()
        xs = np.asarray(solution.value(X)).reshape(nx, n + 1)
        us = np.asarray(solution.value(U)).reshape(nu, n)
        return xs, us

    def _advance(self, x: Vector, u: Vector) -> Vector:
        if self._plant is not None:
            return np.asarray(self._plant.simulate(x, u[None, :], self.settings.h).x[-1], dtype=float)
        from scipy.integrate import solve_ivp

        plant_ode = self.plant_model.ode
        sol = solve_ivp(
            lambda _t, xv: np.asarray(plant_ode(xv, u)).ravel(),
            (0.0, self.settings.h),
            x,
            method="RK45",
            rtol=1e-10,
            atol=1e-10,
        )
        return np.asarray(sol.y[:, -1], dtype=float)

    def run(self, x0: Sequence[float]) -> PeerOutcome:
        """The closed loop from x0: (step solve times, final state, wall time incl. plant)."""
        return _shrinking_loop(self.settings, x0, self._solve, self._advance)


class CrocoddylBoxFddp:
    """crocoddyl's ``SolverBoxFDDP`` on the controller's problem (an arm from a URDF).

    Stage cost h sum_i R_i u_i^2 (crocoddyl's 0.5 w |r|^2 with w = 2 R, integrated over the
    step), terminal cost weight |x_N - x_target|^2, the URDF's effort limits as input
    bounds; the dynamics are crocoddyl's free forward dynamics (Pinocchio's ABA) integrated by
    RK4 (``IntegratedActionModelRK``), the Opti baseline's scheme (one step agrees with
    robotmpc's RK4 step of the same arm to 2e-16). ``urdf`` and ``locked`` are the arm's file
    and locked joints; ``plant(x, u)`` moves the true state over one interval. It runs on one
    thread, as the modes do. ``armature`` (kg m^2) is added to every joint's rotor inertia;
    ``gravity`` False removes gravity (an arm whose input is on top of its gravity
    compensation). At most ``max_iter`` iterations per step, stopping at crocoddyl's
    ``th_stop``.
    """

    def __init__(
        self,
        settings: ShrinkingHorizonSettings,
        urdf: str,
        locked: Sequence[str],
        plant: Callable[[Vector, Vector], Vector],
        *,
        armature: float = 0.0,
        gravity: bool = True,
        max_iter: int = 100,
        th_stop: float = 1e-9,
    ) -> None:
        started = time.perf_counter()
        self._crocoddyl = importlib.import_module("crocoddyl")
        pinocchio = importlib.import_module("pinocchio")
        self.settings = settings
        self.plant = plant
        self.max_iter = max_iter
        self.th_stop = th_stop
        full = pinocchio.buildModelFromUrdf(urdf)
        lock_ids = [full.getJointId(name) for name in locked]
        self.robot = (
            pinocchio.buildReducedModel(full, lock_ids, pinocchio.neutral(full)) if lock_ids else full
        )
        self.robot.armature = self.robot.armature + armature
        if not gravity:
            self.robot.gravity.linear = np.zeros(3)
        self.version = str(getattr(self._crocoddyl, "__version__", "unknown"))
        self.problems: dict[int, Any] = {}
        for k in range(settings.steps):
            n = settings.intervals_total - k * settings.intervals_per_step
            self.problems[n] = self._solver(n, k)
        self.build_time_s = time.perf_counter() - started

    def _action(self, h: float, cost: Callable[[Any, Any], None]) -> Any:
        croc = self._crocoddyl
        state = croc.StateMultibody(self.robot)
        actuation = croc.ActuationModelFull(state)
        costs = croc.CostModelSum(state, actuation.nu)
        cost(state, costs)
        differential = croc.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        return croc.IntegratedActionModelRK(differential, croc.RKType.four, h)

    def _solver(self, n: int, k: int) -> Any:
        croc = self._crocoddyl
        s = self.settings
        nu = s.model.nu
        r = np.broadcast_to(np.asarray(s.R, dtype=float), (nu,))
        weight = float(s.terminal_weight_at(k * s.delta) or 0.0)
        target = np.asarray(s.x_target, dtype=float)

        def stage_cost(state: Any, costs: Any) -> None:
            residual = croc.ResidualModelControl(state, nu)
            activation = croc.ActivationModelWeightedQuad(2.0 * r)
            costs.addCost("energy", croc.CostModelResidual(state, activation, residual), 1.0)

        def terminal_cost(state: Any, costs: Any) -> None:
            residual = croc.ResidualModelState(state, target, nu)
            costs.addCost("terminal", croc.CostModelResidual(state, residual), 2.0 * weight)

        running = []
        for _ in range(n):
            action = self._action(s.h, stage_cost)
            action.u_lb = np.asarray(s.bounds.u_min, dtype=float)
            action.u_ub = np.asarray(s.bounds.u_max, dtype=float)
            running.append(action)
        problem = croc.ShootingProblem(np.zeros(s.model.nx), running, self._action(0.0, terminal_cost))
        problem.nthreads = 1  # one core, as every mode (crocoddyl's OpenMP would take them all)
        solver = croc.SolverBoxFDDP(problem)
        solver.th_stop = self.th_stop
        return solver

    def _solve(self, n: int, x: Vector, previous: tuple[Vector, Vector] | None) -> tuple[Vector, Vector]:
        s = self.settings
        m = s.intervals_per_step
        solver = self.problems[n]
        solver.problem.x0 = x
        if previous is None:
            xs_guess = [x.copy() for _ in range(n + 1)]
            us_guess = list(solver.problem.quasiStatic(xs_guess[:-1]))
        else:
            xs_guess = [c.copy() for c in previous[0][:, m:].T]
            xs_guess[0] = x.copy()
            us_guess = [c.copy() for c in previous[1][:, m:].T]
        solver.solve(xs_guess, us_guess, self.max_iter, False)
        xs = np.array(solver.xs).T
        us = np.array(solver.us).T
        return xs, us

    def run(self, x0: Sequence[float]) -> PeerOutcome:
        """The closed loop from x0: (step solve times, final state, wall time incl. plant)."""
        return _shrinking_loop(self.settings, x0, self._solve, self.plant)
