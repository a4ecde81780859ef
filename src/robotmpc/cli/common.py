"""What every command module shares: exit codes, one-line errors, option types."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, NoReturn

from robotmpc._export import CSV_SUFFIXES, PARQUET_SUFFIXES, check_output_file
from robotmpc.errors import ConfigError
from robotmpc.models import Bounds, Model, load
from robotmpc.models.loading import MODEL_SPEC_HELP
from robotmpc.models.two_link import ArmParameters
from robotmpc.ocp.obstacles import DEFAULT_MARGIN, DEFAULT_POINTS, DEFAULT_RADIUS, obstacle_constraint
from robotmpc.ocp.problems import StateConstraint
from robotmpc.reports.files import check_output_folder, os_reason, unwritable_folder

__all__ = [
    "EXIT_FAILED",
    "EXIT_OK",
    "EXIT_USAGE",
    "StepBar",
    "UsageError",
    "add_bound_options",
    "add_model_option",
    "add_obstacle_options",
    "add_plant_options",
    "arm_parameters",
    "bounds_from",
    "check_output_folder",
    "constraints_from",
    "counted",
    "csv_file",
    "diagonal",
    "model_from",
    "mujoco_missing",
    "nonnegative_float",
    "numbers",
    "parquet_file",
    "plot_file",
    "positive_float",
    "positive_int",
    "print_replay",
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


def _output_file(text: str, suffixes: Sequence[str]) -> Path:
    """A file name ending in one of ``suffixes`` that is not a directory, in an existing folder
    that can be written (an ``ArgumentTypeError`` saying why not)."""
    path = Path(text)
    allowed = " or ".join(suffixes)
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"must be a file name, got {text!r}")
    if path.suffix.lower() not in suffixes:
        raise argparse.ArgumentTypeError(f"must be a file name ending in {allowed}, got {text!r}")
    try:
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"`{text}` is a directory; give a file name ending in {allowed}")
        parent = path.parent
        if not parent.exists():
            raise argparse.ArgumentTypeError(f"the folder `{parent}` does not exist")
        reason = unwritable_folder(parent)
    except OSError as exc:  # a name too long, a symlink loop on the way
        raise argparse.ArgumentTypeError(f"`{text}`: {os_reason(exc)}") from None
    if reason is not None:
        raise argparse.ArgumentTypeError(reason)
    return path


def plot_file(text: str) -> Path:
    """The type of ``--plot FILE.png``: checked before any solve (the figure is drawn after it):
    a .png name that is not a directory, in an existing folder that can be written."""
    return _output_file(text, (".png",))


def _table_file(text: str, suffixes: Sequence[str], what: str) -> Path:
    path = _output_file(text, suffixes)
    try:
        return check_output_file(path, suffixes, what)  # the library's own rules, as it writes
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("`path` ")) from None


def csv_file(text: str) -> Path:
    """The type of ``--csv FILE.csv``: checked as ``plot_file`` is, before any solve (the
    trajectory is written after it)."""
    return _table_file(text, CSV_SUFFIXES, "a CSV table")


def parquet_file(text: str) -> Path:
    """The type of ``--parquet FILE.parquet`` (or ``.pq``): checked as ``plot_file`` is."""
    return _table_file(text, PARQUET_SUFFIXES, "a Parquet table")


def add_table_options(parser: argparse.ArgumentParser, what: str = "the trajectory") -> None:
    """``--csv FILE.csv`` and ``--parquet FILE.parquet``: ``what`` written as a table (one row
    per time sample, a column per state and input with its unit)."""
    parser.add_argument(
        "--csv",
        type=csv_file,
        metavar="FILE.csv",
        help=f"also write {what} as CSV: one row per time sample, columns `t [s]`, states and inputs with units",
    )
    parser.add_argument(
        "--parquet",
        type=parquet_file,
        metavar="FILE.parquet",
        help=f"also write {what} as Parquet (the CSV's columns, units in the field metadata)",
    )


def write_tables(args: argparse.Namespace, result: Any) -> None:
    """Write ``result`` (it has ``to_csv`` and ``to_parquet``) to ``--csv`` and ``--parquet``,
    each as given, and say so on stderr."""
    for option, path in (
        ("--csv", getattr(args, "csv", None)),
        ("--parquet", getattr(args, "parquet", None)),
    ):
        if path is None:
            continue
        written = result.to_csv(path) if option == "--csv" else result.to_parquet(path)
        print(f"robotmpc: wrote {written}", file=sys.stderr)


def counted(count: int, singular: str, plural: str | None = None) -> str:
    """``1 run``, ``2 runs``, ``1 local optimum``, ``2 local optima`` (``plural`` when the
    plural is not ``singular + "s"``)."""
    word = singular if count == 1 else (plural if plural is not None else singular + "s")
    return f"{count} {word}"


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


PLANT_CHOICES = ("ode", "mujoco")
"""``--plant``: robotmpc's ODE plant (``Plant``) or MuJoCo (``MujocoPlant``)."""


def add_plant_options(parser: argparse.ArgumentParser) -> None:
    """``--plant {ode,mujoco}`` and ``--plant-effects FILE.toml`` (the report's Table 1
    effects; docs/plant.md)."""
    parser.add_argument(
        "--plant",
        choices=PLANT_CHOICES,
        default="ode",
        help="the true arm: ode, the plant's model integrated by --plant-integrator (default), or mujoco, "
        "MuJoCo at 1 ms steps (RK4) with the effects of --plant-effects; mujoco needs a URDF, MJCF or "
        "catalogue arm or a rigid two-link arm (a [physical] parameter file), not the benchmark's "
        "eight parameters",
    )
    parser.add_argument(
        "--plant-effects",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="with --plant mujoco: the plant's effects, a TOML file of one [effects] table ([effects.payload], "
        "friction, load, elasticity, delay, lag, torque, wind, impact, sensor; docs/plant.md); "
        "default none",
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


def add_obstacle_options(parser: argparse.ArgumentParser) -> None:
    """``--obstacles FILE.toml`` (and ``--self-collision``) and how they become path constraints
    (``constraints_from``)."""
    group = parser.add_argument_group("obstacles (URDF, MJCF and catalogue arms, physical two-link arms)")
    group.add_argument(
        "--obstacles",
        metavar="FILE.toml",
        default=None,
        help="[[obstacles]] tables (type sphere|capsule|box|halfspace, size, position, rpy, normal, "
        "velocity): every link stays --obstacle-margin away from each",
    )
    group.add_argument(
        "--obstacle-margin",
        type=nonnegative_float,
        default=DEFAULT_MARGIN,
        help=f"with --obstacles or --self-collision: m (default {DEFAULT_MARGIN:g})",
    )
    group.add_argument(
        "--obstacle-points",
        type=nonnegative_int,
        default=DEFAULT_POINTS,
        help=f"with --obstacles or --self-collision: points inside each interval where the distance is checked too (default "
        f"{DEFAULT_POINTS}; a fast motion can pass an obstacle between them: the MuJoCo replay says, and 4 "
        "or more keep it)",
    )
    group.add_argument(
        "--link-radius",
        type=positive_float,
        default=DEFAULT_RADIUS,
        help="with --obstacles or --self-collision: m, the capsules along links whose URDF gives no sphere, cylinder or capsule "
        f"(default {DEFAULT_RADIUS:g})",
    )
    group.add_argument(
        "--self-collision",
        action="store_true",
        help="also keep every pair of link shapes on non-adjacent bodies --obstacle-margin apart (with "
        "or without --obstacles)",
    )


def constraints_from(args: argparse.Namespace, model: Model) -> tuple[StateConstraint, ...]:
    """The path constraints the options ask for (``--obstacles``), () without."""
    path = getattr(args, "obstacles", None)
    self_collision = bool(getattr(args, "self_collision", False))
    if path is None and not self_collision:
        defaults = {
            "obstacle_margin": DEFAULT_MARGIN,
            "obstacle_points": DEFAULT_POINTS,
            "link_radius": DEFAULT_RADIUS,
        }
        for option, default in defaults.items():
            if getattr(args, option, default) != default:
                raise UsageError(
                    f"--{option.replace('_', '-')} goes with --obstacles FILE.toml or --self-collision"
                )
        return ()
    from robotmpc.models.geometry import Obstacles, read_obstacles

    constraint = obstacle_constraint(
        model,
        Obstacles(()) if path is None else read_obstacles(path),
        margin=args.obstacle_margin,
        intermediate=args.obstacle_points,
        radius=args.link_radius,
        self_collision=self_collision,
    )
    return (constraint,)


def mujoco_missing() -> dict[str, str] | None:
    """The replay record of a machine without the mujoco package (None when it is there;
    ``robotmpc.control.mujoco_replay.mujoco_missing``, imported when asked)."""
    from robotmpc.control.mujoco_replay import mujoco_missing as missing

    return missing()


def print_replay(record: dict[str, Any] | None, what: str) -> None:
    """The summary line of a MuJoCo replay record (``what`` says what was replayed)."""
    if record is None:
        return
    if "skipped" in record:
        print(f"mujoco replay   skipped: {record['skipped']}")
        return
    drift = f"; drift {record['drift']:.2e}" if "drift" in record else ""
    print(
        f"mujoco replay   closest {record['min_distance'] * 1e3:.2f} mm ({record['pair']} at t = "
        f"{record['t']:.3f} s), penetration {record['penetration'] * 1e3:.2f} mm ({record['samples']} "
        f"samples of {what}{drift})"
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


class StepBar:
    """A tqdm bar on stderr over ``total`` steps, fed with a work's progress messages (it is
    the ``progress`` callback): each message starts a step, and the one before is done.

    ``steps="parts"``: only messages that do not start with a space are steps (the parts of
    ``robotmpc run``); indented ones (the steps within a part) are shown beside the bar.
    The bar appears with the first message (input refused before any work shows none); its
    total grows when more steps come than announced. ``done()`` completes it; use it as a
    context manager so that it closes. ``quiet``: no bar at all."""

    def __init__(
        self,
        total: int,
        *,
        desc: str,
        unit: str,
        quiet: bool = False,
        steps: Literal["all", "parts"] = "all",
    ) -> None:
        self._options: dict[str, Any] = {"total": total, "desc": desc, "unit": unit, "disable": quiet}
        self._steps = steps
        self._bar: Any = None

    def __call__(self, message: str) -> None:
        step = self._steps == "all" or not message.startswith(" ")
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(file=sys.stderr, dynamic_ncols=True, **self._options)
        elif step:
            self._advance(1)
        self._bar.set_postfix_str(" ".join(message.split())[:70])

    def _advance(self, steps: int) -> None:
        bar = self._bar
        if bar.total is not None and bar.n + steps > bar.total:
            bar.total = bar.n + steps
        bar.update(steps)

    def done(self) -> None:
        """Every step is done."""
        if self._bar is None:
            return
        remaining = (self._bar.total or 0) - self._bar.n
        if remaining > 0:
            self._advance(remaining)
        self._bar.set_postfix_str("done")

    def __enter__(self) -> StepBar:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, trace: TracebackType | None
    ) -> None:
        if self._bar is not None:
            self._bar.close()


def print_note(note: str | None, as_json: bool) -> None:
    """A note: a line of the summary table on stdout, or with --json one line on stderr
    (stdout holds only the JSON object). Nothing for None."""
    if note is None:
        return
    if as_json:
        print(f"robotmpc: note: {note}", file=sys.stderr)
    else:
        print(f"note            {note}")


def progress_printer(quiet: bool) -> Callable[[str], None]:
    """A progress callback that writes one line per message to stderr (unless quiet)."""

    def report(message: str) -> None:
        if not quiet:
            print(f"  {message}", file=sys.stderr, flush=True)

    return report
