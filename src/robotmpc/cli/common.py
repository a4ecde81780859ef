"""What every command module shares: exit codes, one-line errors, option types."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

from robotmpc.errors import ConfigError
from robotmpc.models import Bounds, Model, load
from robotmpc.models.loading import MODEL_SPEC_HELP
from robotmpc.models.two_link import ArmParameters
from robotmpc.reports.files import check_output_folder, os_reason, unwritable_folder

__all__ = [
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_USAGE",
    "UsageError",
    "add_bound_options",
    "add_model_option",
    "arm_parameters",
    "bounds_from",
    "check_output_folder",
    "diagonal",
    "model_from",
    "nonnegative_float",
    "numbers",
    "plot_file",
    "positive_float",
    "positive_int",
    "progress_printer",
    "solver_output_to_stderr",
    "unwritable_folder",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


class UsageError(Exception):
    """Bad command-line input; printed as one line, exit code 2."""


# A value that starts like a negative number (`-1,2`, `-.5`, `-1e3`, `-inf`): argparse takes
# only plain `-1` and `-1.5` for numbers and everything else after a dash for an option.
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors instead of usage dumps, no abbreviated options (``--tf``
    must not silently mean ``--tf-guess``), and option values that look like negative numbers
    or lists of them (``--x0 -1,0,0,0``) passed to the option's type, which says what is wrong."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message}")

    def _get_values(self, action: argparse.Action, arg_strings: list[str]) -> Any:
        # Python 3.11 drops the value of `--option=--` and stores [] unchecked; keep "--" as the
        # value, so that the option's type or choices refuse it.
        if action.nargs is None and action.option_strings and arg_strings == ["--"]:
            value = self._get_value(action, "--")
            self._check_value(action, value)
            return value
        return super()._get_values(action, arg_strings)

    def _parse_optional(self, arg_string: str) -> Any:
        # No option of robotmpc starts with a dash and a digit, so such a string is a value.
        if _NEGATIVE_VALUE.match(arg_string):
            return None
        return super()._parse_optional(arg_string)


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


def model_from(spec: str, option: str = "--model") -> Model:
    """The model ``--model`` names (``robotmpc.models.load``; ConfigError otherwise, also when
    its file cannot be read: a symlink loop, a name too long, no permission)."""
    try:
        return load(spec)
    except OSError as exc:
        raise ConfigError(f"{option}: cannot read `{spec}`: {os_reason(exc)}") from None


def arm_parameters(spec: str, option: str = "--params") -> ArmParameters:
    """``benchmark``, ``mismatched`` or FILE.toml (ConfigError otherwise, also when the file
    cannot be read)."""
    try:
        return ArmParameters.named(spec)
    except OSError as exc:
        raise ConfigError(f"{option}: cannot read `{spec}`: {os_reason(exc)}") from None


def plot_file(text: str) -> Path:
    """The type of ``--plot FILE.png``: checked before any solve (the figure is drawn after it):
    a .png name that is not a directory, in an existing folder that can be written."""
    path = Path(text)
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"must be a file name, got {text!r}")
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"must be a file name ending in .png, got {text!r}")
    try:
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"`{text}` is a directory; give a file name ending in .png")
        parent = path.parent
        if not parent.exists():
            raise argparse.ArgumentTypeError(f"the folder `{parent}` does not exist")
        reason = unwritable_folder(parent)
    except OSError as exc:  # a name too long, a symlink loop on the way
        raise argparse.ArgumentTypeError(f"`{text}`: {os_reason(exc)}") from None
    if reason is not None:
        raise argparse.ArgumentTypeError(reason)
    return path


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
