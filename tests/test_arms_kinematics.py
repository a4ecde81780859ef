"""Inverse kinematics of real arms: targets that a known pose produces are reached, within limits."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from robotmpc.errors import ConfigError
from robotmpc.models.arms.catalogue import ARMS
from robotmpc.models.arms.chain import rpy_matrix
from robotmpc.models.arms.kinematics import solve_ik
from robotmpc.models.arms.loading import load_arm


def _limits(arm):
    return np.asarray(arm.bounds.x_min[: arm.nq]), np.asarray(arm.bounds.x_max[: arm.nq])


def _random_pose(arm, rng):
    """A pose within the limits (joints without limits within +-pi)."""
    lower, upper = _limits(arm)
    return rng.uniform(
        np.where(np.isfinite(lower), lower, -np.pi), np.where(np.isfinite(upper), upper, np.pi)
    )


@pytest.mark.parametrize("name", ["panda", "ur5", "kinova", "so100", "twodofs"])
def test_position_of_a_random_pose_is_reached_within_limits(name):
    arm = load_arm(name)
    rng = np.random.default_rng(7)
    lower, upper = _limits(arm)
    for _ in range(3):
        produced = _random_pose(arm, rng)
        target = arm.frame_position(produced)
        result = solve_ik(arm, target)
        q = np.asarray(result.q)
        assert result.converged
        assert np.linalg.norm(arm.frame_position(q) - target) < 1e-8  # checked independently
        assert np.all(q >= lower) and np.all(q <= upper)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_full_pose_of_a_random_pose_is_reached(name):
    arm = load_arm(name)
    rng = np.random.default_rng(11)
    lower, upper = _limits(arm)
    for _ in range(2):
        produced = _random_pose(arm, rng)
        position, rotation = (np.asarray(v) for v in arm.frame_function(arm.tip)(produced))
        result = solve_ik(arm, position.ravel(), rotation)
        p, r = (np.asarray(v) for v in arm.frame_function(arm.tip)(np.asarray(result.q)))
        assert np.linalg.norm(p.ravel() - position.ravel()) < 1e-8
        assert np.abs(r - rotation).max() < 1e-8
        assert np.all(np.asarray(result.q) >= lower) and np.all(np.asarray(result.q) <= upper)


def test_a_redundant_arm_gets_the_solution_nearest_the_start():
    """Oracle: the constrained least-distance problem solved by IPOPT from the start."""
    arm = load_arm("panda")
    home = np.asarray(arm.home)
    lower, upper = _limits(arm)
    target = arm.frame_position(np.clip(home + np.array([0.3, -0.2, 0.2, 0.3, -0.2, 0.2, 0.1]), lower, upper))
    q = ca.SX.sym("q", arm.nq)
    position, _ = arm.frame_function(arm.tip)(q)
    nearest = ca.nlpsol(
        "nearest",
        "ipopt",
        {"x": q, "f": ca.sumsqr(q - home), "g": position - target},
        {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-12},
    )
    oracle = np.asarray(nearest(x0=home, lbx=lower, ubx=upper, lbg=0, ubg=0)["x"]).ravel()
    result = solve_ik(arm, target, q_start=home)
    assert np.linalg.norm(np.asarray(result.q) - oracle) < 1e-6


def test_a_target_at_a_joint_limit_is_reached_at_the_limit():
    arm = load_arm("z1")  # joint 2 lies in [0, 2.97]: a pose with q2 = 0 is on its limit
    lower, _ = _limits(arm)
    pose = np.array(arm.home)
    pose[1] = lower[1]
    target = arm.frame_position(pose)
    result = solve_ik(arm, target, q_start=arm.home)
    assert np.linalg.norm(arm.frame_position(result.q) - target) < 1e-8
    assert np.asarray(result.q)[1] >= lower[1]


def test_an_unreachable_target_names_the_frame_and_the_residual():
    arm = load_arm("ur5")
    with pytest.raises(ConfigError, match=r"frame `tool0` is out of reach.*leaves 9\.\d+ m"):
        solve_ik(arm, (10.0, 0.0, 0.5))
    miss = solve_ik(arm, (10.0, 0.0, 0.5), strict=False, starts=0)
    assert not miss.converged and miss.position_error > 9.0


def test_a_target_behind_the_limits_is_out_of_reach():
    arm = load_arm("twodofs")
    shoulder = arm.joint_positions(arm.home)[1]
    # Straight behind the shoulder at the full reach: only q1 = pi, beyond the limit 3.14.
    reach = np.linalg.norm(arm.frame_position(arm.home) - shoulder)
    behind = shoulder - np.array([reach, 0.0, 0.0])
    with pytest.raises(ConfigError, match="out of reach within the joint limits"):
        solve_ik(arm, behind)


def test_bad_input_is_refused_before_work():
    arm = load_arm("twodofs")
    with pytest.raises(ConfigError, match="has no frame `nope`"):
        solve_ik(arm, (0.1, 0.1, 0.18), frame="nope")
    with pytest.raises(ConfigError, match="`position`"):
        solve_ik(arm, (0.1, 0.1))
    with pytest.raises(ConfigError, match="rotation matrix"):
        solve_ik(arm, (0.1, 0.1, 0.18), rotation=2 * rpy_matrix(0, 0, 0))
    with pytest.raises(ConfigError, match="`q_start`"):
        solve_ik(arm, (0.1, 0.1, 0.18), q_start=(0.0,))


def test_every_catalogue_tip_reaches_its_own_target_pose():
    for name in ARMS:
        arm = load_arm(name)
        if arm.target is None:
            continue
        target = arm.frame_position(arm.target)
        result = solve_ik(arm, target)
        assert np.linalg.norm(arm.frame_position(result.q) - target) < 1e-8, name
