"""``load_arm``: a ``RobotArm`` from a catalogue name, a URDF or an MJCF file, or an arm TOML.

An arm TOML has one ``[arm]`` table: ``file`` (a URDF or MJCF path, relative to the TOML) or
``name`` (a catalogue arm), and optionally ``base``, ``tip``, ``lock`` (joint names, or a table
of joint = position), ``damping`` (bool), ``home`` and ``target`` (one value per moving joint),
``armature`` (rotor inertia added to every moving joint, kg m^2 or kg, one value or one per
joint, >= 0) and ``gravity_compensated`` (bool: the input is the torque on top of the robot's
own compensation of its gravity, ``RobotArm.gravity_compensated``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from robotmpc.errors import ConfigError
from robotmpc.models.arms.catalogue import ARMS, arm_file
from robotmpc.models.arms.chain import Chain
from robotmpc.models.arms.mjcf import chain_from_mjcf
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.arms.urdf import chain_from_urdf, read_urdf
from robotmpc.models.two_link import PARAMETER_NAMES

__all__ = ["ARM_FILE_SUFFIXES", "is_arm_spec", "is_arm_toml", "load_arm", "with_armature"]

ARM_FILE_SUFFIXES = (".urdf", ".xml")
_ARM_KEYS = {
    "file",
    "name",
    "base",
    "tip",
    "lock",
    "damping",
    "home",
    "target",
    "armature",
    "gravity_compensated",
}


def is_arm_spec(spec: str) -> bool:
    """True when ``spec`` names a catalogue arm or an arm file."""
    return spec in ARMS or spec.lower().endswith(ARM_FILE_SUFFIXES)


def is_arm_toml(path: Path) -> bool:
    """True for a TOML file with an ``[arm]`` table that is not a two-link parameter set (a
    two-link parameter file may hold its b1 ... g2 in an ``[arm]`` table)."""
    try:
        table = tomllib.loads(path.read_text()).get("arm")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return isinstance(table, dict) and not (table and set(table) <= set(PARAMETER_NAMES))


def _locked(value: Any) -> dict[str, float]:
    if value is None:
        return {}
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"`lock.{k}` must be a finite position (rad or m), got {v!r}")
            out[str(k)] = float(v)
        return out
    if isinstance(value, Sequence) and not isinstance(value, str) and all(isinstance(v, str) for v in value):
        return {name: 0.0 for name in value}
    raise ConfigError(f"`lock` must be a list of joint names or a table of joint = position, got {value!r}")


def _rest_pose(chain: Chain) -> tuple[float, ...]:
    """q = 0 moved inside each joint's limits (10 % of the range from the nearer limit)."""
    pose = []
    for joint in chain.joints:
        low, high = joint.lower, joint.upper
        margin = 0.1 * (high - low) if math.isfinite(high - low) else 0.0
        pose.append(min(max(0.0, low + margin), high - margin))
    return tuple(pose)


def load_arm(
    spec: str,
    *,
    base: str | None = None,
    tip: str | None = None,
    lock: Any = None,
    damping: bool = False,
    home: Sequence[float] | None = None,
    target: Sequence[float] | None = None,
) -> RobotArm:
    """The arm that ``spec`` names: a catalogue name (``robotmpc robots``), a ``.urdf`` or
    ``.xml`` (MJCF) file, or an arm TOML (see the module docstring)."""
    if spec.lower().endswith(".toml"):
        return _from_toml(Path(spec))
    locked = _locked(lock)
    if spec in ARMS:
        entry = ARMS[spec]
        locked = {name: 0.0 for name in entry.locked} | locked
        chain = _chain(arm_file(spec), base=base, tip=tip or entry.tip, locked=locked)
        default_home, default_target = (
            (entry.home, entry.target) if chain.dof == len(entry.home) else (None, None)
        )
        pose = tuple(home) if home is not None else default_home or _rest_pose(chain)
        goal = tuple(target) if target is not None else default_target
        return RobotArm(chain, pose, goal, damping, spec)
    chain = _chain(Path(spec), base=base, tip=tip, locked=locked)
    pose = tuple(home) if home is not None else _rest_pose(chain)
    return RobotArm(chain, pose, None if target is None else tuple(target), damping)


def _chain(path: Path, *, base: str | None, tip: str | None, locked: dict[str, float]) -> Chain:
    if not path.is_file():
        raise ConfigError(f"arm file `{path}` does not exist")
    if path.suffix.lower() == ".xml":
        if base is not None:
            raise ConfigError("`base` is not supported for MJCF files: the world body is the base")
        return chain_from_mjcf(path, tip=tip, locked=locked)
    return chain_from_urdf(read_urdf(path), source=str(path), base=base, tip=tip, locked=locked)


def _from_toml(path: Path) -> RobotArm:
    try:
        table = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read arm file `{path}`: {exc}") from None
    arm = table.get("arm")
    if not isinstance(arm, dict):
        raise ConfigError(f"`{path}` must have an [arm] table")
    unknown = sorted(set(arm) - _ARM_KEYS)
    if unknown:
        raise ConfigError(f"`{path}`: unknown keys {unknown} in [arm]; known: {sorted(_ARM_KEYS)}")
    if ("file" in arm) == ("name" in arm):
        raise ConfigError(f"`{path}`: [arm] needs exactly one of `file` (URDF or MJCF) and `name`")
    spec = str(arm["name"]) if "name" in arm else str(path.parent / str(arm["file"]))
    if "name" in arm and spec not in ARMS:
        raise ConfigError(f"`{path}`: no arm called `{spec}`; the arms are: {', '.join(ARMS)}")
    if not isinstance(arm.get("damping", False), bool):
        raise ConfigError(f"`{path}`: `damping` must be true or false, got {arm['damping']!r}")
    options = {k: arm[k] for k in ("base", "tip", "lock", "home", "target") if k in arm}
    loaded = load_arm(spec, damping=arm.get("damping", False), **options)
    if "armature" in arm:
        loaded = with_armature(loaded, arm["armature"], f"`{path}`: `armature`")
    compensated = arm.get("gravity_compensated", False)
    if not isinstance(compensated, bool):
        raise ConfigError(f"`{path}`: `gravity_compensated` must be true or false, got {compensated!r}")
    return loaded.gravity_compensated() if compensated else loaded


def with_armature(arm: RobotArm, armature: Any, name: str = "armature") -> RobotArm:
    """``arm`` with ``armature`` (one value or one per joint, >= 0, kg m^2 or kg) added to its
    joints' rotor inertia."""
    values = list(armature) if isinstance(armature, (list, tuple)) else [armature] * arm.nq
    if len(values) != arm.nq or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
        for v in values
    ):
        raise ConfigError(f"{name} must be one number >= 0 or {arm.nq} of them (kg m^2), got {armature!r}")
    joints = tuple(
        replace(j, armature=j.armature + float(v)) for j, v in zip(arm.chain.joints, values, strict=True)
    )
    return replace(arm, chain=replace(arm.chain, joints=joints))
