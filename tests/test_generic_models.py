"""Models of other dimensions through the generic API: the cart-pole and the three-link arm.

The two models live in ``examples/``; they are loaded from there by path. Their physics is
checked against facts derived here independently (energy conservation, Lagrange's equations,
passivity, static torques), then their optimal-control problems are solved through the same
API as the two-link arm's. Run with ``-s`` to see the measured costs and times.
"""

from __future__ import annotations

import importlib.util
import math
import time
from pathlib import Path
from types import ModuleType

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from robotmpc import (
    RK4,
    ExactTerminal,
    FixedTimeProblem,
    IpoptOptions,
    MinimumTimeProblem,
    MultipleShooting,
    OcpResult,
    OcpSolver,
)
from robotmpc.errors import ConfigError
from robotmpc.models import Model, OdeModel

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
G = 9.81


def _load_example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"robotmpc_example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cartpole_module() -> ModuleType:
    return _load_example("cartpole")


@pytest.fixture(scope="module")
def arm_module() -> ModuleType:
    return _load_example("three_link_arm")


@pytest.fixture(scope="module")
def cartpole(cartpole_module: ModuleType) -> OdeModel:
    return cartpole_module.cartpole()


@pytest.fixture(scope="module")
def arm(arm_module: ModuleType) -> OdeModel:
    return arm_module.three_link_arm()


# -- independent physics ----------------------------------------------------------------------
# Cart-pole: cart 1 kg, uniform pole 0.2 kg of full length 0.5 m (centre of mass at 0.25 m),
# theta = 0 hanging down. Three-link arm: uniform rods, masses 1.2, 1.0, 0.8 kg, lengths 0.5,
# 0.5, 0.4 m, relative angles from the horizontal, gravity along -y.
CART_M, POLE_M, POLE_L = 1.0, 0.2, 0.5
ARM_M, ARM_L = (1.2, 1.0, 0.8), (0.5, 0.5, 0.4)


def cartpole_energy(x):
    """T + V of the cart-pole from the pole's centre-of-mass velocity, on numbers or symbols."""
    theta, dp, dtheta = x[1], x[2], x[3]
    lc = POLE_L / 2
    vx = dp + lc * ca.cos(theta) * dtheta
    vy = lc * ca.sin(theta) * dtheta
    kinetic = (
        0.5 * CART_M * dp**2 + 0.5 * POLE_M * (vx**2 + vy**2) + 0.5 * POLE_M * POLE_L**2 / 12 * dtheta**2
    )
    return kinetic, -POLE_M * G * lc * ca.cos(theta)


def arm_points(q):
    """(centres of mass, proximal joints) of the three links, each a list of (x, y)."""
    centres, joints = [], []
    joint, angle = np.zeros(2), 0.0
    for i in range(3):
        angle = angle + q[i]
        direction = np.array([np.cos(angle), np.sin(angle)])
        joints.append(joint)
        centres.append(joint + ARM_L[i] / 2 * direction)
        joint = joint + ARM_L[i] * direction
    return centres, joints


def arm_energy_function(scale: float = 1.0) -> ca.Function:
    """E(x) = T + V of the three-link arm, written out link by link (absolute angular rates)."""
    x = ca.SX.sym("x", 6)
    q, dq = x[:3], x[3:]
    energy = 0
    px = py = vx = vy = 0
    angle = rate = 0
    for i in range(3):
        mass, length = scale * ARM_M[i], ARM_L[i]
        angle, rate = angle + q[i], rate + dq[i]
        cy = py + length / 2 * ca.sin(angle)
        cvx = vx - length / 2 * ca.sin(angle) * rate
        cvy = vy + length / 2 * ca.cos(angle) * rate
        energy += 0.5 * mass * (cvx**2 + cvy**2) + 0.5 * mass * length**2 / 12 * rate**2 + mass * G * cy
        px, py = px + length * ca.cos(angle), py + length * ca.sin(angle)
        vx, vy = vx - length * ca.sin(angle) * rate, vy + length * ca.cos(angle) * rate
    return ca.Function("E", [x], [energy])


def gravity_torques(q, scale: float = 1.0) -> np.ndarray:
    """Static torques holding the arm: joint j carries the weight moments of links j..3."""
    centres, joints = arm_points(q)
    return np.array(
        [sum(scale * ARM_M[i] * G * (centres[i][0] - joints[j][0]) for i in range(j, 3)) for j in range(3)]
    )


def energy_drift(model: Model, energy, x0: np.ndarray, duration: float) -> tuple[float, float]:
    """(max |E(t) - E(0)| / |E(0)|, the kinetic energy's range / |E(0)|) of a free motion."""
    zero = np.zeros(model.nu)
    solution = solve_ivp(
        lambda _t, x: model.state_derivative(x, zero),
        (0.0, duration),
        x0,
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
        t_eval=np.linspace(0.0, duration, 401),
    )
    assert solution.success
    values = np.array([energy(x) for x in solution.y.T])
    total, kinetic = values.sum(axis=1), values[:, 0]
    scale = abs(total[0])
    return float(np.abs(total - total[0]).max() / scale), float(np.ptp(kinetic) / scale)


def test_cartpole_conserves_energy_without_force(cartpole):
    assert (cartpole.nx, cartpole.nu) == (4, 1)
    x0 = np.array([0.1, 2.0, 0.5, 3.0])
    drift, swing = energy_drift(cartpole, lambda x: [float(v) for v in cartpole_energy(x)], x0, 5.0)
    print(f"\ncart-pole: energy drift {drift:.2e} (relative) over 5 s; kinetic energy swings {swing:.2f}")
    assert swing > 0.5  # the motion exchanges energy between its forms
    assert drift < 1e-8


def test_cartpole_satisfies_lagrange_equations(cartpole, cartpole_module):
    assert (cartpole_module.CART_MASS, cartpole_module.POLE_MASS, cartpole_module.POLE_LENGTH) == (
        CART_M,
        POLE_M,
        POLE_L,
    )
    # Lagrange's equations of the energy above, by CasADi: M(q) ddq + C dq + G = B F.
    q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
    kinetic, potential = cartpole_energy(ca.vertcat(q, dq))
    mass_matrix = ca.hessian(kinetic, dq)[0]
    velocity_terms = ca.jtimes(ca.gradient(kinetic, dq), q, dq) - ca.gradient(kinetic, q)
    terms = ca.Function("terms", [q, dq], [mass_matrix, velocity_terms, ca.gradient(potential, q)])
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform([-1, -np.pi, -3, -6], [1, np.pi, 3, 6])
        force = rng.uniform(-20, 20, 1)
        ddq = cartpole.state_derivative(x, force)[2:]
        assert np.allclose(cartpole.state_derivative(x, force)[:2], x[2:], rtol=0, atol=0)
        m, c, g = (np.asarray(v, dtype=float) for v in terms(x[:2], x[2:]))
        residual = m @ ddq + c.ravel() + g.ravel() - np.array([force[0], 0.0])
        assert np.abs(residual).max() < 1e-10 * (1 + abs(force[0]))


def test_cartpole_task_and_bounds(cartpole):
    assert np.allclose(cartpole.default_start, 0.0)
    assert np.allclose(cartpole.default_target, [0.0, np.pi, 0.0, 0.0])
    assert np.abs(cartpole.equilibrium_input(cartpole.default_target)).max() < 1e-12
    assert cartpole.bounds.u_max == (10.0,) and cartpole.bounds.x_max[0] == 0.4
    assert cartpole.x_units == ("m", "rad", "m/s", "rad/s") and cartpole.u_units == ("N",)


def test_three_link_arm_conserves_energy_without_torque(arm):
    assert (arm.nx, arm.nu, arm.nq) == (6, 3, 3)
    energy = arm_energy_function()
    x0 = np.array([0.3, -0.8, 1.1, 1.5, -2.0, 2.5])

    def parts(x):  # (kinetic, potential): the kinetic part is E(x) - E(x with dq = 0)
        total = float(energy(x))
        potential = float(energy(np.concatenate([x[:3], np.zeros(3)])))
        return [total - potential, potential]

    drift, swing = energy_drift(arm, parts, x0, 3.0)
    print(
        f"\nthree-link arm: energy drift {drift:.2e} (relative) over 3 s; kinetic energy swings {swing:.2f}"
    )
    assert swing > 0.5
    assert drift < 1e-8


def test_three_link_arm_is_passive(arm):
    """dE/dt = dq' u: the torques' power is the whole change of mechanical energy."""
    x = ca.SX.sym("x", 6)
    rate = ca.Function("dE", [x], [ca.gradient(arm_energy_function()(x), x)])
    rng = np.random.default_rng(2)
    for _ in range(20):
        state = rng.uniform([-np.pi] * 3 + [-3] * 3, [np.pi] * 3 + [3] * 3)
        torque = rng.uniform(-20, 20, 3)
        power = float(np.asarray(rate(state)).ravel() @ arm.state_derivative(state, torque))
        expected = float(state[3:] @ torque)
        assert abs(power - expected) < 1e-9 * (1 + abs(expected))


def test_three_link_arm_holds_with_its_gravity_torques(arm, arm_module):
    start, target = np.asarray(arm.default_start), np.asarray(arm.default_target)
    assert np.allclose(start[3:], 0) and np.allclose(target[3:], 0)
    for state in (start, target):
        hold = arm.equilibrium_input(state)
        assert np.allclose(hold, gravity_torques(state[:3]), rtol=1e-10, atol=1e-10)
        assert np.abs(hold).min() > 0.1  # gravity loads every joint at both rest states
        assert np.all(np.abs(hold) < 0.5 * np.asarray(arm.bounds.u_max))  # room left to move
    heavy = arm_module.three_link_arm(mass_scale=1.1)
    assert np.allclose(heavy.equilibrium_input(target), 1.1 * arm.equilibrium_input(target), rtol=1e-10)
    assert heavy.name != arm.name
    torque = np.array([5.0, -3.0, 1.0])  # the same torques accelerate the heavier arm less
    assert not np.allclose(heavy.state_derivative(start, torque), arm.state_derivative(start, torque))
    for bad in (0.0, -1.0, math.nan, True):
        with pytest.raises(ConfigError):
            arm_module.three_link_arm(mass_scale=bad)
    assert arm.bounds.u_max == (40.0, 20.0, 8.0) and arm.bounds.x_max[3:] == (2.5, 3.0, 4.0)
    assert all(math.isinf(v) for v in arm.bounds.x_max[:3])


# -- optimal control through the generic API ---------------------------------------------------


def _solve(problem) -> tuple[OcpResult, float]:
    started = time.perf_counter()
    result = OcpSolver(problem, MultipleShooting(RK4()), IpoptOptions()).solve()
    return result, time.perf_counter() - started


def rk4_defect(model: Model, result: OcpResult) -> float:
    """max |x[k+1] - RK4(x[k], u[k], h)|, RK4 written out here with h = tf / N."""
    h = (result.t[-1] - result.t[0]) / len(result.u)
    worst = 0.0
    for k, u in enumerate(result.u):
        x = result.x[k]
        k1 = model.state_derivative(x, u)
        k2 = model.state_derivative(x + h / 2 * k1, u)
        k3 = model.state_derivative(x + h / 2 * k2, u)
        k4 = model.state_derivative(x + h * k3, u)
        worst = max(worst, float(np.abs(result.x[k + 1] - (x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4))).max()))
    return worst


def within_bounds(model: Model, result: OcpResult, tol: float = 1e-6) -> bool:
    u_min, u_max = model.bounds.u_arrays()
    x_min, x_max = model.bounds.x_arrays()
    inputs_ok = np.all(result.u >= u_min - tol) and np.all(result.u <= u_max + tol)
    states_ok = np.all(result.x[1:] >= x_min - tol) and np.all(result.x[1:] <= x_max + tol)
    return bool(inputs_ok and states_ok)


CARTPOLE_TF, CARTPOLE_N = 2.5, 50


@pytest.fixture(scope="module")
def cartpole_fixed(cartpole) -> OcpResult:
    problem = FixedTimeProblem(model=cartpole, tf=CARTPOLE_TF, N=CARTPOLE_N, R=1.0, terminal=ExactTerminal())
    result, elapsed = _solve(problem)
    print(
        f"\ncart-pole fixed time tf = {CARTPOLE_TF} s, N = {CARTPOLE_N}: {result.status.value}, cost "
        f"{result.cost:.6g} N^2 s, {result.iterations} iterations, {elapsed:.2f} s (IPOPT {result.solve_time_s:.2f} s)"
    )
    return result


@pytest.fixture(scope="module")
def cartpole_minimum_time(cartpole) -> OcpResult:
    problem = MinimumTimeProblem(
        model=cartpole, N=CARTPOLE_N, R=0.0, tf_guess=1.0, tf_min=0.3, tf_max=6.0, terminal=ExactTerminal()
    )
    result, elapsed = _solve(problem)
    print(
        f"\ncart-pole minimum time, N = {CARTPOLE_N}: {result.status.value}, T_min = {result.tf:.6g} s, "
        f"{result.iterations} iterations, {elapsed:.2f} s (IPOPT {result.solve_time_s:.2f} s)"
    )
    return result


def test_cartpole_swing_up_in_fixed_time(cartpole, cartpole_fixed):
    result = cartpole_fixed
    assert result.status.success, result.message
    assert result.x.shape == (CARTPOLE_N + 1, 4) and result.u.shape == (CARTPOLE_N, 1)
    assert np.allclose(result.x[0], cartpole.default_start, atol=1e-12)
    assert np.abs(result.terminal_error).max() < 1e-6
    assert within_bounds(cartpole, result)
    assert np.abs(result.x[:, 0]).max() > 0.4 - 1e-6  # the rail bound is active: the swing-up is constrained
    assert np.unwrap(result.x[:, 1]).max() >= np.pi - 1e-9


def test_cartpole_swing_up_in_minimum_time(cartpole, cartpole_minimum_time):
    fastest = cartpole_minimum_time
    assert fastest.status.success, fastest.message
    assert np.abs(fastest.terminal_error).max() < 1e-6
    assert within_bounds(cartpole, fastest)
    assert fastest.tf < CARTPOLE_TF
    assert np.abs(fastest.u).max() > 10.0 - 1e-6  # bang-bang on the force bound
    outcomes = {}
    for factor in (1.02, 0.9):
        problem = FixedTimeProblem(model=cartpole, tf=factor * fastest.tf, N=CARTPOLE_N, R=1.0)
        result, elapsed = _solve(problem)
        outcomes[factor] = result
        print(f"\ncart-pole fixed time at {factor} T_min: {result.status.value} ({elapsed:.2f} s)")
    assert outcomes[1.02].status.success, outcomes[1.02].message
    assert np.abs(outcomes[1.02].terminal_error).max() < 1e-6
    assert within_bounds(cartpole, outcomes[1.02])
    assert not outcomes[0.9].status.success


ARM_TF = 2.0


@pytest.fixture(scope="module")
def arm_results(arm) -> dict[int, OcpResult]:
    results = {}
    for N in (30, 60):
        result, elapsed = _solve(FixedTimeProblem(model=arm, tf=ARM_TF, N=N, R=1.0, terminal=ExactTerminal()))
        print(
            f"\nthree-link arm fixed time tf = {ARM_TF} s, N = {N}: {result.status.value}, cost "
            f"{result.cost:.6g} N^2 m^2 s, {result.iterations} iterations, {elapsed:.2f} s (IPOPT {result.solve_time_s:.2f} s)"
        )
        results[N] = result
    return results


def test_three_link_arm_rest_to_rest(arm, arm_results):
    for N, result in arm_results.items():
        assert result.status.success, result.message
        assert result.x.shape == (N + 1, 6) and result.u.shape == (N, 3)
        assert np.abs(result.terminal_error).max() < 1e-6
        assert within_bounds(arm, result)
    assert arm_results[60].cost <= 1.01 * arm_results[30].cost


def test_solutions_meet_an_independent_rk4_step(
    cartpole, arm, cartpole_fixed, cartpole_minimum_time, arm_results
):
    defects = {
        "cart-pole fixed time": rk4_defect(cartpole, cartpole_fixed),
        "cart-pole minimum time": rk4_defect(cartpole, cartpole_minimum_time),
        "three-link arm N = 30": rk4_defect(arm, arm_results[30]),
    }
    print("\nRK4 defects: " + ", ".join(f"{name} {value:.1e}" for name, value in defects.items()))
    assert max(defects.values()) < 1e-9


# -- closed loop: the three-link arm on the compiled SQP, masses 10 % low, EKF ----------------


@pytest.fixture(scope="module")
def arm_closed_loops(arm_module: ModuleType):
    """The example's closed loop (EKF on noisy measurements) and its open loop (delta = tf)."""
    from robotmpc import ShrinkingHorizonMpc

    controller = ShrinkingHorizonMpc(arm_module.closed_loop_settings())
    controller.prebuild()
    closed = arm_module.closed_loop(controller, seed=1)
    open_loop = arm_module.closed_loop(
        ShrinkingHorizonMpc(arm_module.closed_loop_settings(delta=2.0)), noisy=False
    )
    return closed, open_loop


def test_three_link_closed_loop_removes_most_of_the_mismatch(arm_closed_loops):
    closed, open_loop = arm_closed_loops
    assert closed.failures == 0 and closed.plant_ok
    angle_error = np.abs(closed.terminal_error[:3]).max()
    open_error = np.abs(open_loop.terminal_error[:3]).max()
    print(f"three-link: |q(tf) - q*| open loop {open_error:.3g} rad, closed loop {angle_error:.3g} rad")
    assert open_error > 1.0  # 10 % lighter links in the model: the open-loop plan misses by far
    assert angle_error < 0.1 and angle_error < open_error / 20


def test_three_link_closed_loop_runs_on_the_compiled_sqp(arm_closed_loops):
    closed, _ = arm_closed_loops
    steps = closed.steps
    by_sqp = [s.solver_status.startswith("SQP converged") for s in steps]
    print(
        f"three-link: {sum(by_sqp)} of {len(steps)} steps by SQP, median {np.median(closed.solve_times[1:]) * 1e3:.1f} ms"
    )
    assert steps[0].solver_status == "Solve_Succeeded"  # the cold first step is IPOPT's
    assert sum(by_sqp) >= 0.75 * len(steps)
    assert closed.x.shape == (21, 6) and closed.u.shape == (20, 3)


def test_three_link_ekf_with_enough_process_noise_follows_the_arm(arm_closed_loops, arm_module):
    """With the model 10 % off, an EKF whose process noise covers the error is as good as the
    sensor (the model adds little), and one that trusts its wrong model drifts away."""
    from robotmpc import ShrinkingHorizonMpc

    closed, _ = arm_closed_loops
    truth = closed.x[: len(closed.t_samples)]  # delta = h: one sample per grid point
    estimate_error = np.sqrt(np.mean((closed.x_hat[2:] - truth[2:]) ** 2))
    measurement_error = np.sqrt(np.mean((closed.y[2:] - truth[2:]) ** 2))
    assert estimate_error < 1.05 * measurement_error
    trusting = arm_module.EKF_PROCESS_STD / 20
    settings = arm_module.closed_loop_settings()
    from robotmpc import ClosedLoopScenario, EstimatorKind, run_scenario

    biased = run_scenario(
        ClosedLoopScenario(
            settings=settings,
            plant_model=arm_module.three_link_arm(),
            estimator=EstimatorKind.EKF,
            noise_std=arm_module.NOISE_STD,
            ekf_process_std=trusting,
            seed=1,
        ),
        ShrinkingHorizonMpc(settings),
    )
    biased_error = np.sqrt(np.mean((biased.x_hat[2:] - biased.x[: len(biased.t_samples)][2:]) ** 2))
    assert biased_error > 3 * estimate_error


# -- the same models from the command line ----------------------------------------------------


def _cli_json(argv: list[str], capsys: pytest.CaptureFixture[str], outcome: str = "ok") -> dict:
    """The command's JSON; it exits 0, or 1 when ``outcome`` names the loop's honest failure."""
    import json

    from robotmpc.cli import main

    code = main(argv)
    captured = capsys.readouterr()
    record = json.loads(captured.out)
    assert (code, record.get("outcome", "ok")) == (0 if outcome == "ok" else 1, outcome), captured.err
    return record


def test_cli_solves_the_cartpole_like_the_api(cartpole_fixed, capsys):
    spec = f"{EXAMPLES / 'cartpole.py'}:cartpole"
    record = _cli_json(["ocp", "--model", spec, "--tf", "2.5", "--N", "50", "--R", "1", "--json"], capsys)
    assert record["cost"] == pytest.approx(cartpole_fixed.cost, rel=1e-9)
    minimum = _cli_json(["mintime", "--model", spec, "--N", "50", "--tf-guess", "2", "--json"], capsys)
    assert minimum["status"] == "solved" and minimum["tf"] < 2.5


def test_cli_runs_the_three_link_closed_loop(capsys):
    arm = EXAMPLES / "three_link_arm.py"
    record = _cli_json(
        [
            "mpc",
            "--model",
            f"{arm}:mismatched_three_link_arm",
            "--plant-model",
            f"{arm}:three_link_arm",
            "--tf",
            "2",
            "--h",
            "0.1",
            "--delta",
            "0.2",
            "--R",
            "1",
            "--terminal",
            "soft",
            "--weight",
            "1e5",
            "--estimator",
            "ekf",
            "--noise-std",
            "0.002,0.002,0.002,0.01,0.01,0.01",
            "--json",
        ],
        capsys,
        # The controller's 10 % lighter links drive the true arm 19 % past a joint-speed bound
        # on the OCP grid at t = 0.4 s: the loop says so and exits 1, and still arrives.
        outcome="bounds_left",
    )
    assert record["steps"] == 10 and record["plant_ok"] and record["failures"] == 0
    assert max(abs(e) for e in record["terminal_error"][:3]) < 0.2
    assert len(record["x"][0]) == 6 and len(record["u"][0]) == 3


def test_cli_designs_the_three_link_terminal_ingredients(capsys):
    spec = f"{EXAMPLES / 'three_link_arm.py'}:three_link_arm"
    record = _cli_json(
        [
            "stability",
            "--model",
            spec,
            "--Q",
            "100,100,100,10,10,10",
            "--R",
            "1",
            "--samples",
            "2000",
            "--json",
        ],
        capsys,
    )
    assert np.asarray(record["P"]).shape == (6, 6) and record["alpha"] > 0
    assert record["sample_check"]["violations"] == 0
