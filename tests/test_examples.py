"""Every example runs to the end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))
SLOW = {"ur5_moving_sphere.py", "three_link_arm.py"}
"""Examples that run with ``-m slow`` only. The UR5's full run takes over a minute and even its
``--quick`` variant about 35 s (its loop with the ball solves by IPOPT per horizon):
tests/test_receding_obstacles.py covers the same loop by default. The three-link arm's example
takes about 20 s: tests/test_generic_models.py solves, closes the loop on and checks the same arm."""
QUICK = {"ur5_moving_sphere.py"}
"""Slow examples with a ``--quick`` variant (also run with ``-m slow``)."""


def _run(path: Path, tmp_path: Path, *options: str) -> None:
    result = subprocess.run(
        [sys.executable, str(path), str(tmp_path), *options],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip(), "an example should say what it computed"


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW else p for p in EXAMPLES],
    ids=[p.name for p in EXAMPLES],
)
def test_example_runs(path, tmp_path):
    _run(path, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in EXAMPLES if p.name in QUICK], ids=sorted(QUICK))
def test_slow_example_runs_quick(path, tmp_path):
    _run(path, tmp_path, "--quick")
