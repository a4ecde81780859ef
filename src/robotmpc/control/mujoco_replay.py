"""An arm's motion replayed in MuJoCo with the obstacles as geoms: MuJoCo's own distances.

An independent check of collision avoidance: nothing here uses robotmpc's distance code.
``MujocoScene(collision, obstacles)`` writes the arm's chain as MJCF
(``robotmpc.models.arms.mjcf_writer``), gives every moving body its link shapes (the
``ArmCollisionModel``'s spheres and capsules) as geoms, and adds every obstacle as a geom
(a sphere, capsule, box or plane; a moving one on a mocap body, placed at each time).
``scene.replay(t, q)`` sets each configuration (``mj_kinematics``) and asks
``mj_geomDistance`` for every link-obstacle pair: the smallest distance over all pairs and
samples, the pair, the time and the largest penetration (0 when every pair stays apart).

``replay_plan(model, collision, obstacles, t, x, u)`` replays a plan densely: from each node,
MuJoCo steps the arm (``MujocoPlant``, RK4 at 1 ms) under the plan's held torque over the
interval, so the motion between the nodes is checked as MuJoCo simulates it; the scene
then measures every sample. Distances in m, times in s. MuJoCo's collider for a capsule
against a box differs from robotmpc's once the segment itself enters the box (both are
negative there, see ``robotmpc.models.geometry.distances``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_array, positive_number
from robotmpc.control.mujoco_plant import MujocoPlant, _mujoco
from robotmpc.errors import ConfigError
from robotmpc.models.arms.mjcf_writer import body_name, chain_mjcf
from robotmpc.models.base import Model
from robotmpc.models.geometry import ArmCollisionModel, Box, Capsule, HalfSpace, Obstacles, Sphere

__all__ = [
    "DISTMAX",
    "MujocoScene",
    "PlanReplay",
    "ReplayClearance",
    "mujoco_missing",
    "replay_plan",
    "scene_mjcf",
]

DISTMAX = 100.0
"""m: the farthest distance MuJoCo measures (``mj_geomDistance`` returns this beyond it)."""


def mujoco_missing() -> dict[str, str] | None:
    """The replay record of a machine without the mujoco package (None when it is there)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return {"skipped": "the mujoco package is not installed (pip install 'robotmpc[arms]')"}
    return None


@dataclass(frozen=True)
class ReplayClearance:
    """MuJoCo's smallest signed distance over a replay (m; negative: overlap), the pair
    ("link shape|obstacle") and the time (s) where it is, the largest penetration depth
    (m, 0 when apart) and how many configurations were checked."""

    min_distance: float
    pair: str
    t: float
    penetration: float
    samples: int

    def to_dict(self) -> dict[str, float | str | int]:
        return {
            "min_distance": self.min_distance,
            "pair": self.pair,
            "t": self.t,
            "penetration": self.penetration,
            "samples": self.samples,
        }


def _text(values: Any) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(np.asarray(values, dtype=float)))


def _quaternion(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    quat = np.array([1.0, 0.0, 0.0, 0.0])  # (w, x, y, z), overwritten
    _mujoco().mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def _frame_with_z(z: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation whose third column is the unit vector z."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


_NO_CONTACT = {"contype": "0", "conaffinity": "0"}


def _obstacle_geom(obstacle: Any, name: str) -> tuple[dict[str, str], NDArray[np.float64]]:
    """The geom's attributes relative to its reference point, and that point (3,) at t = 0."""
    geom = {"name": f"obstacle:{name}", **_NO_CONTACT}
    if isinstance(obstacle, Sphere):
        return {**geom, "type": "sphere", "size": _text(obstacle.radius)}, np.array(obstacle.centre)
    if isinstance(obstacle, Capsule):
        middle = np.array(obstacle.middle)
        ends = np.r_[np.array(obstacle.a) - middle, np.array(obstacle.b) - middle]
        if np.allclose(ends, 0.0):
            return {**geom, "type": "sphere", "size": _text(obstacle.radius)}, middle
        return {**geom, "type": "capsule", "fromto": _text(ends), "size": _text(obstacle.radius)}, middle
    if isinstance(obstacle, Box):
        quat = _quaternion(np.array(obstacle.pose.rotation))
        attrs = {**geom, "type": "box", "size": _text(obstacle.half_extents), "quat": _text(quat)}
        return attrs, np.array(obstacle.pose.translation)
    if isinstance(obstacle, HalfSpace):
        normal = np.array(obstacle.normal)
        quat = _quaternion(_frame_with_z(normal))
        return {**geom, "type": "plane", "size": "0 0 1", "quat": _text(quat)}, normal * obstacle.offset
    raise ConfigError(f"cannot write obstacle `{name}` ({type(obstacle).__name__}) as a MuJoCo geom")


def scene_mjcf(collision: ArmCollisionModel, obstacles: Obstacles) -> str:
    """The MJCF text of the arm (its chain, ``chain_mjcf``) with its moving link shapes as
    geoms ``link:<shape name>`` on their bodies and the obstacles as geoms
    ``obstacle:<name>`` (a moving one on a mocap body ``mocap:<name>``); contacts off."""
    if not isinstance(collision, ArmCollisionModel):
        raise ConfigError(f"`collision` must be an ArmCollisionModel, got {type(collision).__name__}")
    if not isinstance(obstacles, Obstacles):
        raise ConfigError(f"`obstacles` must be Obstacles, got {type(obstacles).__name__}")
    root = ET.fromstring(chain_mjcf(collision.chain))
    ET.SubElement(root, "option", {"ccd_tolerance": "1e-12", "ccd_iterations": "1000"})
    bodies = {b.get("name"): b for b in root.iter("body")}
    for shape in collision.shapes:
        if shape.body < 0:
            continue
        body = bodies[body_name(collision.chain.joints[shape.body])]
        geom = {"name": f"link:{shape.name}", **_NO_CONTACT, "size": _text(shape.radius)}
        if shape.is_sphere:
            geom.update(type="sphere", pos=_text(shape.a))
        else:
            geom.update(type="capsule", fromto=_text(np.r_[shape.a, shape.b]))
        ET.SubElement(body, "geom", geom)
    world = root.find("worldbody")
    assert world is not None
    for obstacle, name in zip(obstacles, obstacles.names, strict=True):
        attrs, point = _obstacle_geom(obstacle, name)
        if obstacle.motion is None:
            ET.SubElement(world, "geom", {**attrs, "pos": _text(point)})
        else:
            body = ET.SubElement(
                world, "body", {"name": f"mocap:{name}", "mocap": "true", "pos": _text(point)}
            )
            ET.SubElement(body, "geom", attrs)
    return ET.tostring(root, encoding="unicode")


class MujocoScene:
    """The arm and the obstacles compiled by MuJoCo (``scene_mjcf``), to measure distances.

    ``pairs``: (name "link shape|obstacle", link geom id, obstacle geom id) for every moving
    link shape against every obstacle; ``xml`` the model's text.
    """

    def __init__(self, collision: ArmCollisionModel, obstacles: Obstacles) -> None:
        mujoco = _mujoco()
        self.collision, self.obstacles = collision, obstacles
        self.xml = scene_mjcf(collision, obstacles)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as exc:
            raise ConfigError(
                f"MuJoCo refuses the obstacle scene of `{collision.chain.name}`: {exc}"
            ) from None
        self._data = mujoco.MjData(self.model)

        def geom(name: str) -> int:
            return int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name))

        links = [s.name for s in collision.shapes if s.body >= 0]
        self.pairs = tuple(
            (f"{link}|{name}", geom(f"link:{link}"), geom(f"obstacle:{name}"))
            for link in links
            for name in obstacles.names
        )
        if not self.pairs:
            raise ConfigError("the obstacles give no pair to check (no obstacle, or no moving link shape)")
        joints = [
            int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, j.name))
            for j in collision.chain.joints
        ]
        self._qpos = np.array([self.model.jnt_qposadr[j] for j in joints], dtype=np.intp)
        self._moving: list[tuple[int, NDArray[np.float64], Any]] = []
        for obstacle, name in zip(obstacles, obstacles.names, strict=True):
            if obstacle.motion is not None:
                body = int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"mocap:{name}"))
                start = np.array(self.model.body_pos[body], dtype=float)
                self._moving.append((int(self.model.body_mocapid[body]), start, obstacle.motion))

    @property
    def nq(self) -> int:
        return len(self._qpos)

    def distances(self, q: ArrayLike, t: float = 0.0) -> NDArray[np.float64]:
        """MuJoCo's signed distance of every pair (``pairs``) at joint positions q (nq,) and
        time t (s), shape (pairs,), m."""
        mujoco = _mujoco()
        data = self._data
        data.qpos[self._qpos] = finite_array(q, (self.nq,), "q")
        for k, start, motion in self._moving:
            data.mocap_pos[k] = start + np.asarray(motion.displacement(float(t)))
        mujoco.mj_kinematics(self.model, data)
        return np.array(
            [mujoco.mj_geomDistance(self.model, data, a, b, DISTMAX, None) for _, a, b in self.pairs]
        )

    def replay(self, t: ArrayLike, q: ArrayLike) -> ReplayClearance:
        """The smallest distance over the configurations q (n, nq) (or states (n, nx), whose
        first nq columns are used) at the times t (n,), s."""
        times = finite_array(t, (None,), "t")
        values = np.atleast_2d(np.asarray(q, dtype=float))
        if values.shape[0] != times.shape[0] or values.shape[1] < self.nq or times.shape[0] == 0:
            raise ConfigError(
                f"`q` must be (n, >= {self.nq}) for the {times.shape[0]} times `t`, got {values.shape}"
            )
        table = self.table(times, values)
        k, p = np.unravel_index(int(np.argmin(table)), table.shape)
        smallest = float(table[k, p])
        return ReplayClearance(
            smallest, self.pairs[p][0], float(times[k]), max(0.0, -smallest), int(times.shape[0])
        )

    def table(self, t: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Every pair's distance (n, pairs), m, at the configurations q (n, >= nq), times t (n,)."""
        return np.array([self.distances(row[: self.nq], tk) for tk, row in zip(t, q, strict=True)])


@dataclass(frozen=True)
class PlanReplay:
    """A plan replayed in MuJoCo: ``clearance`` over the dense samples ``t`` (m,), ``x``
    (m, nx) that MuJoCo simulated interval by interval from the plan's nodes, and ``drift``:
    the largest |x_mujoco(t_k+1) - x_plan(t_k+1)| over the intervals (states' units);
    ``nearest`` (m,): the smallest distance over the pairs at each sample, m."""

    clearance: ReplayClearance
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    drift: float
    nearest: NDArray[np.float64]

    def to_dict(self) -> dict[str, float | str | int]:
        return {**self.clearance.to_dict(), "drift": self.drift}


def replay_plan(
    model: Model,
    collision: ArmCollisionModel,
    obstacles: Obstacles,
    t: ArrayLike,
    x: ArrayLike,
    u: ArrayLike,
    *,
    samples_per_interval: int = 10,
    timestep: float = 1e-3,
) -> PlanReplay:
    """Replay the plan (nodes t (N+1,), s; states x (N+1, nx); inputs u (N, nu), each held
    over its interval) in MuJoCo: from every node the arm (``MujocoPlant(model)``: a
    ``RobotArm`` or a rigid two-link arm) is stepped under the plan's torque with RK4 at
    ``timestep`` (s), sampled ``samples_per_interval`` times per interval, and the scene
    measures every sample."""
    times = finite_array(t, (None,), "t")
    states = finite_array(x, (times.shape[0], model.nx), "x")
    inputs = finite_array(u, (times.shape[0] - 1, model.nu), "u")
    step = positive_number(timestep, "timestep", unit="s", maximum=0.1)
    plant = MujocoPlant(model, timestep=step)
    dense_t, dense_x, drift = [times[:1]], [states[:1]], 0.0
    for k in range(inputs.shape[0]):
        h = float(times[k + 1] - times[k])
        piece = plant.simulate(
            states[k], inputs[k : k + 1], h, t0=float(times[k]), samples_per_interval=samples_per_interval
        )
        dense_t.append(piece.t_dense[1:])
        dense_x.append(piece.x_dense[1:])
        drift = max(drift, float(np.max(np.abs(piece.x[-1] - states[k + 1]))))
    all_t, all_x = np.concatenate(dense_t), np.vstack(dense_x)
    scene = MujocoScene(collision, obstacles)
    table = scene.table(all_t, all_x)
    return PlanReplay(scene.replay(all_t, all_x), all_t, all_x, drift, table.min(axis=1))
