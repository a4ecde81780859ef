"""``robotmpc bench``: time the report's closed loop with every controller mode (a benchmark)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robotmpc.cli.common import EXIT_OK, UsageError, nonnegative_float, nonnegative_int, positive_int
from robotmpc.experiments.bench import MODE_NAMES, ArmTask, BenchConfig, BenchTask, run_bench
from robotmpc.models.integrators import INTEGRATOR_NAMES, integrator_from_name
from robotmpc.ocp.obstacles import DEFAULT_MARGIN

ORDER = 90


def _cmd_bench(args: argparse.Namespace) -> int:
    modes = None  # the task's default modes
    if args.modes is not None:
        modes = tuple(mode.strip() for mode in args.modes.split(","))
        if not all(modes):
            raise UsageError(
                f"robotmpc bench: argument --modes: must be comma-separated mode names "
                f"({', '.join(MODE_NAMES)}), got {args.modes!r}"
            )
    config = BenchConfig(
        repetitions=args.repetitions,
        mc_runs=args.mc_runs,
        workers=args.workers,
        modes=modes,
        task=_task(args),
        peers=not args.no_peers,
    )

    def progress(message: str) -> None:
        print(f"bench: {message}", file=sys.stderr, flush=True)

    report = run_bench(config, progress=progress)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(report.table())
    return EXIT_OK


def _task(args: argparse.Namespace) -> BenchTask | None:
    """The arm task of ``--model`` (None: the report's two-link closed loop)."""
    if args.model is None:
        for option, value in (("--integrator", args.integrator), ("--obstacles", args.obstacles)):
            if value is not None:
                raise UsageError(f"robotmpc bench: argument {option}: needs --model (an arm)")
        return None
    options: dict[str, Any] = {}
    if args.integrator is not None:
        options["integrator"] = integrator_from_name(args.integrator)
    if args.obstacles is not None:
        from robotmpc.models.geometry import read_obstacles

        options["obstacles"] = read_obstacles(args.obstacles)
        options["obstacle_margin"] = args.obstacle_margin
    return ArmTask(model=args.model, **options)


def register(commands: Any) -> None:
    bench = commands.add_parser(
        "bench", help="time the report's closed loop with every controller mode against a plain Opti baseline"
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object with a `modes` list")
    bench.add_argument(
        "--repetitions", type=positive_int, default=5, help="closed loops per mode, interleaved (default 5)"
    )
    bench.add_argument(
        "--mc-runs", type=nonnegative_int, default=400, help="Monte Carlo closed loops (default 400; 0: none)"
    )
    bench.add_argument(
        "--workers", type=positive_int, default=None, help="Monte Carlo processes (default: all cores)"
    )
    bench.add_argument(
        "--modes",
        default=None,
        metavar="M1,M2",
        help=f"comma-separated subset of {', '.join(MODE_NAMES)} (baseline required; default all, "
        "for an arm all but ipopt-per-horizon)",
    )
    bench.add_argument(
        "--model",
        default=None,
        metavar="ARM",
        help="time a rest-to-rest move of a real arm (robotmpc robots, .urdf, .xml) instead of the "
        "report's two-link loop: N = 30, h = 0.05 s, home -> target",
    )
    bench.add_argument(
        "--integrator",
        choices=[name for name in INTEGRATOR_NAMES if name != "collocation"],
        default=None,
        help="the arm controllers' integrator (default heun; with --model)",
    )
    bench.add_argument(
        "--obstacles",
        default=None,
        metavar="FILE.toml",
        help="with --model: the arm's links stay --obstacle-margin away from these obstacles at every node "
        "(modes baseline, ipopt-pinned and sqp; the baseline takes the same rows)",
    )
    bench.add_argument(
        "--obstacle-margin",
        type=nonnegative_float,
        default=DEFAULT_MARGIN,
        help=f"with --obstacles: m (default {DEFAULT_MARGIN:g})",
    )
    bench.add_argument(
        "--no-peers", action="store_true", help="skip the peers (Opti + IPOPT is the baseline mode anyway)"
    )
    bench.set_defaults(handler=_cmd_bench)
