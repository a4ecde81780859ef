"""The nominal closed loop of every named arm (issue 25), with ``robotmpc mpc``'s default
settings for it (no payload, no noise, the plant the controller's model):

- it ends at its target within the integrator's accuracy and keeps the plant's joint speeds
  on the OCP grid within the URDF limits (``BOUND_TOL``), its plans predicting the plant
  (``PREDICTION_TOL``), with no failed solve;
- the loop of the default backend (the compiled SQP, IPOPT when it does not converge) is the
  loop of IPOPT alone on the same problems, to the solvers' tolerances;
- the SQP's ``frozen_start`` and ``cold_start`` on and off give the same loop.

The default run checks the two-joint arms (uncompiled SQP, seconds); ``-m slow`` all ten arms
of ``robotmpc robots`` (each loop a minute or more: IPOPT solves the steps the SQP does not).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robotmpc.cli import build_parser
from robotmpc.cli import mpc as cli_mpc
from robotmpc.control.backends import PinnedIpopt, PinnedSqp
from robotmpc.control.loop import BOUND_TOL, PREDICTION_TOL, ClosedLoopResult
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.experiments.scenarios import ClosedLoopScenario, run_scenario
from robotmpc.models.arms.catalogue import ARMS

TERMINAL_TOL = 5e-3
"""The nominal loop's terminal error bound (rad, rad/s): the soft terminal's own miss plus the
OCP integrator's (RK4, h = 0.1 s) error against the plant over the last steps."""

AGREEMENT_TOL = 1e-3
"""How far (state units) two loops that solve the same problems to their tolerances may part:
the SQP stops at max |dw| <= 1e-4 (``SqpOptions.step_tol``), IPOPT at tol 1e-8."""

FAST_ARMS = ("twodofs", "double_pendulum")
PANDA_OPEN = pytest.mark.xfail(
    strict=True,
    reason="measured: RK4 at h = 0.1 s mispredicts the Panda's light wrist by up to 0.34 rad/s; "
    "terminal error 1.27e-2, grid speeds 0.31 rad/s over the limit (issue 25, left open)",
)
SLOW_ARMS = (
    pytest.param("panda", marks=PANDA_OPEN),
    "ur3",
    "ur5",
    "ur10",
    "xarm7",
    "kinova",
    "z1",
    "so100",
)


def scenario_of(name: str, *argv: str) -> ClosedLoopScenario:
    """``robotmpc mpc --model NAME`` 's scenario (its default settings for the arm)."""
    args = build_parser().parse_args(["mpc", "--model", name, *argv])
    task = cli_mpc.task_from(args, cli_mpc.model_from(args.model), "mpc")
    return cli_mpc.scenario_from(args, task)


def with_backend(scenario: ClosedLoopScenario, backend) -> ClosedLoopScenario:
    return replace(scenario, settings=replace(scenario.settings, backend=backend))


def sqp_backend(scenario: ClosedLoopScenario, **changes) -> PinnedSqp:
    backend = scenario.settings.backend
    assert isinstance(backend, PinnedSqp), backend
    return replace(backend, sqp=replace(backend.sqp, **changes))


def run(scenario: ClosedLoopScenario) -> ClosedLoopResult:
    controller = ShrinkingHorizonMpc(scenario.settings)
    controller.prebuild()
    return run_scenario(scenario, controller)


def check_nominal(result: ClosedLoopResult) -> None:
    settings = result.settings
    assert result.failures == 0 and result.plant_ok, result.failure_reasons
    assert np.max(np.abs(result.terminal_error)) <= TERMINAL_TOL, result.terminal_error
    nq = settings.model.nx // 2
    dq_max = settings.bounds.x_arrays()[1][nq:]
    assert np.all(np.abs(result.x[:, nq:]) <= dq_max + BOUND_TOL)
    assert result.max_prediction_error <= PREDICTION_TOL
    assert result.outcome == "ok", result.failure_reasons


def check_agree(first: ClosedLoopResult, second: ClosedLoopResult) -> None:
    assert first.x.shape == second.x.shape
    np.testing.assert_allclose(first.x, second.x, atol=AGREEMENT_TOL, rtol=0)


def _uncompiled(scenario: ClosedLoopScenario) -> ClosedLoopScenario:
    """The scenario with the SQP on CasADi's virtual machine (the same numbers, no compiler)."""
    return with_backend(scenario, sqp_backend(scenario, compile=False))


@pytest.fixture(scope="module", params=FAST_ARMS)
def fast(request):
    scenario = _uncompiled(scenario_of(request.param))
    return scenario, run(scenario)


def test_a_two_joint_arms_nominal_loop_ends_at_its_target_within_its_limits(fast):
    scenario, result = fast
    if scenario.settings.model.name == "double_pendulum":
        # Measured: without speed or torque limits its plans move so fast that one RK4 step
        # per 0.1 s mispredicts the plant by 0.46 at 1.4 s and 12.8 at the end (IPOPT's loop
        # the same): the loop now says so (outcome prediction_off, exit code 1).
        assert result.outcome == "prediction_off" and result.failures == 0
        pytest.xfail("RK4 at h = 0.1 s is too coarse for the unlimited double pendulum's plans")
    check_nominal(result)


def test_a_two_joint_arms_sqp_loop_is_the_ipopt_loop(fast):
    scenario, result = fast
    ipopt = run(with_backend(scenario, PinnedIpopt(cold=scenario.settings.ipopt)))
    assert ipopt.failures == 0 and result.failures == 0
    check_agree(result, ipopt)


def test_a_two_joint_arms_loop_does_not_depend_on_frozen_and_cold_starts(fast):
    scenario, result = fast
    plain = run(with_backend(scenario, sqp_backend(scenario, frozen_start=False, cold_start=False)))
    check_agree(result, plain)


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW_ARMS)
def test_every_named_arms_nominal_loop(name):
    scenario = scenario_of(name)
    result = run(scenario)
    check_nominal(result)
    check_agree(result, run(with_backend(scenario, PinnedIpopt(cold=scenario.settings.ipopt))))
    plain = sqp_backend(scenario, frozen_start=False, cold_start=False)
    check_agree(result, run(with_backend(scenario, plain)))


def test_the_arms_here_are_robotmpc_robots_ten():
    names = [arm if isinstance(arm, str) else arm.values[0] for arm in SLOW_ARMS]
    assert set(FAST_ARMS) | set(names) == set(ARMS)
