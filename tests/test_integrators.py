"""Tests of the one-interval integration schemes against exact and reference solutions."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from robotmpc import RK4, ArmParameters, Collocation, ConfigError, ExplicitEuler, Heun, arm_model
from robotmpc.models.integrators import Integrator, integrator_from_name
from robotmpc.models.two_link import forward_dynamics

INTEGRATORS = [
    ExplicitEuler(),
    Heun(),
    RK4(),
    RK4(substeps=2),
    *(Collocation(degree=d, scheme="legendre") for d in (1, 2, 3, 4)),
    *(Collocation(degree=d, scheme="radau") for d in (1, 2, 3, 4)),
]
# The textbook orders: Gauss-Legendre collocation of degree d has order 2d, Radau IIA 2d - 1.
EXPECTED_ORDER = [1, 2, 4, 4, 2, 4, 6, 8, 1, 3, 5, 7]


def _id(integrator: Integrator) -> str:
    if isinstance(integrator, Collocation):
        return f"{integrator.scheme}{integrator.degree}"
    return f"{integrator.name}x{integrator.substeps}"  # type: ignore[attr-defined]


# Coarsest number of intervals per order for the global-error study over the horizon: in the
# asymptotic regime, yet with errors far above round-off (~1e-12) for the high orders.
GLOBAL_INTERVALS = {1: 64, 2: 16, 3: 8, 4: 8, 5: 4, 6: 2, 7: 2, 8: 2}
# The same for the arm, whose orders 7 and 8 need slightly finer grids to be asymptotic.
GLOBAL_INTERVALS_ARM = {**GLOBAL_INTERVALS, 7: 4, 8: 3}
# Interval length per order for the one-interval (local error) study on the arm.
LOCAL_STEP = {1: 0.05, 2: 0.05, 3: 0.025, 4: 0.05, 5: 0.1, 6: 0.2, 7: 0.4, 8: 0.4}
ORDER_MARGIN = 0.2

# A linear test ODE xdot = A x + Bu u, the same signature as the arm's f.
A = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [-2.0, 0.5, -0.3, 0.1],
        [0.4, -3.0, 0.2, -0.5],
    ]
)
BU = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.5, 1.0]])


def linear_f() -> ca.Function:
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    return ca.Function("f", [x, u], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(BU), u)], ["x", "u"], ["xdot"])


def linear_exact(x0: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
    """exp of the augmented matrix [[A, Bu u], [0, 0]]: the exact solution for constant u."""
    m = np.zeros((5, 5))
    m[:4, :4] = A
    m[:4, 4] = BU @ u
    return (scipy.linalg.expm(m * t) @ np.r_[x0, 1.0])[:4]


def integrate(integrator: Integrator, f: ca.Function, x0: np.ndarray, u: np.ndarray, t: float, n: int):
    step = integrator.step_function(f, t / n)
    x = np.asarray(x0, dtype=float)
    for _ in range(n):
        x = np.asarray(step(x, u)).ravel()
    return x


def observed_order(errors: tuple[float, float]) -> float:
    return math.log2(errors[0] / errors[1])


def test_expected_orders() -> None:
    assert [integrator.order for integrator in INTEGRATORS] == EXPECTED_ORDER


@pytest.mark.parametrize("integrator", INTEGRATORS, ids=_id)
def test_convergence_order_on_linear_ode(integrator: Integrator) -> None:
    f = linear_f()
    x0 = np.array([0.3, -0.2, 0.5, 0.1])
    u = np.array([0.7, -0.4])
    t_end = 1.0
    exact = linear_exact(x0, u, t_end)
    # Sanity of the exact solution: it satisfies the ODE (finite difference in time).
    eps = 1e-6
    slope = (linear_exact(x0, u, t_end + eps) - linear_exact(x0, u, t_end - eps)) / (2 * eps)
    np.testing.assert_allclose(slope, A @ exact + BU @ u, rtol=1e-7, atol=1e-8)

    n = GLOBAL_INTERVALS[integrator.order]
    errors = tuple(
        float(np.linalg.norm(integrate(integrator, f, x0, u, t_end, k) - exact)) for k in (n, 2 * n)
    )
    assert errors[1] > 1e-11  # above round-off, so the ratio measures the scheme
    assert errors[1] < errors[0]
    assert observed_order(errors) == pytest.approx(integrator.order, abs=ORDER_MARGIN)


ARM_X0 = np.array([-1.0, 0.8, 0.5, -0.3])
ARM_U = np.array([100.0, -50.0])


def arm_reference(t_end: float) -> np.ndarray:
    p = ArmParameters.benchmark()
    sol = solve_ivp(
        lambda t, x: forward_dynamics(p, x, ARM_U),
        (0.0, t_end),
        ARM_X0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
    )
    assert sol.success
    return sol.y[:, -1]


@pytest.fixture(scope="module")
def arm_global_reference() -> np.ndarray:
    return arm_reference(0.8)


@pytest.mark.parametrize("integrator", INTEGRATORS, ids=_id)
def test_convergence_order_on_arm_global(integrator: Integrator, arm_global_reference: np.ndarray) -> None:
    """The one-interval map applied over a fixed horizon: global error O(h^order)."""
    f = arm_model(ArmParameters.benchmark()).f
    n = GLOBAL_INTERVALS_ARM[integrator.order]
    errors = tuple(
        float(np.linalg.norm(integrate(integrator, f, ARM_X0, ARM_U, 0.8, k) - arm_global_reference))
        for k in (n, 2 * n)
    )
    assert errors[1] > 5e-12
    assert observed_order(errors) == pytest.approx(integrator.order, abs=ORDER_MARGIN)


@pytest.mark.parametrize("integrator", INTEGRATORS, ids=_id)
def test_convergence_order_on_arm_one_interval(integrator: Integrator) -> None:
    """One interval of length h: local error O(h^(order + 1))."""
    f = arm_model(ArmParameters.benchmark()).f
    h = LOCAL_STEP[integrator.order]
    errors = tuple(
        float(np.linalg.norm(np.asarray(integrator.step_function(f, step)(ARM_X0, ARM_U)).ravel() - ref))
        for step, ref in ((h, arm_reference(h)), (h / 2, arm_reference(h / 2)))
    )
    assert errors[1] > 1e-11
    assert observed_order(errors) == pytest.approx(integrator.order + 1, abs=ORDER_MARGIN)


def test_rk4_substeps_equal_repeated_half_steps() -> None:
    f = arm_model(ArmParameters.benchmark()).f
    h = 0.1
    two_substeps = RK4(substeps=2).step_function(f, h)
    half = RK4().step_function(f, h / 2)
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = np.r_[rng.uniform(-math.pi, math.pi, 2), rng.uniform(-3, 3, 2)]
        u = rng.uniform(-800, 800, 2)
        expected = np.asarray(half(np.asarray(half(x, u)).ravel(), u)).ravel()
        np.testing.assert_allclose(np.asarray(two_substeps(x, u)).ravel(), expected, rtol=1e-13, atol=1e-13)
    # ... and differs from one full step, so the comparison is not vacuous.
    full = RK4().step_function(f, h)
    assert not np.allclose(np.asarray(full(x, u)).ravel(), expected, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("cls", [ExplicitEuler, Heun])
def test_explicit_substeps_equal_repeated_steps(cls: type) -> None:
    f = linear_f()
    x, u = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.7, -0.4])
    third = cls().step_function(f, 0.1)
    expected = x
    for _ in range(3):
        expected = np.asarray(third(expected, u)).ravel()
    got = np.asarray(cls(substeps=3).step_function(f, 0.3)(x, u)).ravel()
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-15)


def test_explicit_steps_by_hand() -> None:
    """One step of each explicit scheme on xdot = A x + Bu u, written out by hand."""
    f = linear_f()
    x, u, h = np.array([0.3, -0.2, 0.5, 0.1]), np.array([0.7, -0.4]), 0.2

    def rhs(y: np.ndarray) -> np.ndarray:
        return A @ y + BU @ u

    euler = x + h * rhs(x)
    k1 = rhs(x)
    heun = x + h / 2 * (k1 + rhs(x + h * k1))
    k2 = rhs(x + h / 2 * k1)
    k3 = rhs(x + h / 2 * k2)
    k4 = rhs(x + h * k3)
    rk4 = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    for integrator, expected in ((ExplicitEuler(), euler), (Heun(), heun), (RK4(), rk4)):
        got = np.asarray(integrator.step_function(f, h)(x, u)).ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_collocation_matches_known_runge_kutta_on_linear_ode(degree: int) -> None:
    """Linear ODE: Gauss collocation gives the (d, d) Pade approximant of exp(hA); Radau IIA
    the (d - 1, d) one. Degree 1: implicit midpoint and implicit Euler."""
    f = linear_f()
    x, u, h = np.array([0.3, -0.2, 0.5, 0.1]), np.zeros(2), 0.3
    eye = np.eye(4)
    z = h * A
    if degree == 1:
        gauss = np.linalg.solve(eye - z / 2, eye + z / 2)
        radau = np.linalg.inv(eye - z)
    elif degree == 2:
        gauss = np.linalg.solve(eye - z / 2 + z @ z / 12, eye + z / 2 + z @ z / 12)
        radau = np.linalg.solve(eye - 2 * z / 3 + z @ z / 6, eye + z / 3)
    else:
        z2, z3 = z @ z, z @ z @ z
        gauss = np.linalg.solve(eye - z / 2 + z2 / 10 - z3 / 120, eye + z / 2 + z2 / 10 + z3 / 120)
        radau = np.linalg.solve(eye - 3 * z / 5 + 3 * z2 / 20 - z3 / 60, eye + 2 * z / 5 + z2 / 20)
    for scheme, matrix in (("legendre", gauss), ("radau", radau)):
        got = np.asarray(Collocation(degree=degree, scheme=scheme).step_function(f, h)(x, u)).ravel()
        np.testing.assert_allclose(got, matrix @ x, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("integrator", INTEGRATORS, ids=_id)
def test_interval_model_shapes(integrator: Integrator) -> None:
    f = linear_f()
    x = ca.SX.sym("x0", 4)
    u = ca.SX.sym("u0", 2)
    model = integrator.interval(f, x, u, 0.1, "k0")
    assert model.x_end.shape == (4, 1)
    if isinstance(integrator, Collocation):
        assert model.variables.numel() == 4 * integrator.degree
        assert model.equalities.numel() == 4 * integrator.degree
        assert model.variable_guess is not None
        guess = np.asarray(model.variable_guess(np.zeros(4), np.ones(4))).ravel()
        # Linear interpolation at the collocation points, all inside (0, 1].
        taus = np.asarray(ca.collocation_points(integrator.degree, integrator.scheme))
        np.testing.assert_allclose(guess, np.repeat(taus, 4), rtol=1e-14)
        assert all(0.0 < t <= 1.0 for t in taus)
    else:
        assert model.variables.numel() == 0
        assert model.equalities.numel() == 0


def test_radau_end_state_is_last_stage() -> None:
    f = linear_f()
    x = ca.SX.sym("x0", 4)
    u = ca.SX.sym("u0", 2)
    model = Collocation(degree=3, scheme="radau").interval(f, x, u, 0.1, "k")
    end = ca.Function("end", [model.variables, x, u], [model.x_end])
    stages = np.arange(12.0)
    np.testing.assert_allclose(
        np.asarray(end(stages, np.zeros(4), np.zeros(2))).ravel(), stages[8:], atol=1e-12
    )


# -- construction ------------------------------------------------------------------------


def test_integrator_from_name_types() -> None:
    assert type(integrator_from_name("euler")) is ExplicitEuler
    assert type(integrator_from_name("heun")) is Heun
    assert type(integrator_from_name("rk4")) is RK4
    assert type(integrator_from_name("collocation")) is Collocation
    assert integrator_from_name("rk4", substeps=3) == RK4(substeps=3)
    assert integrator_from_name("heun", substeps=2).substeps == 2  # type: ignore[attr-defined]
    radau = integrator_from_name("collocation", degree=2, scheme="radau")
    assert radau == Collocation(degree=2, scheme="radau")
    assert radau.order == 3
    default = integrator_from_name("collocation")
    assert (default.degree, default.scheme) == (3, "legendre")  # type: ignore[attr-defined]
    assert [integrator_from_name(name).name for name in ("euler", "heun", "rk4", "collocation")] == [
        "euler",
        "heun",
        "rk4",
        "collocation",
    ]


@pytest.mark.parametrize("name", ["rk5", "RK4", "", "gauss"])
def test_integrator_from_name_unknown(name: str) -> None:
    with pytest.raises(ConfigError, match=r"integrator must be one of euler, heun, rk4, collocation"):
        integrator_from_name(name)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": "euler", "substeps": 0}, r"`substeps` must be an integer >= 1, got 0"),
        ({"name": "heun", "substeps": -1}, r"`substeps` must be an integer >= 1"),
        ({"name": "rk4", "substeps": 0}, r"`substeps` must be an integer >= 1"),
        ({"name": "rk4", "substeps": 1.5}, r"`substeps` must be an integer >= 1"),
        ({"name": "rk4", "substeps": True}, r"`substeps` must be an integer >= 1"),
        ({"name": "collocation", "degree": 0}, r"collocation `degree` must be an integer in 1\.\.9, got 0"),
        ({"name": "collocation", "degree": 10}, r"collocation `degree` must be an integer in 1\.\.9"),
        ({"name": "collocation", "degree": 2.0}, r"collocation `degree` must be an integer"),
        ({"name": "collocation", "scheme": "gauss"}, r"collocation `scheme` must be `legendre` or `radau`"),
    ],
)
def test_integrator_from_name_bad_options(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        integrator_from_name(**kwargs)  # type: ignore[arg-type]


def test_constructors_validate() -> None:
    with pytest.raises(ConfigError, match=r"`substeps`"):
        RK4(substeps=0)
    with pytest.raises(ConfigError, match=r"`substeps`"):
        ExplicitEuler(substeps=0)
    with pytest.raises(ConfigError, match=r"`degree`"):
        Collocation(degree=0)
    with pytest.raises(ConfigError, match=r"`scheme`"):
        Collocation(scheme="gauss")  # type: ignore[arg-type]
