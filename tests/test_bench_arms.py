"""The arm bench (``robotmpc bench --model``) and the SQP's arm linearisations, on small arms.

Timings are never asserted: only that every mode runs, reports finite times, and that the
converged modes end the same closed loop in the same state; the SQP engine's Gauss-Newton
steps with the chained, inverse-dynamics Jacobian converge to IPOPT's solution; the arm's
Jacobian by the inverse dynamics equals CasADi's derivative of the forward dynamics; a
missing peer is reported as "not installed".
"""

from __future__ import annotations

import importlib.util
import math

import casadi as ca
import numpy as np
import pytest

import robotmpc.ocp.tail_solvers as tail_solvers
from robotmpc.cli import main
from robotmpc.control.backends import PinnedEngine, PinnedIpopt, PinnedSqp
from robotmpc.errors import ConfigError
from robotmpc.experiments.bench import (
    BENCH_PEERS,
    COMPILED_PLANT,
    MODE_NAMES,
    ArmTask,
    BenchConfig,
    BenchPeer,
    BenchSetup,
    run_bench,
    run_peer,
)
from robotmpc.models import load
from robotmpc.models.integrators import RK4, ExplicitEuler
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.problems import FixedTimeProblem, SoftTerminal
from robotmpc.ocp.sqp import (
    ChainedJacobian,
    ExactHessian,
    GaussNewton,
    InverseDynamicsDerivatives,
    SqpEngine,
    SqpOptions,
)
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned

CONVERGED = ("baseline", "ipopt-per-horizon", "ipopt-pinned", "sqp")
# The converged modes solve the same problems (RK4 on the controller's model; the baseline
# writes RK4 out itself) on plants that agree to about 1e-9 (RK45 at 1e-10, compiled RK4 at
# 1 ms). IPOPT stops at tol 1e-8 and the SQP at steps of at most 1e-4 in w, whose points are
# within 1e-6 of IPOPT's (test below): their final states agree to well within 1e-5.
STATE_ATOL = 1e-5
# The real-time iteration takes one (Gauss-Newton) SQP step per sample, not converged: its
# final state is within 1e-2 (rad, rad/s; 1.25 % of the 0.8 rad move) of the converged
# loop's (2e-3 measured).
RTI_ATOL = 1e-2


@pytest.fixture(scope="module")
def arm_report():
    task = ArmTask(model="twodofs", N=8, h=0.1, integrator=RK4())
    config = BenchConfig(repetitions=1, mc_runs=0, task=task, modes=MODE_NAMES)
    return run_bench(config)


def test_the_arm_bench_runs_every_mode_with_finite_times(arm_report):
    record = arm_report.to_dict()
    assert [mode["name"] for mode in record["modes"]] == list(MODE_NAMES)
    for mode in record["modes"]:
        for key in ("step_median_s", "step_p95_s", "step_max_s", "first_step_s", "loop_wall_s"):
            assert math.isfinite(mode[key]) and mode[key] > 0, (mode["name"], key)
        assert math.isfinite(mode["ratio_vs_baseline"]) and mode["ratio_vs_baseline"] > 0
    assert "twodofs" in record["task"] and "twodofs" in arm_report.table()
    assert record["modes"][0]["ratio_vs_baseline"] == pytest.approx(1.0)
    sqp = next(mode for mode in record["modes"] if mode["name"] == "sqp")
    # The cold first step (the prepared solve), by SQP when it converges, else by IPOPT.
    assert sqp["cold_step_s"] > 0 and sqp["cold_step_iterations"] >= 1
    assert sqp["cold_step_solver"] in ("SQP", "IPOPT")
    if sqp["cold_step_solver"] == "SQP":
        assert sqp["cold_step_vs_ipopt"] < 1e-4
    for mode in record["modes"]:  # a prepared mode's cold step is its prepared solve
        assert math.isfinite(mode["cold_step_s"]) and mode["cold_step_s"] > 0, mode["name"]
        if mode["prepare_time_s"] == 0:
            assert mode["cold_step_s"] == mode["first_step_s"], mode["name"]


def test_the_converged_modes_end_in_the_same_state(arm_report):
    modes = {mode.name: mode for mode in arm_report.modes}
    reference = np.asarray(modes["baseline"].extra["terminal_error_vector"])
    assert np.abs(reference).max() > 1e-3  # the payload is felt: the check is not vacuous
    for name in CONVERGED:
        assert modes[name].extra["failures"] == 0, name
        np.testing.assert_allclose(
            modes[name].extra["terminal_error_vector"], reference, rtol=0, atol=STATE_ATOL, err_msg=name
        )
    np.testing.assert_allclose(modes["rti"].extra["terminal_error_vector"], reference, rtol=0, atol=RTI_ATOL)


def test_the_peers_section_names_each_peer(arm_report):
    peers = {peer.name: peer for peer in arm_report.peers}
    assert set(peers) == set(BENCH_PEERS)
    opti, baseline = peers["opti-ipopt"], arm_report.modes[0]
    assert opti.status == "ok" and opti.step_median_s == baseline.step_median_s
    crocoddyl = peers["crocoddyl-boxfddp"]
    if importlib.util.find_spec("crocoddyl") is None:
        assert crocoddyl.status == "not installed"
        assert "robotmpc[peers]" in crocoddyl.detail and "not installed" in arm_report.table()
    else:
        assert crocoddyl.status == "ok" and crocoddyl.step_median_s > 0


def test_a_missing_peer_is_reported_not_installed():
    task = ArmTask(model="twodofs", N=4, h=0.1)
    setup = BenchSetup(task.settings(), task.plant_model(), task.arm().default_start, task)

    def never_built(_setup):
        raise AssertionError("a peer that is not installed is never built")

    peer = BenchPeer(
        "absent", "a peer", COMPILED_PLANT, ("robotmpc_no_such_peer",), "pip install x", never_built
    )
    result = run_peer(peer, setup, 1, 1.0, {})
    assert result.status == "not installed"
    assert result.detail == "no module robotmpc_no_such_peer: pip install x"
    assert math.isnan(result.step_median_s)


def test_the_inverse_dynamics_jacobian_is_the_derivative_of_the_forward_dynamics():
    arm = load("so100")
    x, u = ca.SX.sym("x", arm.nx), ca.SX.sym("u", arm.nu)
    xdot = arm.ode(x, u)
    automatic = ca.Function("ad", [x, u], [xdot, ca.jacobian(xdot, ca.vertcat(x, u))])
    rng = np.random.default_rng(3)
    for _ in range(5):
        xv, uv = rng.uniform(-1, 1, arm.nx), rng.uniform(-1, 1, arm.nu)
        value, jac = (np.asarray(v) for v in arm.ode_jacobian(xv, uv))
        ref_value, ref_jac = (np.asarray(v) for v in automatic(xv, uv))
        np.testing.assert_allclose(value, ref_value, rtol=0, atol=1e-9 * np.abs(ref_value).max())
        np.testing.assert_allclose(jac, ref_jac, rtol=0, atol=1e-9 * np.abs(ref_jac).max())


def _twodofs_nlp(integrator, tf):
    arm = load("twodofs")
    problem = FixedTimeProblem(model=arm, tf=tf, N=10, R=1.0, terminal=SoftTerminal(1e4))
    nlp = transcribe_pinned(problem, integrator)
    return nlp, np.asarray(problem.x0), np.asarray(problem.x_target)


def _gauss_newton_solve(nlp, integrator, x0, target, start, frozen_steps=0):
    """Gauss-Newton SQP from ``start`` (an IPOPT solution of another start). It converges
    linearly: its distance to the solution is about its last step over one minus the
    contraction, so a step tolerance of 1e-9 puts it within 1e-6."""
    linearization = GaussNewton(ChainedJacobian(integrator, InverseDynamicsDerivatives()))
    options = SqpOptions(linearization=linearization, max_iter=50, step_tol=1e-9, frozen_steps=frozen_steps)
    engine = SqpEngine(nlp, options)
    w0 = start.w.copy()
    w0[nlp.layout.x_index(0)] = x0
    outcome = engine.solve(x0, target, 1e4, 0, w0, engine.multipliers_from_nlp(start.lam_g), start.lam_w)
    assert outcome.converged, outcome
    return outcome


@pytest.mark.parametrize("integrator", [RK4(), ExplicitEuler()], ids=["rk4", "euler"])
def test_gauss_newton_sqp_on_an_arm_converges_to_ipopts_solution(integrator):
    """A 1 s move that meets velocity bounds (the active-set steps are needed)."""
    nlp, x0, target = _twodofs_nlp(integrator, 1.0)
    ipopt = PinnedNlpSolver(nlp, IpoptOptions(tol=1e-12))
    reference = ipopt.solve(nlp.parameters(x0, target, 1e4, 0), 0, nlp.default_guess(x0, target, 0))
    assert reference.status.name == "SOLVED", reference.solver_status
    start = x0 + np.array([0.05, -0.05, 0.0, 0.0])
    nearby = ipopt.solve(nlp.parameters(start, target, 1e4, 0), 0, nlp.default_guess(start, target, 0))
    outcome = _gauss_newton_solve(nlp, integrator, x0, target, nearby)
    assert outcome.qp_calls > 0
    np.testing.assert_allclose(outcome.w, reference.w, rtol=0, atol=1e-6 * np.abs(reference.w).max())
    p = nlp.parameters(x0, target, 1e4, 0)
    cost = float(sum(nlp.cost_parts(outcome.w, p)))
    expected = float(sum(nlp.cost_parts(reference.w, p)))
    assert cost == pytest.approx(expected, rel=1e-8)


def test_steps_on_a_stored_factorisation_converge_to_the_same_point():
    """A 3 s move meets no bound: after each bound-free step the engine steps on the stored
    factorisation, and ends at the point of plain Gauss-Newton steps (both KKT points to
    1e-12; IPOPT's own stopping is looser than that on this tiny cost, gradient 0.004)."""
    nlp, x0, target = _twodofs_nlp(ExplicitEuler(), 3.0)
    start = x0 + np.array([0.05, -0.05, 0.0, 0.0])
    ipopt = PinnedNlpSolver(nlp, IpoptOptions())
    nearby = ipopt.solve(nlp.parameters(start, target, 1e4, 0), 0, nlp.default_guess(start, target, 0))
    plain = _gauss_newton_solve(nlp, ExplicitEuler(), x0, target, nearby)
    frozen = _gauss_newton_solve(nlp, ExplicitEuler(), x0, target, nearby, frozen_steps=8)
    assert plain.frozen_steps == 0 and plain.qp_calls == 0 and frozen.frozen_steps > 0
    assert (
        max(plain.stationarity, frozen.stationarity) < 1e-9 and max(plain.gap_norm, frozen.gap_norm) < 1e-12
    )
    np.testing.assert_allclose(frozen.w, plain.w, rtol=0, atol=1e-7 * np.abs(plain.w).max())


@pytest.fixture
def nlpsol_builds(monkeypatch):
    """The pinned NLP solvers (``nlpsol``) built while the test runs, by options type."""
    built: list[str] = []
    build = tail_solvers.build_nlpsol

    def counting(name, nlp, options, equality=None, stages=None):
        built.append(type(options).__name__)
        return build(name, nlp, options, equality, stages)

    monkeypatch.setattr(tail_solvers, "build_nlpsol", counting)
    return built


def test_a_pinned_sqp_engine_builds_ipopt_only_when_a_fallback_needs_it(nlpsol_builds):
    """Building builds no IPOPT; the cold solve (``prepare``) builds the cold one, converged
    SQP solves none, the first unconverged SQP solve the warm one, and both are kept."""
    arm = load("twodofs")
    problem = FixedTimeProblem(model=arm, tf=1.0, N=8, R=1.0, terminal=SoftTerminal(1e4))
    x0, target = np.asarray(problem.x0), np.asarray(problem.x_target)
    nearby = x0 + np.array([0.05, -0.05, 0.0, 0.0])
    converging = PinnedEngine(problem, RK4(), PinnedSqp(sqp=SqpOptions(compile=False)))
    assert nlpsol_builds == [] and converging.built_solvers == ()
    prepared = converging.prepare(x0, target, 1e4)
    assert prepared.success and converging.built_solvers == ("cold",) and len(nlpsol_builds) == 1
    assert converging.fallback_build_time_s > 0  # the cold IPOPT's build, reported apart
    sqp = converging.solve(nearby, target, 1e4, 0, prepared)
    assert sqp.stats["sqp_converged"] and len(nlpsol_builds) == 1

    # One SQP iteration does not converge from the nearby start: IPOPT (warm) takes over.
    limited = PinnedEngine(problem, RK4(), PinnedSqp(sqp=SqpOptions(compile=False, max_iter=1)))
    assert len(nlpsol_builds) == 1 and limited.built_solvers == ()
    limited.prepare(x0, target, 1e4)
    fallbacks = [limited.solve(nearby, target, 1e4, first, prepared) for first in (0, 1)]
    assert limited.built_solvers == ("cold", "warm") and len(nlpsol_builds) == 3
    assert all(r.success and r.stats["sqp_fallback_to_ipopt"] for r in fallbacks)
    # The same problem's solution: the SQP stops within its step tolerance (1e-4 in w).
    np.testing.assert_allclose(fallbacks[0].u, sqp.u, rtol=0, atol=SqpOptions().step_tol)

    # IPOPT's own backend still builds both of its solvers with the engine.
    eager = PinnedEngine(problem, RK4(), PinnedIpopt())
    assert eager.built_solvers == ("cold", "warm") and len(nlpsol_builds) == 5


def test_a_chained_jacobian_must_use_the_controllers_integrator():
    arm = load("twodofs")
    problem = FixedTimeProblem(model=arm, tf=1.0, N=4, R=1.0, terminal=SoftTerminal(1e4))
    nlp = transcribe_pinned(problem, RK4())
    wrong = GaussNewton(ChainedJacobian(ExplicitEuler()))
    with pytest.raises(ConfigError, match="must be the controller's integrator"):
        SqpEngine(nlp, SqpOptions(linearization=wrong, compile=False))
    with pytest.raises(ConfigError, match="linearization"):
        SqpOptions(linearization="gauss-newton")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`frozen_steps` must be an integer in 0\.\.100"):
        SqpOptions(frozen_steps=-1)
    assert SqpOptions().linearization == ExactHessian()


def test_arm_task_and_cli_errors(capsys):
    with pytest.raises(ConfigError, match="must be a robot arm"):
        ArmTask(model="benchmark").settings()
    with pytest.raises(ConfigError, match="`h` must be a finite number > 0"):
        ArmTask(h=0.0)
    with pytest.raises(ConfigError, match="`payload_kg`"):
        ArmTask(payload_kg=-1.0)
    assert main(["bench", "--integrator", "rk4", "--mc-runs", "0"]) == 2
    assert "needs --model" in capsys.readouterr().err


def test_the_obstacle_bench_runs_the_same_constrained_loop_in_every_mode():
    from robotmpc.models.geometry import Obstacles, Sphere
    from robotmpc.ocp.obstacles import clearance

    arm = load("twodofs")
    q = 0.5 * np.asarray(arm.default_target)[: arm.nq]  # a sphere beside the mid-way tip
    tip = arm.frame_position(q)
    centre = (*(tip[:2] * (1 + 0.14 / np.linalg.norm(tip[:2]))), float(tip[2]))
    task = ArmTask(
        model="twodofs", N=8, h=0.1, integrator=RK4(), obstacles=Obstacles((Sphere(0.02, centre),))
    )
    assert task.default_modes == ("baseline", "ipopt-pinned", "sqp", "rti")
    report = run_bench(BenchConfig(repetitions=1, mc_runs=0, task=task))
    modes = {mode.name: mode for mode in report.modes}
    reference = np.asarray(modes["baseline"].extra["terminal_error_vector"])
    for name, atol in (("ipopt-pinned", 1e-4), ("sqp", 1e-4), ("rti", RTI_ATOL)):
        assert modes[name].extra["failures"] == 0, name
        np.testing.assert_allclose(
            modes[name].extra["terminal_error_vector"], reference, rtol=0, atol=atol, err_msg=name
        )
    crocoddyl = {peer.name: peer for peer in report.peers}["crocoddyl-boxfddp"]
    assert crocoddyl.status != "ok"  # it takes no path constraints
    constraint = task.settings().constraints[0]
    assert constraint.names == ("Link1:capsule|sphere0", "Link2:capsule|sphere0")
    assert clearance(constraint, [0.0], [np.asarray(arm.default_start)]).distance > 0
