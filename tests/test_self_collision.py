"""Self-collision from the command line and study files (``--self-collision``,
``self_collision = true``): the shapes of non-adjacent bodies kept apart as path constraints."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.geometry import Obstacles
from robotmpc.ocp.obstacles import clearance, obstacle_constraint

TASK = ["--model", "ur5", "--N", "10"]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any], str]:
    code = main(argv)
    out, err = capsys.readouterr()
    start = out.find("{")
    return code, (json.loads(out[start:]) if start >= 0 else {}), err


def test_the_ur5_plan_keeps_its_links_apart_that_the_free_plan_folds_into_each_other(capsys) -> None:
    """The UR5's default rest-to-rest plan folds its wrist into its arm (5 cm capsules);
    with ``--self-collision`` every non-adjacent pair keeps the margin at the nodes."""
    code, free, _ = _run(["ocp", *TASK, "--json"], capsys)
    assert code == 0 and free["status"] == "solved"
    self_rows = obstacle_constraint(load("ur5"), Obstacles(()), self_collision=True)
    assert all(name.count(":capsule") == 2 for name in self_rows.names)  # link | link pairs only
    assert clearance(self_rows, free["t"], free["x"]).distance < 0.0  # (N = 30: 83 mm)
    code, kept, _ = _run(["ocp", *TASK, "--self-collision", "--json"], capsys)
    assert code == 0 and kept["status"] == "solved"
    assert kept["obstacles"]["min_distance"] >= 0.01 - 1e-7
    assert kept["obstacles"]["pair"].count(":capsule") == 2
    assert clearance(self_rows, kept["t"], kept["x"]).distance >= 0.01 - 1e-7
    assert kept["cost"] > free["cost"]


def test_an_arm_without_self_pairs_is_refused(capsys) -> None:
    code, _, err = _run(["ocp", "--model", "twodofs", "--self-collision"], capsys)
    assert code == 2 and "no pair to check" in err


def test_a_study_file_takes_self_collision(tmp_path: Path) -> None:
    from robotmpc.experiments.studies.config import load_study

    text = '[study]\nname = "s"\nseed = 1\nseeds = 1\n\n[base]\nmodel = "ur5"\ntf = 1.0\nh = 0.1\n'
    (tmp_path / "study.toml").write_text(text + "self_collision = true\nobstacle_margin = 0.02\n")
    (constraint,) = load_study(tmp_path / "study.toml").configurations[0].scenario.settings.constraints
    assert constraint.names == obstacle_constraint(load("ur5"), Obstacles(()), self_collision=True).names
    assert set(constraint.margins) == {0.02}
    (tmp_path / "study.toml").write_text(text + "obstacle_margin = 0.02\n")
    with pytest.raises(ConfigError, match="go with `obstacles` or `self_collision`"):
        load_study(tmp_path / "study.toml")
