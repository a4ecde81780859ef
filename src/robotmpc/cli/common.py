"""What every command module shares: exit codes, one-line errors, option types."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from collections.abc import Callable, Iterator
from typing import NoReturn

from robotmpc.models import Bounds, Model, load
from robotmpc.models.loading import MODEL_SPEC_HELP
from robotmpc.models.two_link import ArmParameters

__all__ = [
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_USAGE",
    "UsageError",
    "add_bound_options",
    "add_model_option",
    "arm_parameters",
    "bounds_from",
    "diagonal",
    "model_from",
    "nonnegative_float",
    "numbers",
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


def numbers(*, positive: bool = False, signed: bool = False) -> Callable[[str], float | tuple[float, ...]]:
    """A type for comma-separated finite numbers (>= 0, > 0 with ``positive``, any sign with
    ``signed``): one number as a float (the records broadcast it), several as a tuple whose
    length the records check against the model."""
    bound = "finite numbers" if signed else ("numbers > 0" if positive else "numbers >= 0")

    def parse(text: str) -> float | tuple[float, ...]:
        message = f"must be one or more comma-separated {bound} like `10,10`, got {text!r}"
        try:
            values = [float(part) for part in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(message) from None
        if not all(math.isfinite(v) and (signed or (v > 0 if positive else v >= 0)) for v in values):
            raise argparse.ArgumentTypeError(message)
        return values[0] if len(values) == 1 else tuple(values)

    return parse


def diagonal(text: str) -> float | tuple[float, ...]:
    """The diagonal of a weight: one number >= 0 for every entry, or one per entry."""
    return numbers()(text)


def model_from(spec: str) -> Model:
    """The model ``--model`` names (``robotmpc.models.load``; ConfigError otherwise)."""
    return load(spec)


def arm_parameters(spec: str) -> ArmParameters:
    """``benchmark``, ``mismatched`` or FILE.toml (ConfigError otherwise)."""
    return ArmParameters.named(spec)


def add_model_option(
    parser: argparse.ArgumentParser, *names: str, dest: str = "model", role: str = "the model"
) -> None:
    """``--model SPEC`` (and its aliases ``names``): benchmark, mismatched, FILE.toml, module:callable."""
    parser.add_argument(
        *(names or ("--model",)),
        dest=dest,
        default="benchmark",
        metavar="SPEC",
        help=f"{role}: {MODEL_SPEC_HELP} (default benchmark)",
    )


def add_bound_options(parser: argparse.ArgumentParser) -> None:
    """``--u-max`` and ``--dq-max``: the model's bounds replaced (``bounds_from``)."""
    parser.add_argument(
        "--u-max",
        type=numbers(positive=True),
        default=None,
        metavar="U1,...",
        help="input bound |u_i| <= u_max, one value or one per input "
        "(default the model's: 1000 N m for the two-link arm)",
    )
    parser.add_argument(
        "--dq-max",
        type=numbers(positive=True),
        default=None,
        metavar="DQ1,...",
        help="joint velocity bound, one value or one per joint "
        "(arms; default the model's: 3 pi/2 rad/s for the two-link arm)",
    )


def bounds_from(args: argparse.Namespace, model: Model) -> Bounds:
    """The model's bounds with ``--u-max`` and ``--dq-max`` applied (``Bounds.with_limits``):
    one value applies to every input (joint), several must match the model's count."""
    u_max, dq_max = getattr(args, "u_max", None), getattr(args, "dq_max", None)
    if dq_max is not None and model.nq is None:
        raise UsageError(
            f"robotmpc: --dq-max: model `{model.name}` has no joints (set its bounds in the model)"
        )
    return model.bounds.with_limits(u_max=u_max, dq_max=dq_max, nq=model.nq)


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
