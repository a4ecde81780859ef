"""An arm's start and target from joint positions or a tip position: ``--q0``, ``--q-target``,
``--tip-target`` (with ``--tip-rpy``, ``--tip-frame``), beside the states ``--x0``, ``--target``.

Joint poses are at rest (zero velocities). A tip target becomes a joint pose by inverse
kinematics (``robotmpc.models.arms.kinematics.solve_ik``) near the start pose.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from robotmpc._validation import finite_vector
from robotmpc.cli.common import UsageError, counted
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import rpy_matrix
from robotmpc.models.arms.kinematics import IkResult, solve_ik
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model

__all__ = ["Task", "add_pose_options", "print_json", "task_from", "triple"]


def _vector(text: str) -> tuple[float, ...]:
    """Comma-separated finite numbers, any sign, as a tuple (also one number)."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated finite numbers like `0.1,-0.2`, got {text!r}"
        ) from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be comma-separated finite numbers, got {text!r}")
    return values


def triple(text: str) -> tuple[float, ...]:
    """Three comma-separated finite numbers (a point or roll, pitch, yaw)."""
    values = _vector(text)
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"needs 3 comma-separated numbers, got {len(values)} in {text!r}")
    return values


def add_pose_options(parser: argparse.ArgumentParser, *, start: bool = True) -> None:
    """``--q0`` (with ``start``), ``--q-target``, ``--tip-target``, ``--tip-rpy``, ``--tip-frame``."""
    if start:
        title = "an arm's start and target, at rest (instead of --x0, --target)"
    else:
        title = "an arm's target, at rest (instead of --target)"
    group = parser.add_argument_group(title)
    if start:
        group.add_argument(
            "--q0",
            type=_vector,
            metavar="Q1,...",
            help="start joint positions, one per joint (default the model's)",
        )
    group.add_argument(
        "--q-target", type=_vector, metavar="Q1,...", help="target joint positions, one per joint"
    )
    group.add_argument(
        "--tip-target",
        type=triple,
        metavar="X,Y,Z",
        help="target position of --tip-frame in the base frame, m: the target is the joint pose "
        "within the limits nearest the start that puts it there (inverse kinematics)",
    )
    group.add_argument(
        "--tip-rpy",
        type=triple,
        metavar="R,P,Y",
        help="with --tip-target: also the frame's orientation, URDF roll, pitch, yaw in rad",
    )
    group.add_argument(
        "--tip-frame", metavar="NAME", help="with --tip-target: which frame (default the arm's tip)"
    )


@dataclass(frozen=True)
class Task:
    """The start and target states the options give (None: the model's own), and the inverse
    kinematics that found the target (None when there was none)."""

    x0: Any  # a sequence of numbers (or one number, which the records refuse with its count) or None
    x_target: Any
    ik: IkResult | None = None

    def to_dict(self) -> dict[str, Any]:
        """The inverse-kinematics record for a JSON output (empty without one)."""
        return {} if self.ik is None else {"ik": self.ik.to_dict()}

    def report(self, as_json: bool) -> None:
        """One line on stderr about the inverse kinematics (nothing with --json or without it)."""
        if self.ik is None or as_json:
            return
        ik = self.ik
        pose = ", ".join(f"{v:.6f}" for v in ik.q)
        print(
            f"tip target      frame `{ik.frame}`: q = [{pose}], residual {ik.position_error:.2e} m, "
            f"{ik.rotation_error:.2e} rad",
            file=sys.stderr,
        )


def _at_rest(values: tuple[float, ...], model: Model, option: str, command: str) -> tuple[float, ...]:
    nq = model.nq
    if nq is None:
        raise UsageError(
            f"robotmpc {command}: {option}: model `{model.name}` has no joints; give the state (--x0, --target)"
        )
    if len(values) != nq:
        raise UsageError(
            f"robotmpc {command}: argument {option}: needs {counted(nq, 'value')} (one per joint of `{model.name}`), "
            f"got {len(values)}"
        )
    lower, upper = model.bounds.x_min[:nq], model.bounds.x_max[:nq]
    for i, value in enumerate(values):
        if not lower[i] <= value <= upper[i]:
            name = model.x_names[i]
            raise UsageError(
                f"robotmpc {command}: argument {option}: {name} = {value:g} lies outside its limits "
                f"[{lower[i]:g}, {upper[i]:g}] ({model.x_units[i]})"
            )
    return tuple(values) + (0.0,) * nq


def _check_choices(args: argparse.Namespace, command: str) -> None:
    start_options = (("--x0", getattr(args, "x0", None)), ("--q0", getattr(args, "q0", None)))
    starts = [name for name, value in start_options if value is not None]
    targets = [
        name
        for name, value in (
            ("--target", args.target),
            ("--q-target", args.q_target),
            ("--tip-target", args.tip_target),
        )
        if value is not None
    ]
    for given, what in ((starts, "start"), (targets, "target")):
        if len(given) > 1:
            raise UsageError(f"robotmpc {command}: {' and '.join(given)} both give the {what}; give one")
    if args.tip_target is None:
        for name, value in (("--tip-rpy", args.tip_rpy), ("--tip-frame", args.tip_frame)):
            if value is not None:
                raise UsageError(f"robotmpc {command}: {name} goes with --tip-target")


def _tip_target(
    args: argparse.Namespace, model: Model, start: tuple[float, ...] | None, command: str
) -> IkResult:
    if not isinstance(model, RobotArm):
        raise UsageError(
            f"robotmpc {command}: --tip-target: model `{model.name}` is no robot arm with frames "
            "(a URDF, MJCF or catalogue arm)"
        )
    x0 = start if start is not None else model.default_start
    q_start = None if x0 is None else np.asarray(x0, dtype=float)[: model.nq]
    rotation = None if args.tip_rpy is None else rpy_matrix(*args.tip_rpy)
    try:
        return solve_ik(model, args.tip_target, rotation, frame=args.tip_frame, q_start=q_start)
    except ConfigError as exc:
        raise ConfigError(f"--tip-target: {exc}") from None


def task_from(args: argparse.Namespace, model: Model, command: str) -> Task:
    """The start and target that ``--x0``/``--q0`` and ``--target``/``--q-target``/``--tip-target``
    give for ``model`` (UsageError for conflicting options or wrong counts)."""
    _check_choices(args, command)
    x0, q0 = getattr(args, "x0", None), getattr(args, "q0", None)
    x0 = x0 if q0 is None else _at_rest(q0, model, "--q0", command)
    if args.tip_target is not None:
        start = None if x0 is None else finite_vector(x0, model.nx, "x0")  # as the problem checks it
        ik = _tip_target(args, model, start, command)
        return Task(x0, _at_rest(ik.q, model, "--tip-target", command), ik)
    target = args.target if args.q_target is None else _at_rest(args.q_target, model, "--q-target", command)
    return Task(x0, target)


def print_json(record: dict[str, Any], task: Task) -> None:
    """The command's JSON object with the task's inverse-kinematics record."""
    print(json.dumps({**record, **task.to_dict()}))
