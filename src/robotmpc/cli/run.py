"""``robotmpc run`` (the main job) and ``robotmpc report`` (rebuild its page from stored data)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from robotmpc.cli.common import EXIT_FAILED, EXIT_OK, positive_int, progress_printer

ORDER = 90


def _cmd_run(args: argparse.Namespace) -> int:
    from robotmpc.reports.run import load_scenario, run_main_job, scenario_with

    scenario = load_scenario(args.scenario)
    if args.seeds is not None:
        scenario = scenario_with(scenario, "--seeds", seeds=args.seeds)
    started = time.perf_counter()
    # run_main_job checks the scenario and --out (a new or empty folder, or an earlier run's,
    # whose files it removes first) before any work.
    result = run_main_job(scenario, args.out, progress=progress_printer(False))
    print(f"report: {result.report.resolve()}")
    print(
        f"wall time {time.perf_counter() - started:.0f} s ("
        + ", ".join(f"{part} {seconds:.0f} s" for part, seconds in result.wall_times_s.items())
        + ")"
    )
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from robotmpc.reports.run import rebuild_report

    path = rebuild_report(args.folder)
    print(f"report: {path.resolve()}")
    return EXIT_OK if path.exists() else EXIT_FAILED


def register(commands: Any) -> None:
    run = commands.add_parser("run", help="the main job: reproduce the whole report and write an HTML report")
    run.add_argument(
        "scenario", nargs="?", type=Path, help="a scenario TOML file (default: the built-in scenario)"
    )
    run.add_argument(
        "--out",
        type=Path,
        default=Path("robotmpc-results"),
        help="results folder (default robotmpc-results): new, empty, or an earlier run's (whose own "
        "files are removed first; files robotmpc did not write are kept and never overwritten)",
    )
    run.add_argument(
        "--seeds", type=positive_int, default=None, help="seeds per noisy closed-loop case (default 20)"
    )
    run.set_defaults(handler=_cmd_run)

    report = commands.add_parser("report", help="rebuild report.html from a run's stored data (no solving)")
    report.add_argument("folder", type=Path, help="the results folder of a run")
    report.set_defaults(handler=_cmd_report)
