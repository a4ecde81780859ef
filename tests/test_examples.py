"""Every example runs to the end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))
SLOW = {"ur5_moving_sphere.py"}
"""Examples whose full run takes over a minute; each has a ``--quick`` variant run by default."""
# As in test_fuzz_cli: the default run has no `-m` expression; this runs only with `-m slow`.
ONLY_WITH_M_SLOW = pytest.mark.skipif(
    "'slow' not in (config.getoption('markexpr') or '')", reason="slow: select with -m slow"
)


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
    [pytest.param(p, marks=[pytest.mark.slow, ONLY_WITH_M_SLOW]) if p.name in SLOW else p for p in EXAMPLES],
    ids=[p.name for p in EXAMPLES],
)
def test_example_runs(path, tmp_path):
    _run(path, tmp_path)


@pytest.mark.parametrize("path", [p for p in EXAMPLES if p.name in SLOW], ids=sorted(SLOW))
def test_slow_example_runs_quick(path, tmp_path):
    _run(path, tmp_path, "--quick")
