"""Lint, format and type checks, run with the tests so that CI enforces them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, check=False
    )


def test_ruff_lint():
    result = _run("ruff", "check", "src", "tests", "examples")
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format():
    result = _run("ruff", "format", "--check", "src", "tests", "examples")
    assert result.returncode == 0, result.stdout + result.stderr


TYPED_AGAINST_NUMPY = (2, 4)
"""The numpy whose stubs src/ is typed against: older stubs type the same expressions otherwise
(numpy 2.2 makes float64 arithmetic floating[Any]), so mypy runs from this version on and the
run at the lower bounds (constraints/lowest.txt) checks behaviour, not types."""


def test_mypy_on_src():
    import numpy as np

    if tuple(int(part) for part in np.__version__.split(".")[:2]) < TYPED_AGAINST_NUMPY:
        pytest.skip(f"src/ is typed against numpy >= {'.'.join(map(str, TYPED_AGAINST_NUMPY))}'s stubs")
    result = _run("mypy")
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_lowest_constraints_are_the_pyprojects_lower_bounds():
    """``constraints/lowest.txt`` pins every direct requirement that has a lower bound at that
    bound, so that installing with it runs the suite at the bottom of the supported range."""
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    requirements = [*project["dependencies"], *project["optional-dependencies"]["test"]]
    requirements += project["optional-dependencies"]["arms"]
    bounds = {}
    for requirement in requirements:
        match = re.fullmatch(r"([A-Za-z0-9_.-]+)(?:\[[^]]*\])?>=([0-9.]+)", requirement)
        if match:
            bounds[match.group(1).lower()] = match.group(2)
    text = (ROOT / "constraints" / "lowest.txt").read_text(encoding="utf-8")
    pins = dict(re.findall(r"^([a-z0-9_.-]+)==(\S+)$", text, re.MULTILINE))
    assert bounds, requirements
    for name, bound in bounds.items():
        assert name in pins, f"constraints/lowest.txt lacks {name}"
        parts = bound.split(".")
        assert pins[name].split(".")[: len(parts)] == parts, (name, pins[name], bound)
