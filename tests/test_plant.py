"""Tests of robotmpc.control.plant: the simulated arm, its input hold and torque disturbance."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.integrate import DOP853, solve_ivp

from robotmpc import ArmParameters, FixedTimeProblem, OcpResult, OcpSolver
from robotmpc.control.plant import CompiledRK4, InputHold, Plant, TorqueDisturbance
from robotmpc.errors import ConfigError, SolveFailedError
from robotmpc.models import Bounds, OdeModel

BENCHMARK = ArmParameters.benchmark()
X0 = np.array([-5.0, -4.0, 0.0, 0.0])


def numpy_rhs(p: ArmParameters, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """dx/dt from benchmark.md, coded independently of robotmpc.models.two_link.

    It uses the report's form of C, -c1 sin q2 [[0, 2 dq1 + dq2], [-dq1, 0]], which gives
    the same C dq as the form in robotmpc.models.two_link, and solves B ddq = rhs with numpy.
    """
    q1, q2, dq1, dq2 = x
    c2, s2 = np.cos(q2), np.sin(q2)
    B = np.array([[p.b1 + p.b2 * c2, p.b3 + p.b4 * c2], [p.b3 + p.b4 * c2, p.b5]])
    C = -p.c1 * s2 * np.array([[0.0, 2 * dq1 + dq2], [-dq1, 0.0]])
    g = np.array([p.g1 * np.cos(q1) + p.g2 * np.cos(q1 + q2), p.g2 * np.cos(q1 + q2)])
    ddq = np.linalg.solve(B, u - C @ np.array([dq1, dq2]) - g)
    return np.array([dq1, dq2, ddq[0], ddq[1]])


def reference_zero_order(
    p: ArmParameters, x0: NDArray[np.float64], u: NDArray[np.float64], h: float, t0: float = 0.0
) -> NDArray[np.float64]:
    """States at the switch grid from DOP853 at rtol = atol = 1e-12, restarting per interval."""
    xs = [np.asarray(x0, dtype=float)]
    for k, uk in enumerate(u):
        span = (t0 + k * h, t0 + (k + 1) * h)
        sol = solve_ivp(
            lambda _t, x, uk=uk: numpy_rhs(p, x, uk), span, xs[-1], method="DOP853", rtol=1e-12, atol=1e-12
        )
        assert sol.success
        xs.append(sol.y[:, -1])
    return np.array(xs)


def input_sequence(n: int, seed: int = 3) -> NDArray[np.float64]:
    """n seeded torques in [-400, 400] N m, shape (n, 2)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-400.0, 400.0, size=(n, 2))


@pytest.fixture(scope="module")
def ocp_solution() -> OcpResult:
    """The report's fixed-time problem (tf = 3 s, N = 30, RK4 transcription)."""
    result = OcpSolver(FixedTimeProblem()).solve()
    return result.raise_for_status()


# -- integration against an independent oracle -------------------------------------------------


def test_zero_order_matches_independent_dop853() -> None:
    u = input_sequence(12)
    trajectory = Plant(BENCHMARK).simulate(X0, u, 0.1)
    reference = reference_zero_order(BENCHMARK, X0, u, 0.1)
    assert trajectory.success
    np.testing.assert_allclose(trajectory.x, reference, rtol=0, atol=1e-7)


def test_mismatched_parameters_are_the_plants_own() -> None:
    params = ArmParameters.mismatched()
    u = input_sequence(5)
    trajectory = Plant(params).simulate(X0, u, 0.1)
    np.testing.assert_allclose(trajectory.x, reference_zero_order(params, X0, u, 0.1), atol=1e-7)
    other = Plant(BENCHMARK).simulate(X0, u, 0.1)
    assert np.abs(other.x - trajectory.x).max() > 1e-3


def test_dense_output_matches_oracle_between_switches() -> None:
    u = input_sequence(3)
    trajectory = Plant(BENCHMARK).simulate(X0, u, 0.1, samples_per_interval=4)
    fine = reference_zero_order(BENCHMARK, X0, np.repeat(u, 4, axis=0), 0.025)
    np.testing.assert_allclose(trajectory.x_dense, fine, atol=1e-7)


@pytest.mark.parametrize("method", ["Radau", "BDF"])
def test_implicit_methods_use_the_casadi_jacobian(method: str) -> None:
    u = input_sequence(3)
    trajectory = Plant(BENCHMARK, method=method, rtol=1e-9, atol=1e-9).simulate(X0, u, 0.1)
    assert trajectory.success
    assert trajectory.njev > 0
    np.testing.assert_allclose(trajectory.x, reference_zero_order(BENCHMARK, X0, u, 0.1), atol=1e-5)


def test_method_may_be_an_ode_solver_class() -> None:
    u = input_sequence(4)
    trajectory = Plant(BENCHMARK, method=DOP853).simulate(X0, u, 0.1)
    np.testing.assert_allclose(trajectory.x, reference_zero_order(BENCHMARK, X0, u, 0.1), atol=1e-7)


def test_state_derivative_and_jacobian_match_numpy_model() -> None:
    plant = Plant(BENCHMARK)
    rng = np.random.default_rng(11)
    for _ in range(5):
        x = rng.uniform(-3.0, 3.0, 4)
        u = rng.uniform(-500.0, 500.0, 2)
        np.testing.assert_allclose(
            plant.state_derivative(x, u), numpy_rhs(BENCHMARK, x, u), rtol=1e-12, atol=1e-10
        )
        eps = 1e-6
        fd = np.column_stack(
            [
                (numpy_rhs(BENCHMARK, x + eps * e, u) - numpy_rhs(BENCHMARK, x - eps * e, u)) / (2 * eps)
                for e in np.eye(4)
            ]
        )
        np.testing.assert_allclose(plant.jacobian(x, u), fd, rtol=1e-6, atol=1e-6)


# -- the report's figure 9 ---------------------------------------------------------------------


def test_figure9_zero_order_hold_reproduces_ocp_and_linear_does_not(ocp_solution: OcpResult) -> None:
    r = ocp_solution
    h = float(r.t[1] - r.t[0])
    zoh = Plant(BENCHMARK).simulate(r.x[0], r.u, h, t0=float(r.t[0]))
    linear = Plant(BENCHMARK, hold=InputHold.LINEAR).simulate(r.x[0], r.u, h, t0=float(r.t[0]))
    assert zoh.success and linear.success
    np.testing.assert_allclose(zoh.t, r.t, atol=1e-12)
    zoh_error = float(np.abs(zoh.x - r.x).max())
    linear_error = float(np.abs(linear.x - r.x).max())
    # The OCP's RK4 (one step per 0.1 s interval) vs the plant's exact ZOH solution.
    assert zoh_error < 5e-2
    assert linear_error >= 5 * zoh_error
    assert linear_error > 0.1


# -- input hold semantics ----------------------------------------------------------------------


def test_linear_hold_equals_zero_order_for_constant_input() -> None:
    u = np.tile([300.0, -100.0], (6, 1))
    zoh = Plant(BENCHMARK).simulate(X0, u, 0.1)
    linear = Plant(BENCHMARK, hold=InputHold.LINEAR).simulate(X0, u, 0.1)
    np.testing.assert_allclose(linear.x, zoh.x, atol=1e-8)


def test_linear_hold_interpolates_interval_start_values() -> None:
    u = input_sequence(5)
    h, t0 = 0.1, 0.4
    # One integration across the kinks of u(t), as the report did; RK45's error estimate is
    # poor at a kink (about 2e-7 at the default 1e-10), so this semantic check runs tighter.
    plant = Plant(BENCHMARK, hold=InputHold.LINEAR, rtol=1e-12, atol=1e-12)
    trajectory = plant.simulate(X0, u, h, t0=t0)
    starts = t0 + h * np.arange(5)

    def u_of_t(t: float) -> NDArray[np.float64]:  # np.interp holds the last value beyond starts[-1]
        return np.array([np.interp(t, starts, u[:, i]) for i in range(2)])

    reference = [X0]
    for k in range(5):  # restart at every kink: smooth pieces
        sol = solve_ivp(
            lambda t, x: numpy_rhs(BENCHMARK, x, u_of_t(t)),
            (t0 + k * h, t0 + (k + 1) * h),
            reference[-1],
            method="DOP853",
            rtol=1e-13,
            atol=1e-13,
        )
        reference.append(sol.y[:, -1])
    np.testing.assert_allclose(trajectory.x, np.array(reference), rtol=0, atol=1e-9)


def test_trajectory_layout() -> None:
    u = input_sequence(4)
    trajectory = Plant(BENCHMARK).simulate(X0, u, 0.25, t0=1.0, samples_per_interval=5)
    np.testing.assert_allclose(trajectory.t, 1.0 + 0.25 * np.arange(5), rtol=0, atol=1e-15)
    assert trajectory.x.shape == (5, 4)
    assert trajectory.t_dense.shape == (21,)
    assert trajectory.x_dense.shape == (21, 4)
    np.testing.assert_array_equal(trajectory.x_dense[::5], trajectory.x)
    np.testing.assert_array_equal(trajectory.t_dense[::5], trajectory.t)
    np.testing.assert_array_equal(trajectory.x[0], X0)
    np.testing.assert_array_equal(trajectory.u_applied, u)
    np.testing.assert_array_equal(trajectory.x_final, trajectory.x[-1])
    assert trajectory.hold is InputHold.ZERO_ORDER
    assert trajectory.nfev > 0
    assert trajectory.raise_for_status() is trajectory


def test_plant_is_a_frozen_record() -> None:
    plant = Plant(BENCHMARK)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plant.rtol = 1e-3  # type: ignore[misc]
    linear = dataclasses.replace(plant, hold=InputHold.LINEAR)
    assert linear.hold is InputHold.LINEAR
    assert linear != plant
    assert dataclasses.replace(linear, hold=InputHold.ZERO_ORDER) == plant


# -- disturbance -------------------------------------------------------------------------------


def test_disturbance_is_reproducible_by_seed() -> None:
    plant = Plant(BENCHMARK, disturbance=TorqueDisturbance((20.0, 10.0)))
    u = input_sequence(5)
    first = plant.simulate(X0, u, 0.1, rng=42)
    again = plant.simulate(X0, u, 0.1, rng=np.random.default_rng(42))
    other = plant.simulate(X0, u, 0.1, rng=43)
    np.testing.assert_array_equal(first.x, again.x)
    np.testing.assert_array_equal(first.u_applied, again.u_applied)
    assert np.abs(first.x - other.x).max() > 1e-6
    assert not np.array_equal(first.u_applied, other.u_applied)
    # The disturbance is one draw per interval, added to that interval's input.
    offsets = first.u_applied - u
    expected = TorqueDisturbance((20.0, 10.0)).sample(5, np.random.default_rng(42))
    np.testing.assert_allclose(offsets, expected, rtol=0, atol=1e-12)


def test_zero_disturbance_equals_none() -> None:
    u = input_sequence(5)
    clean = Plant(BENCHMARK).simulate(X0, u, 0.1)
    for hold in InputHold:
        zero = Plant(BENCHMARK, disturbance=TorqueDisturbance(0.0), hold=hold).simulate(X0, u, 0.1, rng=5)
        none = Plant(BENCHMARK, hold=hold).simulate(X0, u, 0.1, rng=5)
        np.testing.assert_array_equal(zero.u_applied, u)
        np.testing.assert_array_equal(zero.x, none.x)
    np.testing.assert_array_equal(
        Plant(BENCHMARK, disturbance=TorqueDisturbance(0.0)).simulate(X0, u, 0.1).x, clean.x
    )


def test_disturbance_statistics() -> None:
    offsets = TorqueDisturbance((2.0, 5.0)).sample(20000, np.random.default_rng(0))
    assert offsets.shape == (20000, 2)
    np.testing.assert_allclose(offsets.std(axis=0), [2.0, 5.0], rtol=0.03)
    assert np.all(np.abs(offsets.mean(axis=0)) < 5 * np.array([2.0, 5.0]) / np.sqrt(20000))
    # A scalar std is kept as given and fits any input count; a sequence fixes the count.
    assert TorqueDisturbance(3.0).std == 3.0 and TorqueDisturbance(3.0).size is None
    np.testing.assert_array_equal(TorqueDisturbance(3.0).std_for(2), [3.0, 3.0])
    assert TorqueDisturbance([2.0, 5.0]).std == (2.0, 5.0) and TorqueDisturbance([2.0, 5.0]).size == 2
    assert TorqueDisturbance(3.0).sample(7, np.random.default_rng(0), nu=3).shape == (7, 3)
    # The scalar and the broadcast sequence draw the same offsets.
    np.testing.assert_array_equal(
        TorqueDisturbance(3.0).sample(4, np.random.default_rng(1), nu=2),
        TorqueDisturbance((3.0, 3.0)).sample(4, np.random.default_rng(1)),
    )


def test_generator_advances_between_calls() -> None:
    plant = Plant(BENCHMARK, disturbance=TorqueDisturbance(10.0))
    rng = np.random.default_rng(1)
    u = np.zeros((1, 2))
    first = plant.simulate(X0, u, 0.1, rng=rng)
    second = plant.simulate(X0, u, 0.1, rng=rng)
    assert not np.array_equal(first.u_applied, second.u_applied)


# -- failure is data ---------------------------------------------------------------------------


@pytest.mark.parametrize("hold", list(InputHold))
def test_failed_integration_is_reported_not_raised(hold: InputHold) -> None:
    x_huge = np.array([0.0, 0.0, 1e160, 1e160])  # C(q, dq) dq overflows: the step size collapses
    with np.errstate(all="ignore"):
        trajectory = Plant(BENCHMARK, hold=hold).simulate(x_huge, np.zeros((3, 2)), 0.1)
    assert not trajectory.success
    assert "failed" in trajectory.message
    np.testing.assert_array_equal(trajectory.x[0], x_huge)
    assert np.all(np.isnan(trajectory.x[1:]))
    assert trajectory.t.shape == (4,)
    assert trajectory.x_dense.shape == (trajectory.t_dense.shape[0], 4)
    with pytest.raises(SolveFailedError, match="failed"):
        trajectory.raise_for_status()


# -- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"x0": np.zeros(7)}, r"`x0` must have shape \(4,\), got \(7,\)"),
        ({"x0": [0.0, np.nan, 0.0, 0.0]}, r"components of `x0` must be finite"),
        ({"x0": "abc"}, r"`x0` must be an array of numbers"),
        ({"u": np.zeros(2)}, r"`u` must have shape \(n, 2\), got \(2,\)"),
        ({"u": np.zeros((3, 3))}, r"`u` must have shape \(n, 2\), got \(3, 3\)"),
        ({"u": np.zeros((0, 2))}, r"`u` must have shape \(n, 2\) with n >= 1"),
        ({"u": [[0.0, np.inf]]}, r"components of `u` must be finite"),
        ({"h": 0.0}, r"`h` must be a finite number > 0, got 0.0"),
        ({"h": -0.1}, r"`h` must be a finite number > 0"),
        ({"h": float("nan")}, r"`h` must be a finite number > 0"),
        ({"h": True}, r"`h` must be a number > 0"),
        ({"t0": float("inf")}, r"`t0` must be finite"),
        ({"samples_per_interval": 0}, r"`samples_per_interval` must be an integer >= 1"),
        ({"samples_per_interval": 2.5}, r"`samples_per_interval` must be an integer >= 1"),
        ({"rng": "seed"}, r"`rng` must be a numpy Generator, an integer seed or None"),
        ({"rng": -1}, r"`rng` is not a valid seed"),
    ],
)
def test_simulate_rejects_bad_input(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"x0": X0, "u": np.zeros((2, 2)), "h": 0.1}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        Plant(BENCHMARK).simulate(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (
            {"model": "benchmark"},
            r"`model` must be a model \(TwoLinkArm, OdeModel, ...\) or ArmParameters, got str",
        ),
        ({"rtol": 0.0}, r"`rtol` must be a finite number > 0"),
        ({"rtol": 1e-16}, r"`rtol` must be >= .* \(solve_ivp's floor\)"),
        ({"atol": -1.0}, r"`atol` must be a finite number > 0"),
        ({"atol": "tight"}, r"`atol` must be a number > 0"),
        ({"method": "RK54"}, r"`method` must be one of .*; did you mean `RK45`\?"),
        ({"method": int}, r"`method` must be a solve_ivp method name or an OdeSolver subclass"),
        ({"disturbance": 5.0}, r"`disturbance` must be a TorqueDisturbance or None, got float"),
        (
            {"disturbance": TorqueDisturbance((1.0, 2.0, 3.0))},
            r"`disturbance.std` has 3 values, one per input, but the model has 2 inputs",
        ),
        ({"hold": "linear"}, r"`hold` must be an InputHold, got 'linear'"),
    ],
)
def test_plant_rejects_bad_options(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"model": BENCHMARK}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        Plant(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("std", "match"),
    [
        (-1.0, r"`std` must be >= 0"),
        ((1.0, float("nan")), r"components of `std` must be finite"),
        ((), r"`std` must be a number or a non-empty sequence of numbers, got shape \(0,\)"),
        (
            ((1.0, 2.0), (3.0, 4.0)),
            r"`std` must be a number or a non-empty sequence of numbers, got shape \(2, 2\)",
        ),
        ("big", r"`std` must be a number or a sequence of numbers"),
        (True, r"`std` must be a number or a sequence of numbers"),
    ],
)
def test_disturbance_rejects_bad_std(std: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TorqueDisturbance(std)  # type: ignore[arg-type]


def test_numeric_model_rejects_bad_shapes() -> None:
    with pytest.raises(ConfigError, match=r"`x` must have shape \(4,\), got \(3,\)"):
        Plant(BENCHMARK).state_derivative(np.zeros(3), np.zeros(2))
    with pytest.raises(ConfigError, match=r"`u` must have shape \(2,\), got \(1, 2\)"):
        Plant(BENCHMARK).jacobian(np.zeros(4), np.zeros((1, 2)))


# -- a model of another dimension ---------------------------------------------------------------

OMEGA, DECAY = 2.0, 0.7


def linear_model() -> OdeModel:
    """Three states, one input: an undamped oscillator and a first-order lag, both driven by u.

    dx1 = x2, dx2 = -omega^2 x1 + u, dx3 = -lambda x3 + u.
    """
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    xdot = ca.vertcat(x[1], -(OMEGA**2) * x[0] + u[0], -DECAY * x[2] + u[0])
    return OdeModel.from_expression(x, u, xdot, name="oscillator-and-lag", bounds=Bounds.unbounded(3, 1))


def analytic_zero_order(x0: NDArray[np.float64], u: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    """The exact states of ``linear_model`` at the switch grid under a zero-order hold."""
    xs = [np.asarray(x0, dtype=float)]
    c, s = math.cos(OMEGA * h), math.sin(OMEGA * h)
    for (uk,) in u:
        x1, x2, x3 = xs[-1]
        rest = uk / OMEGA**2  # the oscillator's equilibrium under constant u
        decay = math.exp(-DECAY * h)
        xs.append(
            np.array(
                [
                    rest + (x1 - rest) * c + x2 / OMEGA * s,
                    -(x1 - rest) * OMEGA * s + x2 * c,
                    uk / DECAY + (x3 - uk / DECAY) * decay,
                ]
            )
        )
    return np.array(xs)


LINEAR_X0 = np.array([0.3, -0.5, 1.2])
LINEAR_U = np.array([[1.0], [-2.0], [0.5], [3.0], [0.0], [-1.0]])


@pytest.mark.parametrize(
    ("method", "atol"),
    [("RK45", 1e-8), ("Radau", 1e-7), (CompiledRK4(max_step=1e-3, compile=False), 1e-10)],
    ids=["RK45", "Radau", "compiled-RK4"],
)
def test_plant_of_a_three_state_model_matches_the_analytic_solution(method: object, atol: float) -> None:
    plant = Plant(linear_model(), method=method)  # type: ignore[arg-type]
    assert (plant.nx, plant.nu) == (3, 1)
    trajectory = plant.simulate(LINEAR_X0, LINEAR_U, 0.25, samples_per_interval=5)
    assert trajectory.success
    assert trajectory.x.shape == (7, 3) and trajectory.x_dense.shape == (31, 3)
    assert trajectory.u_applied.shape == (6, 1)
    np.testing.assert_allclose(
        trajectory.x, analytic_zero_order(LINEAR_X0, LINEAR_U, 0.25), rtol=0, atol=atol
    )
    # The dense output between the switches is the same exact solution on the finer grid.
    fine = analytic_zero_order(LINEAR_X0, np.repeat(LINEAR_U, 5, axis=0), 0.05)
    np.testing.assert_allclose(trajectory.x_dense, fine, rtol=0, atol=atol)


def test_three_state_plant_numeric_model_is_the_linear_system() -> None:
    plant = Plant(linear_model())
    a = np.array([[0.0, 1.0, 0.0], [-(OMEGA**2), 0.0, 0.0], [0.0, 0.0, -DECAY]])
    b = np.array([1.0, 1.0])
    x, u = np.array([0.1, 0.2, 0.3]), np.array([0.4])
    np.testing.assert_allclose(
        plant.state_derivative(x, u), a @ x + np.array([0.0, b[0], b[1]]) * u[0], rtol=1e-15
    )
    np.testing.assert_allclose(plant.jacobian(x, u), a, rtol=0, atol=0)


def test_three_state_plant_disturbance_has_one_value_per_input() -> None:
    model = linear_model()
    plant = Plant(model, disturbance=TorqueDisturbance(0.5))  # a scalar fits any input count
    trajectory = plant.simulate(LINEAR_X0, LINEAR_U, 0.25, rng=3)
    offsets = trajectory.u_applied - LINEAR_U
    np.testing.assert_allclose(
        offsets, TorqueDisturbance(0.5).sample(6, np.random.default_rng(3), nu=1), atol=0
    )
    # The exact solution under the disturbed inputs: the disturbance acts as an input offset.
    np.testing.assert_allclose(
        trajectory.x, analytic_zero_order(LINEAR_X0, trajectory.u_applied, 0.25), atol=1e-8
    )
    np.testing.assert_array_equal(
        Plant(model, disturbance=TorqueDisturbance([0.5]))
        .simulate(LINEAR_X0, LINEAR_U, 0.25, rng=3)
        .u_applied,
        trajectory.u_applied,
    )
    with pytest.raises(
        ConfigError, match=r"`disturbance.std` has 2 values, one per input, but the model has 1 input"
    ):
        Plant(model, disturbance=TorqueDisturbance((1.0, 1.0)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"x0": np.zeros(4)}, r"`x0` must have shape \(3,\), got \(4,\)"),
        ({"u": np.zeros((2, 2))}, r"`u` must have shape \(n, 1\), got \(2, 2\)"),
        ({"u": np.zeros(2)}, r"`u` must have shape \(n, 1\), got \(2,\)"),
    ],
)
def test_three_state_plant_rejects_wrong_lengths(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {"x0": LINEAR_X0, "u": LINEAR_U, "h": 0.1}
    args.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        Plant(linear_model()).simulate(**args)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`x` must have shape \(3,\), got \(4,\)"):
        Plant(linear_model()).state_derivative(np.zeros(4), np.zeros(1))
    with pytest.raises(ConfigError, match=r"`u` must have shape \(1,\), got \(2,\)"):
        Plant(linear_model()).jacobian(np.zeros(3), np.zeros(2))


def test_plant_takes_a_model_or_parameters() -> None:
    from robotmpc.models import arm_model

    assert Plant(BENCHMARK).model == arm_model(BENCHMARK)
    assert Plant(BENCHMARK) == Plant(arm_model(BENCHMARK))
    assert (Plant(BENCHMARK).nx, Plant(BENCHMARK).nu) == (4, 2)
