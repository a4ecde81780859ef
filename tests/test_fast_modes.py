"""Every fast mode gives the default IPOPT controller's solution, within stated tolerances.

The reference is robotmpc's original controller (one IPOPT solver per horizon length). Speed
is measured by ``robotmpc bench``, never asserted here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robotmpc import ArmParameters, ConfigError, ExactTerminal, SoftTerminal
from robotmpc.closed_loop import ShrinkingHorizonMpc, ShrinkingHorizonSettings, simulate_closed_loop
from robotmpc.fast_mpc import (
    PerHorizonIpopt,
    PinnedFatrop,
    PinnedIpopt,
    PinnedSqp,
    TailSolver,
    default_backend,
)
from robotmpc.integrators import Collocation
from robotmpc.plant import CompiledRK4, InputHold, Plant
from robotmpc.rti import RealTimeIterationMpc
from robotmpc.sqp import QpSolver, SqpOptions

BENCHMARK = ArmParameters.benchmark()
MISMATCHED = ArmParameters.mismatched()
# The report's closed loop at a shorter horizon (N = 15) to keep the tests fast; the
# mismatched model keeps every step's problem new, and the velocity bound is active early.
SETTINGS = ShrinkingHorizonSettings(params=MISMATCHED, tf=1.5, h=0.1, delta=0.1, terminal=SoftTerminal(1e7))
U_RTOL = 1e-4  # relative to max |u| of the run


def _run(settings, controller=None, plant=None):
    controller = controller or ShrinkingHorizonMpc(settings)
    return simulate_closed_loop(controller, plant or Plant(BENCHMARK))


@pytest.fixture(scope="module")
def reference():
    return _run(dataclasses.replace(SETTINGS, backend=PerHorizonIpopt()))


def _assert_same_loop(result, reference, u_rtol=U_RTOL, error_atol=1e-6):
    assert result.failures == 0
    scale = np.max(np.abs(reference.u))
    np.testing.assert_allclose(result.u, reference.u, rtol=0, atol=u_rtol * scale)
    np.testing.assert_allclose(result.terminal_error, reference.terminal_error, rtol=0, atol=error_atol)


def test_default_backend_is_the_compiled_sqp_where_it_applies():
    assert isinstance(default_backend(SETTINGS), PinnedSqp)
    exact = dataclasses.replace(SETTINGS, terminal=ExactTerminal(), fallback_weight=1e10)
    assert isinstance(default_backend(exact), PinnedIpopt)
    assert isinstance(
        default_backend(dataclasses.replace(SETTINGS, integrator=Collocation())), PerHorizonIpopt
    )
    assert isinstance(ShrinkingHorizonMpc(SETTINGS).solver(15), TailSolver)


@pytest.mark.parametrize(
    "backend",
    [
        PinnedIpopt(),
        PinnedFatrop(),
        PinnedSqp(),
        PinnedSqp(sqp=SqpOptions(qp_solver=QpSolver.HPIPM)),
        PinnedSqp(sqp=SqpOptions(compile=False)),
    ],
    ids=["ipopt-pinned", "fatrop-pinned", "sqp-qrqp", "sqp-hpipm", "sqp-uncompiled"],
)
def test_fast_converged_backends_repeat_the_reference_loop(reference, backend):
    settings = dataclasses.replace(SETTINGS, backend=backend)
    result = _run(settings)
    _assert_same_loop(result, reference)
    assert [plan.u.shape[0] for plan in result.plans] == list(range(15, 0, -1))
    for plan, ref in zip(result.plans, reference.plans, strict=True):
        np.testing.assert_allclose(plan.t, ref.t, atol=1e-12)


def test_sqp_converges_by_itself_on_warm_steps(benchmark_loop):
    """On the benchmark's loop (N = 30) every warm step converges by SQP alone."""
    _, result = benchmark_loop
    warm = result.plans[1:]
    assert all(plan.stats.get("sqp_converged") for plan in warm)
    assert not any(plan.stats.get("sqp_fallback_to_ipopt") for plan in warm)
    assert result.failures == 0
    # The velocity bound is active early on: those steps need the QP solver, the rest not.
    assert any(plan.stats.get("sqp_qp_solver_calls") for plan in warm)
    assert not all(plan.stats.get("sqp_qp_solver_calls") for plan in warm)


def test_pinned_exact_terminal_with_fallback_repeats_the_reference():
    base = dataclasses.replace(SETTINGS, terminal=ExactTerminal(), fallback_weight=1e10)
    reference = _run(dataclasses.replace(base, backend=PerHorizonIpopt()))
    result = _run(base)  # default: IPOPT on the pinned NLP
    _assert_same_loop(result, reference, error_atol=1e-5)
    assert result.steps[-1].used_fallback


def test_tail_solver_matches_a_fresh_ocp_solver():
    controller = ShrinkingHorizonMpc(dataclasses.replace(SETTINGS, backend=PinnedIpopt()))
    tail = controller.solver(10)
    from robotmpc import OcpSolver

    x0 = np.array([-2.0, -1.0, 1.0, 0.5])
    mine = tail.solve(x0)
    theirs = OcpSolver(tail.problem).solve(x0)
    assert mine.success and theirs.success
    np.testing.assert_allclose(mine.u, theirs.u, rtol=0, atol=1e-4 * np.max(np.abs(theirs.u)))
    np.testing.assert_allclose(mine.t, theirs.t, atol=1e-12)
    assert mine.cost == pytest.approx(theirs.cost, rel=1e-6)


@pytest.fixture(scope="module")
def benchmark_loop():
    """The benchmark's loop (N = 30), converged by the default controller."""
    settings = dataclasses.replace(SETTINGS, tf=3.0)
    return settings, _run(settings)


def test_rti_stays_within_its_accuracy_of_the_converged_loop(benchmark_loop):
    """RTI's stated accuracy on the benchmark's loop: terminal error within 1 % of the
    converged loop's, inputs within 1 % of max |u| (one SQP step per sample)."""
    settings, reference = benchmark_loop
    controller = RealTimeIterationMpc(settings)
    result = _run(settings, controller)
    assert result.failures == 0
    scale = np.max(np.abs(reference.u))
    np.testing.assert_allclose(result.u, reference.u, rtol=0, atol=1e-2 * scale)
    ratio = np.linalg.norm(result.terminal_error) / np.linalg.norm(reference.terminal_error)
    assert abs(ratio - 1) < 0.01
    kinds = [plan.stats.get("feedback") for plan in result.plans[1:]]
    assert set(kinds) <= {"affine", "qp"} and "affine" in kinds
    assert all(plan.stats["preparation_time_s"] > 0 for plan in result.plans[1:])
    again = _run(settings, controller)  # the controller restarts at step 0
    np.testing.assert_array_equal(again.u, result.u)


def test_rti_and_sqp_reject_what_they_do_not_support():
    exact = dataclasses.replace(SETTINGS, terminal=ExactTerminal(), fallback_weight=1e10)
    with pytest.raises(ConfigError, match="the real-time iteration needs a soft terminal"):
        RealTimeIterationMpc(exact)
    with pytest.raises(ConfigError, match="the SQP engine needs a soft terminal"):
        ShrinkingHorizonMpc(dataclasses.replace(exact, backend=PinnedSqp())).prebuild()
    with pytest.raises(ConfigError, match="needs an explicit integrator"):
        ShrinkingHorizonMpc(
            dataclasses.replace(SETTINGS, integrator=Collocation(), backend=PinnedIpopt())
        ).prebuild()
    with pytest.raises(ConfigError, match="`backend` must be one of"):
        ShrinkingHorizonSettings(backend="sqp")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="SQP `max_iter` must be an integer >= 1"):
        SqpOptions(max_iter=0)


# -- the compiled plant -----------------------------------------------------------------------


def test_compiled_plant_matches_the_reference_rk45(reference):
    """Against solve_ivp RK45 at rtol = atol = 1e-10, over the reference loop's inputs."""
    slow = Plant(BENCHMARK)
    fast = Plant(BENCHMARK, method=CompiledRK4())
    x0 = reference.x[0]
    a = slow.simulate(x0, reference.u, 0.1, samples_per_interval=5)
    b = fast.simulate(x0, reference.u, 0.1, samples_per_interval=5)
    assert b.success and b.nfev > 0 and b.njev == 0
    np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.x_dense, a.x_dense, rtol=0, atol=1e-8)
    np.testing.assert_allclose(b.t_dense, a.t_dense, atol=1e-12)
    assert "compiled RK4" in b.message


def test_compiled_plant_in_the_loop_and_its_limits(reference):
    result = _run(SETTINGS, plant=Plant(BENCHMARK, method=CompiledRK4()))
    np.testing.assert_allclose(result.terminal_error, reference.terminal_error, rtol=0, atol=1e-6)
    with pytest.raises(ConfigError, match="zero-order hold only"):
        Plant(BENCHMARK, method=CompiledRK4(), hold=InputHold.LINEAR)
    with pytest.raises(ConfigError, match="`max_step` must be a finite number > 0"):
        CompiledRK4(max_step=0.0)
