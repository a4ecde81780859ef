"""``robotmpc mpc --estimator offset-free|adaptive [--adapt ...]``: offset-free and adaptive
NMPC from the command line, on the report's mismatched closed loop."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.models.two_link import ArmParameters

MISMATCHED = ["mpc", "--model", "mismatched", "--plant-model", "benchmark", "--terminal", "hard", "--json"]


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any], str]:
    code = main(argv)
    out, err = capsys.readouterr()
    start = out.find("{")
    return code, (json.loads(out[start:]) if start >= 0 else {}), err


def test_adaptive_nmpc_removes_the_mismatch_offset_and_finds_the_true_inertias(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    plot = tmp_path / "estimates.png"
    code, record, _ = run(
        [*MISMATCHED, "--estimator", "adaptive", "--adapt", "b1,b2", "--plot-parameters", str(plot)], capsys
    )
    assert code == 0 and record["failures"] == 0
    error = np.abs(record["terminal_error"])
    # The goal (angles 1e-3 rad, velocities 5e-3 rad/s); measured 2e-5.
    assert error[:2].max() <= 1e-3 and error[2:].max() <= 5e-3
    parameters = record["parameters"]
    assert parameters["names"] == ["b1", "b2"] and parameters["nominal"] == [180.0, 45.0]
    true = ArmParameters.benchmark()
    np.testing.assert_allclose(parameters["estimate"][-1], [true.b1, true.b2], rtol=0.01)
    assert plot.stat().st_size > 10_000
    # Without adaptation the same loop keeps the mismatch's offset (README: 0.0121 rad on q1).
    code, plain, _ = run(MISMATCHED, capsys)
    assert code == 0 and np.abs(plain["terminal_error"])[:2].max() > 10 * error[:2].max()
    assert "parameters" not in plain


def test_offset_free_nmpc_estimates_one_offset_per_input(capsys: pytest.CaptureFixture[str]) -> None:
    code, record, _ = run([*MISMATCHED, "--estimator", "offset-free", "--parameter-std", "5"], capsys)
    assert code == 0
    parameters = record["parameters"]
    assert parameters["names"] == ["d:u1", "d:u2"] and parameters["units"] == ["N m", "N m"]
    assert len(parameters["estimate"]) == record["steps"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--estimator", "adaptive"], "needs `adapt`"),
        (["--adapt", "b1"], "`adapt` needs the `adaptive` estimator"),
        (["--estimator", "offset-free", "--adapt", "b1"], "`adapt` needs the `adaptive` estimator"),
        (["--estimator", "adaptive", "--adapt", "b7"], "distinct names of b1"),
        (["--estimator", "adaptive", "--adapt", ","], "`adapt` must name parameters"),
        (["--estimator", "adaptive", "--adapt", "payload"], "needs a URDF or MJCF arm"),
        (["--estimator", "adaptive", "--adapt", "b1", "--parameter-std", "1,2"], "parameter_std"),
        (
            ["--estimator", "ekf", "--noise-std", "0.1", "--plot-parameters", "x.png"],
            "--plot-parameters needs",
        ),
        (["--estimator", "adaptive", "--adapt", "b1", "--mode", "receding"], "--mode shrinking"),
    ],
)
def test_bad_estimator_options_are_refused_before_any_solve(
    extra: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run([*MISMATCHED, *extra], capsys)
    assert code == 2
    assert message in err
    assert "Traceback" not in err
