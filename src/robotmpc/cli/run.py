"""``robotmpc run``: the main job on the built-in default scenario."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from robotmpc.cli.common import EXIT_OK, positive_int, progress_printer
from robotmpc.model import ArmParameters

ORDER = 90


def _cmd_run(args: argparse.Namespace) -> int:
    from robotmpc.reproduction import format_table, reproduce_closed_loop, reproduce_open_loop
    from robotmpc.reproduction.figures import write_closed_loop_figures, write_open_loop_figures

    out: Path = args.out
    figures_folder = out / "figures"
    out.mkdir(parents=True, exist_ok=True)
    progress = progress_printer(False)
    started = time.perf_counter()
    open_loop = reproduce_open_loop(ArmParameters.benchmark(), progress=progress)
    figures = write_open_loop_figures(open_loop, figures_folder)
    closed_loop = reproduce_closed_loop(seeds=args.seeds, progress=progress)
    figures += write_closed_loop_figures(closed_loop, figures_folder)
    sections = {"open_loop": open_loop.rows, "closed_loop": closed_loop.rows}
    for name, rows in sections.items():
        (out / f"{name}_table.txt").write_text(format_table(rows) + "\n", encoding="utf-8")
        (out / f"{name}_rows.json").write_text(
            json.dumps({"rows": [row.to_dict() for row in rows]}, indent=1), encoding="utf-8"
        )
        print(format_table(rows), end="\n\n")
    print(f"wrote the tables to {out}/ and {len(figures)} figures to {figures_folder}/")
    print(f"wall time {time.perf_counter() - started:.0f} s")
    return EXIT_OK


def register(commands: Any) -> None:
    run = commands.add_parser("run", help="the main job: reproduce the report and write the results")
    run.add_argument("--out", type=Path, default=Path("robotmpc-results"), help="results folder")
    run.add_argument(
        "--seeds",
        type=positive_int,
        default=20,
        help="seeds per noisy closed-loop configuration (default 20)",
    )
    run.set_defaults(handler=_cmd_run)
