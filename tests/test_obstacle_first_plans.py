"""The command line's shrinking-horizon loop and minimum-time solve start past the obstacles:
from a solution that keeps them, not from the straight line through them (the physical
two-link arm past its ball).

Independent facts: the straight line from the start to the target runs the forearm through the
ball (the distance from the ball's centre to each link's segment minus the radii, by hand);
the closed loop's smallest distance along the plant's motion is MuJoCo's on that motion; the
minimum time started from the fixed-time plan is far below the one started from the straight
line, and equals the report's library calls (the fixed-time plan, then the minimum time from it).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.models.geometry import read_obstacles
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import DEFAULT_RADIUS, obstacle_constraint, solve_from_plan, solve_past_obstacles
from robotmpc.ocp.problems import FixedTimeProblem, MinimumTimeProblem
from robotmpc.ocp.solver import OcpSolver

ROOT = Path(__file__).resolve().parents[1]
PHYSICAL = str(ROOT / "studies" / "arms" / "two_link_physical.toml")
SPHERE = str(ROOT / "studies" / "obstacles" / "two_link_sphere.toml")
OBSTACLES = ["--model", PHYSICAL, "--obstacles", SPHERE, "--obstacle-points", "4"]
BALL_CENTRE, BALL_RADIUS = np.array([0.50, 1.10]), 0.10  # the file's, in the arm's (x, z) plane


@pytest.fixture(scope="module")
def two_link():  # type: ignore[no-untyped-def]
    return arm_model(ArmParameters.from_toml(PHYSICAL))


def _ball_distance(arm, x: np.ndarray) -> float:  # type: ignore[no-untyped-def]
    """The links' capsules to the ball by hand: the centre's distance to each segment minus the radii."""
    gaps = []
    for a, b in zip(arm.link_points(x)[:-1], arm.link_points(x)[1:], strict=True):
        s = np.clip(np.dot(BALL_CENTRE - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        gaps.append(float(np.linalg.norm(BALL_CENTRE - (a + s * (b - a)))))
    return min(gaps) - DEFAULT_RADIUS - BALL_RADIUS


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any]]:
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out[out.find("{") :])


def test_the_straight_line_runs_through_the_ball(two_link) -> None:  # type: ignore[no-untyped-def]
    start, target = np.array(two_link.default_start), np.array(two_link.default_target)
    line = [start + s * (target - start) for s in np.linspace(0.0, 1.0, 301)]
    assert min(_ball_distance(two_link, x) for x in line) < -0.05


def test_the_shrinking_loop_starts_from_a_plan_past_the_ball(capsys: pytest.CaptureFixture[str]) -> None:
    # (from the straight line every solve of this loop ended infeasible: 5 of 5). Two points
    # inside each interval, not four: the constrained SQP's row function compiles in half the
    # time (its 2 MB of C were 4 MB), and the plant's motion still keeps clear (1.2 mm).
    two_points = [*OBSTACLES[:-1], "2"]
    code, record = _run(["mpc", *two_points, "--delta", "0.6", "--json"], capsys)
    assert code == 0 and record["failures"] == 0 and record["plant_ok"]
    assert record["step_records"][0]["solver_status"].startswith("SQP")  # warm from the prepared solution
    assert float(np.max(np.abs(record["terminal_error"]))) < 0.05
    near, mujoco = record["obstacles"], record["mujoco"]
    assert near["min_distance"] > 0.0 and near["pair"].endswith("|ball")  # along the plant's motion
    assert mujoco["penetration"] == 0.0
    assert mujoco["min_distance"] == pytest.approx(near["min_distance"], abs=1e-9)


def test_minimum_time_starts_from_the_fixed_time_plan(two_link, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    code, record = _run(["mintime", *OBSTACLES, "--N", "20", "--json"], capsys)
    assert code == 0 and record["status"] == "solved"
    plan = record["fixed_time_plan"]
    assert plan["success"] and (plan["tf"], plan["R"]) == (3.0, 10.0)
    constraint = obstacle_constraint(two_link, read_obstacles(SPHERE), intermediate=4)
    problem = MinimumTimeProblem(model=two_link, N=20, constraints=(constraint,))
    straight = solve_past_obstacles(OcpSolver(problem))
    assert straight.success and record["tf"] < 0.5 * straight.tf  # 1.97 s against 9.03 s
    # What the report does: the fixed-time plan (tf = 3 s, R = 10), the minimum time from it.
    fixed = solve_past_obstacles(
        OcpSolver(FixedTimeProblem(model=two_link, tf=3.0, N=20, R=10.0, constraints=(constraint,)))
    )
    assert record["tf"] == pytest.approx(solve_from_plan(OcpSolver(problem), fixed).tf, rel=1e-9)
    assert record["obstacles"]["min_distance"] >= 0.01 - 1e-6  # the margin at the nodes
