"""The geometry of collision avoidance against MuJoCo and against independent numbers.

- every signed distance against ``mujoco.mj_geomDistance`` on the same two geoms (a small
  MJCF per configuration), 150 seeded random configurations per pair type, some of them
  degenerate on purpose (parallel segments, a segment along a box axis); to 1e-9 m where
  both are exact: apart, and overlapping except a capsule whose segment enters a box (its
  negative value is defined differently, see ``distances``). MuJoCo's pairs here are all analytic colliders: its
  ``ccd_tolerance`` is raised to 1e-12 anyway, and ``distmax`` is 10 m (beyond, it returns
  distmax);
- the link shapes: the Panda's collision URDF (spheres and cylinders) against the geoms
  MuJoCo builds from the same file; the mesh arms' joint capsules against
  ``arm.joint_positions(q)``; the whole distance function of the Panda and the shipped
  obstacles against MuJoCo geoms built from those points;
- gradients against central differences; the TOML reader's errors.
"""

from __future__ import annotations

import itertools
import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import casadi as ca
import mujoco
import numpy as np
import pytest

from robotmpc.errors import ConfigError
from robotmpc.models.arms import load_arm
from robotmpc.models.arms.catalogue import robots_folder
from robotmpc.models.arms.chain import Placement, rpy_matrix
from robotmpc.models.geometry import (
    ArmCollisionModel,
    Box,
    Capsule,
    HalfSpace,
    Motion,
    Obstacles,
    Sphere,
    distance_function,
    obstacle_from_table,
    read_obstacles,
)
from robotmpc.models.geometry.distances import (
    Ball,
    Block,
    Plane,
    Segment,
    signed_distances,
)

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "obstacles" / "panda_table.toml"
TOL = 1e-9  # m
N_CONFIGS = 150
DISTMAX = 10.0  # m


# -- MuJoCo -----------------------------------------------------------------------------------
def _numbers(values: object) -> str:
    return " ".join(repr(float(v)) for v in np.atleast_1d(np.asarray(values, dtype=float)))


def _quat(rotation: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def mj_geom(shape: object) -> str:
    """The MJCF geom of a numeric primitive."""
    if isinstance(shape, Ball):
        return f'<geom type="sphere" pos="{_numbers(shape.centre)}" size="{_numbers(shape.radius)}"/>'
    if isinstance(shape, Segment):
        ends = np.r_[np.ravel(shape.a), np.ravel(shape.b)]
        return f'<geom type="capsule" fromto="{_numbers(ends)}" size="{_numbers(shape.radius)}"/>'
    if isinstance(shape, Block):
        pose = f'pos="{_numbers(shape.centre)}" quat="{_numbers(_quat(np.array(shape.rotation)))}"'
        return f'<geom type="box" {pose} size="{_numbers(shape.half)}"/>'
    assert isinstance(shape, Plane)
    normal = np.ravel(np.asarray(shape.normal, dtype=float))
    rotation = _frame_with_z(normal)
    point = normal * float(shape.offset)
    return f'<geom type="plane" pos="{_numbers(point)}" quat="{_numbers(_quat(rotation))}" size="0 0 1"/>'


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def mj_distance(first: object, second: object) -> float:
    """mj_geomDistance between two geoms in a fresh model (MuJoCo's colliders for these
    pairs are analytic: the order of the geoms and the CCD tolerance make no difference)."""
    geoms = [first, second]
    xml = (
        '<mujoco><option ccd_tolerance="1e-12" ccd_iterations="1000"/><worldbody>'
        + "".join(mj_geom(g) for g in geoms)
        + "</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return float(mujoco.mj_geomDistance(model, data, 0, 1, DISTMAX, None))


# -- random primitives ---------------------------------------------------------------------------
def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


def _point(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-0.6, 0.6, 3)


def random_pair(kind: str, rng: np.random.Generator, k: int) -> tuple[object, object]:
    """A random numeric pair of primitives of ``kind``; every fifth one degenerate on purpose
    (parallel segments, a segment along a box axis, a segment parallel to the plane)."""
    degenerate = k % 5 == 0
    a1 = _point(rng)
    b1 = a1 + rng.uniform(0.05, 0.8) * _unit(rng)
    r1, r2 = rng.uniform(0.02, 0.2, 2)
    capsule = Segment(a1, b1, r1)
    sphere = Ball(_point(rng), r2)
    rotation = _rotation(rng)
    block = Block(_point(rng), rotation, tuple(rng.uniform(0.05, 0.3, 3)))
    if kind == "sphere-sphere":
        return Ball(a1, r1), sphere
    if kind == "capsule-sphere":
        return capsule, sphere
    if kind == "capsule-capsule":
        a2 = _point(rng)
        direction = (b1 - a1) / np.linalg.norm(b1 - a1) if degenerate else _unit(rng)
        return capsule, Segment(a2, a2 + rng.uniform(0.05, 0.8) * direction, r2)
    if kind == "sphere-box":
        return sphere, block
    if kind == "capsule-box":
        if degenerate:
            capsule = Segment(a1, a1 + rotation[:, k % 3] * rng.uniform(0.05, 0.8), r1)
        return capsule, block
    normal = rotation[:, 2]
    plane = Plane(normal, float(normal @ _point(rng)))
    if kind == "sphere-halfspace":
        return sphere, plane
    if degenerate:
        capsule = Segment(a1, a1 + rotation[:, 0] * 0.5, r1)
    return capsule, plane


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def symbolic(shape: object) -> tuple[object, list[ca.SX], list[np.ndarray], int]:
    """The primitive with symbols for everything (and the numbers they take); the count of
    leading symbols that are its points."""
    if isinstance(shape, Ball):
        c, r = ca.SX.sym("c", 3), ca.SX.sym("r")
        return Ball(c, r), [c, r], [np.ravel(shape.centre), shape.radius], 1
    if isinstance(shape, Segment):
        a, b, r = ca.SX.sym("a", 3), ca.SX.sym("b", 3), ca.SX.sym("r")
        return Segment(a, b, r), [a, b, r], [np.ravel(shape.a), np.ravel(shape.b), shape.radius], 2
    if isinstance(shape, Block):
        c, rot, half = ca.SX.sym("c", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("h", 3)
        values = [np.ravel(shape.centre), np.array(shape.rotation), np.array(shape.half)]
        return Block(c, rot, half), [c, rot, half], values, 2
    assert isinstance(shape, Plane)
    n, offset = ca.SX.sym("n", 3), ca.SX.sym("o")
    return Plane(n, offset), [n, offset], [np.ravel(shape.normal), shape.offset], 0


class Distance:
    """One pair type's distance and its gradient with respect to the first shape's points,
    as one Function of every number of both shapes (built once per type)."""

    def __init__(self, first: object, second: object) -> None:
        f1, s1, _, n1 = symbolic(first)
        f2, s2, _, _ = symbolic(second)
        d = signed_distances(f1, f2)[0]
        self.n_points = n1
        points = ca.vertcat(*s1[:n1])
        self.function = ca.Function("d", [*s1, *s2], [d, ca.gradient(d, points)])

    def __call__(self, first: object, second: object) -> tuple[float, np.ndarray, list]:
        values = symbolic(first)[2] + symbolic(second)[2]
        value, grad = self.function(*values)
        return float(value), np.asarray(grad).ravel(), values

    def value(self, values: list) -> float:
        return float(self.function(*values)[0])


PAIR_KINDS = (
    "sphere-sphere",
    "capsule-sphere",
    "capsule-capsule",
    "sphere-box",
    "capsule-box",
    "sphere-halfspace",
    "capsule-halfspace",
)


@pytest.mark.parametrize("kind", PAIR_KINDS)
def test_signed_distances_equal_mujoco(kind: str) -> None:
    rng = np.random.default_rng(sum(map(ord, kind)))
    pairs = [random_pair(kind, rng, k) for k in range(N_CONFIGS)]
    distance = Distance(*pairs[0])
    apart, overlapping = [], []
    for first, second in pairs:
        ours = distance(first, second)[0]
        theirs = mj_distance(first, second)
        if kind == "capsule-box" and ours <= -first.radius:  # type: ignore[attr-defined]
            assert theirs < 0  # the segment inside the box: defined differently, both < 0
            continue
        (apart if ours > 0 else overlapping).append(abs(ours - theirs))
    assert len(apart) >= 20 and len(overlapping) >= 5  # both regimes are exercised
    assert max(apart) < TOL and max(overlapping) < TOL


@pytest.mark.parametrize("kind", PAIR_KINDS)
def test_gradients_equal_central_differences(kind: str) -> None:
    """Where the distance is smooth (apart, not degenerate), d/d(first shape's points)."""
    rng = np.random.default_rng(7 + sum(map(ord, kind)))
    pairs = [random_pair(kind, rng, k) for k in range(150)]
    distance = Distance(*pairs[0])
    h, checked = 1e-6, 0
    for k, (first, second) in enumerate(pairs):
        value, grad, values = distance(first, second)
        if k % 5 == 0 or value <= 1e-3:
            continue
        n = distance.n_points
        flat = np.concatenate(values[:n])
        numeric = np.zeros_like(flat)
        for i in range(len(flat)):
            step = np.zeros_like(flat)
            step[i] = h
            up = distance.value([*np.split(flat + step, n), *values[n:]])
            down = distance.value([*np.split(flat - step, n), *values[n:]])
            numeric[i] = (up - down) / (2 * h)
        assert np.max(np.abs(grad - numeric)) < 1e-6, (kind, k)
        checked += 1
    assert checked >= 20


def test_capsule_box_equals_the_sampled_segment() -> None:
    """Capsule-box everywhere (apart and overlapping) against the box's signed distance at
    20,001 points of the segment, minus the radius (what the distance is defined as): never
    above the sampled minimum, and below it by at most the sampling step."""
    rng = np.random.default_rng(12)
    pairs = [random_pair("capsule-box", rng, k) for k in range(150)]
    distance = Distance(*pairs[0])
    s = np.linspace(0.0, 1.0, 20001)[:, None]
    overlapping = entering = 0
    for segment, block in pairs:
        assert isinstance(segment, Segment) and isinstance(block, Block)
        points = (
            np.ravel(segment.a) + s * (np.ravel(segment.b) - np.ravel(segment.a)) - block.centre
        ) @ block.rotation
        q = np.abs(points) - np.array(block.half)
        sampled = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
        ours = distance(segment, block)[0]
        spacing = float(np.linalg.norm(np.ravel(segment.b) - np.ravel(segment.a))) / 20000
        assert np.min(sampled) - segment.radius - ours <= spacing  # the signed distance is 1-Lipschitz
        assert ours <= np.min(sampled) - segment.radius + 1e-12  # never above a sampled point
        overlapping += int(ours < 0)
        entering += int(ours < -segment.radius)  # the segment itself inside the box
    assert overlapping >= 10 and entering >= 2


def test_overlapping_capsule_box_is_continuous_and_negative() -> None:
    """A capsule pushed into a box: the distance falls continuously below zero and keeps
    falling while the capsule goes deeper (a solver can push it out)."""
    z = ca.SX.sym("z")
    block = Block(ca.DM.zeros(3, 1), ca.DM.eye(3), (0.2, 0.3, 0.1))
    segment = Segment(ca.vertcat(-0.5, 0.05, z), ca.vertcat(0.5, 0.02, z + 0.01), 0.05)
    along = ca.Function("d", [z], [signed_distances(segment, block)[0]])
    heights = np.linspace(0.4, 0.0, 401)
    values = np.asarray(along.map(len(heights))(heights)).ravel()
    assert np.max(np.abs(np.diff(values))) < 1.01 * (heights[0] - heights[1])  # no jump
    assert np.all(np.diff(values) < 0)  # lower is closer, then deeper
    assert values[0] > 0.2 and values[-1] < -0.1


# -- obstacles and motions ---------------------------------------------------------------------
def test_motions_move_the_reference_point() -> None:
    t = ca.SX.sym("t")
    moving = Sphere(0.1, (1.0, 0.0, 0.0), Motion(velocity=(0.0, 0.5, 0.0)))
    path = Motion(times=(1.0, 2.0, 4.0), positions=((0, 0, 0), (1, 0, 0), (1, 2, 0)))
    box = Box((0.1, 0.1, 0.1), Placement(), path)
    at = ca.Function("at", [t], [moving.solid(t).centre, box.solid(t).centre])
    for time, sphere_at, box_at in (
        (0.0, (1.0, 0.0, 0.0), (0, 0, 0)),
        (1.5, (1.0, 0.75, 0.0), (0.5, 0, 0)),
        (3.0, (1.0, 1.5, 0.0), (1, 1, 0)),
        (9.0, (1.0, 4.5, 0.0), (1, 2, 0)),
    ):
        symbolic_sphere, symbolic_box = at(time)
        for got in (np.asarray(symbolic_sphere).ravel(), np.asarray(moving.solid(time).centre).ravel()):
            assert np.allclose(got, sphere_at, atol=1e-15)
        for got in (np.asarray(symbolic_box).ravel(), np.asarray(box.solid(time).centre).ravel()):
            assert np.allclose(got, box_at, atol=1e-15)
    wall = HalfSpace((0.0, 2.0, 0.0), 1.0, Motion(velocity=(0.3, 0.1, 0.0)))
    assert wall.normal == (0.0, 1.0, 0.0) and wall.offset == 0.5
    assert math.isclose(float(wall.solid(2.0).offset), 0.7)


def test_obstacle_records_refuse_bad_values() -> None:
    with pytest.raises(ConfigError, match="radius"):
        Sphere(-1.0)
    with pytest.raises(ConfigError, match="half_extents"):
        Box((0.1, 0.0, 0.1))
    with pytest.raises(ConfigError, match="rotation"):
        Box((0.1, 0.1, 0.1), Placement(((1, 0, 0), (0, 1, 0), (0, 0, 2)), (0, 0, 0)))
    with pytest.raises(ConfigError, match="normal"):
        HalfSpace((0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="strictly increasing"):
        Motion(times=(0.0, 0.0), positions=((0, 0, 0), (1, 0, 0)))
    with pytest.raises(ConfigError, match="same point"):
        Sphere(0.1, (1.0, 0.0, 0.0), Motion(times=(0.0, 1.0), positions=((0, 0, 0), (1, 0, 0))))
    with pytest.raises(ConfigError, match="unique"):
        Obstacles((Sphere(0.1, name="a"), Sphere(0.2, name="a")))


def test_the_shipped_obstacles_file() -> None:
    obstacles = read_obstacles(STUDY)
    assert obstacles.names == ("table", "crate", "ball_left", "ball_right", "ball_drifting")
    kinds = [o.kind for o in obstacles]
    assert kinds == ["halfspace", "box", "sphere", "sphere", "sphere"]
    crate = obstacles[1]
    assert isinstance(crate, Box)
    assert np.allclose(np.array(crate.pose.rotation), rpy_matrix(0.0, 0.0, 0.3))
    assert obstacles.moving


def test_toml_tables_become_obstacles() -> None:
    capsule = obstacle_from_table(
        {"type": "capsule", "size": [0.05, 0.2], "position": [1, 0, 0], "rpy": [0, math.pi / 2, 0]}
    )
    assert isinstance(capsule, Capsule)
    assert np.allclose(capsule.a, (0.8, 0, 0)) and np.allclose(capsule.b, (1.2, 0, 0))
    wall = obstacle_from_table({"type": "halfspace", "normal": [-1, 0, 0], "position": [0.9, 5, 5]})
    assert isinstance(wall, HalfSpace) and wall.offset == pytest.approx(-0.9)
    moving = obstacle_from_table(
        {"type": "sphere", "size": 0.1, "trajectory": {"times": [0, 1], "positions": [[0, 0, 1], [1, 0, 1]]}}
    )
    assert isinstance(moving, Sphere) and moving.centre == (0.0, 0.0, 1.0)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"type": "spere", "size": 0.1}, "did you mean `sphere`"),
        ({"type": "sphere", "radius": 0.1}, "unknown key `radius`"),
        ({"type": "box", "size": [0.1, 0.1, 0.1], "postion": [0, 0, 0]}, "did you mean `position`"),
        ({"type": "box", "size": [0.1, 0.1]}, r"size` of a box must be \[hx, hy, hz\]"),
        ({"type": "capsule", "size": 0.1}, r"\[radius, half_length\]"),
        ({"type": "sphere"}, "size` is required"),
        ({"type": "sphere", "size": 0.1, "rpy": [0, 0, 0]}, "rpy` applies to capsule and box only"),
        ({"type": "halfspace", "size": 1.0}, "size` applies to"),
        ({"type": "halfspace"}, "normal` is required"),
        ({"type": "sphere", "size": -0.1}, "radius"),
        ({"type": "sphere", "size": 0.1, "velocity": [0, 0]}, "velocity` must be 3 finite numbers"),
        ({"type": "sphere", "size": 0.1, "velocity": [0, 0, 1], "trajectory": {}}, "not both"),
        ({"type": "sphere", "size": 0.1, "trajectory": {"time": [0]}}, "did you mean `times`"),
        ({"type": "sphere", "size": 0.1, "name": 3}, "name` must be a string"),
    ],
)
def test_toml_errors_name_the_field(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        obstacle_from_table(table, "obstacles[0]")
    assert "obstacles[0]" in str(caught.value)


def test_toml_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[obstacle]]\ntype = "sphere"\nsize = 0.1\n')
    with pytest.raises(ConfigError, match="did you mean `obstacles`"):
        read_obstacles(bad)
    bad.write_text("[[obstacles]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_obstacles(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        read_obstacles(tmp_path / "missing.toml")
    bad.write_text("obstacles = 3\n")
    with pytest.raises(ConfigError, match="array of tables"):
        read_obstacles(bad)


# -- link shapes -----------------------------------------------------------------------------------
def random_q(arm: object, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    joints = arm.chain.joints  # type: ignore[attr-defined]
    low = np.array([j.lower if math.isfinite(j.lower) else -math.pi for j in joints])
    high = np.array([j.upper if math.isfinite(j.upper) else math.pi for j in joints])
    return rng.uniform(low, high, (count, len(joints)))


def numeric_shapes(model: ArmCollisionModel) -> ca.Function:
    """q -> every shape's two end points (3 x 2 n)."""
    q = ca.SX.sym("q", model.arm.nq)
    ends = []
    for placed in model.link_shapes(q):
        ends += [placed.centre, placed.centre] if isinstance(placed, Ball) else [placed.a, placed.b]
    return ca.Function("ends", [q], [ca.horzcat(*ends)])


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_joint_capsules_join_the_joint_origins(name: str) -> None:
    """Mesh arms: one capsule per body from its joint's origin to the next joint's (the last
    to the tip), exactly the points ``joint_positions`` gives (an independent evaluation)."""
    arm = load_arm(name)
    model = ArmCollisionModel(arm, radius=0.07)
    moving = [s for s in model.shapes if s.body >= 0]
    assert [s.body for s in moving] == list(range(arm.nq))
    assert all(s.radius == 0.07 and s.origin == "joint capsule" for s in model.shapes)
    ends = numeric_shapes(model)
    offset = len(model.shapes) - len(moving)
    for q in random_q(arm, 30, seed=len(name)):
        points = arm.joint_positions(q)
        got = np.asarray(ends(q))
        for body in range(arm.nq):
            column = 2 * (offset + body)
            assert np.allclose(got[:, column], points[body + 1], atol=1e-12)
            assert np.allclose(got[:, column + 1], points[body + 2], atol=1e-12)


def panda_collision_urdf() -> Path:
    return robots_folder() / "panda_description" / "urdf" / "panda_collision.urdf"


def mujoco_collision_model(path: Path, keep: set[str]) -> mujoco.MjModel:
    """MuJoCo's model of the file's primitive collisions (no meshes, other joints fixed)."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for element in link.findall("visual"):
            link.remove(element)
        for element in link.findall("collision"):
            geometry = element.find("geometry")
            if geometry is None or geometry[0].tag not in ("sphere", "cylinder", "capsule"):
                link.remove(element)
    for joint in root.findall("joint"):
        if joint.get("type") != "fixed" and joint.get("name") not in keep:
            joint.set("type", "fixed")
    compiler = '<compiler discardvisual="false" fusestatic="false" balanceinertia="false"/>'
    root.insert(0, ET.fromstring(f"<mujoco>{compiler}</mujoco>"))
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def test_urdf_primitives_equal_mujoco_geoms() -> None:
    """The Panda's collision URDF (spheres, cylinders; fingers locked and merged): every
    MuJoCo cylinder is one of our capsules (same axis, length and radius) and every MuJoCo
    sphere is ours or lies inside one of our shapes of its body, at random q."""
    path = panda_collision_urdf()
    arm = load_arm(str(path), lock=["panda_finger_joint1", "panda_finger_joint2"])
    model = ArmCollisionModel(arm)
    assert {s.origin for s in model.shapes} <= {"urdf sphere", "urdf cylinder"}
    mj = mujoco_collision_model(path, set(arm.joint_names))
    data = mujoco.MjData(mj)
    qpos = [mj.jnt_qposadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in arm.joint_names]
    ends, placed_of = numeric_shapes(model), _placed_function(model)
    cylinders = spheres = 0
    for q in random_q(arm, 20, seed=11):
        data.qpos[:] = 0.0
        data.qpos[qpos] = q
        mujoco.mj_kinematics(mj, data)
        got = np.asarray(ends(q))
        for g in range(mj.ngeom):
            centre, axis = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3)[:, 2]
            radius, half = mj.geom_size[g, 0], mj.geom_size[g, 1]
            if mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
                cylinders += 1
                assert _has_segment(got, model, centre - half * axis, centre + half * axis, radius)
            else:
                spheres += 1
                assert _sphere_covered(placed_of(q), model, centre, radius)
    assert cylinders >= 20 * 8 and spheres >= 20 * 16


def _placed_function(model: ArmCollisionModel):  # type: ignore[no-untyped-def]
    function = numeric_shapes(model)

    def placed(q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
        got = np.asarray(function(q))
        return [(got[:, 2 * i], got[:, 2 * i + 1], s.radius) for i, s in enumerate(model.shapes)]

    return placed


def _has_segment(
    got: np.ndarray, model: ArmCollisionModel, a: np.ndarray, b: np.ndarray, radius: float
) -> bool:
    for i, shape in enumerate(model.shapes):
        ours = (got[:, 2 * i], got[:, 2 * i + 1])
        if shape.radius == pytest.approx(radius, abs=1e-12) and any(
            np.allclose(ours[0], x, atol=1e-10) and np.allclose(ours[1], y, atol=1e-10)
            for x, y in ((a, b), (b, a))
        ):
            return True
    return False


def _sphere_covered(placed: list, model: ArmCollisionModel, centre: np.ndarray, radius: float) -> bool:
    for a, b, r in placed:
        u = b - a
        t = 0.0 if u @ u == 0 else float(np.clip((centre - a) @ u / (u @ u), 0, 1))
        if np.linalg.norm(centre - a - t * u) + radius <= r + 1e-9:
            return True
    return False


def test_panda_distance_function_equals_mujoco() -> None:
    """The whole function: our rows at random (q, t) against mj_geomDistance between geoms
    built from ``joint_positions(q)`` and the obstacles moved by hand (v t)."""
    arm = load_arm("panda")
    obstacles = read_obstacles(STUDY)
    model = ArmCollisionModel(arm, radius=0.06)
    distances = distance_function(model, obstacles, split=False)
    assert len(distances.names) == arm.nq * len(obstacles)
    rng = np.random.default_rng(5)
    worst, rows = 0.0, 0
    for q in random_q(arm, 12, seed=3):
        t = float(rng.uniform(0.0, 4.0))
        d = np.asarray(distances.function(q, t)).ravel()
        points = arm.joint_positions(q)
        for row, pair in enumerate(distances.pairs):
            body = model.shapes[pair.first].body
            a, b = points[body + 1], points[body + 2]
            link = Ball(a, 0.06) if np.allclose(a, b) else Segment(a, b, 0.06)
            theirs = mj_distance(link, _by_hand(obstacles[pair.second], t))
            if theirs < DISTMAX and (d[row] > 0 or obstacles[pair.second].kind != "box"):
                worst = max(worst, abs(d[row] - theirs))
                rows += 1
    assert rows > 300 and worst < TOL


def _by_hand(obstacle: object, t: float) -> object:
    if isinstance(obstacle, HalfSpace):
        return Plane(np.array(obstacle.normal), obstacle.offset)
    shift = np.zeros(3) if obstacle.motion is None else np.array(obstacle.motion.velocity) * t  # type: ignore[attr-defined]
    if isinstance(obstacle, Sphere):
        return Ball(np.array(obstacle.centre) + shift, obstacle.radius)
    assert isinstance(obstacle, Box)
    return Block(
        np.array(obstacle.pose.translation) + shift, np.array(obstacle.pose.rotation), obstacle.half_extents
    )


def test_panda_distance_gradient_equals_central_differences() -> None:
    """d d / d(q, t) of the whole function (self pairs on, one obstacle moving)."""
    arm = load_arm("panda")
    model = ArmCollisionModel(arm, self_collision=True)
    distances = distance_function(model, read_obstacles(STUDY))
    q, t = ca.SX.sym("q", arm.nq), ca.SX.sym("t")
    qt = ca.vertcat(q, t)
    value = ca.Function("d", [qt], [distances.function(q, t)])
    jacobian = ca.Function("J", [qt], [ca.jacobian(distances.function(q, t), qt)])
    h, checked, moving = 1e-6, 0, 0
    for x in random_q(arm, 8, seed=21):
        point = np.append(x, 1.0)
        d = np.asarray(value(point)).ravel()
        ours = np.asarray(jacobian(point))
        steps = np.eye(arm.nq + 1) * h
        numeric = np.column_stack(
            [(np.asarray(value(point + e)) - np.asarray(value(point - e))).ravel() / (2 * h) for e in steps]
        )
        apart = d > 1e-3
        assert np.max(np.abs(ours - numeric)[apart]) < 1e-6
        checked += int(apart.sum())
        moving += int(np.count_nonzero(np.abs(ours[apart, -1]) > 1e-3))
    assert checked > 100 and moving >= 8  # the drifting ball's rows depend on t


def test_self_collision_pairs() -> None:
    """The Panda's joint capsules (a serial chain: bodies b and b + 1 are adjacent): the self
    pairs are exactly the non-adjacent, not excluded bodies whose capsules are apart at the
    home pose, the distances found by sampling the segments from ``joint_positions``."""
    arm = load_arm("panda")
    assert ArmCollisionModel(arm).self_pairs() == []
    model = ArmCollisionModel(arm, radius=0.05, self_collision=True, exclude=[("panda_link0", "panda_link7")])
    points = arm.joint_positions(arm.home)
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    expected = set()
    for i, j in itertools.combinations(range(-1, arm.nq), 2):
        if j - i < 2 or {i, j} == {-1, 6}:
            continue
        a, b = points[i + 1], points[i + 2]
        sampled = a + s * (b - a)
        gap = float(np.min(_to_segment(sampled, points[j + 1], points[j + 2]))) - 0.1
        assert abs(gap) > 1e-3  # no pair at the edge of contact
        if gap > 0:
            expected.add((i, j))
    pairs = model.self_pairs()
    found = {(model.shapes[p.first].body, model.shapes[p.second].body) for p in pairs}
    assert found == expected and len(expected) >= 10
    distances = distance_function(model, Obstacles())
    assert distances.names == tuple(p.name for p in pairs)
    home = np.asarray(distances.function(arm.home, 0.0)).ravel()
    assert np.all(home > 0)


def test_collision_model_options() -> None:
    arm = load_arm("ur5")
    model = ArmCollisionModel(arm, radius={"forearm_link": 0.04}, shapes={"wrist_3_link": [Sphere(0.05)]})
    by_body = {s.body: s for s in model.shapes}
    assert by_body[2].radius == 0.04 and by_body[1].radius == 0.05
    assert by_body[5].origin == "user" and by_body[5].is_sphere
    with pytest.raises(ConfigError, match="did you mean `forearm_link`"):
        ArmCollisionModel(arm, radius={"forarm_link": 0.04})
    with pytest.raises(ConfigError, match="radius"):
        ArmCollisionModel(arm, radius=0.0)
    with pytest.raises(ConfigError, match="Spheres or Capsules"):
        ArmCollisionModel(arm, shapes={"wrist_3_link": [Box((0.1, 0.1, 0.1))]})
    with pytest.raises(ConfigError, match="exclude"):
        ArmCollisionModel(arm, exclude=[("base_link",)])  # type: ignore[list-item]


def test_urdf_collision_shapes_are_read_and_carried_by_merged_links() -> None:
    """The Panda's fingers are locked: their boxes move with their placement into the hand's
    body, whose frame they were offset from."""
    arm = load_arm("panda")
    finger = [c for c in arm.chain.collisions if c.link == "panda_leftfinger"]
    assert len(finger) == 4 and all(c.kind == "box" and c.body == arm.nq - 1 for c in finger)
    frame = arm.chain.frame("panda_leftfinger").placement
    expected = frame.then(Placement.of(np.eye(3), np.array([0.0, 18.5e-3, 11e-3])))
    assert np.allclose(finger[0].placement.translation, expected.translation)
    assert finger[0].size == pytest.approx((22e-3, 15e-3, 20e-3))
    assert arm.chain == load_arm("panda").chain


def test_mesh_radius_covers_mujocos_meshes_and_boxes() -> None:
    """``radius="mesh"``: each Panda joint capsule covers every vertex of its body's meshes
    and finger boxes as MuJoCo places them (same URDF, STL files found by MuJoCo), and
    touches the farthest one, at random q."""
    from robotmpc.models.arms.catalogue import arm_file

    arm = load_arm("panda")
    model = ArmCollisionModel(arm, radius="mesh")
    path = arm_file("panda")
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for element in link.findall("visual"):
            link.remove(element)
    for joint in root.findall("joint"):
        if joint.get("type") != "fixed" and joint.get("name") not in arm.joint_names:
            joint.set("type", "fixed")
    meshdir = path.parent.parent / "meshes" / "collision"
    compiler = f'<compiler meshdir="{meshdir}" strippath="true" fusestatic="false" balanceinertia="false"/>'
    root.insert(0, ET.fromstring(f"<mujoco>{compiler}</mujoco>"))
    mj = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    data = mujoco.MjData(mj)
    qpos = [mj.jnt_qposadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in arm.joint_names]
    body_of = {f.name: f.body for f in arm.chain.frames}
    ends, shapes = numeric_shapes(model), list(model.shapes)
    for q in random_q(arm, 5, seed=2):
        data.qpos[:] = 0.0
        data.qpos[qpos] = q
        mujoco.mj_kinematics(mj, data)
        got = np.asarray(ends(q))
        farthest: dict[int, float] = {}
        for g in range(mj.ngeom):
            body = body_of[mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_BODY, mj.geom_bodyid[g])]
            rotation = data.geom_xmat[g].reshape(3, 3)
            if mj.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                start, count = mj.mesh_vertadr[mj.geom_dataid[g]], mj.mesh_vertnum[mj.geom_dataid[g]]
                local = mj.mesh_vert[start : start + count].astype(float)
            else:
                local = np.array(list(itertools.product(*[(-h, h) for h in mj.geom_size[g]])))
            points = data.geom_xpos[g] + local @ rotation.T
            (i,) = [k for k, s in enumerate(shapes) if s.body == body]
            a, b = got[:, 2 * i], got[:, 2 * i + 1]
            farthest[body] = max(farthest.get(body, 0.0), float(np.max(_to_segment(points, a, b))))
        for shape in shapes:
            assert farthest[shape.body] == pytest.approx(shape.radius, abs=1e-6), shape.name


def _to_segment(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u = b - a
    t = np.clip((points - a) @ u / (u @ u), 0, 1) if u @ u > 0 else np.zeros(len(points))
    return np.linalg.norm(points - a - t[:, None] * u, axis=1)


def test_mesh_files_are_read(tmp_path: Path) -> None:
    from robotmpc.models.geometry.meshes import mesh_file, mesh_vertices

    triangle = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 2.0, 0.5)]
    text = "solid t\nfacet normal 0 0 1\nouter loop\n" + "".join(
        f"vertex {x} {y} {z}\n" for x, y, z in triangle
    )
    (tmp_path / "a.stl").write_text(text + "endloop\nendfacet\nendsolid t\n")
    record = struct.pack("<3f", 0, 0, 1) + b"".join(struct.pack("<3f", *v) for v in triangle) + b"\0\0"
    (tmp_path / "b.stl").write_bytes(b"\0" * 80 + struct.pack("<I", 1) + record)
    (tmp_path / "c.obj").write_text(
        "# obj\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in triangle) + "f 1 2 3\n"
    )
    for name in ("a.stl", "b.stl", "c.obj"):
        assert np.array_equal(mesh_vertices(tmp_path / name), np.array(triangle)), name
    (tmp_path / "d.dae").write_text("<COLLADA/>")
    assert mesh_vertices(tmp_path / "d.dae") is None
    urdf = tmp_path / "pkg" / "urdf" / "arm.urdf"
    urdf.parent.mkdir(parents=True)
    (tmp_path / "pkg" / "meshes").mkdir()
    (tmp_path / "pkg" / "meshes" / "m.stl").write_text(text)
    assert mesh_file("package://pkg/meshes/m.stl", urdf) == tmp_path / "pkg" / "meshes" / "m.stl"
    assert mesh_file("../meshes/m.stl", urdf) == urdf.parent / "../meshes/m.stl"
    assert mesh_file("package://pkg/meshes/none.stl", urdf) is None
