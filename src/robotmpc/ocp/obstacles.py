"""Obstacles as path constraints: the signed distances of an arm's links to obstacles.

``obstacle_constraint(model, obstacles)`` is the ``StateConstraint`` d(q, t) >= margin, one row
per (link shape, obstacle) pair (and non-adjacent link pairs with ``self_collision``), from the
geometry of ``robotmpc.models.geometry``; every solver takes it (IPOPT, and the compiled SQP's
active-set method on its Riccati factorisation). ``clearance`` measures the smallest distance
along a trajectory, for plans and for the plant's true motion; ``clearance_profile`` the smallest
at each sample (what the figures draw). ``solve_past_obstacles`` solves a problem with path
constraints from the optimum without them (``free_optimum_guess``) when the default guess
fails; ``solve_from_plan``
starts a solve from a plan that keeps them (a minimum-time problem from the fixed-time plan of
``fixed_time_plan_problem``: from the straight line IPOPT stops at far slower local optima).

The arm: a URDF, MJCF or catalogue ``RobotArm`` (or a ``ParametricModel`` of one), or a
physical two-link arm (``TwoLinkArm`` of ``ArmParameters.from_physical``, with link lengths):
its links are capsules in its vertical x-z plane (y = 0), q1 from the horizontal +x upwards
and q2 relative to link 1, as ``TwoLinkArm.link_points`` draws them (x, z), through
``rigid_two_link_chain`` (``collision_arm``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import nonnegative_number
from robotmpc.errors import ConfigError
from robotmpc.models.arms.mjcf_writer import rigid_two_link_chain
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.geometry import DEFAULT_RADIUS, ArmCollisionModel, Obstacles, distance_function
from robotmpc.models.integrators import RK4
from robotmpc.models.two_link import TwoLinkArm
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, MinimumTimeProblem, StateConstraint
from robotmpc.ocp.results import InitialGuess, OcpResult
from robotmpc.ocp.solver import OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

__all__ = [
    "DEFAULT_MARGIN",
    "DEFAULT_POINTS",
    "DEFAULT_RADIUS",
    "PLAN_R",
    "Clearance",
    "ClearanceProfile",
    "ObstacleConstraint",
    "clearance",
    "clearance_profile",
    "collision_arm",
    "collision_model",
    "constraint_points",
    "fixed_time_plan_problem",
    "free_optimum_guess",
    "obstacle_constraint",
    "obstacle_constraints",
    "solve_from_plan",
    "solve_past_obstacles",
]

DEFAULT_MARGIN = 0.01
"""The distance every link keeps from every obstacle unless told otherwise, m."""
DEFAULT_POINTS = 1
"""Points inside each interval where the distance is checked too, unless told otherwise."""
PLAN_R = 10.0
"""The input weight of the fixed-time plan a minimum-time solve starts from (the fixed-time
problem's default, and the report's two-link task's)."""


def collision_arm(model: Model) -> RobotArm:
    """The ``RobotArm`` whose links are checked: the model's own (its ``tip_arm``), or for a
    physical two-link arm the rigid chain of its parameters (``rigid_two_link_chain``: joints
    q1, q2 about -y, links along x of lengths l1, l2). ``ConfigError`` for a model without
    geometry (the benchmark two-link arm has no link lengths)."""
    if isinstance(model, TwoLinkArm):
        params = model.params
        if params.lengths is None:
            raise ConfigError(
                "obstacles need a URDF, MJCF or catalogue arm or a physical two-link arm: "
                f"two-link arm `{model.name}` has no link lengths (its eight parameters do not fix "
                "them; drawings use nominal 1 m links), so its links have no place among obstacles; "
                "give ArmParameters.from_physical or a [physical] table with l1, l2"
            )
        chain = rigid_two_link_chain(params)
        start = model.default_start or (0.0,) * model.nq
        return RobotArm(chain, home=tuple(start[: model.nq]), label=model.name)
    arm = getattr(model, "tip_arm", None)
    if not isinstance(arm, RobotArm):
        raise ConfigError(
            f"obstacles need a URDF, MJCF or catalogue arm or a physical two-link arm, got model `{model.name}`"
        )
    return arm


def collision_model(
    model: Model, *, radius: float = DEFAULT_RADIUS, self_collision: bool = False
) -> ArmCollisionModel:
    """The link shapes of ``model``'s arm (``collision_arm``): capsules of ``radius`` (m)
    where the URDF gives no sphere, cylinder or capsule (every link of a two-link arm)."""
    return ArmCollisionModel(collision_arm(model), radius=radius, self_collision=self_collision)


@dataclass(frozen=True)
class ObstacleConstraint(StateConstraint):
    """A ``StateConstraint`` whose rows are signed distances of link shapes to obstacles, m
    (``obstacle_constraint`` makes it; the figures draw its clearance)."""


def obstacle_constraints(constraints: tuple[StateConstraint, ...]) -> tuple[ObstacleConstraint, ...]:
    """The obstacle constraints among ``constraints``, in their order."""
    return tuple(c for c in constraints if isinstance(c, ObstacleConstraint))


def obstacle_constraint(
    model: Model,
    obstacles: Obstacles,
    *,
    margin: float = DEFAULT_MARGIN,
    intermediate: int = DEFAULT_POINTS,
    radius: float = DEFAULT_RADIUS,
    self_collision: bool = False,
) -> ObstacleConstraint:
    """d(q, t) >= ``margin`` (m) for every pair of the arm's link shapes (capsules of
    ``radius`` m where the URDF gives no sphere, cylinder or capsule) and ``obstacles``, at
    the nodes and at ``intermediate`` points inside every interval; t is the absolute time
    of the obstacles' motion. ``model``: a ``RobotArm`` (or a ``ParametricModel`` of one),
    or a physical two-link arm (see ``collision_arm``)."""
    margin = nonnegative_number(margin, "obstacle margin", unit="m")
    collision = collision_model(model, radius=radius, self_collision=self_collision)
    arm = collision.arm
    distances = distance_function(collision, obstacles)
    if not distances.names:
        raise ConfigError("the obstacles give no pair to check (no obstacle, or no moving link shape)")
    x, t = ca.SX.sym("x", model.nx), ca.SX.sym("t")
    function = ca.Function(
        "obstacle_distances", [x, t], [distances.function(x[: arm.nq], t)], ["x", "t"], ["d"]
    )
    return ObstacleConstraint(function, lower=margin, intermediate=intermediate, names=distances.names)


@dataclass(frozen=True)
class Clearance:
    """The smallest signed distance along a trajectory (m; negative: penetration), where and
    when: the pair's name and the time (s); ``margin`` the constraint's."""

    distance: float
    pair: str
    t: float
    margin: float

    @property
    def penetration(self) -> float:
        """How deep the closest pair overlaps, m (0 when apart)."""
        return max(0.0, -self.distance)

    def to_dict(self) -> dict[str, float | str]:
        return {"min_distance": self.distance, "pair": self.pair, "t": self.t, "margin": self.margin}


@dataclass(frozen=True)
class ClearanceProfile:
    """The smallest of a constraint's rows at each sample: ``t`` (n,) s, ``distance`` (n,) m
    (the constraint's units), ``row`` (n,) the index of that sample's smallest row; ``names``
    and ``margins`` of the rows."""

    t: NDArray[np.float64]
    distance: NDArray[np.float64]
    row: NDArray[np.intp]
    names: tuple[str, ...]
    margins: tuple[float, ...]

    def pair(self, k: int) -> str:
        """The name of sample k's smallest row (for obstacles "link shape|obstacle")."""
        return self.names[int(self.row[k])]

    def closest(self) -> Clearance:
        """The smallest over the samples (the first sample where it is reached)."""
        k = int(np.argmin(self.distance))
        row = int(self.row[k])
        return Clearance(float(self.distance[k]), self.names[row], float(self.t[k]), self.margins[row])


def clearance_profile(constraint: StateConstraint, t: ArrayLike, x: ArrayLike) -> ClearanceProfile:
    """The smallest of ``constraint``'s rows at each of the states x (n, nx) at times t (n,)."""
    times = np.asarray(t, dtype=float).ravel()
    states = np.atleast_2d(np.asarray(x, dtype=float))
    if states.shape[0] != times.shape[0] or times.shape[0] == 0:
        raise ConfigError(
            f"`t` has {times.shape[0]} times, `x` {states.shape[0]} states (need as many, >= 1)"
        )
    values: NDArray[np.float64] = np.array(
        [
            np.asarray(constraint.function(xk, tk), dtype=float).ravel()
            for tk, xk in zip(times, states, strict=True)
        ]
    )
    rows = np.argmin(values, axis=1)
    smallest = values[np.arange(times.shape[0]), rows]
    return ClearanceProfile(times, smallest, rows, constraint.names, constraint.margins)


def constraint_points(
    constraint: StateConstraint, model: Model, t: ArrayLike, x: ArrayLike, u: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The times (n,) and states (n, nx) where ``constraint`` holds along a plan of nodes t
    (N + 1,), x (N + 1, nx) and inputs u (N, nu): the nodes and, inside each interval, its
    ``intermediate`` points, each state by one RK4 step of ``model`` from the interval's node
    under its input (as the transcription poses them), in time order."""
    times = np.asarray(t, dtype=float).ravel()
    states = np.atleast_2d(np.asarray(x, dtype=float))
    inputs = np.atleast_2d(np.asarray(u, dtype=float))
    m = constraint.intermediate
    if m == 0 or inputs.shape[0] == 0:
        return times, states
    xs, us, hs = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("h")
    step = ca.Function("step", [xs, us, hs], [RK4().interval(model.ode, xs, us, hs, "inside").x_end])
    all_t, all_x = [times[0]], [states[0]]
    for k in range(inputs.shape[0]):
        h = times[k + 1] - times[k]
        for j in range(1, m + 1):
            all_t.append(times[k] + j * h / (m + 1))
            all_x.append(np.asarray(step(states[k], inputs[k], j * h / (m + 1))).ravel())
        all_t.append(times[k + 1])
        all_x.append(states[k + 1])
    return np.asarray(all_t), np.asarray(all_x)


def clearance(constraint: StateConstraint, t: ArrayLike, x: ArrayLike) -> Clearance:
    """The smallest distance of ``constraint``'s rows over the states x (n, nx) at times t (n,)."""
    return clearance_profile(constraint, t, x).closest()


def solve_past_obstacles(
    solver: OcpSolver,
    guess: InitialGuess | None = None,
    *,
    on_retry: Callable[[OcpResult], None] | None = None,
) -> OcpResult:
    """``solver.solve`` (from ``guess``, default the straight-line one); when its problem has
    path constraints and that fails, the problem without them is solved and the constrained
    one again from that optimum (the straight-line guess can lead IPOPT into an infeasible
    corner around an obstacle); ``on_retry`` gets the failed result first. The first result
    if the retry fails too."""
    first = solver.solve(initial_guess=guess)
    if first.success or not solver.problem.constraints:
        return first
    if on_retry is not None:
        on_retry(first)
    free = free_optimum_guess(solver.problem, solver.transcription, solver.options)
    if free is None:
        return first
    second = solver.solve(initial_guess=free)
    return second if second.success else first


def free_optimum_guess(
    problem: FixedTimeProblem | MinimumTimeProblem,
    transcription: MultipleShooting | None = None,
    options: IpoptOptions | None = None,
) -> InitialGuess | None:
    """``problem`` solved without its path constraints (from the straight line, with
    ``transcription`` and ``options``), as the guess of the constrained problem: its x, u and,
    for a minimum-time problem, tf. None when that solve fails."""
    free = OcpSolver(replace(problem, constraints=()), transcription, options).solve()
    if not free.success:
        return None
    tf = free.tf if isinstance(problem, MinimumTimeProblem) else None
    return InitialGuess(x=free.x, u=free.u, tf=tf)


def solve_from_plan(
    solver: OcpSolver,
    plan: OcpResult | None,
    *,
    on_retry: Callable[[OcpResult], None] | None = None,
) -> OcpResult:
    """``solve_past_obstacles`` of ``solver``'s problem from ``plan`` (a solution of the same
    transfer on the same N intervals: its x, u and, for a minimum-time problem, its tf as the
    guess) when it converged; from the default guess when ``plan`` is None or failed."""
    if plan is None or not plan.success:
        return solve_past_obstacles(solver, on_retry=on_retry)
    tf = plan.tf if isinstance(solver.problem, MinimumTimeProblem) else None
    return solve_past_obstacles(solver, InitialGuess(x=plan.x, u=plan.u, tf=tf), on_retry=on_retry)


def fixed_time_plan_problem(
    problem: MinimumTimeProblem, *, R: float | tuple[float, ...] = PLAN_R
) -> FixedTimeProblem:
    """``problem``'s transfer (start, target, N, terminal, bounds, guide, path constraints) at
    the fixed end time ``problem.tf_guess`` (s) with input weight ``R``: the plan its solve
    starts from when obstacles are in the way (``solve_from_plan``)."""
    return FixedTimeProblem(
        model=problem.model,
        x0=problem.x0,
        x_target=problem.x_target,
        tf=problem.tf_guess,
        N=problem.N,
        R=R,
        terminal=problem.terminal,
        bounds=problem.bounds,
        guide=problem.guide,
        constraints=problem.constraints,
    )
