"""``robotmpc run``: the main job on the built-in default scenario."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from robotmpc.cli.common import EXIT_OK, progress_printer
from robotmpc.model import ArmParameters

ORDER = 90


def _cmd_run(args: argparse.Namespace) -> int:
    from robotmpc.reproduction import format_table, reproduce_open_loop
    from robotmpc.reproduction.figures import write_open_loop_figures

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    reproduction = reproduce_open_loop(ArmParameters.benchmark(), progress=progress_printer(False))
    table = format_table(reproduction.rows)
    (out / "open_loop_table.txt").write_text(table + "\n", encoding="utf-8")
    (out / "open_loop_rows.json").write_text(
        json.dumps({"rows": [row.to_dict() for row in reproduction.rows]}, indent=1), encoding="utf-8"
    )
    figures = write_open_loop_figures(reproduction, out / "figures")
    print(table)
    print(f"\nwrote {out / 'open_loop_table.txt'} and {len(figures)} figures in {out / 'figures'}")
    return EXIT_OK


def register(commands: Any) -> None:
    run = commands.add_parser("run", help="the main job: reproduce the report and write the results")
    run.add_argument("--out", type=Path, default=Path("robotmpc-results"), help="results folder")
    run.set_defaults(handler=_cmd_run)
