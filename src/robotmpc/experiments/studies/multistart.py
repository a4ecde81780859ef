"""Multi-start search for the open-loop problem: many diverse initial guesses, distinct optima.

The report found two local optima of the fixed-end-time problem, from guiding constraints
that force one or the other. Here IPOPT starts from ``starts`` diverse guesses:

- ``linear``: the solver's default (states linear from x0 to the target, zero input);
- ``random-inputs``: a smooth random input sequence (knots uniform in +-60 % of the bound)
  and the states it produces on the controller's model (RK4 rollout, velocities clipped);
- ``waypoint``: a smooth path through a random intermediate pose (within +-pi of the
  straight line) at a random time, with its velocities and inverse-dynamics torques;
- ``perturbed``: the straight line bent by random half- and full-sine bumps, likewise.

The converged solutions are grouped into distinct local optima by cost (relative tolerance
``rtol``) and by which joint leads (``OcpResult.joint_order()``). Every start's seed comes
from ``SeedSequence(seed).spawn(starts)``, so the outcome does not depend on the executor.
"""

from __future__ import annotations

import enum
import threading
from collections import Counter, OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.execution import Executor, LocalExecutor
from robotmpc.models.two_link import coriolis_matrix, forward_dynamics, gravity_vector, mass_matrix
from robotmpc.ocp.problems import FixedTimeProblem
from robotmpc.ocp.results import OcpResult, SolveStatus
from robotmpc.ocp.solver import InitialGuess, IpoptOptions, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

__all__ = [
    "GuessKind",
    "LocalOptimum",
    "MultistartResult",
    "StartGuess",
    "StartOutcome",
    "diverse_guesses",
    "group_optima",
    "multistart",
]


class GuessKind(enum.Enum):
    """How an initial guess was made."""

    LINEAR = "linear"
    RANDOM_INPUTS = "random-inputs"
    WAYPOINT = "waypoint"
    PERTURBED = "perturbed"


@dataclass(frozen=True)
class StartGuess:
    """Start number ``index`` of a multi-start search: its kind and guess."""

    index: int
    kind: GuessKind
    guess: InitialGuess


def _inverse_dynamics(
    problem: FixedTimeProblem, x: NDArray[np.float64], ddq: NDArray[np.float64]
) -> NDArray[np.float64]:
    """u = B(q) ddq + C(q, dq) dq + g(q) at the first N grid points, clipped to the bounds, (N, 2)."""
    p = problem.params
    u = np.empty((problem.N, 2))
    for k in range(problem.N):
        q, dq = x[k, :2], x[k, 2:]
        torque = (
            mass_matrix(p, q) @ ca.DM(ddq[k]) + coriolis_matrix(p, q, dq) @ ca.DM(dq) + gravity_vector(p, q)
        )
        u[k] = np.asarray(torque).ravel()
    limit = np.asarray(problem.bounds.u_max)
    return np.clip(u, -limit, limit)


def _path_guess(
    problem: FixedTimeProblem, times: NDArray[np.float64], q: NDArray[np.float64]
) -> InitialGuess:
    """States and torques along a path q(times) (clamped spline: at rest at both ends)."""
    t = problem.t0 + problem.h * np.arange(problem.N + 1)
    spline = CubicSpline(times, q, axis=0, bc_type="clamped")
    dq_limit = np.asarray(problem.bounds.dq_max)
    x = np.hstack([spline(t), np.clip(spline(t, 1), -dq_limit, dq_limit)])
    return InitialGuess(x=x, u=_inverse_dynamics(problem, x, spline(t, 2)))


def _random_inputs(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    N, h = problem.N, problem.h
    limit = np.asarray(problem.bounds.u_max)
    knots = rng.uniform(-0.6, 0.6, size=(5, 2)) * limit
    s = np.linspace(0.0, 1.0, N)
    u = np.column_stack([np.interp(s, np.linspace(0.0, 1.0, 5), knots[:, j]) for j in range(2)])
    x = np.empty((N + 1, 4))
    x[0] = problem.x0
    dq_limit = np.tile(np.asarray(problem.bounds.dq_max), 2)
    dq_limit[:2] = np.inf
    p = problem.params
    for k in range(N):  # RK4 on the model, velocities kept within their bounds
        xk = x[k]
        k1 = forward_dynamics(p, xk, u[k])
        k2 = forward_dynamics(p, xk + h / 2 * k1, u[k])
        k3 = forward_dynamics(p, xk + h / 2 * k2, u[k])
        k4 = forward_dynamics(p, xk + h * k3, u[k])
        x[k + 1] = np.clip(xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), -dq_limit, dq_limit)
    return InitialGuess(x=x, u=u)


def _waypoint(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    q0, qf = np.asarray(problem.x0[:2]), np.asarray(problem.x_target[:2])
    s = rng.uniform(0.25, 0.75)
    waypoint = q0 + s * (qf - q0) + rng.uniform(-np.pi, np.pi, size=2)
    times = problem.t0 + (problem.tf - problem.t0) * np.array([0.0, s, 1.0])
    return _path_guess(problem, times, np.vstack([q0, waypoint, qf]))


def _perturbed(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    q0, qf = np.asarray(problem.x0[:2]), np.asarray(problem.x_target[:2])
    s = np.linspace(0.0, 1.0, 9)
    bumps = np.outer(np.sin(np.pi * s), rng.normal(0.0, 1.0, 2)) + np.outer(
        np.sin(2 * np.pi * s), rng.normal(0.0, 0.5, 2)
    )
    q = q0 + np.outer(s, qf - q0) + bumps
    return _path_guess(problem, problem.t0 + (problem.tf - problem.t0) * s, q)


_MAKERS = {
    GuessKind.RANDOM_INPUTS: _random_inputs,
    GuessKind.WAYPOINT: _waypoint,
    GuessKind.PERTURBED: _perturbed,
}
_CYCLE = (GuessKind.RANDOM_INPUTS, GuessKind.WAYPOINT, GuessKind.PERTURBED)


def diverse_guesses(problem: FixedTimeProblem, starts: int, *, seed: int = 0) -> tuple[StartGuess, ...]:
    """``starts`` initial guesses: the linear one first, then the three random kinds in turn."""
    if not isinstance(problem, FixedTimeProblem):
        raise ConfigError(f"multi-start needs a FixedTimeProblem, got {type(problem).__name__}")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 1:
        raise ConfigError(f"`starts` must be an integer >= 1, got {starts!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"`seed` must be an integer >= 0, got {seed!r}")
    children = np.random.SeedSequence(seed).spawn(starts)
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    fraction = np.linspace(0.0, 1.0, problem.N + 1)[:, None]
    guesses = [
        StartGuess(
            0, GuessKind.LINEAR, InitialGuess(x=x0 + fraction * (target - x0), u=np.zeros((problem.N, 2)))
        )
    ]
    for index in range(1, starts):
        kind = _CYCLE[(index - 1) % len(_CYCLE)]
        guesses.append(
            StartGuess(index, kind, _MAKERS[kind](problem, np.random.default_rng(children[index])))
        )
    return tuple(guesses)


# -- solving ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class StartOutcome:
    """The solve from one start: its status and, when it converged, the optimum's signature."""

    index: int
    kind: GuessKind
    status: SolveStatus
    cost: float
    joint_order: str | None
    iterations: int
    solve_time_s: float
    result: OcpResult | None = field(default=None, repr=False)
    error: str = ""

    @property
    def success(self) -> bool:
        return self.status.success and self.result is not None


@dataclass(frozen=True)
class _StartTask:
    problem: FixedTimeProblem
    transcription: MultipleShooting
    options: IpoptOptions
    guesses: tuple[StartGuess, ...]


_MEMO = threading.local()


def _solver(problem: FixedTimeProblem, transcription: MultipleShooting, options: IpoptOptions) -> OcpSolver:
    """One solver per problem in each worker process and thread (a per-process memo; an OcpSolver
    is not re-entrant, hence thread-local)."""
    cache: OrderedDict[Any, OcpSolver] | None = getattr(_MEMO, "cache", None)
    if cache is None:
        cache = _MEMO.cache = OrderedDict()
    key = (problem, transcription, options)
    if key not in cache:
        cache[key] = OcpSolver(problem, transcription, options)
        while len(cache) > 4:
            cache.popitem(last=False)
    return cache[key]


def _solve_starts(task: _StartTask) -> tuple[StartOutcome, ...]:
    solver = _solver(task.problem, task.transcription, task.options)
    outcomes = []
    for start in task.guesses:
        try:
            result = solver.solve(initial_guess=start.guess)
        except Exception as exc:  # recorded, the search goes on
            outcomes.append(
                StartOutcome(
                    start.index, start.kind, SolveStatus.FAILED, float("nan"), None, 0, 0.0, None, str(exc)
                )
            )
            continue
        outcomes.append(
            StartOutcome(
                index=start.index,
                kind=start.kind,
                status=result.status,
                cost=result.cost,
                joint_order=result.joint_order() if result.success else None,
                iterations=result.iterations,
                solve_time_s=result.solve_time_s,
                result=result,
            )
        )
    return tuple(outcomes)


@dataclass(frozen=True)
class LocalOptimum:
    """A distinct local optimum: its cost, joint order, how often and from which starts it was found."""

    cost: float
    joint_order: str
    count: int
    starts: tuple[int, ...]
    kinds: tuple[tuple[str, int], ...]
    result: OcpResult = field(repr=False)

    @property
    def peak_times(self) -> tuple[float, float]:
        return self.result.peak_times()

    def to_dict(self) -> dict[str, Any]:
        return {
            "cost": self.cost,
            "joint_order": self.joint_order,
            "count": self.count,
            "starts": list(self.starts),
            "kinds": dict(self.kinds),
            "peak_times": list(self.peak_times),
            "iterations": self.result.iterations,
            "terminal_error_max": float(np.max(np.abs(self.result.terminal_error))),
        }


@dataclass(frozen=True)
class MultistartResult:
    """Every start's outcome and the distinct optima, lowest cost first."""

    outcomes: tuple[StartOutcome, ...]
    optima: tuple[LocalOptimum, ...]
    rtol: float

    @property
    def best(self) -> OcpResult | None:
        """The lowest-cost optimum found (None if no start converged)."""
        return self.optima[0].result if self.optima else None

    @property
    def failures(self) -> int:
        return sum(not outcome.success for outcome in self.outcomes)

    def to_dict(self) -> dict[str, Any]:
        return {
            "starts": len(self.outcomes),
            "failures": self.failures,
            "rtol": self.rtol,
            "optima": [optimum.to_dict() for optimum in self.optima],
            "failed_statuses": dict(Counter(o.status.value for o in self.outcomes if not o.success)),
        }


def group_optima(outcomes: Sequence[StartOutcome], *, rtol: float = 1e-5) -> tuple[LocalOptimum, ...]:
    """Group converged outcomes into distinct optima: same joint order and cost within ``rtol``."""
    groups: list[list[StartOutcome]] = []
    for outcome in sorted((o for o in outcomes if o.success), key=lambda o: (o.cost, o.index)):
        for group in groups:
            reference = group[0]
            if outcome.joint_order == reference.joint_order and abs(
                outcome.cost - reference.cost
            ) <= rtol * abs(reference.cost):
                group.append(outcome)
                break
        else:
            groups.append([outcome])
    optima = []
    for group in groups:
        best = group[0]
        assert best.result is not None and best.joint_order is not None
        kinds = Counter(o.kind.value for o in group)
        optima.append(
            LocalOptimum(
                cost=best.cost,
                joint_order=best.joint_order,
                count=len(group),
                starts=tuple(sorted(o.index for o in group)),
                kinds=tuple(sorted(kinds.items())),
                result=best.result,
            )
        )
    return tuple(sorted(optima, key=lambda optimum: optimum.cost))


def multistart(
    problem: FixedTimeProblem,
    starts: int,
    *,
    seed: int = 0,
    executor: Executor | None = None,
    transcription: MultipleShooting | None = None,
    options: IpoptOptions | None = None,
    rtol: float = 1e-5,
    chunk: int = 4,
) -> MultistartResult:
    """Solve ``problem`` from ``starts`` diverse guesses and group the local optima.

    Parameters
    ----------
    problem: the fixed-end-time problem.
    starts: number of initial guesses (the first is the solver's default guess).
    seed: the search's seed; start i uses ``SeedSequence(seed).spawn(starts)[i]``.
    executor: where the solves run (default: this process).
    transcription, options: of the solver (default: RK4 multiple shooting; IPOPT with
        at most 1000 iterations per start).
    rtol: relative cost tolerance within which two optima of the same joint order are one.
    chunk: starts per task.
    """
    if not (isinstance(rtol, (int, float)) and 0 <= rtol < 1):
        raise ConfigError(f"`rtol` must be a number in [0, 1), got {rtol!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ConfigError(f"`chunk` must be an integer >= 1, got {chunk!r}")
    guesses = diverse_guesses(problem, starts, seed=seed)
    transcription = transcription or MultipleShooting()
    options = options or IpoptOptions(max_iter=1000)
    tasks = [
        _StartTask(problem, transcription, options, guesses[i : i + chunk])
        for i in range(0, len(guesses), chunk)
    ]
    own = executor is None
    executor = executor or LocalExecutor(1)
    outcomes: list[StartOutcome] = []
    try:
        for index, outcome in executor.map_unordered(_solve_starts, tasks):
            if isinstance(outcome, BaseException):
                outcomes.extend(
                    StartOutcome(
                        g.index, g.kind, SolveStatus.FAILED, float("nan"), None, 0, 0.0, None, str(outcome)
                    )
                    for g in tasks[index].guesses
                )
            else:
                outcomes.extend(outcome)
    finally:
        if own:
            executor.close()
    outcomes.sort(key=lambda o: o.index)
    return MultistartResult(tuple(outcomes), group_optima(outcomes, rtol=rtol), float(rtol))
