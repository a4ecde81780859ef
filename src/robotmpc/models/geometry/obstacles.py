"""``Obstacles``: named obstacles, built in code or read from a TOML file of ``[[obstacles]]``.

One table per obstacle::

    [[obstacles]]
    name = "table"            # optional: default "<type><index>"
    type = "halfspace"        # "sphere" | "capsule" | "box" | "halfspace"
    normal = [0.0, 0.0, 1.0]  # halfspace only: points into the free side
    position = [0.0, 0.0, 0.0]

``size``: a sphere's radius (a number or [r]), a capsule's [radius, half_length] (its axis
along its local z), a box's half extents [hx, hy, hz] (m); a halfspace has none.
``position`` (m): the centre (sphere, capsule, box) or a point on the boundary (halfspace),
default the origin; ``rpy`` (rad, URDF order: R = Rz(yaw) Ry(pitch) Rx(roll)): the
orientation of a capsule or a box. Optional motion: ``velocity = [vx, vy, vz]`` (m/s) or
``trajectory = {times = [...], positions = [[x, y, z], ...]}`` (s, m; the centre's path,
``position`` then defaults to its first point). Unknown keys and types are refused with the
nearest valid name.
"""

from __future__ import annotations

import difflib
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robotmpc._validation import finite_vector, is_number
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import Placement, rpy_matrix
from robotmpc.models.geometry.shapes import Box, Capsule, HalfSpace, Motion, Obstacle, Sphere

__all__ = ["OBSTACLE_KEYS", "OBSTACLE_TYPES", "Obstacles", "obstacle_from_table", "read_obstacles"]

OBSTACLE_TYPES = ("sphere", "capsule", "box", "halfspace")
OBSTACLE_KEYS = ("name", "type", "size", "position", "rpy", "normal", "velocity", "trajectory")
_ONLY = {"rpy": ("capsule", "box"), "normal": ("halfspace",), "size": ("sphere", "capsule", "box")}
_TRAJECTORY_KEYS = ("times", "positions")


def _nearest(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)
    return f" (did you mean `{close[0]}`?)" if close else ""


@dataclass(frozen=True)
class Obstacles:
    """A tuple of obstacles with unique names (an unnamed one is called "<type><index>")."""

    items: tuple[Obstacle, ...] = ()

    def __post_init__(self) -> None:
        items = tuple(self.items)
        for i, item in enumerate(items):
            if not isinstance(item, (Sphere, Capsule, Box, HalfSpace)):
                raise ConfigError(f"obstacle {i} must be a Sphere, Capsule, Box or HalfSpace, got {item!r}")
        object.__setattr__(self, "items", items)
        repeated = sorted({n for n in self.names if self.names.count(n) > 1})
        if repeated:
            raise ConfigError(f"obstacle names must be unique, repeated: {repeated}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(item.name or f"{item.kind}{i}" for i, item in enumerate(self.items))

    def __iter__(self) -> Iterator[Obstacle]:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> Obstacle:
        return self.items[index]

    @property
    def moving(self) -> bool:
        """True when some obstacle has a motion (the distances depend on time)."""
        return any(item.motion is not None for item in self.items)

    @classmethod
    def from_tables(cls, tables: Any, where: str = "obstacles") -> Obstacles:
        """From a list of ``[[obstacles]]`` tables (as ``tomllib`` reads them)."""
        if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
            raise ConfigError(f"`{where}` must be an array of tables ([[obstacles]]), got {tables!r}")
        return cls(tuple(obstacle_from_table(t, f"{where}[{i}]") for i, t in enumerate(tables)))


def read_obstacles(path: str | Path) -> Obstacles:
    """The obstacles of a TOML file whose only top-level key is ``obstacles``."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read the obstacles file `{path}`: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"`{path}` is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - {"obstacles"})
    if unknown:
        raise ConfigError(
            f"`{path}`: unknown top-level key `{unknown[0]}`{_nearest(unknown[0], ['obstacles'])}; "
            "the file holds [[obstacles]] tables only"
        )
    return Obstacles.from_tables(data.get("obstacles", []), "obstacles")


def _check_keys(table: Mapping[str, Any], where: str) -> str:
    for key in table:
        if key not in OBSTACLE_KEYS:
            raise ConfigError(
                f"`{where}`: unknown key `{key}`{_nearest(str(key), OBSTACLE_KEYS)}; "
                f"the keys are {', '.join(OBSTACLE_KEYS)}"
            )
    kind = table.get("type")
    if not isinstance(kind, str) or kind not in OBSTACLE_TYPES:
        hint = _nearest(kind, OBSTACLE_TYPES) if isinstance(kind, str) else ""
        raise ConfigError(f"`{where}.type` must be one of {', '.join(OBSTACLE_TYPES)}, got {kind!r}{hint}")
    for key, kinds in _ONLY.items():
        if key in table and kind not in kinds:
            raise ConfigError(f"`{where}.{key}` applies to {' and '.join(kinds)} only, not to a {kind}")
    return kind


def _motion(table: Mapping[str, Any], where: str) -> Motion | None:
    if "velocity" in table and "trajectory" in table:
        raise ConfigError(f"`{where}`: give `velocity` or `trajectory`, not both")
    if "velocity" in table:
        return Motion(velocity=_vector(table["velocity"], 3, f"{where}.velocity"))  # type: ignore[arg-type]
    if "trajectory" not in table:
        return None
    path = table["trajectory"]
    if not isinstance(path, dict):
        raise ConfigError(f"`{where}.trajectory` must be a table {{times = [...], positions = [[...], ...]}}")
    for key in path:
        if key not in _TRAJECTORY_KEYS:
            raise ConfigError(
                f"`{where}.trajectory`: unknown key `{key}`{_nearest(str(key), _TRAJECTORY_KEYS)}"
            )
    try:
        return Motion(times=path.get("times", ()), positions=path.get("positions", ()))
    except ConfigError as exc:
        raise ConfigError(f"`{where}.trajectory`: {exc}") from None


def _vector(value: Any, length: int, where: str) -> tuple[float, ...]:
    try:
        return finite_vector(value, length, where)
    except ConfigError:
        raise ConfigError(f"`{where}` must be {length} finite numbers, got {value!r}") from None


def _size(table: Mapping[str, Any], kind: str, where: str) -> tuple[float, ...]:
    if "size" not in table:
        raise ConfigError(f"`{where}.size` is required for a {kind}")
    value = table["size"]
    if kind == "sphere" and is_number(value):
        value = [value]
    length = {"sphere": 1, "capsule": 2, "box": 3}[kind]
    meaning = {"sphere": "[radius]", "capsule": "[radius, half_length]", "box": "[hx, hy, hz] half extents"}
    try:
        return finite_vector(value, length, f"{where}.size")
    except ConfigError:
        raise ConfigError(f"`{where}.size` of a {kind} must be {meaning[kind]} (m), got {value!r}") from None


def obstacle_from_table(table: Mapping[str, Any], where: str = "obstacle") -> Obstacle:
    """One obstacle from its TOML table (``where`` names it in messages)."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"`{where}` must be a table, got {table!r}")
    kind = _check_keys(table, where)
    name = table.get("name", "")
    if not isinstance(name, str):
        raise ConfigError(f"`{where}.name` must be a string, got {name!r}")
    motion = _motion(table, where)
    start = None if motion is None else motion.start
    default = start if start is not None else (0.0, 0.0, 0.0)
    position = np.array(_vector(table.get("position", default), 3, f"{where}.position"))
    rotation = rpy_matrix(*_vector(table.get("rpy", (0.0, 0.0, 0.0)), 3, f"{where}.rpy"))
    try:
        return _build(kind, table, where, name, motion, Placement.of(rotation, position))
    except ConfigError as exc:
        raise ConfigError(f"`{where}`: {exc}") from None


def _build(
    kind: str, table: Mapping[str, Any], where: str, name: str, motion: Motion | None, pose: Placement
) -> Obstacle:
    if kind == "halfspace":
        if "normal" not in table:
            raise ConfigError(f"`{where}.normal` is required for a halfspace")
        normal = _vector(table["normal"], 3, f"{where}.normal")
        return HalfSpace.through(normal, pose.translation, motion=motion, name=name)
    size = _size(table, kind, where)
    if kind == "sphere":
        return Sphere(size[0], pose.translation, motion, name)
    if kind == "capsule":
        return Capsule.along(size[0], size[1], pose, motion, name)
    return Box(size, pose, motion, name)  # type: ignore[arg-type]
