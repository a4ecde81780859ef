"""``robotmpc reproduce``: the report's experiments beside its numbers."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from robotmpc.cli.common import (
    EXIT_OK,
    StepBar,
    arm_parameters,
    check_output_folder,
    positive_int,
)

ORDER = 40

GUIDED_SEARCHES = 4
"""Multi-start searches of the guided problems in section 2 (two joint orders, plain and windowed)."""
INTEGRATORS = 5
"""Integrators of figure 5 (explicit Euler, Heun, RK4, Legendre and Radau collocation)."""


def open_loop_steps(n_sweep: Sequence[int] | None = None, min_time_n: Sequence[int] | None = None) -> int:
    """How many experiments ``reproduce_open_loop`` announces (one progress message each):
    the exact-terminal solve and its multi-start search, the guided searches and the guided
    solve from the linear guess, figure 3's weights, figure 4's N, figure 5's integrators,
    figure 6's input weights and figure 7's N (N = 30 is figure 6's solve)."""
    from robotmpc.experiments.reproduction.open_loop import (
        DEFAULT_MIN_TIME_N,
        DEFAULT_N_SWEEP,
        REPORT_MIN_TIME,
        REPORT_SOFT,
    )

    n_sweep = DEFAULT_N_SWEEP if n_sweep is None else n_sweep
    min_time_n = DEFAULT_MIN_TIME_N if min_time_n is None else min_time_n
    return (
        2
        + GUIDED_SEARCHES
        + 1
        + len(REPORT_SOFT)
        + len(n_sweep)
        + INTEGRATORS
        + len(REPORT_MIN_TIME)
        + sum(1 for n in min_time_n if n != 30)
    )


def closed_loop_steps() -> int:
    """How many experiments ``reproduce_closed_loop`` announces: Table 3's columns under both
    settings, then figure 12's noisy configurations (each over every seed)."""
    from robotmpc.experiments.reproduction.closed_loop import FIGURE12, TABLE3_COLUMNS

    return 2 * len(TABLE3_COLUMNS) + len(FIGURE12)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tqdm.contrib.logging import logging_redirect_tqdm

    from robotmpc.experiments.reproduction import format_table, reproduce_closed_loop, reproduce_open_loop
    from robotmpc.reports.reproduction_figures import write_closed_loop_figures, write_open_loop_figures

    if args.out is not None:  # before the minutes of solving, not after them
        check_output_folder(args.out, "--out")
    params = arm_parameters(args.params) if args.part == "open-loop" else None
    total = open_loop_steps() if args.part == "open-loop" else closed_loop_steps()
    bar = StepBar(total, desc=args.part, unit="experiment", quiet=args.quiet)
    with logging_redirect_tqdm(), bar:
        if args.part == "open-loop":
            open_loop = reproduce_open_loop(params, progress=bar)
            rows = open_loop.rows
            bar.done()
            if args.out is not None:
                write_open_loop_figures(open_loop, args.out)
        else:
            closed_loop = reproduce_closed_loop(seeds=args.seeds, progress=bar)
            rows = closed_loop.rows
            bar.done()
            if args.out is not None:
                write_closed_loop_figures(closed_loop, args.out)
    if args.json:
        print(json.dumps({"rows": [row.to_dict() for row in rows]}))
    else:
        print(format_table(rows))
    return EXIT_OK


def register(commands: Any) -> None:
    reproduce = commands.add_parser("reproduce", help="reproduce the report's experiments beside its numbers")
    reproduce.add_argument(
        "part", choices=("open-loop", "closed-loop"), help="section 2 (open loop) or 3 (closed loop)"
    )
    reproduce.add_argument(
        "--params", default="benchmark", help="open-loop: arm parameters (default: benchmark)"
    )
    reproduce.add_argument(
        "--seeds",
        type=positive_int,
        default=20,
        help="closed-loop: seeds per noisy configuration (default 20)",
    )
    reproduce.add_argument("--out", type=Path, help="also write the figures into this folder")
    reproduce.add_argument("--json", action="store_true", help="print the table as one JSON object")
    reproduce.add_argument("--quiet", action="store_true", help="no progress bar")
    reproduce.set_defaults(handler=_cmd_reproduce)
