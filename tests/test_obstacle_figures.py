"""Obstacles in the trajectory figures (the clearance panel) and in ``robotmpc run``'s report.

Independent facts: the panel's values are the constraint's own (``clearance`` at each sample)
and equal the geometry computed apart: for the physical two-link arm the distance from the
ball's centre to each link's segment (``TwoLinkArm.link_points``) minus the two radii, for a
URDF arm MuJoCo's ``mj_geomDistance`` on the same shapes. In the report, the closed loop's
smallest distance along the plant's motion equals MuJoCo's on that motion, and the page states
the numbers the run stored.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, run_scenario
from robotmpc.models.arms.loading import load_arm
from robotmpc.models.geometry import Obstacles, Sphere, read_obstacles
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import DEFAULT_RADIUS, clearance, collision_model, obstacle_constraint
from robotmpc.ocp.problems import FixedTimeProblem
from robotmpc.ocp.solver import OcpSolver
from robotmpc.reports.clearance_figures import CLEARANCE_HEIGHT
from robotmpc.reports.figures import plot_closed_loop, plot_trajectories
from robotmpc.reports.page import number
from robotmpc.reports.run import check_scenario, load_scenario, rebuild_report, scenario_fingerprint

ROOT = Path(__file__).resolve().parents[1]
PHYSICAL = ROOT / "studies" / "arms" / "two_link_physical.toml"
SPHERE = ROOT / "studies" / "obstacles" / "two_link_sphere.toml"
SHIPPED = ROOT / "studies" / "runs" / "two_link_sphere.toml"
BALL_CENTRE, BALL_RADIUS = np.array([0.50, 1.10]), 0.10  # the file's, in the arm's (x, z) plane


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    s = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + s * (b - a))))


def _ball_distance(arm, x: np.ndarray) -> float:  # type: ignore[no-untyped-def]
    """The two links' capsules (radius 0.05 m) to the ball, by hand: centre to segment minus radii."""
    base, elbow, tip = arm.link_points(x)
    gap = min(_segment_distance(BALL_CENTRE, base, elbow), _segment_distance(BALL_CENTRE, elbow, tip))
    return gap - DEFAULT_RADIUS - BALL_RADIUS


def _series(panel, label: str) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    line = next(line for line in panel.get_lines() if line.get_label() == label)
    return np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)


@pytest.fixture(scope="module")
def two_link():  # type: ignore[no-untyped-def]
    return arm_model(ArmParameters.from_toml(PHYSICAL))


@pytest.fixture(scope="module")
def free_plan(two_link):  # type: ignore[no-untyped-def]
    """The report's task without the obstacle, N = 30: its forearm passes through the ball."""
    return OcpSolver(FixedTimeProblem(model=two_link, N=30)).solve()


def test_the_panel_draws_the_constraints_distances_at_the_nodes(two_link, free_plan) -> None:  # type: ignore[no-untyped-def]
    constraint = obstacle_constraint(two_link, read_obstacles(SPHERE))
    plain = plot_trajectories([free_plan])
    figure = plot_trajectories([free_plan], constraints=(constraint,))
    assert len(figure.axes) == len(plain.axes) + 1
    assert figure.get_figheight() == pytest.approx(plain.get_figheight() + CLEARANCE_HEIGHT)
    panel = figure.axes[-1]
    t, mm = _series(panel, "at the nodes")
    np.testing.assert_array_equal(t, free_plan.t)
    ours = [
        1e3 * clearance(constraint, [tk], [xk]).distance
        for tk, xk in zip(free_plan.t, free_plan.x, strict=True)
    ]
    np.testing.assert_allclose(mm, ours, rtol=0, atol=1e-12)
    by_hand = [1e3 * _ball_distance(two_link, xk) for xk in free_plan.x]
    np.testing.assert_allclose(mm, by_hand, rtol=0, atol=1e-9)
    assert min(mm) < 0  # the free plan cuts into the ball: the panel shows the overlap below 0
    near = clearance(constraint, free_plan.t, free_plan.x)
    assert f"{near.distance * 1e3:.2f} mm ({near.pair}" in " ".join(panel.get_title(loc="left").split())
    margins = [line for line in panel.get_lines() if line.get_label() == "margin 10 mm"]
    assert len(margins) == 1 and margins[0].get_ydata()[0] == pytest.approx(10.0)
    # A figure without obstacle constraints (none, or only other path constraints) is unchanged.
    assert [ax.get_ylabel() for ax in plot_trajectories([free_plan], constraints=()).axes] == [
        ax.get_ylabel() for ax in plain.axes
    ]


def test_a_urdf_arms_joint_figures_get_the_panel_across_the_columns(tmp_path: Path) -> None:
    mujoco = pytest.importorskip("mujoco")
    del mujoco
    from robotmpc.control.mujoco_replay import MujocoScene

    arm = load_arm("twodofs")
    obstacles = Obstacles((Sphere(0.015, (0.255, 0.05, 0.18), name="peg"),))
    constraint = obstacle_constraint(arm, obstacles, margin=0.005, intermediate=2, radius=0.01)
    start, target = (*arm.home, 0.0, 0.0), (*arm.target, 0.0, 0.0)
    settings = ShrinkingHorizonSettings(
        model=arm,
        x_target=target,
        tf=2.0,
        h=0.2,
        delta=0.4,
        R=1.0,
        bounds=arm.bounds,
        constraints=(constraint,),
    )
    loop = run_scenario(ClosedLoopScenario(settings=settings, plant_model=arm, x0=start))
    assert loop.failures == 0
    figure = plot_closed_loop(loop)
    assert len(figure.axes) == 3 * arm.nq + 1  # the joints' grid and one panel below it
    panel = figure.axes[-1]
    t, mm = _series(panel, "plant's motion")
    np.testing.assert_array_equal(t, loop.t_dense)
    ours = [1e3 * clearance(constraint, [tk], [xk]).distance for tk, xk in zip(t, loop.x_dense, strict=True)]
    np.testing.assert_allclose(mm, ours, rtol=0, atol=1e-12)
    scene = MujocoScene(collision_model(arm, radius=0.01), obstacles)
    theirs = [1e3 * scene.distances(xk[: arm.nq], tk).min() for tk, xk in zip(t, loop.x_dense, strict=True)]
    np.testing.assert_allclose(mm, theirs, rtol=0, atol=1e-9)
    t_nodes, at_nodes = _series(panel, "plans' nodes")
    assert len(t_nodes) == settings.intervals_total  # nodes 1 and 2 of each of the 5 plans
    assert min(at_nodes) >= 5.0 - 1e-3  # every plan keeps the margin at its nodes
    # The open-loop figure of the same arm takes the joint layout with the panel too.
    plan = OcpSolver(settings.problem(settings.intervals_total, t0=0.0)).solve()
    assert len(plot_trajectories([plan], constraints=(constraint,)).axes) == 3 * arm.nq + 1


SMALL_RUN = f"""
params = "{PHYSICAL.as_posix()}"
parts = ["open_loop", "closed_loop"]
obstacles = "{SPHERE.as_posix()}"
obstacle_points = 4
[task]
N = 30
minimum_time = false
[loop]
delta = 0.6
estimator = "exact"
noise_std = 0.0
"""


@pytest.fixture(scope="module")
def sphere_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The physical two-link arm past its ball through ``robotmpc run``: N = 30, five closed-loop steps."""
    folder = tmp_path_factory.mktemp("sphere")
    scenario = folder / "s.toml"
    scenario.write_text(SMALL_RUN)
    out = folder / "out"
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 0
    return out


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_the_report_poses_the_problems_with_the_obstacles(sphere_run: Path) -> None:
    figures = sorted(p.name for p in (sphere_run / "figures").iterdir())
    assert figures == [
        "arm_closed_loop.png",
        "arm_closed_loop_mujoco.png",
        "arm_open_loop.png",
        "arm_open_loop_mujoco.png",
    ]
    assert _json(sphere_run / "data" / "obstacles.json")["obstacles"] == [
        {"name": "ball", "type": "sphere", "moving": False}
    ]
    plan = _json(sphere_run / "data" / "arm_open_loop.json")["fixed_time"]
    assert plan["success"]
    nodes = plan["obstacles"]["nodes"]
    assert nodes["min_distance"] == pytest.approx(0.01, abs=1e-6)  # the margin binds
    trajectory = _json(sphere_run / "data" / "trajectories.json")["open_loop_optimum"]
    by_hand = min(
        _ball_distance(arm_model(ArmParameters.from_toml(PHYSICAL)), np.array(x)) for x in trajectory["x"]
    )
    assert nodes["min_distance"] == pytest.approx(by_hand, abs=1e-9)
    loop = _json(sphere_run / "data" / "arm_closed_loop.json")
    assert loop["failures"] == 0 and loop["plant_ok"]
    near = loop["obstacles"]
    assert near["nodes"]["min_distance"] >= 0.01 - 1e-6
    assert near["motion"]["min_distance"] == pytest.approx(near["mujoco"]["min_distance"], abs=1e-9)
    assert near["motion"]["min_distance"] > 0  # the plant's motion keeps clear of the ball


def test_the_page_states_the_smallest_distances(sphere_run: Path) -> None:
    page = (sphere_run / "report.html").read_text(encoding="utf-8")
    plan = _json(sphere_run / "data" / "arm_open_loop.json")["fixed_time"]["obstacles"]
    near = _json(sphere_run / "data" / "arm_closed_loop.json")["obstacles"]
    assert '<section id="obstacles"><h3>Obstacles</h3>' in page and "two_link_sphere.toml" in page
    for record in (plan["nodes"], plan["mujoco"], near["nodes"], near["motion"], near["mujoco"]):
        assert f"{number(1000 * record['min_distance'])} mm ({record['pair']}" in page
    assert "closest to the obstacles along the plant&#39;s motion" in page
    assert len(re.findall(r"src='data:image/png", page)) == 4
    (sphere_run / "report.html").unlink()
    rebuild_report(sphere_run)  # from the stored data alone
    assert (sphere_run / "report.html").read_text(encoding="utf-8") == page


def test_the_obstacles_files_bytes_are_in_the_fingerprint(tmp_path: Path) -> None:
    ball = tmp_path / "ball.toml"
    shutil.copy(SPHERE, ball)
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'params = "{PHYSICAL.as_posix()}"\nparts = ["open_loop"]\nobstacles = "ball.toml"\n')
    loaded = load_scenario(scenario)
    assert loaded.obstacles == str(tmp_path / "ball.toml")  # relative to the scenario file
    before = scenario_fingerprint(loaded)
    ball.write_text(ball.read_text().replace("size = 0.10", "size = 0.11"))
    assert scenario_fingerprint(loaded) != before
    assert set(loaded.record()) >= {"obstacles", "obstacle_margin"}
    plain = load_scenario(_written(tmp_path / "p.toml", f'params = "{PHYSICAL.as_posix()}"\n'))
    assert not {"obstacles", "obstacle_margin", "obstacle_points", "link_radius"} & set(plain.record())


def _written(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("lines", "key"),
    [
        ('obstacles = "{sphere}"\nobstacle_margin = -0.01', "obstacle_margin"),
        ('obstacles = "{sphere}"\nobstacle_points = 50', "obstacle_points"),
        ('obstacles = "{sphere}"\nlink_radius = 0', "link_radius"),
        ('obstacles = "missing.toml"', "obstacles"),
        ("obstacle_margin = 0.02", "obstacle_margin"),
        ('obstacles = "{sphere}"\nparts = ["open_loop", "stability"]', "parts"),
    ],
)
def test_bad_obstacle_keys_are_refused_by_name(tmp_path: Path, lines: str, key: str) -> None:
    text = f'params = "{PHYSICAL.as_posix()}"\n' + lines.format(sphere=SPHERE.as_posix()) + "\n"
    if "parts" not in lines:
        text += 'parts = ["open_loop"]\n'
    with pytest.raises(ConfigError, match=rf"(^|: ){key}: "):
        check_scenario(load_scenario(_written(tmp_path / "s.toml", text)))


def test_the_benchmark_arm_has_no_links_for_obstacles(tmp_path: Path) -> None:
    ball = f'obstacles = "{SPHERE.as_posix()}"\nparts = ["open_loop"]\n'
    for text in (
        ball,
        'params = "benchmark"\n' + ball + "[task]\nN = 10\n",
    ):  # the report's, and a task of its own
        with pytest.raises(ConfigError, match=r"^obstacles: .*link lengths"):
            check_scenario(load_scenario(_written(tmp_path / "s.toml", text)))


def test_the_shipped_scenario_is_checked_and_names_its_files() -> None:
    scenario = load_scenario(SHIPPED)
    run = check_scenario(scenario)
    assert run is not None and run.obstacles is not None and len(run.constraints) == 1
    assert Path(scenario.obstacles or "").resolve() == SPHERE.resolve()
    assert run.obstacles.points == 4 and run.obstacles.margin == 0.01
