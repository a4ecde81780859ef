"""The arm's links as spheres and capsules, and the pairs to check against obstacles.

Where the shapes come from, per body (a moving joint's link with every link fixed or locked
to it merged in):

- a URDF ``<sphere>`` is a sphere; a ``<cylinder>`` or ``<capsule>`` of radius r and length
  L is a capsule of radius r whose segment has length L along the shape's z (a cylinder is
  thus covered, its flat ends rounded out by r);
- when the body has a ``<mesh>`` or ``<box>`` collision, or no collision element at all, one
  capsule from the body's joint origin to each child joint's origin (no child: to the tip
  frame when the body carries it, else to its farthest frame; all at the origin: a sphere),
  of radius ``radius`` (default ``DEFAULT_RADIUS``, or per link; ``radius="mesh"``: the
  smallest radius that covers the body's collision meshes and boxes, read from the files
  when they can be found, else the default);
- a sphere inside another shape of the same body is dropped (the Panda's collision URDF
  caps every cylinder with two such spheres).

``shapes`` replaces a body's shapes by the user's ``Sphere``/``Capsule`` records given in the
coordinates of one of its frames. The base's shapes (body -1) take part only in
self-collision: against an obstacle their distance does not depend on q.
"""

from __future__ import annotations

import difflib
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc._validation import positive_number
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import Chain, CollisionShape, Placement
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.geometry.distances import Ball, Segment, as_column, signed_distances
from robotmpc.models.geometry.meshes import mesh_file, mesh_vertices
from robotmpc.models.geometry.obstacles import Obstacles
from robotmpc.models.geometry.shapes import Capsule, Sphere

__all__ = ["DEFAULT_RADIUS", "ArmCollisionModel", "Distances", "LinkShape", "Pair", "distance_function"]

DEFAULT_RADIUS = 0.05
"""m: the radius of a capsule made for a link whose collision geometry is a mesh or a box."""

_INSIDE_TOL = 1e-9  # m


@dataclass(frozen=True)
class LinkShape:
    """A sphere (``a == b``) or a capsule fixed to joint ``body``'s frame (-1: the base):
    end points ``a``, ``b`` (3,, m, in that frame), ``radius`` (m); ``origin`` says where it
    came from ("urdf sphere", "urdf cylinder", "urdf capsule", "joint capsule", "user")."""

    name: str
    body: int
    radius: float
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    origin: str

    @property
    def is_sphere(self) -> bool:
        return math.dist(self.a, self.b) <= 1e-12

    def placed(self, rotation: Any, position: Any) -> Ball | Segment:
        """The shape in base coordinates, its body's frame at (rotation 3x3, position 3x1)."""
        a = position + rotation @ as_column(self.a)
        if self.is_sphere:
            return Ball(a, self.radius)
        return Segment(a, position + rotation @ as_column(self.b), self.radius)


class Pair(NamedTuple):
    """One row of the distance function: ``name``, the link shape's index ``first``, the
    obstacle's index (or the second link shape's, for ``kind == "self"``) ``second``, and
    ``end`` ("a"/"b" for the one end point of a capsule against a half-space, else "")."""

    name: str
    first: int
    second: int
    kind: str
    end: str = ""


def _three(v: Any) -> tuple[float, float, float]:
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def _from_urdf(shape: CollisionShape, name: str) -> LinkShape:
    r = np.array(shape.placement.rotation)
    p = np.array(shape.placement.translation)
    if shape.kind == "sphere":
        return LinkShape(name, shape.body, shape.size[0], _three(p), _three(p), "urdf sphere")
    half = r[:, 2] * shape.size[1] / 2
    return LinkShape(
        name, shape.body, shape.size[0], _three(p - half), _three(p + half), f"urdf {shape.kind}"
    )


def _contains(outer: LinkShape, inner: LinkShape) -> bool:
    """True when the sphere ``inner`` lies inside ``outer`` (same body)."""
    c, a, b = np.array(inner.a), np.array(outer.a), np.array(outer.b)
    u = b - a
    t = 0.0 if outer.is_sphere else float(np.clip((c - a) @ u / (u @ u), 0.0, 1.0))
    return float(np.linalg.norm(c - a - t * u)) + inner.radius <= outer.radius + _INSIDE_TOL


def _covering_radius(capsules: list[LinkShape], points: NDArray[np.float64]) -> float:
    """The smallest radius (m) at which the capsules' segments cover every point (n, 3);
    ``DEFAULT_RADIUS`` when there is no point."""
    if len(points) == 0:
        return DEFAULT_RADIUS
    nearest = np.full(len(points), np.inf)
    for c in capsules:
        a, u = np.array(c.a), np.array(c.b) - np.array(c.a)
        t = np.clip((points - a) @ u / (u @ u), 0.0, 1.0) if u @ u > 0 else np.zeros(len(points))
        nearest = np.minimum(nearest, np.linalg.norm(points - a - t[:, None] * u, axis=1))
    return max(float(nearest.max()), 1e-3)


def _pruned(shapes: list[LinkShape]) -> list[LinkShape]:
    """The shapes without the spheres inside a capsule of their body or inside a sphere
    kept before them."""
    kept: list[LinkShape] = []
    for s in shapes:
        holders = [o for o in shapes if o.body == s.body and not o.is_sphere]
        holders += [o for o in kept if o.body == s.body and o.is_sphere]
        if not (s.is_sphere and any(_contains(o, s) for o in holders)):
            kept.append(s)
    return kept


class Distances(NamedTuple):
    """``function``: (q[nq], t) -> d[n] (m, one row per pair); ``names``: the rows' names;
    ``pairs``: what each row compares."""

    function: ca.Function
    names: tuple[str, ...]
    pairs: tuple[Pair, ...]


class ArmCollisionModel:
    """The link shapes of ``arm`` and the pairs to check.

    ``radius``: m, for the joint-to-joint capsules (a number; a mapping of link names to
    numbers, the others getting ``DEFAULT_RADIUS``; or "mesh": each covers its body's
    meshes and boxes); ``shapes``: link (frame) name -> Spheres and Capsules in that
    frame's coordinates, replacing the body's shapes; ``primitives``: use the file's
    spheres, cylinders and capsules (False: joint capsules only);
    ``self_collision``: also pair non-adjacent bodies with each other; ``exclude``: pairs
    of link names never to check against each other.
    """

    def __init__(
        self,
        arm: RobotArm,
        *,
        radius: float | Mapping[str, float] | str = DEFAULT_RADIUS,
        shapes: Mapping[str, Sequence[Sphere | Capsule]] | None = None,
        primitives: bool = True,
        self_collision: bool = False,
        exclude: Sequence[tuple[str, str]] = (),
    ) -> None:
        if not isinstance(arm, RobotArm):
            raise ConfigError(f"`arm` must be a RobotArm, got {type(arm).__name__}")
        for key, flag in (("primitives", primitives), ("self_collision", self_collision)):
            if not isinstance(flag, bool):
                raise ConfigError(f"`{key}` must be true or false, got {flag!r}")
        self.arm = arm
        self.chain: Chain = arm.chain
        self.body_names = tuple(self._body_name(b) for b in range(-1, self.chain.dof))
        radii = self._radii(radius)
        user = self._user_shapes(shapes or {})
        made = [s for b in range(-1, self.chain.dof) for s in self._body_shapes(b, radii, primitives, user)]
        self.shapes: tuple[LinkShape, ...] = tuple(_pruned(made))
        self.self_collision = self_collision
        self._excluded = self._exclusions(exclude)

    # -- building ----------------------------------------------------------------------------
    def _body_name(self, body: int) -> str:
        for frame in self.chain.frames:
            if frame.body == body:
                return frame.name
        return "base" if body < 0 else self.chain.joints[body].name

    @property
    def link_names(self) -> tuple[str, ...]:
        """The chain's frame (link) names, which ``radius``, ``shapes`` and ``exclude`` use."""
        return tuple(f.name for f in self.chain.frames)

    def _link(self, name: str, field_name: str) -> int:
        for frame in self.chain.frames:
            if frame.name == name:
                return frame.body
        close = difflib.get_close_matches(name, list(self.link_names), n=1)
        hint = f" (did you mean `{close[0]}`?)" if close else ""
        raise ConfigError(f"`{field_name}`: `{name}` is not a link of `{self.chain.name}`{hint}")

    def _radii(self, radius: float | Mapping[str, float] | str) -> dict[int, float | None]:
        """Each body's capsule radius (None: cover its meshes)."""
        if isinstance(radius, str):
            if radius != "mesh":
                raise ConfigError(
                    f'`radius` must be a number > 0 (m), a table of them or "mesh", got {radius!r}'
                )
            return {b: None for b in range(-1, self.chain.dof)}
        if isinstance(radius, Mapping):
            out: dict[int, float | None] = {b: DEFAULT_RADIUS for b in range(-1, self.chain.dof)}
            for name, value in radius.items():
                out[self._link(str(name), "radius")] = positive_number(value, f"radius[{name}]", unit="m")
            return out
        value = positive_number(radius, "radius", unit="m")
        return {b: value for b in range(-1, self.chain.dof)}

    def _user_shapes(self, shapes: Mapping[str, Sequence[Sphere | Capsule]]) -> dict[int, list[LinkShape]]:
        out: dict[int, list[LinkShape]] = {}
        for name, given in shapes.items():
            body = self._link(str(name), "shapes")
            frame = self.chain.frame(str(name)).placement
            items = [given] if isinstance(given, (Sphere, Capsule)) else list(given)
            for k, item in enumerate(items):
                out.setdefault(body, []).append(self._user_shape(item, body, frame, f"{name}:user{k}"))
        return out

    @staticmethod
    def _user_shape(item: Any, body: int, frame: Placement, name: str) -> LinkShape:
        if isinstance(item, Sphere):
            a = b = item.centre
        elif isinstance(item, Capsule):
            a, b = item.a, item.b
        else:
            raise ConfigError(f"`shapes`: link shapes must be Spheres or Capsules, got {item!r}")
        if item.motion is not None:
            raise ConfigError(f"`shapes`: a link shape cannot have a motion ({name})")
        r, p = np.array(frame.rotation), np.array(frame.translation)
        return LinkShape(
            name, body, item.radius, _three(p + r @ np.array(a)), _three(p + r @ np.array(b)), "user"
        )

    def _body_shapes(
        self, body: int, radii: dict[int, float | None], primitives: bool, user: dict[int, list[LinkShape]]
    ) -> list[LinkShape]:
        if body in user:
            return user[body]
        mine = [c for c in self.chain.collisions if c.body == body]
        out: list[LinkShape] = []
        if primitives:
            prims = [c for c in mine if c.kind in ("sphere", "cylinder", "capsule")]
            out = [_from_urdf(c, f"{c.link}:{c.kind}{k}") for k, c in enumerate(prims)]
        if not out or any(c.kind in ("mesh", "box") for c in mine):
            capsules = self._joint_capsules(body, DEFAULT_RADIUS)
            radius = radii[body]
            if radius is None:
                radius = _covering_radius(capsules, self._covered_points(mine))
            out.extend(LinkShape(c.name, c.body, radius, c.a, c.b, c.origin) for c in capsules)
        return out

    def _covered_points(self, shapes: list[CollisionShape]) -> NDArray[np.float64]:
        """The vertices (n, 3) of the body's meshes (the files that can be read) and boxes,
        in the body's frame, m."""
        parts = [np.zeros((0, 3))]
        for c in shapes:
            if c.kind == "box":
                local = np.array(list(itertools.product(*[(-v / 2, v / 2) for v in c.size])))
            elif c.kind == "mesh" and self.chain.source:
                path = mesh_file(c.mesh, self.chain.source)
                found = None if path is None else mesh_vertices(path)
                if found is None:
                    continue
                local = found * np.array(c.scale)
            else:
                continue
            r, p = np.array(c.placement.rotation), np.array(c.placement.translation)
            parts.append(local @ r.T + p)
        return np.vstack(parts)

    def _joint_capsules(self, body: int, radius: float) -> list[LinkShape]:
        """Capsules from the body's origin to each child joint's origin (or the tip)."""
        name = self.body_names[body + 1]
        ends = [j.placement.translation for j in self.chain.joints if j.parent == body]
        if not ends:
            frames = [f for f in self.chain.frames if f.body == body]
            tip = [f for f in frames if f.name == self.chain.tip]
            far = max(frames, key=lambda f: float(np.linalg.norm(f.placement.translation)), default=None)
            chosen = tip[0] if tip else far
            ends = [chosen.placement.translation if chosen is not None else (0.0, 0.0, 0.0)]
        zero = (0.0, 0.0, 0.0)
        return [
            LinkShape(
                f"{name}:capsule{k}" if len(ends) > 1 else f"{name}:capsule",
                body,
                radius,
                zero,
                _three(e),
                "joint capsule",
            )
            for k, e in enumerate(ends)
        ]

    def _exclusions(self, exclude: Sequence[tuple[str, str]]) -> set[frozenset[int]]:
        out: set[frozenset[int]] = set()
        for k, pair in enumerate(exclude):
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
                raise ConfigError(f"`exclude[{k}]` must be a pair of link names, got {pair!r}")
            out.add(frozenset(self._link(str(n), f"exclude[{k}]") for n in pair))
        return out

    # -- geometry ----------------------------------------------------------------------------
    def link_shapes(self, q: Any) -> list[Ball | Segment]:
        """Every link shape in base coordinates at joint positions q (nq,: CasADi or numbers),
        as ``Ball``/``Segment`` primitives, in the order of ``shapes``."""
        column = (
            q if isinstance(q, (ca.SX, ca.MX)) else ca.SX(ca.DM(np.asarray(q, dtype=float).reshape(-1, 1)))
        )
        poses = self.arm.dynamics.joint_poses(column)
        base = (ca.DM.eye(3), ca.DM.zeros(3, 1))
        return [s.placed(*(base if s.body < 0 else poses[s.body])) for s in self.shapes]

    def adjacent(self, first: int, second: int) -> bool:
        """True when the two bodies (joint indices, -1 the base) are the same or one is the
        other's parent."""
        parent = {i: j.parent for i, j in enumerate(self.chain.joints)}
        return first == second or parent.get(first) == second or parent.get(second) == first

    def obstacle_pairs(self, obstacles: Obstacles, *, split: bool = True) -> list[Pair]:
        """Every moving link shape against every obstacle (split: a capsule against a
        half-space gives one row per end point)."""
        pairs: list[Pair] = []
        for i, s in enumerate(self.shapes):
            if s.body < 0:
                continue
            for k, (obstacle, oname) in enumerate(zip(obstacles, obstacles.names, strict=True)):
                if split and obstacle.kind == "halfspace" and not s.is_sphere:
                    pairs.extend(Pair(f"{s.name}@{e}|{oname}", i, k, "obstacle", e) for e in ("a", "b"))
                else:
                    pairs.append(Pair(f"{s.name}|{oname}", i, k, "obstacle"))
        return pairs

    def self_pairs(self) -> list[Pair]:
        """Shapes of non-adjacent bodies, except excluded link pairs and pairs already in
        contact at the arm's home pose (such a pair would always be infeasible)."""
        if not self.self_collision:
            return []
        placed = self.link_shapes(self.arm.home)
        pairs: list[Pair] = []
        for i, j in itertools.combinations(range(len(self.shapes)), 2):
            bi, bj = self.shapes[i].body, self.shapes[j].body
            if self.adjacent(bi, bj) or frozenset((bi, bj)) in self._excluded:
                continue
            if float(ca.DM(signed_distances(placed[i], placed[j])[0])) <= 0.0:
                continue
            pairs.append(Pair(f"{self.shapes[i].name}|{self.shapes[j].name}", i, j, "self"))
        return pairs


def distance_function(model: ArmCollisionModel, obstacles: Obstacles, *, split: bool = True) -> Distances:
    """The signed distances (m) of every pair, as a CasADi SX Function (q[nq], t) -> d[n].

    Rows: every moving link shape against every obstacle (``obstacle_pairs``), then the
    self-collision pairs when the model has them on. ``t`` (s) moves the obstacles; it does
    not enter when none moves. ``split``: a capsule against a half-space gives two rows (its
    end points), each smooth, instead of their minimum.
    """
    if not isinstance(model, ArmCollisionModel):
        raise ConfigError(f"`model` must be an ArmCollisionModel, got {type(model).__name__}")
    if not isinstance(obstacles, Obstacles):
        raise ConfigError(f"`obstacles` must be Obstacles, got {type(obstacles).__name__}")
    q, t = ca.SX.sym("q", model.arm.nq), ca.SX.sym("t")
    links = model.link_shapes(q)
    solids = [o.solid(t) for o in obstacles]
    pairs = [*model.obstacle_pairs(obstacles, split=split), *model.self_pairs()]
    rows = []
    for pair in pairs:
        other = links[pair.second] if pair.kind == "self" else solids[pair.second]
        found = signed_distances(links[pair.first], other, split=bool(pair.end))
        rows.append(found[1] if pair.end == "b" else found[0])
    d = ca.vertcat(*rows) if rows else ca.SX(0, 1)
    function = ca.Function("signed_distance", [q, t], [d], ["q", "t"], ["d"], {"cse": True})
    return Distances(function, tuple(p.name for p in pairs), tuple(pairs))
