"""The command line with real arms: ``robots``, joint and tip targets, a payload on the plant."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robotmpc.cli import build_parser, main
from robotmpc.cli.mpc import scenario_from
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.arms import catalogue
from robotmpc.models.arms.loading import load_arm

# Within reach of the two-DoF arm's tip (its shoulder is at (0.044, 0, 0.18), the plane z = 0.18).
TIP = (0.15, 0.12, 0.18)


def _json_run(capsys, argv):
    code = main(argv)
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def _total_mass(arm) -> float:
    return sum(joint.body.mass for joint in arm.chain.joints)


def test_robots_lists_every_arm_with_its_joints(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    for name in catalogue.ARMS:
        assert any(line.startswith(name + " ") for line in out.splitlines()), name
    code, record, _ = _json_run(capsys, ["robots", "--json"])
    assert code == 0 and record["installed"] is True
    assert [arm["name"] for arm in record["arms"]] == list(catalogue.ARMS)
    for arm in record["arms"]:
        loaded = load_arm(arm["name"])
        assert arm["dof"] == loaded.nq == len(arm["joints"]) == len(arm["effort"])
        assert arm["tip"] == loaded.tip
        assert (catalogue.robots_folder() / arm["file"]).is_file()


def test_robots_without_the_files_still_names_them(capsys, monkeypatch):
    def missing():
        raise ConfigError("example-robot-data is not installed")

    monkeypatch.setattr(catalogue, "robots_folder", missing)
    assert main(["robots"]) == 0
    captured = capsys.readouterr()
    assert "pip install 'robotmpc[arms]'" in captured.out and "Traceback" not in captured.err
    for name in catalogue.ARMS:
        assert name in captured.out
    code, record, _ = _json_run(capsys, ["robots", "--json"])
    assert code == 0 and record["installed"] is False
    assert [arm["name"] for arm in record["arms"]] == list(catalogue.ARMS)


def test_ocp_to_a_joint_target_ends_there_at_rest(capsys):
    code, record, _ = _json_run(
        capsys, ["ocp", "--model", "twodofs", "--q-target", "0.5,-0.4", "--N", "15", "--json"]
    )
    assert code == 0 and record["status"] == "solved"
    assert np.abs(np.asarray(record["terminal_error"])).max() < 1e-6
    np.testing.assert_allclose(record["x_final"], [0.5, -0.4, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(record["x"][0], load("twodofs").default_start, atol=1e-12)


def test_ocp_from_a_joint_start(capsys):
    code, record, _ = _json_run(
        capsys, ["ocp", "--model", "twodofs", "--q0", "0.2,0.1", "--N", "15", "--json"]
    )
    assert code == 0
    np.testing.assert_allclose(record["x"][0], [0.2, 0.1, 0.0, 0.0], atol=1e-12)


def test_ocp_to_a_tip_target_puts_the_tip_there(capsys):
    code, record, _ = _json_run(
        capsys, ["ocp", "--model", "twodofs", "--tip-target", "0.15,0.12,0.18", "--N", "15", "--json"]
    )
    assert code == 0 and record["status"] == "solved"
    arm = load("twodofs")
    q_final = np.asarray(record["x_final"][: arm.nq])
    assert np.linalg.norm(arm.frame_position(q_final) - np.asarray(TIP)) < 1e-6
    assert np.abs(record["x_final"][arm.nq :]).max() < 1e-6  # at rest
    assert record["ik"]["frame"] == "Tip" and record["ik"]["position_error_m"] < 1e-8


def test_mintime_to_a_tip_target_prints_the_pose_on_stderr(capsys):
    assert main(["mintime", "--model", "twodofs", "--tip-target", "0.15,0.12,0.18", "--N", "15"]) == 0
    captured = capsys.readouterr()
    assert "tip target      frame `Tip`: q = [" in captured.err
    assert "status          solved" in captured.out


def test_mpc_payload_loads_the_plant_only(capsys):
    argv = ["mpc", "--model", "twodofs", "--payload", "0.3", "--payload-com", "0,0,0.01", "--tf", "1"]
    scenario = scenario_from(build_parser().parse_args(argv))
    nominal = scenario.settings.model
    assert _total_mass(scenario.true_plant_model) == pytest.approx(_total_mass(nominal) + 0.3)
    assert _total_mass(scenario.plant().model) == pytest.approx(_total_mass(nominal) + 0.3)
    assert _total_mass(scenario.settings.model) == pytest.approx(_total_mass(load("twodofs")))
    code, record, err = _json_run(capsys, [*argv, "--json"])
    # The unknown 0.3 kg drives the arm past its joint-speed limits at the first step: every
    # solve succeeds, and the loop says the plant left the bounds (exit 1).
    assert record["failures"] == 0 and (code, record["outcome"]) == (1, "bounds_left")
    assert "the plant left the state bounds" in err
    assert record["plant_model"] == "twodofs+0.3kg"


def test_mpc_receding_takes_the_joint_start_and_target(capsys):
    code, record, _ = _json_run(
        capsys,
        [
            "mpc",
            "--mode",
            "receding",
            "--model",
            "twodofs",
            "--q0",
            "0.75,-0.55",
            "--q-target",
            "0.8,-0.6",
            "--horizon",
            "1",
            "--duration",
            "0.4",
            "--json",
        ],
    )
    assert code in (0, 1)
    assert record["terminal"]["x_target"] == [0.8, -0.6, 0.0, 0.0]
    np.testing.assert_allclose(record["x"][0], [0.75, -0.55, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ocp", "--q0", "1,2,3"], "argument --q0: needs 2 values (one per joint of `twodofs`), got 3"),
        (
            ["mintime", "--q-target", "1"],
            "argument --q-target: needs 2 values (one per joint of `twodofs`), got 1",
        ),
        (["mpc", "--q0", "1,2,3"], "argument --q0: needs 2 values"),
        (["mpc", "--mode", "receding", "--q-target", "1,2,3"], "argument --q-target: needs 2 values"),
        (["ocp", "--q0", "0,0", "--x0", "0,0,0,0"], "--x0 and --q0 both give the start; give one"),
        (["ocp", "--target", "0,0,0,0", "--q-target", "0,0"], "--target and --q-target both give the target"),
        (
            ["mpc", "--q-target", "0,0", "--tip-target", "0.15,0.12,0.18"],
            "--q-target and --tip-target both give",
        ),
        (["ocp", "--tip-frame", "Tip"], "--tip-frame goes with --tip-target"),
        (["ocp", "--tip-rpy", "0,0,0"], "--tip-rpy goes with --tip-target"),
        (["ocp", "--tip-target", "1,2"], "argument --tip-target: needs 3 comma-separated numbers, got 2"),
        (["ocp", "--q0", "1,x"], "argument --q0: must be comma-separated finite numbers"),
        (
            ["ocp", "--q-target", "0,4"],
            "argument --q-target: q:J2 = 4 lies outside its limits [-3.14, 3.14] (rad)",
        ),
        (
            ["ocp", "--tip-target", "5,5,0.18"],
            "--tip-target: the target [5.0, 5.0, 0.18] m of frame `Tip` is out",
        ),
        (["ocp", "--tip-target", "0.15,0.12,0.18", "--tip-frame", "nope"], "has no frame `nope`"),
        (["mpc", "--payload-com", "0,0,0.1"], "--payload-com goes with --payload KG"),
        (["mpc", "--payload", "-1"], "argument --payload: must be a finite number >= 0"),
        (["ocp", "--x0", "1,2"], "`x0` must have shape (4,), got (2,)"),
    ],
)
def test_bad_arm_options_exit_2_naming_the_option(capsys, argv, message):
    assert main([*argv, "--model", "twodofs"]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["mpc", "--payload", "1"], "--payload: the plant's model `benchmark` is no robot arm"),
        (
            ["mpc", "--model", "twodofs", "--plant-model", "benchmark", "--payload", "1"],
            "`benchmark` is no robot arm",
        ),
        (["ocp", "--tip-target", "0.1,0.1,0.1"], "--tip-target: model `benchmark` is no robot arm"),
    ],
)
def test_arm_options_on_the_two_link_arm_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_the_plan_defect_falls_with_the_integrators_order(capsys):
    """RK4's local error is O(h^5): two substeps shrink the per-interval defect about 32-fold."""
    argv = ["ocp", "--model", "twodofs", "--N", "15", "--integrator", "rk4", "--json"]
    _, coarse, _ = _json_run(capsys, argv)
    _, fine, _ = _json_run(capsys, [*argv, "--substeps", "2"])
    assert 0 < fine["plan_defect"]["worst"] < coarse["plan_defect"]["worst"] / 16


def test_a_coarse_plan_is_flagged_on_stderr(capsys):
    code, record, err = _json_run(capsys, ["ocp", "--model", "double_pendulum", "--N", "20", "--json"])
    assert code == 0 and record["plan_defect"]["worst"] > 1e-3
    assert "the integrator is too coarse for this model" in err


def test_stability_of_an_arm_file_at_a_joint_target(capsys):
    """A URDF has no default target: ``--q-target`` gives it; Q defaults to 1e3 per joint angle
    and 1e2 per joint velocity, as for the two-link arm."""
    path = str(catalogue.arm_file("twodofs"))
    argv = ["stability", "--model", path, "--q-target", "0.8,-0.6", "--samples", "200", "--json"]
    code, record, _ = _json_run(capsys, argv)
    assert code == 0
    assert record["x_target"] == [0.8, -0.6, 0.0, 0.0]
    np.testing.assert_array_equal(np.diag(record["Q"]), [1e3, 1e3, 1e2, 1e2])
    assert main(["stability", "--model", path, "--samples", "200"]) == 2
    assert "`x_target` is required" in capsys.readouterr().err


# -- mpc --mode receding with sensor noise and the EKF -----------------------------------------

# The double pendulum's URDF has no torque or velocity limits; the terminal design needs them.
PENDULUM = ["--model", "double_pendulum", "--u-max", "5", "--dq-max", "6"]
RECEDING = ["mpc", "--mode", "receding", "--horizon", "1.5", "--h", "0.05", "--delta", "0.05"]


def _at_samples(record) -> np.ndarray:
    """The plant's true states at the sampling times, (K, nx)."""
    rows = np.rint(np.asarray(record["t_samples"]) / record["h"]).astype(int)
    return np.asarray(record["x"])[rows]


def test_mpc_receding_with_the_ekf_settles_the_double_pendulum(capsys):
    """Noisy angles and velocities (sigma = 1e-3), the EKF on the controller's model: the arm
    settles at q_f, every solve started from the filter's estimate, which beats the sensor."""
    sigma = 1e-3
    argv = [*RECEDING, *PENDULUM, "--duration", "3", "--estimator", "ekf", "--noise-std", str(sigma)]
    code, record, err = _json_run(capsys, [*argv, "--ekf-process-std", "1e-3", "--seed", "1", "--json"])
    assert code == 0, err
    assert record["estimator"] == "ekf" and record["failures"] == 0 and record["steps"] == 60
    arm = load_arm("double_pendulum")
    q_f = np.asarray(arm.default_target)[: arm.nq]
    # The library's own run (tests/test_receding_arms.py) measured |q(3 s) - q_f| <= 3.4e-4 rad.
    assert np.max(np.abs(np.asarray(record["x"][-1])[: arm.nq] - q_f)) < 2e-3
    assert record["values"][-1] < 1e-5 * record["values"][0]
    # The target is held by gravity's torque, which the loop's input tends to.
    u_s = np.asarray(arm.gravity(q_f), dtype=float).ravel()
    np.testing.assert_allclose(record["u_target"], u_s, rtol=1e-9)
    np.testing.assert_allclose(record["u"][-1], u_s, atol=1e-2)  # measured 5e-4 N m
    # The solves started from estimates, not the true state: off by less than the sensor's sigma.
    error = np.asarray(record["x_hat"]) - _at_samples(record)
    rms = np.sqrt(np.mean(error[:, : arm.nq] ** 2))
    assert 0.02 * sigma < rms < 0.5 * sigma


def test_mpc_receding_with_noise_and_a_payload(capsys):
    """Noise alone means the noisy measurement (as in the shrinking mode); the plant carries
    the payload; the summary states how good the estimate was."""
    argv = ["mpc", "--mode", "receding", "--model", "twodofs", "--q-target", "0.8,-0.6", "--q0", "0.75,-0.55"]
    argv += ["--horizon", "1", "--duration", "0.2", "--noise-std", "1e-3"]
    args = build_parser().parse_args([*argv, "--payload", "0.3"])
    from robotmpc.cli.mpc import receding_plant

    plant = receding_plant(args)
    assert _total_mass(plant.model) == pytest.approx(_total_mass(load("twodofs")) + 0.3)
    code, record, _ = _json_run(capsys, [*argv, "--payload", "0.3", "--json"])
    assert code == 0 and record["plant_model"] == "twodofs+0.3kg" and record["estimator"] == "noisy"
    error = np.asarray(record["x_hat"]) - _at_samples(record)
    assert 0 < np.max(np.abs(error)) < 6e-3  # the raw measurement: within 6 sigma
    assert main([*argv, "--estimator", "ekf"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("estimator ")]
    assert len(lines) == 1 and "ekf: RMS error of the estimate [" in lines[0]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--estimator", "ekf"], "the `ekf` estimator needs `noise_std` > 0 on every state"),
        (["--estimator", "ekf", "--noise-std", "1e-3,0,1e-3,1e-3"], "needs `noise_std` > 0 on every"),
        (["--estimator", "exact", "--noise-std", "1e-3"], "needs the `noisy` or `ekf` estimator"),
        (["--noise-std", "1,2,3"], "`noise_std` must be a scalar or have shape (4,), got (3,)"),
        (["--disturbance-std", "1,2,3"], "`disturbance_std` must be a scalar or have shape (2,)"),
        (["--open-loop"], "--open-loop applies to --mode shrinking only"),
    ],
)
def test_mpc_receding_refuses_bad_estimation_options_before_work(capsys, monkeypatch, argv, message):
    import robotmpc.cli.mpc as mpc

    def no_work(*args, **kwargs):
        raise AssertionError("the terminal design started although the input is invalid")

    monkeypatch.setattr(mpc, "design_terminal", no_work)
    assert main(["mpc", "--mode", "receding", "--model", "twodofs", "--q-target", "0.8,-0.6", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
