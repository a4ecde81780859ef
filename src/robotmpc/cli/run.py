"""``robotmpc run`` (the main job) and ``robotmpc report`` (rebuild its page from stored data)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robotmpc.cli.common import EXIT_FAILED, EXIT_OK, StepBar, positive_int

if TYPE_CHECKING:
    from robotmpc.reports.files import RunMode

ORDER = 90


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm.contrib.logging import logging_redirect_tqdm

    from robotmpc.reports.run import load_scenario, run_main_job, scenario_with

    scenario = load_scenario(args.scenario)
    if args.seeds is not None:
        scenario = scenario_with(scenario, "--seeds", seeds=args.seeds)
    mode: RunMode = "force" if args.force else "resume" if args.resume else "new"
    started = time.perf_counter()
    # run_main_job checks the scenario and --out (a new or empty folder; an earlier run's only
    # with --force or --resume) before any work.
    bar = StepBar(len(scenario.run_parts), desc="run", unit="part", quiet=args.quiet, steps="parts")
    with logging_redirect_tqdm(), bar:
        result = run_main_job(scenario, args.out, progress=bar, mode=mode, workers=args.workers)
        bar.done()
    print(f"report: {result.report.resolve()}")
    times = ", ".join(
        f"{part} {seconds:.0f} s" + (" (kept)" if part in result.kept else "")
        for part, seconds in result.wall_times_s.items()
    )
    print(f"wall time {time.perf_counter() - started:.0f} s ({times})")
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from robotmpc.reports.run import rebuild_report

    path = rebuild_report(args.folder)
    print(f"report: {path.resolve()}")
    return EXIT_OK if path.exists() else EXIT_FAILED


def register(commands: Any) -> None:
    run = commands.add_parser(
        "run",
        help="the main job: the report's study, or your own scenario's arm and task, solved and "
        "written as an HTML report",
    )
    run.add_argument(
        "scenario",
        nargs="?",
        type=Path,
        metavar="SCENARIO.toml",
        help="a scenario TOML file (default: the report's study)",
    )
    run.add_argument(
        "--out",
        type=Path,
        default=Path("robotmpc-results"),
        metavar="DIR",
        help="results folder (default robotmpc-results): new or empty; the folder of an earlier run "
        "only with --force or --resume (files robotmpc did not write are kept and never overwritten)",
    )
    again = run.add_mutually_exclusive_group()
    again.add_argument(
        "--force",
        action="store_true",
        help="replace the earlier run in DIR: remove the files it wrote (and nothing else) first",
    )
    again.add_argument(
        "--resume",
        action="store_true",
        help="continue the earlier run of the same scenario in DIR: keep the parts it finished, run "
        "the others (another scenario is refused)",
    )
    run.add_argument(
        "--seeds", type=positive_int, default=None, help="seeds per noisy closed-loop case (default 20)"
    )
    run.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="processes of the region-of-attraction map (default: all cores; 1 runs in this process)",
    )
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(handler=_cmd_run)

    report = commands.add_parser("report", help="rebuild report.html from a run's stored data (no solving)")
    report.add_argument("folder", type=Path, help="the results folder of a run")
    report.set_defaults(handler=_cmd_report)
