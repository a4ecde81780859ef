"""Every fast mode gives the default IPOPT controller's solution, within stated tolerances.

The reference is robotmpc's original controller (one IPOPT solver per horizon length). Speed
is measured by ``robotmpc bench``, never asserted here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robotmpc import ArmParameters, ConfigError, ExactTerminal, SoftTerminal
from robotmpc.control.backends import (
    PerHorizonIpopt,
    PinnedFatrop,
    PinnedIpopt,
    PinnedSqp,
    TailSolver,
)
from robotmpc.control.loop import simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, InputHold, Plant
from robotmpc.control.rti import RealTimeIterationMpc
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.models.integrators import Collocation
from robotmpc.ocp.problems import Bounds
from robotmpc.ocp.sqp import QpSolver, SqpEngine, SqpOptions

BENCHMARK = ArmParameters.benchmark()
MISMATCHED = ArmParameters.mismatched()
# The report's closed loop at a shorter horizon (N = 15) to keep the tests fast; the
# mismatched model keeps every step's problem new, and the velocity bound is active early.
SETTINGS = ShrinkingHorizonSettings(model=MISMATCHED, tf=1.5, h=0.1, delta=0.1, terminal=SoftTerminal(1e7))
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
    assert isinstance(SETTINGS.resolved_backend(), PinnedSqp)
    exact = dataclasses.replace(SETTINGS, terminal=ExactTerminal(), fallback_weight=1e10)
    assert isinstance(exact.resolved_backend(), PinnedIpopt)
    assert isinstance(
        dataclasses.replace(SETTINGS, integrator=Collocation()).resolved_backend(), PerHorizonIpopt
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
        PinnedSqp(sqp=SqpOptions(active_set=False)),
    ],
    ids=["ipopt-pinned", "fatrop-pinned", "sqp-qrqp", "sqp-hpipm", "sqp-uncompiled", "sqp-qp-solver-only"],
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


def _qp_kkt_residuals(engine, w, first, dw, lam, lam_w):
    """The KKT conditions of the last linearisation's QP at (dw, lambda, lam_w): the largest
    relative stationarity residual, equality residual, bound violation and sign error."""
    qp = engine.qp_data()
    nx = engine.nx
    lbw, ubw = engine.qp_bounds(first)
    scale = max(1.0, np.max(np.abs(qp.grad)), np.max(np.abs(lam_w)))
    stationarity = np.max(np.abs(qp.H @ dw + qp.grad + qp.A.T @ lam + lam_w)) / scale
    equality = max(np.max(np.abs(qp.A @ dw + qp.gap)), np.max(np.abs(dw[:nx] - (qp.x0 - w[:nx]))))
    end = (w + dw)[nx:]
    violation = max(np.max(lbw[nx:] - end), np.max(end - ubw[nx:]), 0.0)
    mu = lam_w[nx:]
    inside = (end > lbw[nx:] + 1e-8) & (end < ubw[nx:] - 1e-8)
    sign = (
        max(
            np.max(np.where(inside, np.abs(mu), 0.0)),
            np.max(np.where(end <= lbw[nx:] + 1e-8, np.maximum(mu, 0.0), 0.0)),
            np.max(np.where(end >= ubw[nx:] - 1e-8, np.maximum(-mu, 0.0), 0.0)),
        )
        / scale
    )
    return stationarity, equality, violation, sign


def test_active_set_steps_solve_their_qps(monkeypatch):
    """Every QP the active-set method solves on the Riccati factorisation meets the QP's KKT
    conditions (the QP is strictly convex on the dynamics: that is its solution), checked
    with the sparse H and A. Tighter velocity bounds make several bounds active at once (the
    general working-set loop, not only the two-bound call); the loop is the reference's."""
    settings = dataclasses.replace(SETTINGS, bounds=Bounds.arm(u_max=(1000.0, 1000.0), dq_max=(3.5, 3.5)))
    sizes = []
    original = SqpEngine.active_set_step

    def checked(self, w, first, guess=None):
        step = original(self, w, first, guess)
        if step is not None and step[3]:
            dw, lam, lam_w = (np.array(a) for a in step[:3])
            stationarity, equality, violation, sign = _qp_kkt_residuals(self, w, first, dw, lam, lam_w)
            assert stationarity < 1e-9 and equality < 1e-9 and violation < 2e-9 and sign < 1e-9
            if not sizes:  # the check is not vacuous: a perturbed step fails it
                assert _qp_kkt_residuals(self, w, first, dw + 1e-4, lam, lam_w)[0] > 1e-6
            sizes.append(len(step[3]))
        return step

    monkeypatch.setattr(SqpEngine, "active_set_step", checked)
    result = _run(dataclasses.replace(settings, backend=PinnedSqp()))
    assert sizes and min(sizes) <= 2 < max(sizes)
    reference = _run(dataclasses.replace(settings, backend=PerHorizonIpopt()))
    _assert_same_loop(result, reference)


def test_sqp_options_validation():
    with pytest.raises(ConfigError, match=r"SQP `max_active` must be an integer in 1\.\.64"):
        SqpOptions(max_active=65)
    with pytest.raises(ConfigError, match="SQP `active_set` must be a bool"):
        SqpOptions(active_set=1)  # type: ignore[arg-type]


# -- preparation: the first step warm-started from a solution computed before the loop ---------


@pytest.mark.parametrize(
    "backend", [None, PinnedIpopt(), PerHorizonIpopt()], ids=["sqp", "ipopt-pinned", "ipopt-per-horizon"]
)
def test_a_prepared_controller_repeats_the_reference_loop(reference, backend):
    controller = ShrinkingHorizonMpc(dataclasses.replace(SETTINGS, backend=backend))
    controller.prebuild()
    build_time = controller.build_time_s
    assert controller.prepare() == controller.preparation_time_s > 0
    assert controller.build_time_s == build_time  # preparation is reported apart
    _assert_same_loop(_run(SETTINGS, controller), reference)


def test_a_prepared_first_step_solves_from_its_own_noisy_start(benchmark_loop):
    """The prepared solution is for the nominal start; a run from another start (a noisy
    estimate) solves its own problem, by SQP from the prepared solution: the same loop as
    the unprepared original controller's from that start (benchmark loop, N = 30)."""
    settings, _ = benchmark_loop
    start = np.asarray(settings.problem(30, t0=0.0).x0) + np.array([0.02, -0.03, 0.05, -0.04])
    unprepared = simulate_closed_loop(
        ShrinkingHorizonMpc(dataclasses.replace(settings, backend=PerHorizonIpopt())), Plant(BENCHMARK), start
    )
    controller = ShrinkingHorizonMpc(settings)
    controller.prepare()
    result = simulate_closed_loop(controller, Plant(BENCHMARK), start)
    _assert_same_loop(result, unprepared)
    first = result.plans[0]
    assert first.stats.get("sqp_converged") and first.iterations >= 2
    np.testing.assert_allclose(first.x[0], start, atol=1e-12)
    nominal = _run(settings, controller)  # and from the nominal start itself
    assert nominal.plans[0].stats.get("sqp_converged")


def test_run_scenario_prepares_once_per_start(monkeypatch):
    from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario

    scenario = ClosedLoopScenario(
        settings=SETTINGS, estimator=EstimatorKind.NOISY, noise_std=(0.005,) * 4, seed=3
    )
    unprepared = run_scenario(scenario, ShrinkingHorizonMpc(SETTINGS))
    controller = ShrinkingHorizonMpc(SETTINGS)
    calls = []
    original = ShrinkingHorizonMpc.prepare
    monkeypatch.setattr(
        ShrinkingHorizonMpc, "prepare", lambda self, x0=None: calls.append(x0) or original(self, x0)
    )
    first = run_scenario(scenario, controller, prepare=True)
    again = run_scenario(scenario, controller, prepare=True)
    assert len(calls) == 1 and controller.prepared_start == scenario.x0
    _assert_same_loop(first, unprepared)
    np.testing.assert_array_equal(again.u, first.u)  # the same seed, the same run

    class Unpreparable:
        settings = SETTINGS

        def plan(self, step, x_hat, previous):
            raise AssertionError("not reached")

    with pytest.raises(ConfigError, match="`prepare`: a Unpreparable cannot be prepared"):
        run_scenario(scenario, Unpreparable(), prepare=True)  # type: ignore[arg-type]


def test_rti_prepared_first_step_converges_by_sqp(benchmark_loop):
    settings, reference = benchmark_loop
    controller = RealTimeIterationMpc(settings)
    assert controller.prepare() > 0
    result = _run(settings, controller)
    assert result.failures == 0 and result.plans[0].stats.get("sqp_converged")
    scale = np.max(np.abs(reference.u))
    np.testing.assert_allclose(result.u, reference.u, rtol=0, atol=1e-2 * scale)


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


def test_compiled_plant_with_several_blocks_per_sample(reference):
    """Samples that need several blocks of substeps (h / samples and max_step not aligned)."""
    slow = Plant(BENCHMARK)
    fast = Plant(BENCHMARK, method=CompiledRK4())
    u = reference.u[:6]
    a = slow.simulate(reference.x[0], u, 0.1, samples_per_interval=3)
    b = fast.simulate(reference.x[0], u, 0.1, samples_per_interval=3)
    np.testing.assert_allclose(b.x_dense, a.x_dense, rtol=0, atol=1e-8)
    assert b.nfev == 4 * 10 * 4 * 3 * 6  # 4 blocks of 10 RK4 substeps per sample


def test_compiled_plant_in_the_loop_and_its_limits(reference):
    result = _run(SETTINGS, plant=Plant(BENCHMARK, method=CompiledRK4()))
    np.testing.assert_allclose(result.terminal_error, reference.terminal_error, rtol=0, atol=1e-6)
    with pytest.raises(ConfigError, match="zero-order hold only"):
        Plant(BENCHMARK, method=CompiledRK4(), hold=InputHold.LINEAR)
    with pytest.raises(ConfigError, match="`max_step` must be a finite number > 0"):
        CompiledRK4(max_step=0.0)
