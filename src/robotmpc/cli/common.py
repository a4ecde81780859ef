"""What every command module shares: exit codes, one-line errors, option types."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable, Iterator
from typing import NoReturn

from robotmpc.models.two_link import ArmParameters

__all__ = [
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_USAGE",
    "UsageError",
    "arm_parameters",
    "diagonal",
    "nonnegative_float",
    "positive_float",
    "positive_int",
    "progress_printer",
    "solver_output_to_stderr",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input; printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors instead of usage dumps."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def nonnegative_floats(count: int, example: str) -> Callable[[str], tuple[float, ...]]:
    """A type for ``count`` comma-separated numbers >= 0 (one number is broadcast)."""

    def parse(text: str) -> tuple[float, ...]:
        message = f"must be one or {count} numbers >= 0 like `{example}`, got {text!r}"
        try:
            values = [float(part) for part in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(message) from None
        if len(values) == 1:
            values = values * count
        if len(values) != count or not all(math.isfinite(v) and v >= 0 for v in values):
            raise argparse.ArgumentTypeError(message)
        return tuple(values)

    return parse


def diagonal(text: str) -> tuple[float, float]:
    """Two comma-separated numbers >= 0, the diagonal of a 2x2 weight."""
    parts = [part.strip() for part in text.split(",")]
    message = f"must be two numbers >= 0 like `10,10`, got {text!r}"
    try:
        values = [float(part) for part in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(message) from None
    if len(values) != 2 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(message)
    return values[0], values[1]


def arm_parameters(spec: str) -> ArmParameters:
    """``benchmark``, ``mismatched`` or FILE.toml (ConfigError otherwise)."""
    return ArmParameters.named(spec)


@contextlib.contextmanager
def solver_output_to_stderr(enabled: bool) -> Iterator[None]:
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


def progress_printer(quiet: bool) -> Callable[[str], None]:
    """A progress callback that writes one line per message to stderr (unless quiet)."""

    def report(message: str) -> None:
        if not quiet:
            print(f"  {message}", file=sys.stderr, flush=True)

    return report
