"""The ``robotmpc`` command line: parses options into the library's records and calls it.

Exit codes: 0 success, 1 a solve that did not succeed, 2 bad input (one line on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import NoReturn

from robotmpc.errors import ConfigError
from robotmpc.integrators import INTEGRATOR_NAMES, Integrator, integrator_from_name
from robotmpc.model import ArmParameters
from robotmpc.problems import (
    Bounds,
    ExactTerminal,
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    SoftTerminal,
    TerminalCondition,
)
from robotmpc.results import OcpResult
from robotmpc.solver import IpoptOptions, OcpSolver
from robotmpc.transcription import MultipleShooting

__all__ = ["main"]

logger = logging.getLogger("robotmpc")

EXIT_OK = 0
EXIT_SOLVE_FAILED = 1
EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input; printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors instead of usage dumps."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


# -- option types ------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _diagonal(text: str) -> tuple[float, float]:
    parts = [part.strip() for part in text.split(",")]
    try:
        values = [float(part) for part in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be two numbers >= 0 like `10,10`, got {text!r}") from None
    if len(values) != 2 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"must be two numbers >= 0 like `10,10`, got {text!r}")
    return values[0], values[1]


# -- shared option groups --------------------------------------------------------------------


def _add_problem_options(parser: argparse.ArgumentParser, *, fixed_time: bool) -> None:
    parser.add_argument(
        "--params",
        default="benchmark",
        metavar="benchmark|mismatched|FILE.toml",
        help="arm parameters (default: benchmark)",
    )
    parser.add_argument("--N", type=_positive_int, default=30, help="number of intervals (default 30)")
    if fixed_time:
        parser.add_argument("--tf", type=_positive_float, default=3.0, help="end time in s (default 3)")
    default_r = "10,10" if fixed_time else "0,0"
    parser.add_argument(
        "--R",
        type=_diagonal,
        default=_diagonal(default_r),
        metavar="R1,R2",
        help=f"diagonal of the input weight (default {default_r})",
    )
    parser.add_argument(
        "--terminal", choices=("hard", "soft"), default="hard", help="terminal state (default hard)"
    )
    parser.add_argument(
        "--weight", type=_nonnegative_float, default=1e7, help="soft terminal weight w (default 1e7)"
    )
    parser.add_argument("--integrator", choices=INTEGRATOR_NAMES, default="rk4", help="default rk4")
    parser.add_argument("--substeps", type=_positive_int, default=1, help="explicit integrator sub-steps")
    parser.add_argument("--degree", type=_positive_int, default=3, help="collocation degree (default 3)")
    parser.add_argument(
        "--scheme", choices=("legendre", "radau"), default="legendre", help="collocation points"
    )
    parser.add_argument(
        "--guide",
        choices=("none", *(order.value for order in JointOrder)),
        default="none",
        help="the report's guiding constraints",
    )
    parser.add_argument(
        "--windowed", action="store_true", help="guiding constraints on tf/12..tf/6, 5tf/6..11tf/12"
    )
    parser.add_argument(
        "--u-max", type=_positive_float, default=1000.0, help="input bound in N m (default 1000)"
    )
    parser.add_argument(
        "--dq-max",
        type=_positive_float,
        default=1.5 * math.pi,
        help="velocity bound in rad/s (default 3 pi/2)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="draw states and inputs")
    parser.add_argument("--verbose", action="store_true", help="show the solver's iterations")


def _terminal(args: argparse.Namespace) -> TerminalCondition:
    return SoftTerminal(args.weight) if args.terminal == "soft" else ExactTerminal()


def _guide(args: argparse.Namespace) -> GuidingConstraints | None:
    if args.guide == "none":
        if args.windowed:
            raise UsageError("--windowed needs --guide joint2-later or joint2-earlier")
        return None
    return GuidingConstraints(JointOrder(args.guide), windowed=args.windowed)


def _integrator(args: argparse.Namespace) -> Integrator:
    return integrator_from_name(
        args.integrator, substeps=args.substeps, degree=args.degree, scheme=args.scheme
    )


def _bounds(args: argparse.Namespace) -> Bounds:
    return Bounds(u_max=(args.u_max, args.u_max), dq_max=(args.dq_max, args.dq_max))


@contextlib.contextmanager
def _solver_output_to_stderr(enabled: bool) -> Iterator[None]:
    """Send C-level stdout (IPOPT's log) to stderr, keeping stdout for JSON."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _print_result(result: OcpResult, args: argparse.Namespace) -> None:
    if args.json:
        print(json.dumps(result.to_dict()))
        return
    error = ", ".join(f"{v:+.3e}" for v in result.terminal_error)
    print(f"status          {result.status.value} ({result.solver_status}): {result.message}")
    print(f"cost            {result.cost:.6e}")
    print(f"stage cost      {result.stage_cost:.6e}")
    print(f"terminal cost   {result.terminal_cost:.6e}")
    print(f"tf              {result.tf:.6f} s")
    print(f"iterations      {result.iterations}")
    print(f"solve time      {result.solve_time_s * 1e3:.1f} ms")
    print(f"terminal error  [{error}]  (x(tf) - x_target)")
    print(
        f"optimum type    {result.joint_order()} (peaks at {result.peak_times()[0]:.2f} s, "
        f"{result.peak_times()[1]:.2f} s)"
    )


def _plot(
    results: Sequence[OcpResult], path: Path, problem: FixedTimeProblem | MinimumTimeProblem, title: str
) -> None:
    from robotmpc.plots import plot_trajectories, save_figure

    figure = plot_trajectories(results, bounds=problem.bounds, title=title, x_target=problem.x_target)
    save_figure(figure, path)
    logger.info("wrote %s", path)


def _solve_and_report(
    problem: FixedTimeProblem | MinimumTimeProblem, args: argparse.Namespace, title: str
) -> int:
    options = IpoptOptions(print_level=5 if args.verbose else 0)
    solver = OcpSolver(problem, MultipleShooting(_integrator(args)), options)
    with _solver_output_to_stderr(args.json and args.verbose):
        result = solver.solve()
    _print_result(result, args)
    if args.plot is not None:
        _plot([result], args.plot, problem, title)
    if not result.success:
        print(f"robotmpc: {result.message}", file=sys.stderr)
        return EXIT_SOLVE_FAILED
    return EXIT_OK


# -- commands ------------------------------------------------------------------------------------


def _cmd_ocp(args: argparse.Namespace) -> int:
    problem = FixedTimeProblem(
        params=ArmParameters.named(args.params),
        tf=args.tf,
        N=args.N,
        R=args.R,
        terminal=_terminal(args),
        bounds=_bounds(args),
        guide=_guide(args),
    )
    return _solve_and_report(problem, args, f"fixed end time tf = {args.tf:g} s, N = {args.N}")


def _cmd_mintime(args: argparse.Namespace) -> int:
    problem = MinimumTimeProblem(
        params=ArmParameters.named(args.params),
        N=args.N,
        R=args.R,
        terminal=_terminal(args),
        bounds=_bounds(args),
        guide=_guide(args),
        tf_guess=args.tf_guess,
    )
    return _solve_and_report(
        problem, args, f"minimum time, R = diag({args.R[0]:g}, {args.R[1]:g}), N = {args.N}"
    )


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from robotmpc.reproduction import format_table, reproduce_open_loop
    from robotmpc.reproduction.figures import write_open_loop_figures

    params = ArmParameters.named(args.params)
    reproduction = reproduce_open_loop(params, progress=_progress(args))
    if args.out is not None:
        write_open_loop_figures(reproduction, args.out)
    if args.json:
        print(json.dumps({"rows": [row.to_dict() for row in reproduction.rows]}))
    else:
        print(format_table(reproduction.rows))
    return EXIT_OK


def _cmd_run(args: argparse.Namespace) -> int:
    from robotmpc.reproduction import format_table, reproduce_open_loop
    from robotmpc.reproduction.figures import write_open_loop_figures

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    reproduction = reproduce_open_loop(ArmParameters.benchmark(), progress=_progress(args))
    table = format_table(reproduction.rows)
    (out / "open_loop_table.txt").write_text(table + "\n", encoding="utf-8")
    (out / "open_loop_rows.json").write_text(
        json.dumps({"rows": [row.to_dict() for row in reproduction.rows]}, indent=1), encoding="utf-8"
    )
    figures = write_open_loop_figures(reproduction, out / "figures")
    print(table)
    print(f"\nwrote {out / 'open_loop_table.txt'} and {len(figures)} figures in {out / 'figures'}")
    return EXIT_OK


def _progress(args: argparse.Namespace) -> Callable[[str], None]:
    quiet = getattr(args, "json", False)

    def report(message: str) -> None:
        if not quiet:
            print(f"  solving: {message}", file=sys.stderr, flush=True)

    return report


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = _Parser(prog="robotmpc", description="Optimal control and NMPC of a two-link arm.")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    ocp = commands.add_parser("ocp", help="solve the fixed-end-time problem (report section 2a/b)")
    _add_problem_options(ocp, fixed_time=True)
    ocp.set_defaults(handler=_cmd_ocp)

    mintime = commands.add_parser("mintime", help="solve the minimum-time problem (report section 2c-e)")
    _add_problem_options(mintime, fixed_time=False)
    mintime.add_argument("--tf-guess", type=_positive_float, default=3.0, help="initial guess of tf in s")
    mintime.set_defaults(handler=_cmd_mintime)

    reproduce = commands.add_parser("reproduce", help="reproduce the report's experiments")
    reproduce.add_argument("part", choices=("open-loop",), help="which section")
    reproduce.add_argument("--params", default="benchmark", help="arm parameters (default: benchmark)")
    reproduce.add_argument("--out", type=Path, help="also write the figures into this folder")
    reproduce.add_argument("--json", action="store_true", help="print the table as one JSON object")
    reproduce.set_defaults(handler=_cmd_reproduce)

    run = commands.add_parser("run", help="the main job: reproduce the report and write the results")
    run.add_argument("--out", type=Path, default=Path("robotmpc-results"), help="results folder")
    run.set_defaults(handler=_cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``robotmpc`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        handler: Callable[[argparse.Namespace], int] = args.handler
        return handler(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as exc:
        print(f"robotmpc: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("robotmpc: interrupted", file=sys.stderr)
        return 130
