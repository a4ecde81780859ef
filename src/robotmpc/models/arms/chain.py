"""A rigid-body tree with 1-DoF joints, as numbers: what a URDF or MJCF file describes.

Every moving joint i has one body (its child link with every link fixed to it merged in),
a parent index (-1 for the base), a fixed placement of its frame in the parent's joint frame
and an axis in its own frame. Named frames (links, tips) are fixed offsets in a body's frame.
Lengths in m, masses in kg, inertias in kg m^2 about the centre of mass in the body's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import ConfigError

__all__ = [
    "COLLISION_KINDS",
    "BodyInertia",
    "Chain",
    "ChainJoint",
    "CollisionShape",
    "Frame",
    "Placement",
    "rpy_matrix",
    "skew",
]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]
REVOLUTE, PRISMATIC = "revolute", "prismatic"


def _vec(value: NDArray[np.float64]) -> Vec3:
    a = np.asarray(value, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _mat(value: NDArray[np.float64]) -> Mat3:
    a = np.asarray(value, dtype=float).reshape(3, 3)
    return (_vec(a[0]), _vec(a[1]), _vec(a[2]))


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """The cross-product matrix of a 3-vector: ``skew(a) @ b == cross(a, b)``, (3, 3)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """The URDF rotation Rz(yaw) Ry(pitch) Rx(roll), (3, 3)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class Placement:
    """A rigid transform: ``rotation`` (3x3, the child's axes in parent coordinates) and
    ``translation`` (3,, the child's origin in parent coordinates, m)."""

    rotation: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    translation: Vec3 = (0.0, 0.0, 0.0)

    @classmethod
    def of(cls, rotation: NDArray[np.float64], translation: NDArray[np.float64]) -> Placement:
        return cls(_mat(rotation), _vec(translation))

    @property
    def matrix(self) -> NDArray[np.float64]:
        """The homogeneous 4x4 matrix."""
        top = np.hstack([np.array(self.rotation), np.array(self.translation)[:, None]])
        return np.vstack([top, [0.0, 0.0, 0.0, 1.0]])

    def then(self, other: Placement) -> Placement:
        """``self * other``: ``other`` expressed in the frame that ``self`` places."""
        r, p = np.array(self.rotation), np.array(self.translation)
        return Placement.of(r @ np.array(other.rotation), p + r @ np.array(other.translation))

    def inverse(self) -> Placement:
        r = np.array(self.rotation)
        return Placement.of(r.T, -r.T @ np.array(self.translation))


@dataclass(frozen=True)
class BodyInertia:
    """Mass (kg), centre of mass (3,, m) and rotational inertia about it (3x3, kg m^2), all
    in the frame the inertia is attached to."""

    mass: float = 0.0
    com: Vec3 = (0.0, 0.0, 0.0)
    inertia: Mat3 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    @classmethod
    def of(cls, mass: float, com: NDArray[np.float64], inertia: NDArray[np.float64]) -> BodyInertia:
        return cls(float(mass), _vec(com), _mat(inertia))

    def moved(self, placement: Placement) -> BodyInertia:
        """The same body seen from the parent frame of ``placement``."""
        r = np.array(placement.rotation)
        com = np.array(placement.translation) + r @ np.array(self.com)
        return BodyInertia(self.mass, _vec(com), _mat(r @ np.array(self.inertia) @ r.T))

    def plus(self, other: BodyInertia) -> BodyInertia:
        """Two bodies in the same frame as one (parallel-axis theorem)."""
        mass = self.mass + other.mass
        if mass <= 0.0:
            return BodyInertia()
        c1, c2 = np.array(self.com), np.array(other.com)
        com = (self.mass * c1 + other.mass * c2) / mass
        inertia = np.zeros((3, 3))
        for body, c in ((self, c1), (other, c2)):
            d = c - com
            inertia += np.array(body.inertia) + body.mass * (d @ d * np.eye(3) - np.outer(d, d))
        return BodyInertia(mass, _vec(com), _mat(inertia))

    @property
    def spatial(self) -> NDArray[np.float64]:
        """The 6x6 spatial inertia about the frame's origin, [angular; linear] order."""
        c = np.array(self.com)
        cx = skew(c)
        top = np.array(self.inertia) + self.mass * cx @ cx.T
        return np.block([[top, self.mass * cx], [self.mass * cx.T, self.mass * np.eye(3)]])


@dataclass(frozen=True)
class ChainJoint:
    """One moving joint and the body it carries.

    ``kind``: "revolute" (q in rad) or "prismatic" (q in m); ``axis``: unit vector in the
    joint frame; ``placement``: the joint frame at q = 0 in the parent joint's frame (or the
    base frame); ``lower``/``upper``: position limits (+-inf for continuous joints);
    ``velocity``, ``effort``: limits (inf when the file gives none); ``damping``: viscous
    coefficient (N m s/rad or N s/m); ``armature``: rotor inertia added to the joint.
    """

    name: str
    kind: str
    parent: int
    placement: Placement
    axis: Vec3
    body: BodyInertia
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    effort: float = math.inf
    damping: float = 0.0
    armature: float = 0.0

    @property
    def unit(self) -> str:
        return "rad" if self.kind == REVOLUTE else "m"

    @property
    def effort_unit(self) -> str:
        return "N m" if self.kind == REVOLUTE else "N"

    def carrying(self, extra: BodyInertia) -> ChainJoint:
        """The joint with ``extra`` (in its joint frame) added to the body it moves."""
        return replace(self, body=self.body.plus(extra))


@dataclass(frozen=True)
class Frame:
    """A named frame fixed to joint ``body``'s frame (-1: the base) at ``placement``."""

    name: str
    body: int
    placement: Placement = field(default_factory=Placement)


COLLISION_KINDS = ("sphere", "cylinder", "capsule", "box", "mesh")
"""The kinds of a ``CollisionShape``: a URDF ``<collision>`` geometry element's tag."""


@dataclass(frozen=True)
class CollisionShape:
    """One ``<collision>`` element of a link, fixed to joint ``body``'s frame (-1: the base).

    ``kind``: one of ``COLLISION_KINDS``; ``size`` (m): (radius,) for a sphere, (radius,
    length) for a cylinder or a capsule (length of the axis, along the shape's z), the full
    edge lengths (x, y, z) for a box, () for a mesh; ``placement``: the shape's frame in the
    body's frame (fixed links merged into a body carry their shapes along); ``link``: the
    file's link it came from; ``mesh``: a mesh's file name as the file gives it (not opened
    here), ``scale`` its scale factors.
    """

    link: str
    body: int
    kind: str
    size: tuple[float, ...]
    placement: Placement = field(default_factory=Placement)
    mesh: str = ""
    scale: Vec3 = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Chain:
    """A fixed-base rigid-body tree: joints in an order where parents come first, named
    frames, gravity (3,, m/s^2, in the base frame), where it came from and the collision
    shapes the file gives (``collisions``, empty when it gives none)."""

    name: str
    joints: tuple[ChainJoint, ...]
    frames: tuple[Frame, ...]
    gravity: Vec3 = (0.0, 0.0, -9.81)
    tip: str = ""
    source: str = ""
    collisions: tuple[CollisionShape, ...] = field(default=(), compare=False)
    """The file's collision geometry per body (not part of equality: the dynamics do not
    depend on it)."""

    def __post_init__(self) -> None:
        if not self.joints:
            raise ConfigError(f"arm `{self.name}` has no moving joint")
        for i, joint in enumerate(self.joints):
            if not -1 <= joint.parent < i:
                raise ConfigError(f"arm `{self.name}`: joint `{joint.name}` comes before its parent")
        joint_names = [j.name for j in self.joints]
        repeated = sorted({n for n in joint_names if joint_names.count(n) > 1})
        if repeated:
            raise ConfigError(f"arm `{self.name}`: joint names must be unique, repeated: {repeated}")
        self._check_moved_inertia()
        names = [f.name for f in self.frames]
        if self.tip and self.tip not in names:
            raise ConfigError(f"arm `{self.name}`: tip frame `{self.tip}` is not one of its frames")

    def _check_moved_inertia(self) -> None:
        """Every joint must move some mass, inertia or armature: a massless subtree makes the
        mass matrix singular (NaN accelerations)."""
        moved = [
            j.body.mass + float(np.abs(np.array(j.body.inertia)).sum()) + j.armature for j in self.joints
        ]
        for i in reversed(range(len(self.joints))):
            if self.joints[i].parent >= 0:
                moved[self.joints[i].parent] += moved[i]
        for joint, amount in zip(self.joints, moved, strict=True):
            if amount <= 0.0:
                raise ConfigError(
                    f"arm `{self.name}`: joint `{joint.name}` moves no mass (no link below it has an "
                    "inertial); its acceleration is undefined: lock it or give its links inertia"
                )

    @property
    def dof(self) -> int:
        return len(self.joints)

    def frame(self, name: str) -> Frame:
        """The frame called ``name`` (ConfigError naming the frames there are)."""
        for frame in self.frames:
            if frame.name == name:
                return frame
        known = ", ".join(f.name for f in self.frames)
        raise ConfigError(f"arm `{self.name}` has no frame `{name}`; its frames are: {known}")

    def tip_load(self, load: BodyInertia, frame: str | None = None) -> tuple[int, BodyInertia]:
        """Where ``load`` (given in ``frame``'s coordinates, default the tip) sits: the index of
        the joint whose body carries that frame, and the load in that body's frame."""
        where = self.frame(frame or self.tip or self.frames[-1].name)
        if where.body < 0:
            raise ConfigError(f"frame `{where.name}` is fixed to the base: a load there does nothing")
        return where.body, load.moved(where.placement)

    def with_tip_load(self, load: BodyInertia, frame: str | None = None) -> Chain:
        """The chain with ``load`` (given in ``frame``'s coordinates, default the tip) added
        to the body that carries that frame."""
        body, moved = self.tip_load(load, frame)
        joints = list(self.joints)
        joints[body] = joints[body].carrying(moved)
        return replace(self, joints=tuple(joints))
