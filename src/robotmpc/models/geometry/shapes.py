"""Obstacles: spheres, capsules, boxes and half-spaces, fixed or moving, in the arm's base frame.

Every record is a validated frozen dataclass (a ``ConfigError`` names the field). Lengths in
m, times in s. A ``Motion`` translates an obstacle (never rotates it): a constant velocity
from t = 0, or a trajectory of its reference point (a sphere's or box's centre, a capsule's
mid-point) linearly interpolated between given times and held before the first and after
the last. ``solid(t)`` places an obstacle at time t (a number or a CasADi symbol) as one of
the primitives of ``distances``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from robotmpc._validation import finite_array, finite_vector, positive_number
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import Placement
from robotmpc.models.geometry.distances import Ball, Block, Plane, Segment, as_column

__all__ = ["Box", "Capsule", "HalfSpace", "Motion", "Obstacle", "Sphere"]

Vec3 = tuple[float, float, float]
_SAME_POINT = 1e-9  # m: a trajectory's first point and the obstacle's position must agree


def _vec3(value: Any, name: str) -> Vec3:
    x, y, z = finite_vector(value, 3, name)
    return (x, y, z)


def _symbolic(t: Any) -> bool:
    return isinstance(t, (ca.SX, ca.MX, ca.DM))


@dataclass(frozen=True)
class Motion:
    """A translation of an obstacle over time.

    Either ``velocity`` (3,, m/s: displacement v t) or ``times`` (k >= 2 strictly increasing,
    s) with ``positions`` (k, 3), m: where the obstacle's reference point is at those times
    (the obstacle's own position must be ``positions[0]``), linear in between, held outside.
    """

    velocity: Vec3 | None = None
    times: tuple[float, ...] = ()
    positions: tuple[Vec3, ...] = ()

    def __post_init__(self) -> None:
        if self.velocity is not None:
            if self.times or self.positions:
                raise ConfigError("a motion has either `velocity` or `times` and `positions`, not both")
            object.__setattr__(self, "velocity", _vec3(self.velocity, "velocity"))
            return
        times = finite_array(self.times, (None,), "times")
        points = finite_array(self.positions, (None, 3), "positions")
        if len(times) < 2 or len(points) != len(times):
            raise ConfigError(
                f"`times` and `positions` must have the same length >= 2, got {len(times)} and {len(points)}"
            )
        if np.any(np.diff(times) <= 0):
            raise ConfigError(f"`times` must be strictly increasing (s), got {times.tolist()}")
        object.__setattr__(self, "times", tuple(float(t) for t in times))
        object.__setattr__(self, "positions", tuple(_vec3(p, "positions") for p in points))

    @property
    def start(self) -> Vec3 | None:
        """The reference point at the first time of a trajectory (None for a velocity)."""
        return self.positions[0] if self.positions else None

    def displacement(self, t: Any) -> Any:
        """The translation (3,) at time t (s): a numpy array for a number, a 3x1 CasADi
        expression for a CasADi symbol or expression."""
        if self.velocity is not None:
            v = np.array(self.velocity)
            return ca.DM(v) * t if _symbolic(t) else v * float(t)
        p = np.array(self.positions)
        total: Any = ca.DM.zeros(3, 1) if _symbolic(t) else np.zeros(3)
        for k in range(len(self.times) - 1):
            t0, t1 = self.times[k], self.times[k + 1]
            slope = (p[k + 1] - p[k]) / (t1 - t0)
            if _symbolic(t):
                total = total + ca.DM(slope) * (ca.fmin(ca.fmax(t, t0), t1) - t0)
            else:
                total = total + slope * (min(max(float(t), t0), t1) - t0)
        return total


def _moved(point: Vec3, motion: Motion | None, t: Any) -> Any:
    if motion is None:
        return as_column(point)
    shift = motion.displacement(t)
    return as_column(point) + (shift if _symbolic(shift) else ca.DM(shift))


def _check_start(motion: Motion | None, point: Vec3, field_name: str) -> None:
    start = None if motion is None else motion.start
    if start is not None and float(np.linalg.norm(np.subtract(start, point))) > _SAME_POINT:
        raise ConfigError(
            f"the trajectory starts at {list(start)} but `{field_name}` is {list(point)}: "
            "they must be the same point (m)"
        )


def _radius(value: Any) -> float:
    return positive_number(value, "radius", unit="m")


@dataclass(frozen=True)
class Sphere:
    """A ball of ``radius`` (m, > 0) about ``centre`` (3,, m)."""

    radius: float
    centre: Vec3 = (0.0, 0.0, 0.0)
    motion: Motion | None = None
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _radius(self.radius))
        object.__setattr__(self, "centre", _vec3(self.centre, "centre"))
        _check_start(self.motion, self.centre, "centre")

    kind = "sphere"

    def solid(self, t: Any = 0.0) -> Ball:
        return Ball(_moved(self.centre, self.motion, t), self.radius)


@dataclass(frozen=True)
class Capsule:
    """The points within ``radius`` (m, > 0) of the segment from ``a`` to ``b`` (3,, m)."""

    radius: float
    a: Vec3
    b: Vec3
    motion: Motion | None = None
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _radius(self.radius))
        object.__setattr__(self, "a", _vec3(self.a, "a"))
        object.__setattr__(self, "b", _vec3(self.b, "b"))
        _check_start(self.motion, self.middle, "the capsule's mid-point")

    kind = "capsule"

    @classmethod
    def along(
        cls,
        radius: float,
        half_length: float,
        pose: Placement | None = None,
        motion: Motion | None = None,
        name: str = "",
    ) -> Capsule:
        """A capsule whose segment runs along the z axis of ``pose`` (default the base
        frame) from -half_length to +half_length (m, >= 0)."""
        half = finite_vector([half_length], 1, "half_length")[0]
        if half < 0:
            raise ConfigError(f"`half_length` must be >= 0 m, got {half}")
        place = pose or Placement()
        axis = np.array(place.rotation)[:, 2] * half
        centre = np.array(place.translation)
        return cls(radius, _vec3(centre - axis, "a"), _vec3(centre + axis, "b"), motion, name)

    @property
    def middle(self) -> Vec3:
        return _vec3((np.array(self.a) + np.array(self.b)) / 2, "a")

    def solid(self, t: Any = 0.0) -> Ball | Segment:
        """The placed capsule (a ``Ball`` when a == b)."""
        a, b = _moved(self.a, self.motion, t), _moved(self.b, self.motion, t)
        if math.dist(self.a, self.b) <= 0.0:
            return Ball(a, self.radius)
        return Segment(a, b, self.radius)


@dataclass(frozen=True)
class Box:
    """A box of ``half_extents`` (3,, m, each > 0) centred at ``pose.translation`` with its
    axes ``pose.rotation`` (the columns, in base coordinates)."""

    half_extents: Vec3
    pose: Placement = field(default_factory=Placement)
    motion: Motion | None = None
    name: str = ""

    def __post_init__(self) -> None:
        half = _vec3(self.half_extents, "half_extents")
        if min(half) <= 0:
            raise ConfigError(f"`half_extents` must all be > 0 m, got {list(half)}")
        object.__setattr__(self, "half_extents", half)
        if not isinstance(self.pose, Placement):
            raise ConfigError(f"`pose` must be a Placement, got {type(self.pose).__name__}")
        rotation = np.array(self.pose.rotation)
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-9) or np.linalg.det(rotation) < 0:
            raise ConfigError("`pose.rotation` must be a rotation matrix (orthonormal, det +1)")
        _check_start(self.motion, self.pose.translation, "pose.translation")

    kind = "box"

    def solid(self, t: Any = 0.0) -> Block:
        centre = _moved(self.pose.translation, self.motion, t)
        return Block(centre, ca.DM(np.array(self.pose.rotation)), self.half_extents)


@dataclass(frozen=True)
class HalfSpace:
    """The occupied half-space n . x < offset: points with n . x >= offset are free.

    ``normal`` (3,, not zero; stored as a unit vector, pointing into the free side),
    ``offset`` (m, the boundary's distance from the origin along the unit normal). A motion
    moves the boundary by the displacement's component along the normal.
    """

    normal: Vec3
    offset: float = 0.0
    motion: Motion | None = None
    name: str = ""

    def __post_init__(self) -> None:
        n = np.array(_vec3(self.normal, "normal"))
        length = float(np.linalg.norm(n))
        if length < 1e-12:
            raise ConfigError(f"`normal` must not be zero, got {n.tolist()}")
        object.__setattr__(self, "normal", _vec3(n / length, "normal"))
        object.__setattr__(self, "offset", finite_vector([self.offset], 1, "offset")[0] / length)
        if self.motion is not None and self.motion.start is not None:
            raise ConfigError("a half-space moves by a `velocity`, not a trajectory")

    kind = "halfspace"

    @classmethod
    def through(cls, normal: Any, point: Any = (0.0, 0.0, 0.0), **options: Any) -> HalfSpace:
        """The half-space whose boundary passes through ``point`` (3,, m)."""
        n = np.array(_vec3(normal, "normal"))
        return cls(_vec3(n, "normal"), float(n @ np.array(_vec3(point, "position"))), **options)

    def solid(self, t: Any = 0.0) -> Plane:
        n = np.array(self.normal)
        if self.motion is None:
            return Plane(n, self.offset)
        shift = self.motion.displacement(t)
        along = ca.dot(ca.DM(n), shift) if _symbolic(shift) else float(n @ shift)
        return Plane(n, self.offset + along)


Obstacle = Sphere | Capsule | Box | HalfSpace
