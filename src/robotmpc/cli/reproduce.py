"""``robotmpc reproduce``: the report's experiments beside its numbers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from robotmpc.cli.common import (
    EXIT_OK,
    arm_parameters,
    check_output_folder,
    positive_int,
    progress_printer,
)

ORDER = 40


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from robotmpc.experiments.reproduction import format_table, reproduce_closed_loop, reproduce_open_loop
    from robotmpc.reports.reproduction_figures import write_closed_loop_figures, write_open_loop_figures

    if args.out is not None:  # before the minutes of solving, not after them
        check_output_folder(args.out, "--out")
    params = arm_parameters(args.params) if args.part == "open-loop" else None
    progress = progress_printer(args.json)
    if args.part == "open-loop":
        open_loop = reproduce_open_loop(params, progress=progress)
        rows = open_loop.rows
        if args.out is not None:
            write_open_loop_figures(open_loop, args.out)
    else:
        closed_loop = reproduce_closed_loop(seeds=args.seeds, progress=progress)
        rows = closed_loop.rows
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
    reproduce.set_defaults(handler=_cmd_reproduce)
