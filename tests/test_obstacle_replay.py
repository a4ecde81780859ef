"""The MuJoCo replay of a motion among obstacles (``robotmpc.control.mujoco_replay``).

Independent facts: MuJoCo's ``mj_geomDistance`` on the scene's geoms equals robotmpc's own
distance function wherever both are exact (everything but a capsule whose segment enters a
box); a straight arm swept through a sphere penetrates it by exactly the sum of the radii
when its axis crosses the centre; the physical two-link arm's capsules lie on
``TwoLinkArm.link_points``; its constrained plan keeps the sphere clear along MuJoCo's own
simulation of the plan.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.control.mujoco_replay import MujocoScene, replay_plan, scene_mjcf
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.arms.chain import Placement, rpy_matrix
from robotmpc.models.geometry import (
    Capsule,
    HalfSpace,
    Motion,
    Obstacles,
    Sphere,
    distance_function,
    read_obstacles,
)
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import clearance, collision_model, obstacle_constraint
from robotmpc.ocp.problems import FixedTimeProblem
from robotmpc.ocp.results import InitialGuess
from robotmpc.ocp.solver import OcpSolver

ROOT = Path(__file__).resolve().parents[1]
PHYSICAL = ROOT / "studies" / "arms" / "two_link_physical.toml"
SPHERE = ROOT / "studies" / "obstacles" / "two_link_sphere.toml"
TABLE = ROOT / "studies" / "obstacles" / "panda_table.toml"
TOL = 1e-9  # m


@pytest.fixture(scope="module")
def two_link():  # type: ignore[no-untyped-def]
    return arm_model(ArmParameters.from_toml(PHYSICAL))


def _segment_enters_box(collision, obstacles, pair_name: str, ours: float) -> bool:  # type: ignore[no-untyped-def]
    """A capsule-box pair whose segment is inside the box: the two definitions differ."""
    link, name = pair_name.split("|")
    shape = next(s for s in collision.shapes if s.name == link)
    obstacle = obstacles[obstacles.names.index(name)]
    return obstacle.kind == "box" and ours < -shape.radius - 1e-12


def test_scene_distances_equal_robotmpcs_own() -> None:
    arm = load("panda")
    shipped = read_obstacles(TABLE)
    rod = Capsule.along(
        0.05,
        0.2,
        Placement.of(rpy_matrix(0.3, 0.2, 0.1), np.array([0.3, 0.3, 0.3])),
        Motion(velocity=(0.1, 0, 0)),
    )
    wall = HalfSpace((0.0, 1.0, 0.2), -0.5, Motion(velocity=(0.0, 0.1, 0.0)), "wall")
    obstacles = Obstacles((*shipped, rod, wall))
    collision = collision_model(arm)
    scene = MujocoScene(collision, obstacles)
    ours = distance_function(collision, obstacles, split=False)
    assert [p[0] for p in scene.pairs] == list(ours.names)
    rng = np.random.default_rng(7)
    compared = 0
    for _ in range(40):
        q, t = rng.uniform(-2.0, 2.0, arm.nq), float(rng.uniform(0.0, 3.0))
        theirs = scene.distances(q, t)
        mine = np.asarray(ours.function(q, t), dtype=float).ravel()
        for name, a, b in zip(ours.names, theirs, mine, strict=True):
            if _segment_enters_box(collision, obstacles, name, b):
                assert a < 0 and b < 0
                continue
            assert abs(a - b) <= TOL, name
            compared += 1
    assert compared > 0.9 * 40 * len(ours.names)


def test_a_cut_through_a_sphere_reports_its_depth(two_link) -> None:  # type: ignore[no-untyped-def]
    # The straight arm (q2 = 0) along +x sweeps q1 through 0: its forearm axis crosses the
    # sphere's centre at t = 1 s, so the depth there is the two radii.
    radius, link_radius = 0.1, 0.05
    obstacles = Obstacles((Sphere(radius, (1.5, 0.0, 0.0), name="ball"),))
    scene = MujocoScene(collision_model(two_link, radius=link_radius), obstacles)
    t = np.linspace(0.0, 2.0, 21)
    q = np.column_stack([0.4 * (t - 1.0), np.zeros_like(t)])
    found = scene.replay(t, q)
    assert found.penetration == pytest.approx(radius + link_radius, abs=TOL)
    assert found.min_distance == pytest.approx(-(radius + link_radius), abs=TOL)
    assert found.t == pytest.approx(1.0)
    assert found.pair == "link2:capsule|ball"
    # Far from the sphere: no penetration, and the distance is the plain geometry.
    apart = scene.replay(t[:2], q[:2])
    assert apart.penetration == 0.0
    elbow_angle = 0.4 * (t[1] - 1.0)
    segment = np.array([[math.cos(elbow_angle), math.sin(elbow_angle)]]) * np.array([[1.0], [1.8]])
    closest = min(np.linalg.norm(p - np.array([1.5, 0.0])) for p in segment)
    assert apart.min_distance <= closest - radius - link_radius + TOL


def test_two_link_capsules_lie_on_link_points(two_link) -> None:  # type: ignore[no-untyped-def]
    collision = collision_model(two_link)
    scene = MujocoScene(collision, Obstacles((Sphere(0.1, (3.0, 0.0, 0.0)),)))
    data = mujoco.MjData(scene.model)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-4.0, 4.0, (10, 2)):
        planar = two_link.link_points(q)  # base, elbow, tip in (x, z)
        points = collision.arm.joint_positions(q)
        assert np.allclose(points[[0, -2, -1]][:, [0, 2]], planar, atol=1e-12)
        assert np.allclose(points[:, 1], 0.0)
        data.qpos[:] = q
        mujoco.mj_kinematics(scene.model, data)
        for k, name in enumerate(("link:link1:capsule", "link:link2:capsule")):
            geom = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_GEOM, name)
            middle = (planar[k] + planar[k + 1]) / 2
            axis = (planar[k + 1] - planar[k]) / np.linalg.norm(planar[k + 1] - planar[k])
            xmat = data.geom_xmat[geom].reshape(3, 3)
            assert np.allclose(data.geom_xpos[geom][[0, 2]], middle, atol=1e-12)
            assert abs(data.geom_xpos[geom][1]) < 1e-12
            assert abs(abs(xmat[:, 2][[0, 2]] @ axis) - 1.0) < 1e-12


def test_a_model_without_lengths_is_refused() -> None:
    with pytest.raises(ConfigError, match="no link lengths"):
        obstacle_constraint(arm_model(ArmParameters.benchmark()), read_obstacles(SPHERE))


def test_scene_refuses_no_pairs(two_link) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match="no pair"):
        MujocoScene(collision_model(two_link), Obstacles(()))
    assert "obstacle:ball" in scene_mjcf(collision_model(two_link), read_obstacles(SPHERE))


def test_two_link_constrained_plan_is_clear_in_mujoco(two_link) -> None:  # type: ignore[no-untyped-def]
    obstacles = read_obstacles(SPHERE)
    free = OcpSolver(FixedTimeProblem(model=two_link)).solve()
    constraint = obstacle_constraint(two_link, obstacles, intermediate=4)
    collision = collision_model(two_link)
    before = replay_plan(two_link, collision, obstacles, free.t, free.x, free.u)
    assert before.clearance.penetration > 0.05  # the free optimum passes through the sphere
    problem = FixedTimeProblem(model=two_link, constraints=(constraint,))
    plan = OcpSolver(problem).solve(initial_guess=InitialGuess(x=free.x, u=free.u))
    assert plan.success
    assert plan.cost > free.cost
    assert clearance(constraint, plan.t, plan.x).distance >= 0.01 - 1e-6
    after = replay_plan(two_link, collision, obstacles, plan.t, plan.x, plan.u)
    assert after.clearance.penetration == 0.0
    assert after.clearance.min_distance > 0.0
    assert after.t.shape[0] == 10 * (plan.t.shape[0] - 1) + 1


def test_cli_records_the_mujoco_replay(capsys) -> None:  # type: ignore[no-untyped-def]
    code = main(
        [
            "ocp",
            "--model",
            str(PHYSICAL),
            "--obstacles",
            str(SPHERE),
            "--obstacle-points",
            "4",
            "--json",
        ]
    )
    assert code == 0
    record = json.loads(capsys.readouterr().out)
    replay = record["mujoco"]
    assert set(replay) >= {"min_distance", "pair", "t", "penetration"}
    assert replay["penetration"] == 0.0
    assert replay["min_distance"] <= record["obstacles"]["min_distance"] + 0.01


def test_drawings_show_the_obstacles_where_they_are(two_link, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    from robotmpc.reports.animation import animate_arm, animate_arm_3d, arm_scene, obstacle_snapshot

    velocity = (0.0, 0.1, 0.0)
    obstacles = Obstacles(
        (
            *read_obstacles(TABLE),
            Sphere(0.05, (0.4, 0.0, 0.5), Motion(velocity=velocity), "drifting"),
        )
    )
    arm = load("panda")
    t = np.linspace(0.0, 2.0, 11)
    x = np.tile(np.r_[arm.home, np.zeros(arm.nq)], (t.size, 1))
    scene = arm_scene(t, x, arm, frames=5, obstacles=obstacles)
    drifting = [(line, base) for line, base, o in scene.obstacle_lines if o.name == "drifting"]
    moving = {o.name for _, _, o in scene.obstacle_lines}
    assert moving == {o.name for o in obstacles if o.motion is not None} == {"drifting", "ball_drifting"}
    scene.show(4)
    line, base = drifting[0]
    moved = np.column_stack(line.get_data_3d())
    assert np.allclose(moved - base, np.array(velocity) * scene.frame_times[4])
    gif = animate_arm_3d(t, x, tmp_path / "panda.gif", arm=arm, frames=4, obstacles=obstacles)
    assert gif.stat().st_size > 0
    planar = animate_arm(t, np.zeros((t.size, 4)), tmp_path / "two.gif", model=two_link, obstacles=obstacles)
    assert planar.stat().st_size > 0
    figure = obstacle_snapshot(t, x, arm, obstacles, at=1.0, nearest=(t, 0.1 + 0 * t), margin=0.01)
    figure.savefig(tmp_path / "snapshot.png")
    assert (tmp_path / "snapshot.png").stat().st_size > 0
