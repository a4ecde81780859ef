"""``robotmpc reproduce``: the report's experiments beside its numbers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from robotmpc.cli.common import EXIT_OK, arm_parameters, progress_printer

ORDER = 40


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from robotmpc.reproduction import format_table, reproduce_open_loop
    from robotmpc.reproduction.figures import write_open_loop_figures

    reproduction = reproduce_open_loop(arm_parameters(args.params), progress=progress_printer(args.json))
    if args.out is not None:
        write_open_loop_figures(reproduction, args.out)
    if args.json:
        print(json.dumps({"rows": [row.to_dict() for row in reproduction.rows]}))
    else:
        print(format_table(reproduction.rows))
    return EXIT_OK


def register(commands: Any) -> None:
    reproduce = commands.add_parser("reproduce", help="reproduce the report's experiments")
    reproduce.add_argument("part", choices=("open-loop",), help="which section")
    reproduce.add_argument("--params", default="benchmark", help="arm parameters (default: benchmark)")
    reproduce.add_argument("--out", type=Path, help="also write the figures into this folder")
    reproduce.add_argument("--json", action="store_true", help="print the table as one JSON object")
    reproduce.set_defaults(handler=_cmd_reproduce)
