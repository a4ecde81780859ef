"""``robotmpc ocp`` and ``robotmpc mintime``: one open-loop optimal-control problem."""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from robotmpc.cli._poses import Task, add_pose_options, print_json, task_from
from robotmpc.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    UsageError,
    add_bound_options,
    add_model_option,
    add_obstacle_options,
    add_table_options,
    bounds_from,
    constraints_from,
    counted,
    diagonal,
    model_from,
    mujoco_missing,
    nonnegative_float,
    nonnegative_int,
    numbers,
    plot_file,
    positive_float,
    positive_int,
    print_note,
    print_replay,
    solver_output_to_stderr,
    write_tables,
)
from robotmpc.control.plant import Plant
from robotmpc.limits import check_limit
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.integrators import INTEGRATOR_NAMES, Integrator, integrator_from_name
from robotmpc.models.two_link import ArmParameters, TwoLinkArm, joint_order, offers_joint_order
from robotmpc.ocp.obstacles import (
    PLAN_R,
    Clearance,
    clearance,
    constraint_points,
    fixed_time_plan_problem,
    solve_from_plan,
    solve_past_obstacles,
)
from robotmpc.ocp.problems import (
    TERMINAL_KINDS,
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    TerminalCondition,
    terminal_from_name,
)
from robotmpc.ocp.results import OcpResult
from robotmpc.ocp.solver import IpoptOptions, OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

if TYPE_CHECKING:
    from robotmpc.experiments.studies.execution import Executor
    from robotmpc.experiments.studies.multistart import MultistartResult

ORDER = 10
logger = logging.getLogger("robotmpc")


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    """Where many solves or runs go: a local process pool, or Dask (shared by ``ocp`` and ``study``)."""
    parser.add_argument(
        "--workers",
        type=positive_int,
        metavar="N",
        help="worker processes (default: all cores; 1 runs in this process; with --dask-local default 2)",
    )
    dask = parser.add_mutually_exclusive_group()
    dask.add_argument(
        "--dask-local", action="store_true", help="start a Dask LocalCluster on 127.0.0.1 and run on it"
    )
    dask.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler")


@contextlib.contextmanager
def executor_from(args: argparse.Namespace) -> Iterator[Executor]:
    """The executor the options name, closed on exit."""
    from robotmpc.experiments.studies.execution import DaskExecutor, LocalExecutor

    executor: Executor
    if args.scheduler:
        if not args.scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
            raise UsageError(f"--scheduler must be an address like tcp://HOST:PORT, got {args.scheduler!r}")
        executor = DaskExecutor(args.scheduler)
    elif args.dask_local:
        executor = DaskExecutor.local(args.workers or 2)
    else:
        executor = LocalExecutor(args.workers)
    try:
        yield executor
    finally:
        executor.close()


ARM_INTEGRATOR = "collocation"
"""The default integrator of ``ocp`` and ``mintime`` for a URDF or MJCF arm. Measured on the Panda
(N = 30, tf = 3 s): one RK4 step per interval leaves plans that the exact dynamics miss by up
to 0.48 rad/s per interval (RK4 with two substeps 0.014) and takes 39 s to build; Legendre
collocation of degree 3 misses by 2e-3 and builds in 14 s, solving as fast."""


def add_model_options(
    parser: argparse.ArgumentParser, *, default_r: str = "10", arm_integrator: str = "rk4"
) -> None:
    """Options shared by every command that poses the transfer problem (any model);
    ``arm_integrator``: the default integrator for a URDF or MJCF arm."""
    parser.add_argument(
        "--R",
        type=diagonal,
        default=diagonal(default_r),
        metavar="R1,R2,...",
        help=f"diagonal of the input weight, one value or one per input (default {default_r} for every input)",
    )
    parser.add_argument(
        "--x0",
        type=numbers(signed=True),
        default=None,
        metavar="X1,X2,...",
        help="start state (default the model's)",
    )
    parser.add_argument(
        "--target",
        type=numbers(signed=True),
        default=None,
        metavar="X1,X2,...",
        help="target state (default the model's)",
    )
    add_pose_options(parser)
    parser.add_argument(
        "--terminal", choices=tuple(TERMINAL_KINDS), default="hard", help="terminal state (default hard)"
    )
    parser.add_argument(
        "--weight", type=nonnegative_float, default=1e7, help="soft terminal weight w (default 1e7)"
    )
    arm_default = "" if arm_integrator == "rk4" else f"; {arm_integrator} for a URDF or MJCF arm"
    parser.add_argument(
        "--integrator", choices=INTEGRATOR_NAMES, default=None, help=f"default rk4{arm_default}"
    )
    parser.set_defaults(arm_integrator=arm_integrator)
    parser.add_argument("--substeps", type=positive_int, default=1, help="explicit integrator sub-steps")
    parser.add_argument("--degree", type=positive_int, default=3, help="collocation degree (default 3)")
    parser.add_argument(
        "--scheme", choices=("legendre", "radau"), default="legendre", help="collocation points"
    )
    parser.add_argument(
        "--guide",
        choices=("none", *(order.value for order in JointOrder)),
        default="none",
        help="the report's guiding constraints",
    )
    parser.add_argument(
        "--windowed", action="store_true", help="guiding constraints on tf/12..tf/6, 5tf/6..11tf/12"
    )
    add_bound_options(parser)
    add_obstacle_options(parser)


def _add_problem_options(parser: argparse.ArgumentParser, *, fixed_time: bool) -> None:
    add_model_option(parser, "--model", "--params")
    parser.add_argument("--N", type=positive_int, default=30, help="number of intervals (default 30)")
    if fixed_time:
        parser.add_argument("--tf", type=positive_float, default=3.0, help="end time in s (default 3)")
    add_model_options(parser, default_r="10" if fixed_time else "0", arm_integrator=ARM_INTEGRATOR)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--plot", type=plot_file, metavar="FILE.png", help="draw states and inputs")
    add_table_options(
        parser, "the trajectory (with --multistart: the best optimum's)" if fixed_time else "the trajectory"
    )
    parser.add_argument("--verbose", action="store_true", help="show the solver's iterations")


def terminal_from(args: argparse.Namespace) -> TerminalCondition:
    return terminal_from_name(args.terminal, args.weight)


def guide_from(args: argparse.Namespace) -> GuidingConstraints | None:
    if args.guide == "none":
        if args.windowed:
            raise UsageError("--windowed needs --guide joint2-later or joint2-earlier")
        return None
    return GuidingConstraints(JointOrder(args.guide), windowed=args.windowed)


def integrator_from(args: argparse.Namespace, model: Model) -> Integrator:
    """``--integrator`` (with its options), or the command's default for the model."""
    name = args.integrator or (args.arm_integrator if isinstance(model, RobotArm) else "rk4")
    return integrator_from_name(name, substeps=args.substeps, degree=args.degree, scheme=args.scheme)


DEFECT_WARNING = 1e-3
"""A plan of a URDF or MJCF arm whose exact integration departs from its next node by more than
this (in the states' units) gets a warning: the integrator is too coarse for the model at that
interval length (light wrists make one RK4 step per 0.1 s miss by up to 1 rad/s; the two-link
arm's output is as it was)."""


@dataclass(frozen=True)
class PlanDefect:
    """How far the exact dynamics (the plant's RK45 at 1e-10) take each node of a plan under
    its input, from the plan's next node: ``per_state`` the largest |x_true - x_plan| over the
    intervals (nx,), in the states' units; ``worst`` its largest entry, ``state`` whose."""

    per_state: tuple[float, ...]
    worst: float
    state: str

    @classmethod
    def of(cls, result: OcpResult, model: Model) -> PlanDefect:
        plant = Plant(model)
        h = float(result.t[1] - result.t[0])
        ends = [plant.simulate(result.x[k], result.u[k : k + 1], h).x_final for k in range(len(result.u))]
        gaps = np.nan_to_num(np.abs(np.asarray(ends) - result.x[1:]), nan=np.inf).max(axis=0)
        worst = int(np.argmax(gaps))
        return cls(tuple(float(g) for g in gaps), float(gaps[worst]), model.x_names[worst])

    def to_dict(self) -> dict[str, Any]:
        return {"per_state": list(self.per_state), "worst": self.worst, "state": self.state}


def _warn_defect(defect: PlanDefect) -> None:
    if defect.worst > DEFECT_WARNING:
        print(
            f"robotmpc: warning: under the plan's inputs the exact dynamics depart from the plan by up to "
            f"{defect.worst:.3g} ({defect.state}) per interval: the integrator is too coarse for this model; "
            "refine with a larger --N (or --substeps, --degree)",
            file=sys.stderr,
        )


def is_benchmark(model: Model) -> bool:
    """True for the report's two-link arm with the benchmark's parameters."""
    return isinstance(model, TwoLinkArm) and model.params == ArmParameters.benchmark()


MULTISTART_HINT = 16
"""The number of guesses the --multistart hint proposes (the report's reproduction uses 16)."""


def multistart_note(problem: FixedTimeProblem, args: argparse.Namespace) -> str | None:
    """The hint at ``--multistart`` for a single solve of the benchmark arm (None otherwise):
    for the report's own problem (its start, target, tf, N, R, exact terminal state, RK4),
    that the default guess leads to the higher of its two local optima."""
    if args.multistart is not None or problem.guide is not None or not is_benchmark(problem.model):
        return None
    search = f"`--multistart K` solves from K diverse guesses and returns the best (say --multistart {MULTISTART_HINT})"
    default_integrator = args.integrator in (None, "rk4") and args.substeps == 1
    if default_integrator and problem == FixedTimeProblem(model=problem.model):
        return (
            "the report's problem has two local optima (joint2-later and joint2-earlier), and a single "
            f"solve from the default guess finds the higher one; {search}"
        )
    return f"the benchmark arm's transfers can have several local optima; a single solve finds one; {search}"


MUJOCO_SAMPLES = 10
"""Samples per interval of the MuJoCo replay of a plan with ``--obstacles``."""


def mujoco_replay(
    args: argparse.Namespace, problem: FixedTimeProblem | MinimumTimeProblem, result: OcpResult
) -> dict[str, Any] | None:
    """With ``--obstacles``: the plan replayed in MuJoCo (``replay_plan``: MuJoCo steps the arm
    from every node under the plan's torque, ``MUJOCO_SAMPLES`` samples per interval, and
    measures every link-obstacle pair with ``mj_geomDistance``) as a JSON record; a record
    with ``skipped`` when the mujoco package is not installed or the plan failed; None
    without ``--obstacles``."""
    path = getattr(args, "obstacles", None)
    if path is None:
        return None
    if not result.success:
        return {"skipped": "the plan did not converge"}
    missing = mujoco_missing()
    if missing is not None:
        return missing
    from robotmpc.control.mujoco_replay import replay_plan
    from robotmpc.models.geometry import read_obstacles
    from robotmpc.ocp.obstacles import collision_model

    collision = collision_model(problem.model, radius=args.link_radius)
    obstacles = read_obstacles(path)
    replay = replay_plan(
        problem.model,
        collision,
        obstacles,
        result.t,
        result.x,
        result.u,
        samples_per_interval=MUJOCO_SAMPLES,
    )
    record: dict[str, Any] = replay.to_dict()
    if getattr(args, "plot", None) is not None:
        _plot_obstacles(args, problem, result, collision.arm, obstacles, replay)
    return record


def _plot_obstacles(
    args: argparse.Namespace,
    problem: FixedTimeProblem | MinimumTimeProblem,
    result: OcpResult,
    arm: RobotArm,
    obstacles: Any,
    replay: Any,
) -> None:
    """``--plot FILE.png`` with ``--obstacles``: also FILE-obstacles.png, the arm in 3D at
    MuJoCo's closest approach among the obstacles, with the distance over time."""
    from robotmpc.reports.animation import obstacle_snapshot
    from robotmpc.reports.figures import save_figure

    figure = obstacle_snapshot(
        result.t,
        result.x,
        arm,
        obstacles,
        at=replay.clearance.t,
        nearest=(replay.t, replay.nearest),
        margin=args.obstacle_margin,
        title=f"closest {replay.clearance.min_distance * 1e3:.1f} mm in MuJoCo",
    )
    target = args.plot.with_name(f"{args.plot.stem}-obstacles.png")
    logger.info("wrote %s", save_figure(figure, target))


def _clearance_inside(problem: FixedTimeProblem | MinimumTimeProblem, result: OcpResult) -> Clearance | None:
    """The smallest distance of the first path constraint at its nodes and at its points
    inside the intervals (``constraint_points``), when it has such points and a plan."""
    if not problem.constraints or problem.constraints[0].intermediate == 0 or not result.success:
        return None
    constraint = problem.constraints[0]
    return clearance(constraint, *constraint_points(constraint, problem.model, result.t, result.x, result.u))


def _print_result(
    result: OcpResult,
    as_json: bool,
    problem: FixedTimeProblem | MinimumTimeProblem,
    task: Task,
    replay: dict[str, Any] | None = None,
    plan: OcpResult | None = None,
) -> None:
    model = problem.model
    defect = PlanDefect.of(result, model) if result.success and isinstance(model, RobotArm) else None
    if defect is not None:
        _warn_defect(defect)
    nearest = [clearance(c, result.t, result.x) for c in problem.constraints]
    inside = _clearance_inside(problem, result)
    if as_json:
        record = result.to_dict()
        if defect is not None:
            record["plan_defect"] = defect.to_dict()
        if nearest:
            record["obstacles"] = nearest[0].to_dict()
            if inside is not None:
                record["obstacles"]["with_points_inside"] = inside.to_dict()
        if plan is not None:
            record["fixed_time_plan"] = _plan_record(plan)
        if replay is not None:
            record["mujoco"] = replay
        print_json(record, task)
        return
    error = ", ".join(f"{v:+.3e}" for v in result.terminal_error)
    print(f"status          {result.status.value} ({result.solver_status}): {result.message}")
    print(f"cost            {result.cost:.6e}")
    print(f"stage cost      {result.stage_cost:.6e}")
    print(f"terminal cost   {result.terminal_cost:.6e}")
    print(f"tf              {result.tf:.6f} s")
    print(f"iterations      {result.iterations}")
    print(f"solve time      {result.solve_time_s * 1e3:.1f} ms")
    print(f"terminal error  [{error}]  (x(tf) - x_target)")
    if plan is not None:
        print(f"started from    {_plan_text(plan)}")
    if defect is not None:
        print(
            f"plan defect     {defect.worst:.3e} ({defect.state}; the exact dynamics from each node, per interval)"
        )
    for near in nearest:
        print(
            f"obstacles       closest {near.distance * 1e3:.2f} mm ({near.pair} at t = {near.t:.3f} s; "
            f"margin {near.margin * 1e3:g} mm, at the nodes)"
        )
    if inside is not None:
        print(
            f"                with the points inside the intervals {inside.distance * 1e3:.2f} mm "
            f"({inside.pair} at t = {inside.t:.3f} s)"
        )
    if replay is not None:
        print_replay(replay, "MuJoCo's simulation from each node")
    if offers_joint_order(model):
        peaks = ", ".join(f"{p:.2f} s" for p in result.peak_times())
        print(f"optimum type    {joint_order(result)} (speed peaks at {peaks})")


def _solve_and_report(
    problem: FixedTimeProblem | MinimumTimeProblem,
    args: argparse.Namespace,
    title: str,
    task: Task,
    note: str | None = None,
) -> int:
    options = IpoptOptions(print_level=5 if args.verbose else 0)
    transcription = MultipleShooting(integrator_from(args, problem.model))
    solver = OcpSolver(problem, transcription, options)
    with solver_output_to_stderr(args.json and args.verbose):
        plan = _fixed_time_plan(problem, transcription, options)
        result = solve_from_plan(solver, plan, on_retry=_say_retry)
    _print_result(result, args.json, problem, task, mujoco_replay(args, problem, result), plan)
    print_note(note, args.json)
    write_tables(args, result)
    if args.plot is not None:
        from robotmpc.reports.figures import plot_trajectories, save_figure

        figure = plot_trajectories(
            [result],
            bounds=problem.bounds,
            title=title,
            x_target=problem.x_target,
            constraints=problem.constraints,
        )
        logger.info("wrote %s", save_figure(figure, args.plot))
    if not result.success:
        print(f"robotmpc: {result.message}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _fixed_time_plan(
    problem: FixedTimeProblem | MinimumTimeProblem, transcription: MultipleShooting, options: IpoptOptions
) -> OcpResult | None:
    """For a minimum-time problem with path constraints: the fixed-time plan past them that its
    solve starts from (``fixed_time_plan_problem``: tf = ``--tf-guess``, R = ``PLAN_R``, through
    ``solve_past_obstacles``), as ``robotmpc run`` does; from the straight line IPOPT stops at
    far slower local optima. None for any other problem."""
    if not isinstance(problem, MinimumTimeProblem) or not problem.constraints:
        return None
    fixed = fixed_time_plan_problem(problem)
    return solve_past_obstacles(OcpSolver(fixed, transcription, options), on_retry=_say_plan_retry)


def _plan_record(plan: OcpResult) -> dict[str, Any]:
    """The JSON's ``fixed_time_plan``: the plan a minimum-time solve started from."""
    return {
        "tf": plan.tf,
        "R": PLAN_R,
        "status": plan.status.value,
        "success": plan.success,
        "cost": plan.cost,
        "iterations": plan.iterations,
        "solve_time_s": plan.solve_time_s,
    }


def _plan_text(plan: OcpResult) -> str:
    what = f"the fixed-time plan past the obstacles (tf = {plan.tf:g} s, R = {PLAN_R:g})"
    if not plan.success:
        return f"the straight line: {what} ended {plan.status.value}"
    return f"{what}, cost {plan.cost:.6e}, {plan.iterations} iterations"


def _say_plan_retry(failed: OcpResult) -> None:
    print(
        f"robotmpc: the fixed-time plan past the obstacles (the minimum-time solve's start) ended "
        f"{failed.status.value} from the straight line; planning again from the optimum without them",
        file=sys.stderr,
    )


def _say_retry(failed: OcpResult) -> None:
    print(
        f"robotmpc: the solve with --obstacles from its first guess ended {failed.status.value}; "
        "solving again from the optimum without the obstacles",
        file=sys.stderr,
    )


def _cmd_ocp(args: argparse.Namespace) -> int:
    if args.multistart is not None:
        check_limit(args.multistart, "starts", "--multistart")
    model = model_from(args.model, "--model/--params")
    task = task_from(args, model, "ocp")
    problem = FixedTimeProblem(
        model=model,
        x0=task.x0,
        x_target=task.x_target,
        tf=args.tf,
        N=args.N,
        R=args.R,
        terminal=terminal_from(args),
        bounds=bounds_from(args, model),
        guide=guide_from(args),
        constraints=constraints_from(args, model),
    )
    title = f"fixed end time tf = {args.tf:g} s, N = {args.N}"
    task.report(args.json)
    if args.multistart is not None:
        return _multistart_and_report(problem, args, title, task)
    if args.workers is not None or args.dask_local or args.scheduler:
        raise UsageError("robotmpc ocp: --workers, --dask-local and --scheduler go with --multistart K")
    return _solve_and_report(problem, args, title, task, multistart_note(problem, args))


def _print_optima(search: MultistartResult) -> None:
    converged = len(search.outcomes) - search.failures
    print(
        f"multi-start     {counted(len(search.outcomes), 'start')}, {converged} converged, "
        f"{counted(len(search.optima), 'distinct optimum', 'distinct optima')} "
        f"(same joint order, cost within rtol {search.rtol:g})"
    )
    print(f"  {'#':>2}  {'cost':<14}{'joint order':<16}{'found':>6}  {'peak |dq| times':<19}found from")
    for rank, optimum in enumerate(search.optima, start=1):
        peaks = ", ".join(f"{p:.2f} s" for p in optimum.peak_times) or "-"
        kinds = ", ".join(f"{kind} {count}" for kind, count in optimum.kinds)
        print(
            f"  {rank:>2}  {optimum.cost:<14.6e}{optimum.joint_order:<16}{optimum.count:>6}  "
            f"{peaks:<19}{kinds}"
        )
    failed = search.to_dict()["failed_statuses"]
    if failed:
        print("  not converged: " + ", ".join(f"{status} {count}" for status, count in failed.items()))
    print("best optimum:")


def _multistart_and_report(
    problem: FixedTimeProblem, args: argparse.Namespace, title: str, task: Task
) -> int:
    from robotmpc.experiments.studies.multistart import multistart

    options = IpoptOptions(max_iter=1000)
    with executor_from(args) as executor:
        search = multistart(
            problem,
            args.multistart,
            seed=args.seed,
            executor=executor,
            transcription=MultipleShooting(integrator_from(args, problem.model)),
            options=options,
        )
    best = search.best
    if args.json:
        record: dict[str, Any] = best.to_dict() if best is not None else {"status": "failed"}
        record["multistart"] = search.to_dict()
        print_json(record, task)
    else:
        _print_optima(search)
        if best is not None:
            _print_result(best, False, problem, task, mujoco_replay(args, problem, best))
    if best is None:
        failed = (
            "the one start did not converge"
            if args.multistart == 1
            else f"none of the {args.multistart} starts converged"
        )
        print(f"robotmpc: {failed}", file=sys.stderr)
        return EXIT_FAILED
    write_tables(args, best)
    if args.plot is not None:
        from robotmpc.reports.figures import plot_trajectories, save_figure

        results = [optimum.result for optimum in search.optima]
        figure = plot_trajectories(
            results,
            bounds=problem.bounds,
            title=title,
            x_target=problem.x_target,
            constraints=problem.constraints,
        )
        logger.info("wrote %s", save_figure(figure, args.plot))
    return EXIT_OK


def _cmd_mintime(args: argparse.Namespace) -> int:
    model = model_from(args.model, "--model/--params")
    task = task_from(args, model, "mintime")
    problem = MinimumTimeProblem(
        model=model,
        x0=task.x0,
        x_target=task.x_target,
        N=args.N,
        R=args.R,
        terminal=terminal_from(args),
        bounds=bounds_from(args, model),
        guide=guide_from(args),
        tf_guess=args.tf_guess,
        constraints=constraints_from(args, model),
    )
    weights = ", ".join(f"{v:g}" for v in np.atleast_1d(problem.R))
    task.report(args.json)
    return _solve_and_report(problem, args, f"minimum time, R = diag({weights}), N = {args.N}", task)


def register(commands: Any) -> None:
    ocp = commands.add_parser("ocp", help="solve the fixed-end-time problem (report section 2a/b)")
    _add_problem_options(ocp, fixed_time=True)
    ocp.add_argument(
        "--multistart",
        type=positive_int,
        metavar="K",
        help="solve from K diverse initial guesses, list the distinct local optima, return the best",
    )
    ocp.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the --multistart guesses")
    add_executor_options(ocp)
    ocp.set_defaults(handler=_cmd_ocp)

    mintime = commands.add_parser("mintime", help="solve the minimum-time problem (report section 2c-e)")
    _add_problem_options(mintime, fixed_time=False)
    mintime.add_argument(
        "--tf-guess",
        type=positive_float,
        default=3.0,
        help="initial guess of tf in s (with --obstacles the end time of the fixed-time plan past them "
        f"that the solve starts from, R = {PLAN_R:g})",
    )
    mintime.set_defaults(handler=_cmd_mintime)
