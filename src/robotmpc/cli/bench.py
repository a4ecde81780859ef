"""``robotmpc bench``: time the report's closed loop with every controller mode (a benchmark)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robotmpc.cli.common import EXIT_OK, UsageError, nonnegative_int, positive_int
from robotmpc.experiments.bench import MODE_NAMES, BenchConfig, run_bench

ORDER = 90


def _cmd_bench(args: argparse.Namespace) -> int:
    modes = MODE_NAMES
    if args.modes is not None:
        modes = tuple(mode.strip() for mode in args.modes.split(","))
        if not all(modes):
            raise UsageError(
                f"robotmpc bench: argument --modes: must be comma-separated mode names "
                f"({', '.join(MODE_NAMES)}), got {args.modes!r}"
            )
    config = BenchConfig(
        repetitions=args.repetitions, mc_runs=args.mc_runs, workers=args.workers, modes=modes
    )

    def progress(message: str) -> None:
        print(f"bench: {message}", file=sys.stderr, flush=True)

    report = run_bench(config, progress=progress)
    if args.json:
        print(json.dumps(report.to_dict()))
    else:
        print(report.table())
    return EXIT_OK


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
        help=f"comma-separated subset of {', '.join(MODE_NAMES)} (baseline required)",
    )
    bench.set_defaults(handler=_cmd_bench)
