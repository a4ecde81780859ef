"""Studies of offset-free and adaptive NMPC on arms: the estimator keys, arm TOML files with
armature and gravity compensation, and the tip error of arm studies."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robotmpc.control.backends import PinnedSqp
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import load_study
from robotmpc.experiments.studies.execution import LocalExecutor, run_study
from robotmpc.experiments.studies.statistics import metrics_of
from robotmpc.experiments.studies.storage import StudyStore
from robotmpc.models import load
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.parametric import ParametricModel, TipPayload
from robotmpc.ocp.sqp import GaussNewton

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_panda_study_builds_each_estimators_controller() -> None:
    study = load_study("adaptive_panda")
    assert study.fingerprint() == load_study(ROOT / "studies" / "adaptive_panda.toml").fingerprint()
    plain, adaptive = (c.scenario.settings for c in study.configurations)
    assert isinstance(plain.model, RobotArm) and plain.model.compensation == plain.model.chain
    assert all(j.armature == pytest.approx(0.1) for j in plain.model.chain.joints)
    assert isinstance(adaptive.model, ParametricModel) and isinstance(adaptive.model.adapted, TipPayload)
    assert adaptive.model.input_offset and adaptive.model.n_theta == 4 + 7
    for settings in (plain, adaptive):  # the arm's SQP options, parametric or not
        assert isinstance(settings.backend, PinnedSqp) and isinstance(
            settings.backend.sqp.linearization, GaussNewton
        )
    assert "tip_error" in metrics_of(study.variables)


def _write(tmp_path: Path, arm: str, base: str, axes: str) -> Path:
    (tmp_path / "arm.toml").write_text(arm)
    study = f'[study]\nname = "s"\nseed = 1\nseeds = 1\n\n[base]\n{base}\n[axes]\n{axes}\n'
    (tmp_path / "study.toml").write_text(study)
    return tmp_path / "study.toml"


def test_an_arm_study_records_the_tip_error_and_fingerprints_its_arm_file(tmp_path: Path) -> None:
    base = (
        'model = "arm.toml"\nplant = "mujoco"\ntf = 0.4\nh = 0.05\ndelta = 0.2\nR = 0.1\n'
        'adapt = "payload-mass"\n[base.plant_effects.payload]\nmass = 0.2\n'
    )
    path = _write(
        tmp_path,
        '[arm]\nname = "twodofs"\ngravity_compensated = true\n',
        base,
        'estimator = ["exact", "adaptive"]',
    )
    study = load_study(path)
    before = study.fingerprint()
    with LocalExecutor(1) as executor:
        outcome = run_study(study, tmp_path / "out", executor=executor)
    assert (outcome.completed, outcome.failed) == (2, 0)
    rows = StudyStore(tmp_path / "out").read_summary().to_pylist()
    arm = load("twodofs")
    for row in rows:
        q_error = np.array([row[f"err_q:{name}"] for name in arm.joint_names])
        target = np.array(arm.default_target)[: arm.nq]
        assert math.isfinite(row["tip_error"])
        assert row["tip_error"] == pytest.approx(arm.tip_error(target + q_error, target), rel=1e-9, abs=1e-12)
    (tmp_path / "arm.toml").write_text(
        '[arm]\nname = "twodofs"\ngravity_compensated = true\narmature = 0.01\n'
    )
    assert load_study(path).fingerprint() != before


def test_bad_arm_file_keys_are_refused_by_name(tmp_path: Path) -> None:
    for arm, message in (
        ('[arm]\nname = "twodofs"\narmature = -1\n', "armature` must be one number >= 0"),
        ('[arm]\nname = "twodofs"\narmature = [0.1]\n', "or 2 of them"),
        (
            '[arm]\nname = "twodofs"\ngravity_compensated = "yes"\n',
            "`gravity_compensated` must be true or false",
        ),
    ):
        (tmp_path / "arm.toml").write_text(arm)
        with pytest.raises(ConfigError, match=message):
            load(str(tmp_path / "arm.toml"))
