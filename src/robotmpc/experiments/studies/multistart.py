"""Multi-start search for the open-loop problem: many diverse initial guesses, distinct optima.

The report found two local optima of the fixed-end-time problem, from guiding constraints
that force one or the other. Here IPOPT starts from ``starts`` diverse guesses:

- ``linear``: the solver's default (states linear from x0 to the target, zero input);
- ``random-inputs``: a smooth random input sequence (knots uniform in +-60 % of the input
  range around its middle) and the states it produces on the problem's model (RK4 rollout
  with ``model.state_derivative``, states clipped to their bounds);
- ``waypoint``: a smooth path through a random intermediate point at a random time;
- ``perturbed``: the straight line bent by random half- and full-sine bumps.

Paths: for an arm (``model.nq`` joints, x = [q, dq]) the path is in the joint angles (the
waypoint within +-pi rad of the straight line), the velocities are its derivative and the
inputs the model's inverse dynamics (``model.inverse(x, ddq) -> u``, as ``TwoLinkArm`` has)
clipped to the bounds; for other models, and arms without ``inverse``, the path is in the
whole state (waypoint within +-max(|x_target - x0|, 1) per state) and the input is the one
that holds the model at the target (``model.equilibrium_input``; zero if there is none).

The converged solutions are grouped into distinct local optima by cost (relative tolerance
``rtol``) and, for models that offer guiding constraints, by which joint leads
(``robotmpc.models.two_link.joint_order``; "none" for other models). Every start's seed comes from
``SeedSequence(seed).spawn(starts)``, so the outcome does not depend on the executor.
"""

from __future__ import annotations

import enum
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from robotmpc._cache import worker_cache
from robotmpc._export import error_number, number, record_repr, text_table
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.execution import (
    Executor,
    LocalExecutor,
    check_interrupted,
    interrupt_on_sigterm,
)
from robotmpc.limits import check_limit
from robotmpc.models.base import inverse_dynamics, inverse_dynamics_function
from robotmpc.models.two_link import joint_order, offers_joint_order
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


NO_ORDER = "none"
"""The joint order of optima of models without guiding constraints."""


def _holding_input(problem: FixedTimeProblem) -> NDArray[np.float64]:
    """The input that holds the model at the target, or zero where the target is no equilibrium."""
    try:
        return np.asarray(problem.model.equilibrium_input(problem.x_target), dtype=float).ravel()
    except ConfigError:
        return np.zeros(problem.model.nu)


def _clip_inputs(problem: FixedTimeProblem, u: NDArray[np.float64]) -> NDArray[np.float64]:
    u_min, u_max = problem.bounds.u_arrays()
    return np.clip(u, u_min, u_max)


def _path_inputs(
    problem: FixedTimeProblem, x: NDArray[np.float64], ddq: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """The inputs at the first N grid points of a path, clipped to the bounds, (N, nu): the
    inverse dynamics u(x, ddq) where the model has it, else the target's holding input."""
    if ddq is None or inverse_dynamics_function(problem.model) is None:
        return _clip_inputs(problem, np.tile(_holding_input(problem), (problem.N, 1)))
    return _clip_inputs(problem, inverse_dynamics(problem.model, x[: problem.N], ddq[: problem.N]))


def _joint_path(problem: FixedTimeProblem) -> int | None:
    """The joint count when paths are drawn in the joint angles (an arm with inverse dynamics)."""
    return problem.model.nq if inverse_dynamics_function(problem.model) is not None else None


def _path_ends(problem: FixedTimeProblem) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Start and end of a path: the joint angles of an arm, else the whole state."""
    nq = _joint_path(problem)
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    return (x0[:nq], target[:nq]) if nq is not None else (x0, target)


def _path_guess(
    problem: FixedTimeProblem, times: NDArray[np.float64], path: NDArray[np.float64]
) -> InitialGuess:
    """States and inputs along a path (clamped spline: at rest at both ends), states clipped
    to their bounds."""
    t = problem.t0 + problem.h * np.arange(problem.N + 1)
    spline = CubicSpline(times, path, axis=0, bc_type="clamped")
    x_min, x_max = problem.bounds.x_arrays()
    if _joint_path(problem) is not None:
        x = np.clip(np.hstack([spline(t), spline(t, 1)]), x_min, x_max)
        return InitialGuess(x=x, u=_path_inputs(problem, x, spline(t, 2)))
    x = np.clip(spline(t), x_min, x_max)
    return InitialGuess(x=x, u=_path_inputs(problem, x, None))


def _input_range(problem: FixedTimeProblem) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Middle and half-width of each input's range; where a bound is infinite, the target's
    holding input and max(1, |it|)."""
    u_min, u_max = problem.bounds.u_arrays()
    finite = np.isfinite(u_min) & np.isfinite(u_max)
    hold = _holding_input(problem) if not finite.all() else np.zeros(problem.model.nu)
    middle = np.where(finite, (u_min + u_max) / 2, hold)
    half = np.where(finite, (u_max - u_min) / 2, np.maximum(1.0, np.abs(hold)))
    return middle, half


def _random_inputs(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    N, h = problem.N, problem.h
    model = problem.model
    middle, half = _input_range(problem)
    knots = middle + rng.uniform(-0.6, 0.6, size=(5, model.nu)) * half
    s = np.linspace(0.0, 1.0, N)
    u = np.column_stack([np.interp(s, np.linspace(0.0, 1.0, 5), knots[:, j]) for j in range(model.nu)])
    x = np.empty((N + 1, model.nx))
    x[0] = problem.x0
    x_min, x_max = problem.bounds.x_arrays()
    f = model.state_derivative
    for k in range(N):  # RK4 on the model, states kept within their bounds
        xk = x[k]
        k1 = f(xk, u[k])
        k2 = f(xk + h / 2 * k1, u[k])
        k3 = f(xk + h / 2 * k2, u[k])
        k4 = f(xk + h * k3, u[k])
        x[k + 1] = np.clip(xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), x_min, x_max)
    return InitialGuess(x=x, u=u)


def _offsets(problem: FixedTimeProblem, rng: np.random.Generator, size: int) -> NDArray[np.float64]:
    """Random offsets of a path point: +-pi rad per joint, or +-max(|x_target - x0|, 1) per state."""
    if _joint_path(problem) is not None:
        return rng.uniform(-np.pi, np.pi, size=size)
    start, end = _path_ends(problem)
    return rng.uniform(-1.0, 1.0, size=size) * np.maximum(np.abs(end - start), 1.0)


def _waypoint(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    q0, qf = _path_ends(problem)
    s = rng.uniform(0.25, 0.75)
    waypoint = q0 + s * (qf - q0) + _offsets(problem, rng, q0.size)
    times = problem.t0 + (problem.tf - problem.t0) * np.array([0.0, s, 1.0])
    return _path_guess(problem, times, np.vstack([q0, waypoint, qf]))


def _perturbed(problem: FixedTimeProblem, rng: np.random.Generator) -> InitialGuess:
    q0, qf = _path_ends(problem)
    s = np.linspace(0.0, 1.0, 9)
    if _joint_path(problem) is not None:
        first, second = rng.normal(0.0, 1.0, q0.size), rng.normal(0.0, 0.5, q0.size)
    else:
        scale = np.maximum(np.abs(qf - q0), 1.0) / np.pi
        first, second = rng.normal(0.0, 1.0, q0.size) * scale, rng.normal(0.0, 0.5, q0.size) * scale
    bumps = np.outer(np.sin(np.pi * s), first) + np.outer(np.sin(2 * np.pi * s), second)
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
    check_limit(starts, "starts", "starts")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"`seed` must be an integer >= 0, got {seed!r}")
    children = np.random.SeedSequence(seed).spawn(starts)
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    guesses = [
        StartGuess(
            0,
            GuessKind.LINEAR,
            InitialGuess.linear(x0, target, problem.N, problem.model.nu),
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
    peak_times: tuple[float, ...] = ()
    """When each joint's speed peaks (an arm), s; () for other models or failed starts."""

    @property
    def success(self) -> bool:
        return self.status.success and self.result is not None


@dataclass(frozen=True)
class _StartTask:
    problem: FixedTimeProblem
    transcription: MultipleShooting
    options: IpoptOptions
    guesses: tuple[StartGuess, ...]


def _solver(problem: FixedTimeProblem, transcription: MultipleShooting, options: IpoptOptions) -> OcpSolver:
    """One solver per problem in each worker process and thread (``robotmpc._cache``: an
    OcpSolver is not re-entrant); the last four are kept."""
    solver, _ = worker_cache("multistart-solvers", 4).get(
        (problem, transcription, options), lambda: OcpSolver(problem, transcription, options)
    )
    return solver


def _joint_order(problem: FixedTimeProblem, result: OcpResult) -> str:
    """The optimum's joint order for the two-link arm, else ``NO_ORDER``."""
    if not offers_joint_order(problem.model):
        return NO_ORDER
    return joint_order(result)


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
                joint_order=_joint_order(task.problem, result) if result.success else None,
                iterations=result.iterations,
                solve_time_s=result.solve_time_s,
                result=result,
                peak_times=result.peak_times(),
            )
        )
    return tuple(outcomes)


@dataclass(frozen=True)
class LocalOptimum:
    """A distinct local optimum: its cost, joint order, how often and from which starts it was
    found, and when each joint's speed peaks (an arm; () for other models)."""

    cost: float
    joint_order: str
    count: int
    starts: tuple[int, ...]
    kinds: tuple[tuple[str, int], ...]
    result: OcpResult = field(repr=False)
    peak_times: tuple[float, ...] = ()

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
    """Every start's outcome and the distinct optima, lowest cost first.

    ``model_name`` names the problem's model (None when not known; not compared by ``==``).
    ``repr`` is one line (model, starts, failures, optima, best cost); ``summary()`` a table
    of the optima.
    """

    outcomes: tuple[StartOutcome, ...]
    optima: tuple[LocalOptimum, ...]
    rtol: float
    model_name: str | None = field(default=None, compare=False)

    def __repr__(self) -> str:
        items = [f"model={self.model_name!r}"] if self.model_name is not None else []
        items += [
            f"starts={len(self.outcomes)}",
            f"failures={self.failures}",
            f"optima={len(self.optima)}",
            f"best_cost={number(self.optima[0].cost) if self.optima else None}",
            f"rtol={self.rtol:g}",
        ]
        return record_repr(type(self).__name__, items)

    def summary(self) -> str:
        """A short text: how many starts converged, and per distinct optimum (lowest cost
        first) its cost, joint order, how often it was found, its largest terminal error and
        when each joint's speed peaks (s)."""
        converged = len(self.outcomes) - self.failures
        model = f" of model {self.model_name!r}" if self.model_name is not None else ""
        head = (
            f"{type(self).__name__}{model}: {len(self.outcomes)} "
            f"start{'s' if len(self.outcomes) != 1 else ''}, {converged} converged, {len(self.optima)} "
            f"distinct optim{'a' if len(self.optima) != 1 else 'um'} (cost rtol {self.rtol:g})"
        )
        rows = [
            (
                str(rank),
                number(optimum.cost),
                optimum.joint_order,
                str(optimum.count),
                error_number(float(np.max(np.abs(optimum.result.terminal_error)))),
                ", ".join(number(t, 3) for t in optimum.peak_times) or "-",
            )
            for rank, optimum in enumerate(self.optima, start=1)
        ]
        header = ("optimum", "cost", "joint order", "found", "max |x(tf) - x_target|", "speed peaks [s]")
        return "\n".join([head, text_table(header, rows)] if rows else [head])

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
                peak_times=best.peak_times,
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
    with interrupt_on_sigterm():
        results = executor.map_unordered(_solve_starts, tasks)
        try:
            _collect(results, tasks, outcomes)
        finally:
            close = getattr(results, "close", None)
            if close is not None:
                close()  # a pool stopped early ends its workers now
            if own:
                executor.close()
    outcomes.sort(key=lambda o: o.index)
    return MultistartResult(
        tuple(outcomes), group_optima(outcomes, rtol=rtol), float(rtol), model_name=problem.model.name
    )


def _collect(results: Any, tasks: Sequence[_StartTask], outcomes: list[StartOutcome]) -> None:
    """Every start's outcome; a task that raised fails each of its starts."""
    for index, outcome in results:
        check_interrupted()  # a solve in this process may have swallowed Ctrl-C or SIGTERM
        if isinstance(outcome, BaseException):
            outcomes.extend(
                StartOutcome(
                    g.index, g.kind, SolveStatus.FAILED, float("nan"), None, 0, 0.0, None, str(outcome)
                )
                for g in tasks[index].guesses
            )
        else:
            outcomes.extend(outcome)
