"""The arm SQP options: what ``robotmpc mpc`` picks for a ``RobotArm`` and leaves for others."""

from __future__ import annotations

import pytest

from robotmpc.cli import build_parser
from robotmpc.cli.mpc import scenario_from
from robotmpc.control.arm_options import arm_sqp_options, with_arm_sqp
from robotmpc.control.backends import PinnedSqp
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.experiments import bench
from robotmpc.models import load
from robotmpc.models.integrators import RK4, Collocation
from robotmpc.ocp.codegen import CompileLevel
from robotmpc.ocp.problems import ExactTerminal, SoftTerminal
from robotmpc.ocp.sqp import GaussNewton


def _arm_settings(**changes) -> ShrinkingHorizonSettings:
    base = {"model": load("twodofs"), "tf": 1.0, "h": 0.1, "delta": 0.1, "terminal": SoftTerminal(1e5)}
    base.update(changes)
    return ShrinkingHorizonSettings(**base)


def test_arm_settings_get_gauss_newton_sqp_on_their_integrator():
    integrator = RK4()
    settings = with_arm_sqp(_arm_settings(integrator=integrator))
    assert isinstance(settings.backend, PinnedSqp)
    assert isinstance(settings.backend.sqp.linearization, GaussNewton)
    assert settings.backend.sqp.optimize is CompileLevel.O2_NATIVE
    assert settings.backend.sqp == arm_sqp_options(integrator)
    assert settings.backend.ipopt.cold == settings.ipopt


def test_arm_settings_without_the_compiled_sqp_are_left_alone():
    for settings in (_arm_settings(terminal=ExactTerminal()), _arm_settings(integrator=Collocation())):
        assert with_arm_sqp(settings) is settings


def test_mpc_uses_the_arm_options_for_arms_only():
    arm = scenario_from(build_parser().parse_args(["mpc", "--model", "twodofs", "--tf", "1"]))
    assert isinstance(arm.settings.backend, PinnedSqp)
    assert isinstance(arm.settings.backend.sqp.linearization, GaussNewton)
    two_link = scenario_from(build_parser().parse_args(["mpc", "--tf", "1"]))
    assert two_link.settings.backend is None


def test_bench_keeps_the_same_builder():
    assert bench.arm_sqp_options is arm_sqp_options


def test_the_compile_level_variable_sets_every_librarys_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    """``$ROBOTMPC_COMPILE_LEVEL`` overrides what the code asks for; unset, the code decides
    (by the source's size for None); a bad value names the variable and the levels."""
    from robotmpc.errors import ConfigError
    from robotmpc.ocp.codegen import LARGE_SOURCE_CHARS, optimization_flags

    small, large = "x" * 10, "x" * (LARGE_SOURCE_CHARS + 1)
    monkeypatch.setenv("ROBOTMPC_COMPILE_LEVEL", "o2")
    assert optimization_flags(large) == optimization_flags(small, CompileLevel.O0) == ("-O2",)
    monkeypatch.setenv("ROBOTMPC_COMPILE_LEVEL", "")
    assert optimization_flags(small) == ("-O2",) and optimization_flags(large) == ("-O0",)
    assert optimization_flags(small, CompileLevel.O2_NATIVE) == ("-O2", "-march=native")
    monkeypatch.delenv("ROBOTMPC_COMPILE_LEVEL")
    assert optimization_flags(small, False) == ("-O0",)
    monkeypatch.setenv("ROBOTMPC_COMPILE_LEVEL", "fast")
    with pytest.raises(
        ConfigError, match=r"ROBOTMPC_COMPILE_LEVEL must be one of O0, O2, O2_NATIVE, got 'fast'"
    ):
        optimization_flags(small)
