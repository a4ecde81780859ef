"""``robotmpc robots``: the catalogue of named arms (example-robot-data's URDFs)."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from typing import Any

from robotmpc.cli.common import EXIT_OK
from robotmpc.errors import ConfigError
from robotmpc.models.arms import catalogue
from robotmpc.models.arms.loading import load_arm
from robotmpc.models.arms.model import RobotArm

ORDER = 5

INSTALL_HINT = "pip install 'robotmpc[arms]'"


def _finite(value: float) -> float | None:
    """A number for JSON (None for an infinite limit)."""
    return value if math.isfinite(value) else None


def _common_start(texts: Sequence[str]) -> str:
    """The longest string every text starts with."""
    first = min(texts, key=len)
    for i, char in enumerate(first):
        if any(text[i] != char for text in texts):
            return first[:i]
    return first


def short_names(names: Sequence[str]) -> list[str]:
    """The joint names without the prefix and suffix they all share (``panda_joint1`` -> ``1``),
    as long as every name keeps something."""
    if len(names) < 2:
        return list(names)
    prefix = _common_start(names)
    suffix = _common_start([n[::-1] for n in names])[::-1]
    cut = [n[len(prefix) : len(n) - len(suffix)] for n in names]
    if all(cut) and len(set(cut)) == len(cut):
        return cut
    cut = [n[len(prefix) :] for n in names]
    return cut if all(cut) and len(set(cut)) == len(cut) else list(names)


def _number(value: float) -> str:
    return "inf" if math.isinf(value) else f"{value:.3g}"


def compact(values: Sequence[float]) -> str:
    """Runs of equal values as ``value x count``: ``87x4,12x3``."""
    runs: list[list[Any]] = []
    for value in values:
        if runs and runs[-1][0] == value:
            runs[-1][1] += 1
        else:
            runs.append([value, 1])
    return ",".join(_number(v) + (f"x{n}" if n > 1 else "") for v, n in runs)


def position_limits(lower: Sequence[float], upper: Sequence[float]) -> str:
    """``+-2.9`` for a symmetric range, ``-3.07..-0.07`` otherwise, ``free`` without limits;
    runs of equal ranges as ``(range)xN``."""
    texts = []
    for low, high in zip(lower, upper, strict=True):
        if math.isinf(low) and math.isinf(high):
            texts.append("free")
        elif low == -high:
            texts.append(f"+-{_number(high)}")
        else:
            texts.append(f"{_number(low)}..{_number(high)}")
    runs: list[list[Any]] = []
    for text in texts:
        if runs and runs[-1][0] == text:
            runs[-1][1] += 1
        else:
            runs.append([text, 1])
    return ",".join(t if n == 1 else f"({t})x{n}" for t, n in runs)


def _record(name: str, arm: RobotArm) -> dict[str, Any]:
    joints = arm.chain.joints
    entry = catalogue.ARMS[name]
    return {
        "name": name,
        "dof": arm.nq,
        "joints": [j.name for j in joints],
        "kinds": [j.kind for j in joints],
        "lower": [_finite(j.lower) for j in joints],
        "upper": [_finite(j.upper) for j in joints],
        "velocity": [_finite(j.velocity) for j in joints],
        "effort": [_finite(j.effort) for j in joints],
        "tip": arm.tip,
        "file": entry.path,
        "locked": list(entry.locked),
        "description": entry.description,
    }


def _row(record: dict[str, Any], arm: RobotArm) -> list[str]:
    joints = arm.chain.joints
    return [
        record["name"],
        str(record["dof"]),
        ",".join(short_names(record["joints"])),
        position_limits([j.lower for j in joints], [j.upper for j in joints]),
        compact([j.velocity for j in joints]),
        compact([j.effort for j in joints]),
        record["tip"],
        record["file"],
        record["description"],
    ]


_HEADER = ["name", "dof", "joints", "q limits (rad, m)", "dq max", "effort max", "tip", "file", "description"]


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(row[i]) for row in [_HEADER, *rows]) for i in range(len(_HEADER))]
    lines = [
        "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        for row in [_HEADER, *rows]
    ]
    return "\n".join(line.rstrip() for line in lines)


def _cmd_robots(args: argparse.Namespace) -> int:
    try:
        folder = catalogue.robots_folder()
    except ConfigError:
        return _not_installed(args.json)
    records: list[dict[str, Any]] = []
    rows: list[list[str]] = []
    for name in catalogue.ARMS:
        try:
            arm = load_arm(name)
        except (ConfigError, OSError) as exc:  # a damaged or missing file: say so, list the rest
            entry = catalogue.ARMS[name]
            records.append(
                {"name": name, "file": entry.path, "description": entry.description, "error": str(exc)}
            )
            rows.append([name, "?", "", "", "", "", entry.tip, entry.path, f"cannot be read: {exc}"])
            continue
        records.append(_record(name, arm))
        rows.append(_row(records[-1], arm))
    if args.json:
        print(json.dumps({"installed": True, "robots_folder": str(folder), "arms": records}))
    else:
        print(_table(rows))
        print(f"\nfiles in {folder}; use a name as --model NAME (or --model FILE.urdf for any other arm)")
    return EXIT_OK


def _not_installed(as_json: bool) -> int:
    names = list(catalogue.ARMS)
    message = f"the arms' files come from example-robot-data, which is not installed: {INSTALL_HINT}"
    if as_json:
        arms = [{"name": n, "description": catalogue.ARMS[n].description} for n in names]
        print(json.dumps({"installed": False, "install": INSTALL_HINT, "arms": arms}))
        return EXIT_OK
    width = max(len(n) for n in names)
    for name in names:
        print(f"{name.ljust(width)}  {catalogue.ARMS[name].description}")
    print(f"\n{message}")
    return EXIT_OK


def register(commands: Any) -> None:
    robots = commands.add_parser(
        "robots", help="list the named arms (--model NAME) with their joints and limits"
    )
    robots.add_argument("--json", action="store_true", help="print one JSON object with an `arms` list")
    robots.set_defaults(handler=_cmd_robots)
