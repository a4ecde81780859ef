"""Physics that any correct arm model obeys, checked without a reference implementation.

- energy: with tau = 0 and no damping, T + V (T = dq' M dq / 2, V = -sum_i m_i g . c_i with
  the centres of mass c_i from ``ArmDynamics.joint_poses`` and the chain's bodies) is constant
  along a fine RK4 trajectory;
- power: dE/dt = dq . tau (minus dq' D dq with damping), exactly, from the CasADi graph;
- derivatives: the Jacobians of ``RobotArm.ode`` equal central finite differences.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from arm_references import HANDMADE_MJCF, mapped, random_states, relative_error
from robotmpc.models.arms import ARMS, RobotArm, load_arm


@pytest.fixture(scope="module")
def handmade_arm(tmp_path_factory: pytest.TempPathFactory) -> RobotArm:
    """A three-joint MJCF arm (hinge, slide, hinge on general axes, armature, damping)."""
    path = tmp_path_factory.mktemp("physics") / "handmade.xml"
    path.write_text(HANDMADE_MJCF)
    return load_arm(str(path), damping=True)


def energy_function(arm: RobotArm) -> ca.Function:
    """x[2 dof] -> (E, T): total and kinetic energy, J. V = -sum_i m_i g . c_i, c_i the centre
    of mass of body i in the base frame."""
    x = ca.SX.sym("x", arm.nx)
    q, dq = x[: arm.nq], x[arm.nq :]
    kinetic = 0.5 * dq.T @ arm.mass(q) @ dq
    gravity = ca.DM(arm.chain.gravity)
    potential = 0
    for (rotation, origin), joint in zip(arm.dynamics.joint_poses(q), arm.chain.joints, strict=True):
        centre = origin + rotation @ ca.DM(joint.body.com)
        potential -= joint.body.mass * gravity.T @ centre
    return ca.Function("energy", [x], [kinetic + potential, kinetic])


def rk4_trajectory(arm: RobotArm, x0: np.ndarray, step: float, count: int) -> np.ndarray:
    """``count`` classical RK4 steps of ``step`` s from x0 with tau = 0: (count + 1, nx)."""
    x = ca.MX.sym("x", arm.nx)
    u = ca.DM.zeros(arm.nu)
    k1 = arm.ode(x, u)
    k2 = arm.ode(x + step / 2 * k1, u)
    k3 = arm.ode(x + step / 2 * k2, u)
    k4 = arm.ode(x + step * k3, u)
    rk4 = ca.Function("rk4", [x], [x + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    later = np.asarray(rk4.mapaccum(count)(x0)).T
    return np.vstack([x0, later])


@pytest.mark.parametrize("name", ["double_pendulum", "ur5", "panda"])
def test_energy_is_conserved_without_damping_or_torque(name: str) -> None:
    """1 s of free motion from a pose away from rest: the drift of T + V, relative to the
    largest kinetic energy reached (the energy the arm exchanges), stays below 1e-6."""
    arm = load_arm(name)
    start = random_states(arm, 1, seed=20)
    x0 = np.hstack([start.q[0], start.dq[0]])
    trajectory = rk4_trajectory(arm, x0, step=5e-4, count=2000)
    total, kinetic = (a.ravel() for a in mapped(energy_function(arm), trajectory))
    assert kinetic.max() > 10 * kinetic[0] + 1e-3  # the arm fell: energy was exchanged
    drift = np.max(np.abs(total - total[0])) / kinetic.max()
    assert drift < 1e-6


def _power_error(arm: RobotArm, seed: int) -> tuple[float, float]:
    """(error, size) of dE/dt - (dq . tau - dq' D dq), dE/dt = dE/dx . f(x, tau), at 50
    random states."""
    x, u = ca.SX.sym("x", arm.nx), ca.SX.sym("u", arm.nu)
    (energy, _) = energy_function(arm)(x)
    rate = ca.jacobian(energy, x) @ arm.ode(x, u)
    dq = x[arm.nq :]
    damping = ca.DM(arm.dynamics.damping)
    supplied = dq.T @ u - dq.T @ (damping * dq)
    power = ca.Function("power", [x, u], [rate, supplied])
    states = random_states(arm, 50, seed)
    rate_values, supplied_values = mapped(power, states.x, states.tau)
    size = float(np.max(np.abs(supplied_values)))
    return relative_error(rate_values, supplied_values), size


@pytest.mark.parametrize("name", list(ARMS))
def test_power_balance(name: str) -> None:
    """dE/dt = dq . tau: the model neither creates nor destroys energy beyond the input."""
    error, size = _power_error(load_arm(name), seed=21)
    assert size > 1.0
    assert error < 1e-9


@pytest.mark.parametrize("name", ["xarm7", "z1", "double_pendulum"])
def test_power_balance_with_damping(name: str) -> None:
    """With damping, dE/dt = dq . tau - dq' D dq."""
    arm = load_arm(name, damping=True)
    assert float(ca.mmax(arm.dynamics.damping)) > 0
    error, _ = _power_error(arm, seed=22)
    assert error < 1e-9


def test_power_balance_mjcf_with_armature_and_damping(handmade_arm: RobotArm) -> None:
    """Armature is rotor inertia: the mass matrix (hence T) includes it, so the balance holds."""
    assert any(j.armature > 0 for j in handmade_arm.chain.joints)
    error, _ = _power_error(handmade_arm, seed=23)
    assert error < 1e-9


def _finite_difference_jacobians(
    arm: RobotArm, x: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of ``arm.ode`` in x and u, steps 1e-5 max(1, |value|), evaluated
    in one mapped call: (nx, nx) and (nx, nu)."""
    z = np.concatenate([x, u])
    steps = 1e-5 * np.maximum(1.0, np.abs(z))
    shifts = np.diag(steps)
    points = np.vstack([z + shifts, z - shifts])
    (values,) = mapped(arm.ode, points[:, : arm.nx], points[:, arm.nx :])
    n = z.size
    jacobian = ((values[:n] - values[n:]) / (2 * steps[:, None])).T
    return jacobian[:, : arm.nx], jacobian[:, arm.nx :]


@pytest.mark.parametrize("name", list(ARMS))
def test_ode_jacobians_match_finite_differences(name: str) -> None:
    arm = load_arm(name, damping=True)
    x, u = ca.SX.sym("x", arm.nx), ca.SX.sym("u", arm.nu)
    f = arm.ode(x, u)
    jacobians = ca.Function("ode_jacobians", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    states = random_states(arm, 5, seed=24)
    for xi, ui in zip(states.x, states.tau, strict=True):
        dx, du = (np.asarray(a) for a in jacobians(xi, ui))
        fd_x, fd_u = _finite_difference_jacobians(arm, xi, ui)
        assert relative_error(dx, fd_x) < 1e-6
        assert relative_error(du, fd_u) < 1e-6
        # independent facts: d(dq)/d(dq) = I, d(ddq)/du = M^-1
        np.testing.assert_array_equal(dx[: arm.nq, arm.nq :], np.eye(arm.nq))
        mass = np.asarray(arm.mass(xi[: arm.nq]))
        assert relative_error(du[arm.nq :] @ mass, np.eye(arm.nq)) < 1e-9


def test_inverse_undoes_forward_dynamics(handmade_arm: RobotArm) -> None:
    """rnea(q, dq, aba(q, dq, tau)) = tau for every arm, damping on (the MJCF arm too)."""
    for name, arm in [(n, load_arm(n, damping=True)) for n in ARMS] + [("handmade", handmade_arm)]:
        states = random_states(arm, 50, seed=25)
        (xdot,) = mapped(arm.ode, states.x, states.tau)
        (tau,) = mapped(arm.inverse, states.x, xdot[:, arm.nq :])
        assert max(relative_error(a, b) for a, b in zip(tau, states.tau, strict=True)) < 1e-9, name
