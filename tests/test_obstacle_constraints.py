"""Obstacles as path constraints (robotmpc.ocp.obstacles, --obstacles): a plan that passes
through a sphere without them keeps the margin with them, planned and in the plant's motion."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.geometry import Obstacles, Sphere
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import clearance, obstacle_constraint
from robotmpc.ocp.problems import FixedTimeProblem
from robotmpc.ocp.solver import OcpSolver

MARGIN = 0.005
TASK = dict(tf=1.0, N=20, R=0.1)


@pytest.fixture(scope="module")
def arm():
    return load("twodofs")  # two links in a horizontal plane at z = 0.18 m


@pytest.fixture(scope="module")
def in_the_way(arm):
    """A sphere 2.5 cm beyond the tip's path at mid-time: the free plan cuts 5 mm into it."""
    free = OcpSolver(FixedTimeProblem(model=arm, **TASK)).solve()
    tip = arm.frame_position(free.x[TASK["N"] // 2][: arm.nq])
    outward = tip[:2] / np.linalg.norm(tip[:2])
    centre = (*(tip[:2] + 0.025 * outward), float(tip[2]))
    return free, Obstacles((Sphere(0.02, centre),))


def test_the_plan_keeps_the_margin_that_the_free_plan_breaks(arm, in_the_way):
    free, obstacles = in_the_way
    constraint = obstacle_constraint(arm, obstacles, margin=MARGIN, intermediate=1, radius=0.01)
    assert constraint.names == ("Link1:capsule|sphere0", "Link2:capsule|sphere0")
    assert clearance(constraint, free.t, free.x).distance < -0.004  # it passes through
    result = OcpSolver(FixedTimeProblem(model=arm, constraints=(constraint,), **TASK)).solve()
    assert result.success
    assert clearance(constraint, result.t, result.x).distance >= MARGIN - 1e-7
    assert result.cost > free.cost


def _write(tmp_path: Path, obstacles: Obstacles) -> Path:
    sphere = obstacles[0]
    path = tmp_path / "sphere.toml"
    centre = ", ".join(repr(float(v)) for v in sphere.centre)
    path.write_text(
        f'[[obstacles]]\nname = "ball"\ntype = "sphere"\nsize = {sphere.radius}\nposition = [{centre}]\n'
    )
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any], str]:
    code = main(argv)
    out, err = capsys.readouterr()
    start = out.find("{")
    return code, (json.loads(out[start:]) if start >= 0 else {}), err


def test_the_command_line_plans_and_closes_the_loop_around_it(
    in_the_way, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _write(tmp_path, in_the_way[1])
    options = ["--obstacles", str(path), "--obstacle-margin", str(MARGIN), "--link-radius", "0.01"]
    code, plan, _ = _run(
        ["ocp", "--model", "twodofs", "--tf", "1", "--N", "20", "--R", "0.1", *options, "--json"], capsys
    )
    assert code == 0 and plan["obstacles"]["min_distance"] >= MARGIN - 1e-7
    assert plan["obstacles"]["pair"].endswith("|ball")
    loop = ["mpc", "--model", "twodofs", "--tf", "1", "--h", "0.05", "--delta", "0.1", "--R", "0.1"]
    code, record, _ = _run([*loop, *options, "--json"], capsys)
    assert code == 0 and record["failures"] == 0
    # Along the plant's true motion (10 samples per interval): no penetration.
    assert record["obstacles"]["min_distance"] > 0.0
    # MuJoCo measures the same motion with the obstacles as geoms: the same distance, independently.
    assert record["mujoco"]["penetration"] == 0.0
    assert record["mujoco"]["min_distance"] == pytest.approx(record["obstacles"]["min_distance"], abs=1e-9)
    assert any("SQP" in step["solver_status"] for step in record["step_records"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ocp", "--obstacle-margin", "0.02"], "--obstacle-margin goes with --obstacles"),
        (
            ["ocp", "--model", "benchmark", "--obstacles", "SPHERE"],
            "obstacles need a URDF, MJCF or catalogue arm",
        ),
        # (the test's sphere sits beside the target: the receding horizon refuses it before any solve)
        (["mpc", "--model", "twodofs", "--mode", "receding", "--obstacles", "SPHERE"], "the target keeps"),
        (["ocp", "--model", "twodofs", "--obstacles", "missing.toml"], "cannot read the obstacles file"),
    ],
)
def test_bad_obstacle_options_are_refused_before_any_solve(
    argv: list[str], message: str, in_the_way, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = str(_write(tmp_path, in_the_way[1]))
    code, _, err = _run([path if a == "SPHERE" else a for a in argv], capsys)
    assert code == 2 and message in err and "Traceback" not in err


def test_a_model_without_links_is_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="obstacles need a URDF"):
        obstacle_constraint(arm_model(ArmParameters.benchmark()), Obstacles((Sphere(0.1, (0.0, 0.0, 0.0)),)))


def test_a_study_file_takes_the_obstacles_and_fingerprints_them(in_the_way, tmp_path: Path) -> None:
    from robotmpc.experiments.studies.config import load_study
    from robotmpc.experiments.studies.execution import LocalExecutor, run_study

    _write(tmp_path, in_the_way[1])
    study_text = (
        '[study]\nname = "s"\nseed = 1\nseeds = 1\n\n[base]\nmodel = "twodofs"\ntf = 1.0\nh = 0.05\n'
        'delta = 0.5\nR = 0.1\nobstacles = "sphere.toml"\nobstacle_margin = 0.005\nlink_radius = 0.01\n'
    )
    (tmp_path / "study.toml").write_text(study_text)
    study = load_study(tmp_path / "study.toml")
    (constraint,) = study.configurations[0].scenario.settings.constraints
    assert constraint.names == ("Link1:capsule|ball", "Link2:capsule|ball") and constraint.margins == (
        0.005,
        0.005,
    )
    assert study.files["sphere.toml"]["kind"] == "obstacles"
    with LocalExecutor(1) as executor:
        outcome = run_study(study, tmp_path / "out", executor=executor)
    assert (outcome.completed, outcome.failed) == (1, 0)
    before = study.fingerprint()
    (tmp_path / "sphere.toml").write_text(
        (tmp_path / "sphere.toml").read_text().replace("size = 0.02", "size = 0.021")
    )
    assert load_study(tmp_path / "study.toml").fingerprint() != before
    (tmp_path / "study.toml").write_text(study_text.replace('obstacles = "sphere.toml"\n', ""))
    with pytest.raises(ConfigError, match="go with `obstacles`"):
        load_study(tmp_path / "study.toml")


def test_the_points_inside_the_intervals_are_where_the_constraint_holds(arm, in_the_way):
    """``constraint_points``: the nodes and the constraint's points inside each interval, each by
    one RK4 step from its node (an independent RK45 integration agrees); the plan keeps the
    margin at every one of them, as its NLP asks."""
    from scipy.integrate import solve_ivp

    from robotmpc.ocp.obstacles import constraint_points

    _, obstacles = in_the_way
    constraint = obstacle_constraint(arm, obstacles, margin=MARGIN, intermediate=2, radius=0.01)
    result = OcpSolver(FixedTimeProblem(model=arm, constraints=(constraint,), **TASK)).solve()
    assert result.success
    t, x = constraint_points(constraint, arm, result.t, result.x, result.u)
    assert t.shape == (TASK["N"] * 3 + 1,) and np.all(np.diff(t) > 0)
    np.testing.assert_array_equal(x[::3], result.x)  # the nodes themselves
    k = 7  # the points inside interval k against an RK45 integration from node k under u_k
    ode = arm.ode
    exact = solve_ivp(
        lambda _, s: np.asarray(ode(s, result.u[k])).ravel(),
        (result.t[k], result.t[k + 1]),
        result.x[k],
        t_eval=t[3 * k + 1 : 3 * k + 3],
        rtol=1e-11,
        atol=1e-12,
    )
    np.testing.assert_allclose(x[3 * k + 1 : 3 * k + 3], exact.y.T, rtol=0, atol=1e-5)
    assert clearance(constraint, t, x).distance >= MARGIN - 1e-7
