"""Tests of the two-link arm model against independent facts.

The reference quantities here (B, C, g, the energy, the parameter formulas) are written
out again in plain numpy from the benchmark's definition (docs/benchmark.md); the library's own
``mass_matrix`` & co. are never used as the reference.
"""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from robotmpc import ArmParameters, ConfigError, arm_model, forward_dynamics

# -- independent numpy model (benchmark.md) ----------------------------------------------


def B_np(p: ArmParameters, q: np.ndarray) -> np.ndarray:
    c2 = math.cos(q[1])
    b12 = p.b3 + p.b4 * c2
    return np.array([[p.b1 + p.b2 * c2, b12], [b12, p.b5]])


def C_np(p: ArmParameters, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The general eight-parameter form of benchmark.md."""
    s2 = math.sin(q[1])
    return -p.c1 * s2 * np.array([[dq[1], dq[0] + dq[1]], [-dq[0], 0.0]])


def C_report(p: ArmParameters, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """The report's form: -c1 sin q2 [[0, 2 dq1 + dq2], [-dq1, 0]]."""
    s2 = math.sin(q[1])
    return -p.c1 * s2 * np.array([[0.0, 2 * dq[0] + dq[1]], [-dq[0], 0.0]])


def g_np(p: ArmParameters, q: np.ndarray) -> np.ndarray:
    c12 = math.cos(q[0] + q[1])
    return np.array([p.g1 * math.cos(q[0]) + p.g2 * c12, p.g2 * c12])


def dB_dt_np(p: ArmParameters, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """d/dt B(q(t)) = dB/dq2 * dq2, from differentiating B's formula by hand."""
    s2 = math.sin(q[1])
    return -s2 * dq[1] * np.array([[p.b2, p.b4], [p.b4, 0.0]])


def energy_np(p: ArmParameters, x: np.ndarray) -> float:
    q, dq = x[:2], x[2:]
    return float(0.5 * dq @ B_np(p, q) @ dq + p.g1 * math.sin(q[0]) + p.g2 * math.sin(q[0] + q[1]))


# -- parameter sets ------------------------------------------------------------------------

# (m1, m2, m3, J1, J2, l1, l2, g)
PHYSICAL_ARM = (10.0, 8.0, 2.0, 0.8, 0.5, 1.0, 0.8, 9.81)
# b1..g2 of PHYSICAL_ARM worked out by hand from the report's section 1a formulas:
#   b1 = 0.8 + 0.5 + 10/4 + 8 + 2 + 0.64*8/4 + 0.64*2 = 16.36
#   b2 = 0.8*8 + 2*0.8*2 = 9.6,  b3 = 0.5 + 0.64*8/4 + 0.64*2 = 3.06
#   g1 = (5 + 8 + 2) * 9.81 = 147.15,  g2 = (4 + 2) * 0.8 * 9.81 = 47.088
PHYSICAL_ARM_VALUES = {
    "b1": 16.36,
    "b2": 9.6,
    "b3": 3.06,
    "b4": 4.8,
    "b5": 3.06,
    "c1": 4.8,
    "g1": 147.15,
    "g2": 47.088,
}
BENCHMARK_VALUES = {
    "b1": 200.0,
    "b2": 50.0,
    "b3": 23.5,
    "b4": 25.0,
    "b5": 122.5,
    "c1": -25.0,
    "g1": 784.8,
    "g2": 245.3,
}


def physical() -> ArmParameters:
    return ArmParameters.from_physical(*PHYSICAL_ARM)


def light_physical() -> ArmParameters:
    """A second, lighter arm with a payload and lunar gravity."""
    return ArmParameters.from_physical(m1=1.5, m2=0.7, m3=0.4, J1=0.02, J2=0.01, l1=0.5, l2=0.35, g=1.62)


PARAMETER_SETS = {
    "benchmark": ArmParameters.benchmark,
    "mismatched": ArmParameters.mismatched,
    "physical": physical,
    "light_physical": light_physical,
}
# Typical torque scale per set, so that random inputs are of the size of gravity.
TORQUE_SCALE = {"benchmark": 800.0, "mismatched": 800.0, "physical": 150.0, "light_physical": 2.0}


def random_points(rng: np.random.Generator, n: int, torque: float) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(-math.pi, math.pi, size=(n, 2))
    dq = rng.uniform(-3.0, 3.0, size=(n, 2))
    u = rng.uniform(-torque, torque, size=(n, 2))
    return np.hstack([q, dq]), u


@pytest.fixture(params=sorted(PARAMETER_SETS))
def param_set(request: pytest.FixtureRequest) -> tuple[str, ArmParameters]:
    return request.param, PARAMETER_SETS[request.param]()


# -- equations of motion -----------------------------------------------------------------


def test_forward_dynamics_satisfies_equations_of_motion(param_set: tuple[str, ArmParameters]) -> None:
    name, p = param_set
    rng = np.random.default_rng(0)
    xs, us = random_points(rng, 25, TORQUE_SCALE[name])
    for x, u in zip(xs, us, strict=True):
        xdot = forward_dynamics(p, x, u)
        assert xdot.shape == (4,)
        q, dq = x[:2], x[2:]
        np.testing.assert_array_equal(xdot[:2], dq)
        ddq = xdot[2:]
        residual = B_np(p, q) @ ddq + C_np(p, q, dq) @ dq + g_np(p, q) - u
        scale = np.abs(u).max() + np.abs(g_np(p, q)).max() + np.abs(B_np(p, q)).max() * np.abs(ddq).max()
        assert np.abs(residual).max() <= 1e-12 * scale
        # The same accelerations from a direct linear solve.
        expected = np.linalg.solve(B_np(p, q), u - C_np(p, q, dq) @ dq - g_np(p, q))
        np.testing.assert_allclose(ddq, expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())


def test_report_coriolis_form_gives_the_same_torques(param_set: tuple[str, ArmParameters]) -> None:
    _, p = param_set
    model = arm_model(p)
    rng = np.random.default_rng(1)
    xs, _ = random_points(rng, 25, 1.0)
    for x in xs:
        q, dq = x[:2], x[2:]
        library_c = np.asarray(model.coriolis(x))
        np.testing.assert_allclose(library_c, C_np(p, q, dq), rtol=1e-13, atol=1e-13 * abs(p.c1))
        report_torque = C_report(p, q, dq) @ dq
        np.testing.assert_allclose(library_c @ dq, report_torque, rtol=1e-12, atol=1e-12 * abs(p.c1))
    # The matrices themselves differ (only the product C dq is shared), so the check is not vacuous.
    x = np.array([0.1, 1.0, 0.7, -0.4])
    assert not np.allclose(np.asarray(model.coriolis(x)), C_report(p, x[:2], x[2:]))


def test_compiled_functions_match_independent_formulas(param_set: tuple[str, ArmParameters]) -> None:
    _, p = param_set
    model = arm_model(p)
    rng = np.random.default_rng(2)
    xs, _ = random_points(rng, 10, 1.0)
    for x in xs:
        q, dq = x[:2], x[2:]
        np.testing.assert_allclose(np.asarray(model.mass(x)), B_np(p, q), rtol=1e-14)
        np.testing.assert_allclose(np.asarray(model.gravity(x)).ravel(), g_np(p, q), rtol=1e-12, atol=1e-12)
        assert float(model.energy(x)) == pytest.approx(energy_np(p, x), rel=1e-12, abs=1e-12 * p.g1)
        ddq = rng.normal(size=2)
        torque = np.asarray(model.inverse(x, ddq)).ravel()
        np.testing.assert_allclose(
            torque, B_np(p, q) @ ddq + C_np(p, q, dq) @ dq + g_np(p, q), rtol=1e-12, atol=1e-10
        )
        # inverse and forward dynamics are inverse maps of each other.
        xdot = forward_dynamics(p, x, torque)
        np.testing.assert_allclose(xdot[2:], ddq, rtol=1e-9, atol=1e-9)


def test_gravity_is_gradient_of_potential_energy(param_set: tuple[str, ArmParameters]) -> None:
    _, p = param_set
    energy = arm_model(p).energy
    rng = np.random.default_rng(3)
    eps = 1e-6
    for q in rng.uniform(-math.pi, math.pi, size=(10, 2)):
        grad = np.empty(2)
        for i in range(2):
            step = np.zeros(4)
            step[i] = eps
            x = np.r_[q, 0.0, 0.0]
            grad[i] = (float(energy(x + step)) - float(energy(x - step))) / (2 * eps)
        np.testing.assert_allclose(grad, g_np(p, q), rtol=1e-7, atol=1e-7 * p.g1)


# -- batches and shapes --------------------------------------------------------------------


def test_forward_dynamics_batches_equal_row_by_row() -> None:
    p = ArmParameters.benchmark()
    rng = np.random.default_rng(4)
    xs, us = random_points(rng, 7, 800.0)
    rows = np.array([forward_dynamics(p, x, u) for x, u in zip(xs, us, strict=True)])

    batch = forward_dynamics(p, xs, us)
    assert batch.shape == (7, 4)
    np.testing.assert_allclose(batch, rows, rtol=1e-14, atol=1e-12)

    # One state, many inputs, and many states, one input.
    many_u = forward_dynamics(p, xs[0], us)
    assert many_u.shape == (7, 4)
    np.testing.assert_allclose(many_u, [forward_dynamics(p, xs[0], u) for u in us], rtol=1e-14, atol=1e-12)
    many_x = forward_dynamics(p, xs, us[0])
    assert many_x.shape == (7, 4)
    np.testing.assert_allclose(many_x, [forward_dynamics(p, x, us[0]) for x in xs], rtol=1e-14, atol=1e-12)

    # A batch of one stays a batch; lists work like arrays.
    single = forward_dynamics(p, xs[:1], us[0])
    assert single.shape == (1, 4)
    np.testing.assert_allclose(single[0], rows[0], rtol=1e-14, atol=1e-12)
    np.testing.assert_allclose(
        forward_dynamics(p, xs[0].tolist(), us[0].tolist()), rows[0], rtol=1e-14, atol=1e-12
    )


def test_forward_dynamics_empty_batch() -> None:
    p = ArmParameters.benchmark()
    assert forward_dynamics(p, np.zeros((0, 4)), np.zeros(2)).shape == (0, 4)
    assert forward_dynamics(p, np.zeros((0, 4)), np.zeros((0, 2))).shape == (0, 4)
    assert forward_dynamics(p, np.zeros(4), np.zeros((0, 2))).shape == (0, 4)


@pytest.mark.parametrize(
    ("x", "u", "match"),
    [
        (np.zeros(3), np.zeros(2), r"`x` must have shape \(4,\) or \(n, 4\), got \(3,\)"),
        (np.zeros((5, 3)), np.zeros(2), r"`x` must have shape"),
        (np.zeros((2, 5, 4)), np.zeros(2), r"`x` must have shape"),
        (np.zeros((4, 1)), np.zeros(2), r"`x` must have shape"),
        (0.0, np.zeros(2), r"`x` must have shape"),
        (np.zeros(4), np.zeros(3), r"`u` must have shape \(2,\) or \(n, 2\), got \(3,\)"),
        (np.zeros(4), np.zeros((3, 4)), r"`u` must have shape"),
        (np.zeros((3, 4)), np.zeros((2, 2)), r"`x` and `u` batches differ in length: 3 and 2"),
    ],
)
def test_forward_dynamics_rejects_bad_shapes(x: object, u: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        forward_dynamics(ArmParameters.benchmark(), x, u)  # type: ignore[arg-type]


# -- derivatives ---------------------------------------------------------------------------


def test_casadi_jacobians_match_finite_differences(param_set: tuple[str, ArmParameters]) -> None:
    name, p = param_set
    f = arm_model(p).f
    xs_sym = ca.SX.sym("x", 4)
    us_sym = ca.SX.sym("u", 2)
    xdot = f(xs_sym, us_sym)
    jac = ca.Function("jacobians", [xs_sym, us_sym], [ca.jacobian(xdot, xs_sym), ca.jacobian(xdot, us_sym)])
    rng = np.random.default_rng(5)
    xs, us = random_points(rng, 5, TORQUE_SCALE[name])
    for x, u in zip(xs, us, strict=True):
        jx, ju = (np.asarray(m) for m in jac(x, u))
        fd_x = np.empty((4, 4))
        for i in range(4):
            eps = 1e-5 * max(1.0, abs(x[i]))
            step = np.zeros(4)
            step[i] = eps
            fd_x[:, i] = (forward_dynamics(p, x + step, u) - forward_dynamics(p, x - step, u)) / (2 * eps)
        fd_u = np.empty((4, 2))
        for i in range(2):
            eps = 1e-5 * max(1.0, abs(u[i]))
            step = np.zeros(2)
            step[i] = eps
            fd_u[:, i] = (forward_dynamics(p, x, u + step) - forward_dynamics(p, x, u - step)) / (2 * eps)
        np.testing.assert_allclose(jx, fd_x, rtol=1e-6, atol=1e-6 * np.abs(jx).max())
        np.testing.assert_allclose(ju, fd_u, rtol=1e-6, atol=1e-6 * np.abs(ju).max())
        # Structure known without any differentiation: d(dq)/d(dq) = I, d(dq)/du = 0,
        # and d(ddq)/du = B(q)^-1.
        np.testing.assert_array_equal(jx[:2, :], np.hstack([np.zeros((2, 2)), np.eye(2)]))
        np.testing.assert_array_equal(ju[:2, :], np.zeros((2, 2)))
        np.testing.assert_allclose(ju[2:, :], np.linalg.inv(B_np(p, x[:2])), rtol=1e-10, atol=1e-14)


# -- parameter sets and their properties ---------------------------------------------------


def test_benchmark_and_mismatched_values() -> None:
    benchmark = ArmParameters.benchmark()
    assert benchmark.as_dict() == BENCHMARK_VALUES
    mismatched = ArmParameters.mismatched()
    assert mismatched.as_dict() == {**BENCHMARK_VALUES, "b1": 180.0, "b2": 45.0}
    assert benchmark.name == "benchmark"
    assert mismatched.name == "mismatched"


def test_benchmark_is_neither_passive_nor_rigid_body() -> None:
    for p in (ArmParameters.benchmark(), ArmParameters.mismatched()):
        assert p.c1 == -p.b4
        assert not p.is_passive
        assert not p.is_rigid_body


def test_from_physical_reproduces_report_formulas() -> None:
    p = physical()
    for key, value in PHYSICAL_ARM_VALUES.items():
        assert getattr(p, key) == pytest.approx(value, rel=1e-13), key
    assert p.is_passive
    assert p.is_rigid_body
    assert p.name == "physical"


def test_from_physical_formulas_second_arm() -> None:
    m1, m2, m3, J1, J2, l1, l2, g = 1.5, 0.7, 0.4, 0.02, 0.01, 0.5, 0.35, 1.62
    p = ArmParameters.from_physical(m1, m2, m3, J1, J2, l1, l2, g, name="moon")
    b1 = J1 + J2 + l1**2 * m1 / 4 + l1**2 * m2 + l1**2 * m3 + l2**2 * m2 / 4 + l2**2 * m3
    b2 = l1 * l2 * m2 + 2 * l1 * l2 * m3
    b3 = J2 + l2**2 * m2 / 4 + l2**2 * m3
    expected = {
        "b1": b1,
        "b2": b2,
        "b3": b3,
        "b4": b2 / 2,
        "b5": b3,
        "c1": b2 / 2,
        "g1": (m1 / 2 + m2 + m3) * l1 * g,
        "g2": (m2 / 2 + m3) * l2 * g,
    }
    assert p.as_dict() == pytest.approx(expected, rel=1e-13)
    assert p.name == "moon"
    assert p.is_passive
    assert p.is_rigid_body
    # Default gravity is 9.81 m/s^2.
    default_g = ArmParameters.from_physical(m1, m2, m3, J1, J2, l1, l2)
    assert default_g.g1 == pytest.approx((m1 / 2 + m2 + m3) * l1 * 9.81, rel=1e-13)


def test_passive_but_not_rigid_body() -> None:
    # b2 = 2 c1 = 2 b4 makes dB/dt - 2C skew, but b5 != b3 cannot come from a rigid arm.
    p = ArmParameters(10.0, 4.0, 1.0, 2.0, 3.0, 2.0, 5.0, 1.0)
    assert p.is_passive
    assert not p.is_rigid_body


@pytest.mark.parametrize("factory", [physical, light_physical])
def test_skew_symmetry_for_physical_arm(factory: object) -> None:
    p = factory()  # type: ignore[operator]
    coriolis = arm_model(p).coriolis
    rng = np.random.default_rng(6)
    xs, _ = random_points(rng, 20, 1.0)
    eps = 1e-6
    for x in xs:
        q, dq = x[:2], x[2:]
        fd = (B_np(p, q + eps * dq) - B_np(p, q - eps * dq)) / (2 * eps)
        analytic = dB_dt_np(p, q, dq)
        np.testing.assert_allclose(fd, analytic, rtol=1e-7, atol=1e-8 * p.b1)
        n = analytic - 2 * np.asarray(coriolis(x))
        assert np.abs(n + n.T).max() <= 1e-12 * (p.b1 + abs(p.c1)) * np.abs(dq).max()
        n_fd = fd - 2 * np.asarray(coriolis(x))
        assert np.abs(n_fd + n_fd.T).max() <= 1e-7 * (p.b1 + abs(p.c1)) * np.abs(dq).max()
        assert abs(dq @ n @ dq) <= 1e-12 * p.b1 * (dq @ dq)


def test_skew_symmetry_fails_for_benchmark() -> None:
    p = ArmParameters.benchmark()
    coriolis = arm_model(p).coriolis
    x = np.array([0.3, 1.1, 0.8, -0.5])
    n = dB_dt_np(p, x[:2], x[2:]) - 2 * np.asarray(coriolis(x))
    assert np.abs(n + n.T).max() > 10.0


def _energy_run(p: ArmParameters, x0: np.ndarray, torque: float, t_end: float) -> dict[str, float]:
    """Simulate with u(t) smooth; integrate the power dq'u, |dq'u| and the passivity defect.

    The defect 0.5 dq'(dB/dt - 2C)dq uses the independent numpy formulas; energy
    conservation says dE/dt = dq'u + defect for any parameter set.
    """

    def u_of(t: float) -> np.ndarray:
        return torque * np.array([0.3 + math.sin(1.3 * t), 0.5 * math.cos(2.1 * t + 0.4)])

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        x = y[:4]
        u = u_of(t)
        xdot = forward_dynamics(p, x, u)
        q, dq = x[:2], x[2:]
        power = dq @ u
        n = dB_dt_np(p, q, dq) - 2 * C_np(p, q, dq)
        return np.r_[xdot, power, abs(power), 0.5 * dq @ n @ dq]

    sol = solve_ivp(rhs, (0.0, t_end), np.r_[x0, 0.0, 0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-10)
    assert sol.success
    energy = arm_model(p).energy
    x_end = sol.y[:4, -1]
    # The library's energy against the independent formula along the trajectory.
    for k in range(0, sol.y.shape[1], max(1, sol.y.shape[1] // 10)):
        xk = sol.y[:4, k]
        assert float(energy(xk)) == pytest.approx(energy_np(p, xk), rel=1e-12, abs=1e-12 * p.g1)
    return {
        "dE": float(energy(x_end)) - float(energy(x0)),
        "work": float(sol.y[4, -1]),
        "abs_work": float(sol.y[5, -1]),
        "defect": float(sol.y[6, -1]),
        "motion": float(np.abs(sol.y[2:4]).max()),
    }


@pytest.mark.parametrize(("factory", "torque"), [(physical, 60.0), (light_physical, 0.3)])
def test_energy_balance_holds_for_physical_arm(factory: object, torque: float) -> None:
    p = factory()  # type: ignore[operator]
    run = _energy_run(p, np.array([0.3, 1.0, 0.5, -0.4]), torque, 3.0)
    assert run["motion"] > 0.5  # the arm really moves
    assert run["abs_work"] > 0.0
    assert abs(run["dE"] - run["work"]) <= 1e-6 * run["abs_work"]
    assert abs(run["defect"]) <= 1e-9 * run["abs_work"]


def test_energy_balance_fails_for_benchmark() -> None:
    p = ArmParameters.benchmark()
    run = _energy_run(p, np.array([0.3, 1.0, 0.5, -0.4]), 300.0, 2.0)
    assert run["motion"] > 0.5
    violation = abs(run["dE"] - run["work"])
    assert violation > 1e-2 * run["abs_work"]  # far above the 1e-6 of a passive arm
    # ... and the mismatch is exactly the integrated defect 0.5 dq'(dB/dt - 2C)dq.
    assert run["dE"] - run["work"] == pytest.approx(run["defect"], rel=1e-6, abs=1e-6 * run["abs_work"])


# -- validation ----------------------------------------------------------------------------


def benchmark_with(**changes: object) -> dict[str, object]:
    return {**BENCHMARK_VALUES, **changes}


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("b1", float("nan"), r"`b1` must be finite"),
        ("g2", float("inf"), r"`g2` must be finite"),
        ("c1", -float("inf"), r"`c1` must be finite"),
        ("b3", "23.5", r"`b3` must be a number"),
        ("b5", None, r"`b5` must be a number"),
        ("g1", True, r"`g1` must be a number"),
        ("b4", [25.0], r"`b4` must be a number"),
    ],
)
def test_parameters_must_be_finite_numbers(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ArmParameters(**benchmark_with(**{field: value}))  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"b1": 50.0}, r"B\(q\) indefinite: B11 .* at q2 = pi; need b1 > \|b2\|"),
        ({"b1": 40.0}, r"B\(q\) indefinite: B11 .* need b1 > \|b2\|"),
        ({"b1": 40.0, "b2": -50.0}, r"B\(q\) indefinite: B11 .* at q2 = 0; need b1 > \|b2\|"),
        ({"b5": 0.0}, r"B\(q\) indefinite: b5 = 0 <= 0"),
        ({"b5": -1.0}, r"B\(q\) indefinite: b5 = -1 <= 0"),
        # (b1 + b2) b5 = 250 * 5 < (b3 + b4)^2 = 48.5^2: singular at q2 = 0 only.
        ({"b5": 5.0}, r"B\(q\) singular or indefinite: det B = .* <= 0 at q2 = 0"),
        # With b4 = -25: det at q2 = 0 is 250 * 10 - 1.5^2 > 0, at pi 150 * 10 - 48.5^2 < 0.
        ({"b4": -25.0, "b5": 10.0}, r"B\(q\) singular or indefinite: det B = .* <= 0 at q2 = pi"),
        # Exactly singular: (b1 + b2) b5 = (b3 + b4)^2.
        ({"b1": 3.0, "b2": 1.0, "b3": 1.0, "b4": 1.0, "b5": 1.0}, r"B\(q\) singular"),
    ],
)
def test_parameters_with_indefinite_mass_matrix_are_refused(changes: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ArmParameters(**benchmark_with(**changes))  # type: ignore[arg-type]


def test_validation_agrees_with_eigenvalues_of_mass_matrix() -> None:
    """Random parameter sets: accepted iff B(q) is positive definite on a dense q2 grid."""
    rng = np.random.default_rng(7)
    q2_grid = np.linspace(-math.pi, math.pi, 721)
    accepted = refused = 0
    for _ in range(300):
        b1, b2, b3, b4, b5 = rng.uniform([0.1, -3, -3, -3, -1], [5, 3, 3, 3, 5])
        c2 = np.cos(q2_grid)
        b11 = b1 + b2 * c2
        b12 = b3 + b4 * c2
        # Smallest eigenvalue of [[b11, b12], [b12, b5]] in closed form.
        lam_min = np.min(0.5 * (b11 + b5) - np.sqrt(0.25 * (b11 - b5) ** 2 + b12**2))
        if abs(lam_min) < 1e-3:
            continue  # too close to the boundary for a grid to decide
        values = {"b1": b1, "b2": b2, "b3": b3, "b4": b4, "b5": b5, "c1": 0.3, "g1": 1.0, "g2": 0.5}
        if lam_min > 0:
            p = ArmParameters(**values)
            assert p.b1 == b1
            accepted += 1
        else:
            with pytest.raises(ConfigError, match=r"B\(q\)"):
                ArmParameters(**values)
            refused += 1
    assert accepted > 20
    assert refused > 20


@pytest.mark.parametrize(
    ("index", "value", "match"),
    [
        (0, -1.0, r"physical parameter `m1` must be >= 0"),
        (1, -0.5, r"physical parameter `m2` must be >= 0"),
        (2, -2.0, r"physical parameter `m3` must be >= 0"),
        (3, -0.1, r"physical parameter `J1` must be >= 0"),
        (4, -0.1, r"physical parameter `J2` must be >= 0"),
        (5, 0.0, r"physical parameter `l1` must be > 0"),
        (6, 0.0, r"physical parameter `l2` must be > 0"),
        (6, -1.0, r"physical parameter `l2` must be > 0"),
        (7, -9.81, r"physical parameter `g` must be >= 0"),
        (3, float("nan"), r"physical parameter `J1` must be a finite number"),
        (5, float("inf"), r"physical parameter `l1` must be a finite number"),
        (0, "10", r"physical parameter `m1` must be a finite number"),
    ],
)
def test_from_physical_refuses_bad_values(index: int, value: object, match: str) -> None:
    args: list[object] = list(PHYSICAL_ARM)
    args[index] = value
    with pytest.raises(ConfigError, match=match):
        ArmParameters.from_physical(*args)  # type: ignore[arg-type]


def test_from_physical_massless_arm_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"B\(q\)"):
        ArmParameters.from_physical(0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)


def test_from_mapping() -> None:
    p = ArmParameters.from_mapping(BENCHMARK_VALUES, name="mine")
    assert p.as_dict() == BENCHMARK_VALUES
    assert p.name == "mine"
    assert ArmParameters.from_mapping({**BENCHMARK_VALUES, "name": "inside"}).name == "inside"


def test_from_mapping_refuses_unknown_and_missing_keys() -> None:
    with pytest.raises(ConfigError, match=r"unknown arm parameter `b6`; allowed: b1, b2, b3"):
        ArmParameters.from_mapping({**BENCHMARK_VALUES, "b6": 1.0})
    missing = dict(BENCHMARK_VALUES)
    del missing["c1"]
    with pytest.raises(ConfigError, match=r"arm parameter `c1` is missing"):
        ArmParameters.from_mapping(missing)
    with pytest.raises(ConfigError, match=r"arm parameter `b1` is missing"):
        ArmParameters.from_mapping({})


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_from_toml_eight_parameters(tmp_path: Path) -> None:
    text = "\n".join(f"{key} = {value!r}" for key, value in BENCHMARK_VALUES.items())
    top = ArmParameters.from_toml(_write(tmp_path / "top.toml", text))
    assert top.as_dict() == BENCHMARK_VALUES
    assert top.name == "top"
    table = ArmParameters.from_toml(_write(tmp_path / "tab.toml", "[arm]\n" + text.replace("200.0", "200")))
    assert table.as_dict() == BENCHMARK_VALUES
    assert table.name == "tab"


def test_from_toml_physical_table(tmp_path: Path) -> None:
    text = "[physical]\nm1 = 10.0\nm2 = 8\nm3 = 2.0\nJ1 = 0.8\nJ2 = 0.5\nl1 = 1.0\nl2 = 0.8\n"
    p = ArmParameters.from_toml(_write(tmp_path / "arm.toml", text))
    assert p.as_dict() == pytest.approx(PHYSICAL_ARM_VALUES, rel=1e-13)  # default g = 9.81
    assert p.name == "arm"
    assert p.is_rigid_body
    moon = ArmParameters.from_toml(_write(tmp_path / "moon.toml", text + "g = 1.62\n"))
    assert moon.g1 == pytest.approx(147.15 * 1.62 / 9.81, rel=1e-13)


def test_from_toml_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"parameter file `.*nowhere\.toml` does not exist"):
        ArmParameters.from_toml(tmp_path / "nowhere.toml")
    bad = _write(tmp_path / "bad.toml", "b1 = = 3\n[arm\n")
    with pytest.raises(ConfigError, match=r"parameter file `.*bad\.toml` is not valid TOML"):
        ArmParameters.from_toml(bad)
    unknown = _write(tmp_path / "unknown.toml", "[physical]\nm1 = 1\nmass = 3\n")
    with pytest.raises(ConfigError, match=r"unknown physical parameter `mass`"):
        ArmParameters.from_toml(unknown)
    incomplete = _write(tmp_path / "incomplete.toml", "[physical]\nm1 = 1.0\nm2 = 1.0\n")
    with pytest.raises(ConfigError, match=r"physical parameter `J1` is missing in `.*incomplete\.toml`"):
        ArmParameters.from_toml(incomplete)
    with pytest.raises(ConfigError, match=r"`physical` in `.*scalar\.toml` must be a table"):
        ArmParameters.from_toml(_write(tmp_path / "scalar.toml", "physical = 3\n"))
    with pytest.raises(ConfigError, match=r"unknown key `b1` in `.*both\.toml` beside the `\[arm\]` table"):
        ArmParameters.from_toml(_write(tmp_path / "both.toml", "b1 = 2.0\n[arm]\nb2 = 1.0\n"))
    with pytest.raises(ConfigError, match=r"cannot be read"):
        ArmParameters.from_toml(tmp_path)
    with pytest.raises(ConfigError, match=r"`x` must be an array of numbers"):
        forward_dynamics(ArmParameters.benchmark(), ["a", "b", "c", "d"], [0.0, 0.0])
    with pytest.raises(ConfigError, match=r"physical parameter `m1` must be a finite number"):
        ArmParameters.from_physical(True, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    assert ArmParameters(np.int64(200), 50, 23.5, 25, 122.5, -25, 784.8, 245.3).b1 == 200.0
    physical_text = "[physical]\nm1 = -1\nm2 = 1\nm3 = 0\nJ1 = 0\nJ2 = 0\nl1 = 1\nl2 = 1\n"
    with pytest.raises(ConfigError, match=r"`m1` must be >= 0"):
        ArmParameters.from_toml(_write(tmp_path / "negative.toml", physical_text))
    with pytest.raises(ConfigError, match=r"arm parameter `c1` is missing"):
        ArmParameters.from_toml(
            _write(tmp_path / "short.toml", "\n".join(f"b{i} = 1.0" for i in range(1, 6)))
        )
    text = "\n".join(f"{key} = {value!r}" for key, value in {**BENCHMARK_VALUES, "b1": "heavy"}.items())
    with pytest.raises(ConfigError, match=r"`b1` must be a number"):
        ArmParameters.from_toml(_write(tmp_path / "text.toml", text))


def test_named() -> None:
    assert ArmParameters.named("benchmark") == ArmParameters.benchmark()
    assert ArmParameters.named("mismatched") == ArmParameters.mismatched()
    assert ArmParameters.named("mismatched").b1 == 180.0


def test_named_toml_file(tmp_path: Path) -> None:
    text = "\n".join(f"{key} = {value!r}" for key, value in {**BENCHMARK_VALUES, "b1": 210.0}.items())
    path = _write(tmp_path / "x.toml", text)
    p = ArmParameters.named(str(path))
    assert p.b1 == 210.0
    assert p.name == "x"


@pytest.mark.parametrize("spec", ["foo", "", "Benchmark", "x.yaml"])
def test_named_unknown(spec: str) -> None:
    with pytest.raises(ConfigError, match=r"parameters must be `benchmark`, `mismatched` or a FILE\.toml"):
        ArmParameters.named(spec)


def test_scaled_multiplies_only_the_named_parameter() -> None:
    base = ArmParameters.benchmark()
    scaled = base.scaled(b1=0.9)
    assert scaled.b1 == pytest.approx(180.0, rel=1e-15)
    for key in ("b2", "b3", "b4", "b5", "c1", "g1", "g2"):
        assert getattr(scaled, key) == getattr(base, key)
    both = base.scaled(b2=1.1, g1=0.5)
    assert both.b2 == pytest.approx(55.0) and both.g1 == pytest.approx(392.4) and both.b1 == 200.0
    assert base.b1 == 200.0  # the original is untouched (frozen)
    with pytest.raises(ConfigError, match=r"unknown arm parameter `m1`"):
        base.scaled(m1=2.0)
    with pytest.raises(ConfigError, match=r"B\(q\)"):
        base.scaled(b1=0.2)  # b1 = 40 < b2 = 50: re-validated


def test_arm_model_is_memoised_and_consistent() -> None:
    p = ArmParameters.benchmark()
    assert arm_model(p) is arm_model(ArmParameters.benchmark())
    x, u = np.array([0.2, -0.3, 0.4, 0.1]), np.array([10.0, -20.0])
    np.testing.assert_allclose(
        np.asarray(arm_model(p).f(x, u)).ravel(), forward_dynamics(p, x, u), rtol=1e-15
    )
    # Different parameters give different dynamics.
    assert not np.allclose(forward_dynamics(ArmParameters.mismatched(), x, u), forward_dynamics(p, x, u))
