"""Reading a URDF file into a ``Chain``: revolute, continuous and prismatic joints move,
fixed joints (and joints locked by name) are merged into their parent body.

Only the kinematic, inertial and collision elements are read (the standard library's XML
parser); meshes are never opened (a mesh collision is kept by its file name). A link without ``<inertial>`` has no mass (stated in the README).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import (
    PRISMATIC,
    REVOLUTE,
    BodyInertia,
    Chain,
    ChainJoint,
    CollisionShape,
    Frame,
    Placement,
    rpy_matrix,
    skew,
)

__all__ = ["chain_from_urdf", "read_urdf"]

_MOVING = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}


def _numbers(element: ET.Element | None, attribute: str, count: int, default: str, where: str) -> list[float]:
    text = default if element is None else element.get(attribute, default)
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        raise ConfigError(f"{where}: `{attribute}` must be {_count(count)}, got {text!r}") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{where}: `{attribute}` must be {_count(count, 'finite ')}, got {text!r}")
    return values


def _count(count: int, kind: str = "") -> str:
    return f"{count} {kind}number" + ("s" if count > 1 else "")


def _origin(element: ET.Element | None, where: str) -> Placement:
    origin = None if element is None else element.find("origin")
    xyz = _numbers(origin, "xyz", 3, "0 0 0", where)
    rpy = _numbers(origin, "rpy", 3, "0 0 0", where)
    return Placement.of(rpy_matrix(*rpy), np.array(xyz))


def _inertial(link: ET.Element) -> BodyInertia:
    where = f"link `{link.get('name')}`"
    inertial = link.find("inertial")
    if inertial is None:
        return BodyInertia()
    mass = _numbers(inertial.find("mass"), "value", 1, "0", where)[0]
    if mass < 0:
        raise ConfigError(f"{where}: mass must be >= 0, got {mass}")
    element = inertial.find("inertia")
    names = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    xx, xy, xz, yy, yz, zz = (_numbers(element, n, 1, "0", where)[0] for n in names)
    about_com = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    frame = _origin(inertial, where)
    rotation = np.array(frame.rotation)
    return BodyInertia.of(mass, np.array(frame.translation), rotation @ about_com @ rotation.T)


_GEOMETRY_SIZES = {"sphere": ("radius",), "cylinder": ("radius", "length"), "capsule": ("radius", "length")}


def _collisions(link: ET.Element, body: int, offset: Placement) -> list[CollisionShape]:
    """The link's ``<collision>`` elements placed in body ``body``'s frame (``offset``: the
    link's frame there); an element without a known geometry is left out."""
    name = link.get("name", "")
    where = f"link `{name}` collision"
    shapes = []
    for element in link.findall("collision"):
        geometry = element.find("geometry")
        shape = None if geometry is None or len(geometry) == 0 else geometry[0]
        if shape is None or shape.tag not in (*_GEOMETRY_SIZES, "box", "mesh"):
            continue
        if shape.tag == "box":
            size = tuple(_numbers(shape, "size", 3, "0 0 0", where))
        elif shape.tag == "mesh":
            size = ()
        else:
            size = tuple(_numbers(shape, key, 1, "0", where)[0] for key in _GEOMETRY_SIZES[shape.tag])
        if any(v < 0 for v in size):
            raise ConfigError(f"{where}: the {shape.tag}'s sizes must be >= 0 m, got {list(size)}")
        placement = offset.then(_origin(element, where))
        sx, sy, sz = _numbers(shape, "scale", 3, "1 1 1", where) if shape.tag == "mesh" else (1.0, 1.0, 1.0)
        mesh = shape.get("filename", "")
        shapes.append(CollisionShape(name, body, shape.tag, size, placement, mesh, (sx, sy, sz)))
    return shapes


@dataclass(frozen=True)
class _UrdfJoint:
    name: str
    kind: str
    parent: str
    child: str
    placement: Placement
    axis: tuple[float, float, float]
    limits: tuple[float, float, float, float]
    damping: float


def _joint(element: ET.Element) -> _UrdfJoint:
    name = element.get("name", "")
    where = f"joint `{name}`"
    kind = element.get("type", "")
    if kind not in (*_MOVING, "fixed"):
        raise ConfigError(f"{where}: type `{kind}` is not supported (revolute, continuous, prismatic, fixed)")
    parent, child = element.find("parent"), element.find("child")
    if parent is None or child is None:
        raise ConfigError(f"{where}: needs a parent and a child link")
    axis = np.array(_numbers(element.find("axis"), "xyz", 3, "1 0 0", where))
    if kind != "fixed" and np.linalg.norm(axis) == 0.0:
        raise ConfigError(f"{where}: the axis must not be zero")
    limit = element.find("limit")

    def bound(key: str, default: str) -> float:
        return _numbers(limit, key, 1, default, where)[0]

    lower, upper = (
        (bound("lower", "0"), bound("upper", "0")) if kind in ("revolute", "prismatic") else (0.0, 0.0)
    )
    if lower > upper:
        raise ConfigError(f"{where}: limit `lower` ({lower}) must not exceed `upper` ({upper})")
    if kind == "continuous" or lower == upper:  # equal limits (as in double_pendulum.urdf): none
        lower, upper = -math.inf, math.inf
    velocity = bound("velocity", "0") or math.inf
    effort = bound("effort", "0") or math.inf
    damping = _numbers(element.find("dynamics"), "damping", 1, "0", where)[0]
    return _UrdfJoint(
        name,
        kind,
        parent.get("link", ""),
        child.get("link", ""),
        _origin(element, where),
        tuple(float(v) for v in axis / max(np.linalg.norm(axis), 1e-300)),  # type: ignore[arg-type]
        (lower, upper, velocity, effort),
        damping,
    )


def read_urdf(path: str | Path) -> ET.Element:
    """The ``<robot>`` element of a URDF file (ConfigError when it is not one)."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ConfigError(f"cannot read URDF `{path}`: {exc}") from None
    if root.tag != "robot":
        raise ConfigError(f"`{path}` is not a URDF file (its root element is <{root.tag}>)")
    return root


def chain_from_urdf(
    robot: ET.Element,
    *,
    source: str = "",
    base: str | None = None,
    tip: str | None = None,
    locked: Mapping[str, float] | None = None,
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
) -> Chain:
    """The chain from ``base`` (default: the root link) to ``tip`` (default: the deepest
    link), with the joints in ``locked`` held at the given positions (rad or m).

    Links beside the base-to-tip path that hang on a locked or fixed joint are merged; any
    other moving joint off the path must be locked (ConfigError naming it).
    """
    for key, value in (("base", base), ("tip", tip)):
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"`{key}` must be a link name, got {value!r}")
    locked = dict(locked or {})
    links = {link.get("name", ""): link for link in robot.findall("link")}
    joints = [_joint(j) for j in robot.findall("joint")]
    _check_tree(robot, links, joints)
    by_child = {j.child: j for j in joints}
    unknown = sorted(set(locked) - {j.name for j in joints})
    if unknown:
        raise ConfigError(f"joints to lock {unknown} are not joints of `{robot.get('name')}`")
    root = base or _root(links, by_child, robot)
    if root not in links:
        raise ConfigError(f"base link `{root}` is not a link of `{robot.get('name')}`")
    if tip is not None:
        if tip not in links:
            raise ConfigError(f"tip link `{tip}` is not a link of `{robot.get('name')}`")
        locked.update(
            {
                j.name: 0.0
                for j in joints
                if j.kind != "fixed"
                and j.name not in locked
                and j.name not in _path_joints(by_child, root, tip)
            }
        )
    builder = _ChainBuilder(links, joints, locked)
    builder.walk(root, body=-1, offset=Placement())
    chain_tip = tip or builder.deepest
    return Chain(
        name=robot.get("name", "robot"),
        joints=tuple(builder.chain_joints),
        frames=tuple(builder.frames),
        gravity=gravity,
        tip=chain_tip,
        source=source,
        collisions=tuple(builder.collisions),
    )


def _check_tree(robot: ET.Element, links: dict[str, ET.Element], joints: list[_UrdfJoint]) -> None:
    """Unique link and joint names, every joint between defined links, one parent per link."""
    where = f"`{robot.get('name')}`"
    for kind, names in (
        ("link", [link.get("name", "") for link in robot.findall("link")]),
        ("joint", [j.name for j in joints]),
    ):
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ConfigError(f"{where}: {kind} names must be unique, repeated: {repeated}")
    children: set[str] = set()
    for joint in joints:
        for role, link in (("parent", joint.parent), ("child", joint.child)):
            if link not in links:
                raise ConfigError(f"joint `{joint.name}`: {role} link `{link}` is not a link of {where}")
        if joint.child in children:
            raise ConfigError(f"{where}: link `{joint.child}` is the child of more than one joint")
        children.add(joint.child)


def _root(links: dict[str, ET.Element], by_child: dict[str, _UrdfJoint], robot: ET.Element) -> str:
    roots = [name for name in links if name not in by_child]
    if len(roots) != 1:
        raise ConfigError(f"`{robot.get('name')}` must have one root link, has {roots}")
    return roots[0]


def _path_joints(by_child: dict[str, _UrdfJoint], base: str, tip: str) -> set[str]:
    """The joints from ``base`` down to ``tip`` (ConfigError when tip is not below base)."""
    names, link = set(), tip
    while link != base:
        joint = by_child.get(link)
        if joint is None:
            raise ConfigError(f"tip link `{tip}` is not below the base link `{base}`")
        names.add(joint.name)
        link = joint.parent
    return names


class _ChainBuilder:
    """Walks the link tree from the base, merging fixed links into the moving body above."""

    def __init__(self, links: dict[str, ET.Element], joints: list[_UrdfJoint], locked: dict[str, float]):
        self.links, self.locked = links, locked
        self.children: dict[str, list[_UrdfJoint]] = {}
        for joint in joints:
            self.children.setdefault(joint.parent, []).append(joint)
        self.chain_joints: list[ChainJoint] = []
        self.frames: list[Frame] = []
        self.collisions: list[CollisionShape] = []
        self.deepest, self._depth = "", -1

    def walk(self, link: str, body: int, offset: Placement, depth: int = 0) -> None:
        """Add ``link`` (placed at ``offset`` in body ``body``'s frame) and everything below."""
        if link not in self.links:
            raise ConfigError(f"link `{link}` is named by a joint but not defined")
        self.frames.append(Frame(link, body, offset))
        self.collisions.extend(_collisions(self.links[link], body, offset))
        if body >= 0:
            carrier = self.chain_joints[body]
            moved = _inertial(self.links[link]).moved(offset)
            self.chain_joints[body] = carrier.carrying(moved)
        if depth >= self._depth and body >= 0 and not self.children.get(link):
            self.deepest, self._depth = link, depth  # the last leaf link of the deepest body
        for joint in self.children.get(link, []):
            if joint.kind == "fixed" or joint.name in self.locked:
                self.walk(joint.child, body, offset.then(self._locked_motion(joint)), depth)
            else:
                self._add_moving(joint, body, offset)
                self.walk(joint.child, len(self.chain_joints) - 1, Placement(), depth + 1)

    def _locked_motion(self, joint: _UrdfJoint) -> Placement:
        value = self.locked.get(joint.name, 0.0)
        axis = np.array(joint.axis)
        if joint.kind == "fixed" or value == 0.0:
            return joint.placement
        if _MOVING[joint.kind] == PRISMATIC:
            motion = Placement.of(np.eye(3), axis * value)
        else:
            motion = Placement.of(_axis_angle(axis, value), np.zeros(3))
        return joint.placement.then(motion)

    def _add_moving(self, joint: _UrdfJoint, body: int, offset: Placement) -> None:
        lower, upper, velocity, effort = joint.limits
        self.chain_joints.append(
            ChainJoint(
                name=joint.name,
                kind=_MOVING[joint.kind],
                parent=body,
                placement=offset.then(joint.placement),
                axis=joint.axis,
                body=BodyInertia(),
                lower=lower,
                upper=upper,
                velocity=velocity,
                effort=effort,
                damping=joint.damping,
            )
        )


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    k = skew(axis)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * k @ k
