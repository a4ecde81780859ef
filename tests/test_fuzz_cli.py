"""Random command lines end with exit code 0, 1 or 2, never with a traceback.

The command lines are built from every command's options as ``robotmpc.cli.build_parser()``
defines them, with hostile values: huge, negative, NaN, inf, empty, text, lists of the wrong
length, and paths that are folders, files, missing, symlink loops or binary. Each runs in
process through ``robotmpc.cli.main`` in a fresh sandbox folder (the current directory),
within a time bound.

Long work never runs: ``run``, ``study``, ``bench``, ``reproduce``, multi-start, Dask and
the region map stop where their work would start (``ReachedWork``: the input passed every
check). In the default test the solvers and closed loops stop there too, so that every
option's checks are fuzzed in seconds; the ``slow`` variant solves for real (small problems).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import signal
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotmpc.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]

EXCLUDED = {"--dask-local", "--help", "-h"}  # a Dask cluster is long work; --help exits by design
"""Options never drawn."""


class ReachedWork(BaseException):
    """Raised where long work would start (not an error: the input passed every check)."""


class TimedOut(BaseException):
    """An example ran longer than its bound."""


def _reached(*args: Any, **kwargs: Any) -> Any:
    raise ReachedWork


# Long work that never runs, as (module, attribute).
ALWAYS_STOPPED = (
    ("robotmpc.experiments.reproduction", "reproduce_open_loop"),
    ("robotmpc.experiments.reproduction", "reproduce_closed_loop"),
    ("robotmpc.reports.run", "stability_part"),
    ("robotmpc.experiments.studies.multistart", "multistart"),
    ("robotmpc.experiments.studies.execution", "run_study"),
    ("robotmpc.experiments.studies.execution.DaskExecutor", "__init__"),
    ("robotmpc.cli.bench", "run_bench"),
    ("robotmpc.control.receding", "region_of_attraction"),
)
# What the default test stops as well: every solve, terminal design and closed loop.
STOPPED_WHEN_FAST = (
    ("robotmpc.ocp.solver.OcpSolver", "__init__"),
    ("robotmpc.control.shrinking.ShrinkingHorizonMpc", "__init__"),
    ("robotmpc.control.receding.RecedingHorizonMpc", "__init__"),
    ("robotmpc.control.terminal", "design_terminal"),
    ("robotmpc.cli.mpc", "design_terminal"),  # the names the commands imported
    ("robotmpc.cli.stability", "design_terminal"),
)


def _target(dotted: str) -> Any:
    """A module or a class of a module by its dotted name."""
    try:
        return importlib.import_module(dotted)
    except ImportError:
        module, _, name = dotted.rpartition(".")
        return getattr(importlib.import_module(module), name)


STRICT = bool(os.environ.get("ROBOTMPC_FUZZ_STRICT"))
"""With ROBOTMPC_FUZZ_STRICT=1, an OSError that only main's last resort turned into one line
fails the example with its traceback: it shows which check is missing where."""


def _reraise(exc: OSError) -> str:
    raise exc


@contextlib.contextmanager
def _stopped(fast: bool) -> Iterator[None]:
    with contextlib.ExitStack() as stack:
        for dotted, attribute in ALWAYS_STOPPED + (STOPPED_WHEN_FAST if fast else ()):
            target = _target(dotted)
            if hasattr(target, attribute):  # a command that no longer imports the name needs no stop
                stack.enter_context(mock.patch.object(target, attribute, _reached))
        if STRICT:
            stack.enter_context(mock.patch("robotmpc.cli._os_error_line", _reraise))
        yield


@contextlib.contextmanager
def _time_bound(seconds: float) -> Iterator[None]:
    def expire(signum: int, frame: Any) -> None:
        raise TimedOut(f"longer than {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _sandbox(folder: Path) -> None:
    """The files that the path values name, made afresh for each example."""
    (folder / "adir").mkdir()
    (folder / "adir.png").mkdir()
    (folder / "afile.txt").write_text("x")
    (folder / "bad.toml").write_text("[[[ not toml")
    (folder / "binary.toml").write_bytes(b"\x00\xff\xfe\x80")
    (folder / "empty.toml").write_text("")
    (folder / "nothing.toml").write_text("parts = []\n")
    (folder / "arm.toml").write_text(
        "[physical]\nm1 = 10.0\nm2 = 5.0\nm3 = 1.0\nJ1 = 1.0\nJ2 = 0.5\nl1 = 1.0\nl2 = 0.8\n"
    )
    (folder / "loop.toml").symlink_to("loop.toml")
    (folder / "run").mkdir()
    (folder / "run" / "manifest.json").write_text('{"written_by": "robotmpc run", "files": []}')
    (folder / "corrupt").mkdir()
    (folder / "corrupt" / "manifest.json").write_text("{")


PATHS = [
    "adir",
    "adir.png",
    "afile.txt",
    "bad.toml",
    "binary.toml",
    "empty.toml",
    "nothing.toml",
    "arm.toml",
    "loop.toml",
    "run",
    "corrupt",
    "missing",
    "missing/x.png",
    "missing.toml",
    "afile.txt/x.png",
    "x.png",
    "X.PNG",
    "a" * 300 + ".png",
    "a" * 300 + ".toml",
    "/",
    "/dev/null",
    str(REPO / "studies" / "figure12.toml"),
]
NUMBERS = [
    "0",
    "1",
    "2",
    "3",
    "-1",
    "-0",
    "0.5",
    "1e-300",
    "1e308",
    "-1e308",
    "1e400",
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "Infinity",
    "5001",
    "10001",
    "100001",
    "99999999999999999999",
    "1e3",
    "0x10",
    "1_000",
    "\uff13",  # a full-width digit three: int() takes it
]
LISTS = ["1,2", "1,2,3", "1,2,3,4", "-1,2", "1,,2", ",", "1,nan", "inf,1", "0,0", "1e308,1e308", "-1,0,0,0"]
TEXT = ["", " ", "x", "-", "--", "-x", "ü", "a" * 300, "benchmark", "mismatched", "tcp", "baseline"]
MODELS = [
    "benchmark",
    "mismatched",
    "nosuchmodule:f",
    "robotmpc:nothing",
    "math:pi",
    "os:getcwd",
    f"{REPO / 'examples' / 'cartpole.py'}:cartpole",
    f"{REPO / 'examples' / 'cartpole.py'}:nothing",
    "missing.py:f",
]
HOSTILE = st.sampled_from(NUMBERS + LISTS + TEXT + PATHS)
# Free text: no ':' (a module:callable spec would import and call whatever it names) and
# nothing that a real command line cannot hold (NUL, unpaired surrogates).
FREE_TEXT = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00:"), max_size=12
)


@dataclass(frozen=True)
class Command:
    name: str
    positionals: tuple[argparse.Action, ...]
    options: tuple[argparse.Action, ...]


def _commands() -> dict[str, Command]:
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    commands = {}
    for name, sub in subparsers.choices.items():
        actions = [a for a in sub._actions if not isinstance(a, argparse._HelpAction)]
        commands[name] = Command(
            name,
            tuple(a for a in actions if not a.option_strings),
            tuple(a for a in actions if a.option_strings and not set(a.option_strings) & EXCLUDED),
        )
    return commands


COMMANDS = _commands()


# Values of the right form, many of them extreme: they pass the option's type and test the
# checks behind it.
TYPED = {
    "positive_int": ["1", "2", "3", "5", "10", "5001", "10001", "100001", "99999999999999999999"],
    "nonnegative_int": ["0", "1", "2", "5", "100001", "99999999999999999999"],
    "positive_float": ["1e-300", "1e-9", "0.01", "0.1", "0.5", "1", "3", "20", "1e5", "1e308"],
    "nonnegative_float": ["0", "1e-300", "0.5", "1", "1e7", "1e308"],
    "parse": [
        "0",
        "1",
        "10",
        "1e-300",
        "1e308",
        "1,2",
        "0,1e-6",
        "1,2,3",
        "1,2,3,4",
        "-1,0,0,0",
        "1,0,0,0,0",
    ],
    "diagonal": ["0", "1", "10", "0,1e-6", "1e308", "1,2,3"],
    "plot_file": ["x.png", "X.PNG", "adir.png", "missing/x.png", "afile.txt/x.png", "a" * 300 + ".png"],
    "csv_file": ["x.csv", "X.CSV", "adir", "missing/x.csv", "afile.txt/x.csv", "a" * 300 + ".csv", "x.png"],
    "parquet_file": ["x.parquet", "x.pq", "missing/x.parquet", "afile.txt/x.pq", "a" * 300 + ".parquet"],
    "Path": PATHS,
}


def _values(action: argparse.Action) -> st.SearchStrategy[str]:
    dest = action.dest
    if dest == "scheduler":  # never a real address: connecting is long work
        return st.sampled_from(["", "x", "localhost:8786", "udp:x", "tcp"])
    typed = TYPED.get(getattr(action.type, "__name__", ""), [])
    if action.choices:
        typed = [str(c) for c in action.choices]
    if dest in ("model", "plant_model", "legacy_controller", "params"):
        typed = [*MODELS, "arm.toml", "loop.toml", "binary.toml", "adir", "a" * 300 + ".toml"]
    if dest == "modes":
        typed = ["", ",", "baseline", "baseline,rti", "rti", "baseline,,sqp", "baseline,turbo"]
    if dest == "out":
        typed = [
            "new",
            "adir",
            "run",
            "afile.txt",
            "afile.txt/x",
            "missing/deeper",
            "/",
            "corrupt",
            "loop.toml",
        ]
    strategies = [HOSTILE, FREE_TEXT]
    if typed:  # twice as likely as a hostile value
        strategies = [st.sampled_from(typed), st.sampled_from(typed), *strategies]
    return st.one_of(strategies)


@st.composite
def command_lines(draw: st.DrawFn) -> list[str]:
    command = COMMANDS[draw(st.sampled_from(sorted(COMMANDS)))]
    argv = [command.name]
    for action in command.positionals:
        if action.nargs == "?" and draw(st.booleans()):
            continue
        argv.append(draw(_values(action)))
    chosen = (
        draw(st.lists(st.sampled_from(command.options), max_size=4, unique_by=lambda a: a.dest))
        if command.options
        else []
    )
    for action in chosen:
        flag = draw(st.sampled_from(action.option_strings))
        if action.nargs == 0:
            argv.append(flag)
            continue
        value = draw(_values(action))
        argv += [f"{flag}={value}"] if draw(st.booleans()) else [flag, value]
    return argv


def _run(argv: list[str], *, fast: bool, seconds: float) -> None:
    """``main(argv)`` in a fresh sandbox: exit 0, 1 or 2 (or long work reached), no traceback."""
    out, err = io.StringIO(), io.StringIO()
    with tempfile.TemporaryDirectory() as folder:
        _sandbox(Path(folder))
        try:
            with (
                contextlib.chdir(folder),
                _stopped(fast),
                contextlib.redirect_stdout(out),
                contextlib.redirect_stderr(err),
                _time_bound(seconds),
            ):
                code = main(argv)
        except ReachedWork:
            return
        except SystemExit as exc:  # only --help (as a value, `-h` is an option to argparse)
            assert exc.code == 0, (argv, exc.code, err.getvalue())
            return
        except TimedOut as exc:
            pytest.fail(f"{argv}: {exc}")
    assert isinstance(code, int) and code in (0, 1, 2), (argv, code, err.getvalue())
    assert "Traceback" not in err.getvalue(), (argv, err.getvalue())
    if code == 2:
        assert err.getvalue().strip().count("\n") == 0, (argv, err.getvalue())


_SETTINGS = {
    "derandomize": True,
    "deadline": None,
    "database": None,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.filter_too_much],
}


@settings(max_examples=150, **_SETTINGS)
@given(argv=command_lines())
def test_random_command_lines_end_with_an_exit_code(argv):
    _run(argv, fast=True, seconds=10)


@pytest.mark.slow
@settings(max_examples=3000, **_SETTINGS)
@given(argv=command_lines())
def test_random_command_lines_end_with_an_exit_code_many(argv):
    _run(argv, fast=True, seconds=10)


@pytest.mark.slow
@settings(max_examples=300, **_SETTINGS)
@given(argv=command_lines())
def test_random_command_lines_solving_for_real(argv):
    _run(argv, fast=False, seconds=120)
