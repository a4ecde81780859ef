"""``robotmpc study``, ``robotmpc studies`` and ``robotmpc study-report``: many closed-loop
runs, the studies shipped with robotmpc, and their statistics."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from robotmpc.cli.common import EXIT_OK, counted, positive_int
from robotmpc.cli.ocp import add_executor_options, executor_from

ORDER = 30
logger = logging.getLogger("robotmpc")


def _cmd_study(args: argparse.Namespace) -> int:
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    from robotmpc.experiments.studies.config import load_study
    from robotmpc.experiments.studies.execution import StudyProgress, run_study
    from robotmpc.experiments.studies.storage import StudyStore

    study = load_study(args.file)
    StudyStore(args.out).check_location()  # a file, under a file, read-only: before any executor starts
    total = study.n_runs if args.limit is None else min(args.limit, study.n_runs)
    bars: list[tqdm[Any]] = []  # made on the first report, once the number of runs to do is known

    def progress(update: StudyProgress) -> None:
        if not bars:
            bars.append(
                tqdm(total=update.total, desc=study.name, unit="run", file=sys.stderr, disable=args.quiet)
            )
        bar = bars[0]
        bar.update(update.done - bar.n)
        bar.set_postfix(failed=update.failed, refresh=False)

    with executor_from(args) as executor, logging_redirect_tqdm():
        try:
            run = run_study(
                study,
                args.out,
                executor=executor,
                resume=args.resume,
                limit=args.limit,
                on_progress=progress,
                repair=args.repair,
            )
        finally:
            for bar in bars:
                bar.close()
    if args.json:
        print(json.dumps(run.to_dict()))
    else:
        print(
            f"study {study.name}: {counted(run.completed, 'run')} done ({run.failed} not ok), "
            f"{run.skipped} already stored, {run.skipped + run.completed} of {total} "
            f"{'(limit) ' if args.limit else ''}in {run.directory}"
        )
        print(
            f"wall time {run.wall_time_s:.1f} s, {run.runs_per_minute:.1f} runs/min on {run.executor}; "
            f"`robotmpc study-report {run.directory}` for the statistics"
        )
    return EXIT_OK


def _cmd_studies(args: argparse.Namespace) -> int:
    from robotmpc.experiments.studies.config import load_study
    from robotmpc.experiments.studies.shipped import shipped_studies, shipped_study

    studies = shipped_studies()
    if args.json:
        records = [
            {
                "name": name,
                "description": text,
                "runs": load_study(name).n_runs,
                "file": str(shipped_study(name)),
            }
            for name, text in studies.items()
        ]
        print(json.dumps({"studies": records}))
        return EXIT_OK
    width = max((len(name) for name in studies), default=0)
    for name, text in studies.items():
        runs = counted(load_study(name).n_runs, "run")
        print(f"{name.ljust(width)}  {text or '(no description)'} ({runs})")
    print("\nrun one with `robotmpc study NAME --out DIR` (or `robotmpc study FILE.toml` for your own)")
    return EXIT_OK


def _cmd_study_report(args: argparse.Namespace) -> int:
    from robotmpc.experiments.studies.statistics import summarize
    from robotmpc.experiments.studies.storage import StudyStore
    from robotmpc.reports.study_figures import write_study_figures

    store = StudyStore(args.directory)
    manifest = store.read_manifest()
    table = store.read_summary()
    statistics = summarize(table, manifest)
    if args.json:
        print(json.dumps(statistics.to_dict()))
    else:
        print(statistics.format_table())
    if not args.no_figures:
        figures = write_study_figures(table, manifest, args.figures or store.directory / "figures")
        if figures:
            print(f"wrote {counted(len(figures), 'figure')} in {figures[0].parent}", file=sys.stderr)
    return EXIT_OK


def register(commands: Any) -> None:
    from robotmpc.experiments.studies.shipped import shipped_studies

    study = commands.add_parser(
        "study",
        help="run a study (Monte Carlo, sweeps), shipped or from a TOML file, into a directory",
    )
    study.add_argument(
        "file",
        type=Path,
        metavar="NAME|FILE.toml",
        help=f"a shipped study by name (`robotmpc studies` lists them: {', '.join(shipped_studies())}) "
        "or a study file",
    )
    study.add_argument("--out", type=Path, required=True, metavar="DIR", help="the study directory")
    study.add_argument("--limit", type=positive_int, metavar="K", help="run only the first K runs")
    study.add_argument(
        "--resume",
        action="store_true",
        help="continue DIR: run only the missing runs (corrupted or foreign chunks are moved to "
        "DIR/quarantine and run again)",
    )
    study.add_argument(
        "--repair",
        action="store_true",
        help="--resume, and keep one copy of every run stored twice (the other chunks are rewritten, "
        "their originals moved to DIR/quarantine)",
    )
    add_executor_options(study)
    study.add_argument("--quiet", action="store_true", help="no progress bar")
    study.add_argument("--json", action="store_true", help="print the session's summary as one JSON object")
    study.set_defaults(handler=_cmd_study)

    studies = commands.add_parser(
        "studies", help="list the studies shipped with robotmpc (robotmpc study NAME)"
    )
    studies.add_argument("--json", action="store_true", help="print one JSON object with a `studies` list")
    studies.set_defaults(handler=_cmd_studies)

    report = commands.add_parser("study-report", help="statistics, box plots and histograms of a study")
    report.add_argument("directory", type=Path, metavar="DIR", help="a study directory")
    report.add_argument("--json", action="store_true", help="print the table as one JSON object")
    report.add_argument(
        "--figures", type=Path, metavar="DIR", help="where to write the figures (default DIR/figures)"
    )
    report.add_argument("--no-figures", action="store_true", help="only the table")
    report.set_defaults(handler=_cmd_study_report)
