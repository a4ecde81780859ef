"""A planar three-link arm as a user model (``OdeModel``), derived by CasADi from its Lagrangian:
a rest-to-rest transfer in fixed time, then the same transfer in closed loop by
shrinking-horizon NMPC on the compiled SQP backend, with every link mass 10 % low in the
controller's model and an extended Kalman filter on noisy measurements.

Run: python examples/three_link_arm.py
The same from the command line:
    robotmpc ocp --model examples/three_link_arm.py:three_link_arm --tf 2 --N 30 --R 1
    robotmpc mpc --model examples/three_link_arm.py:mismatched_three_link_arm \
        --plant-model examples/three_link_arm.py:three_link_arm --tf 2 --h 0.1 --delta 0.1 \
        --R 1 --terminal soft --weight 1e5 --estimator ekf --noise-std 0.002,0.002,0.002,0.01,0.01,0.01
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np

from robotmpc import (
    ClosedLoopResult,
    ClosedLoopScenario,
    EstimatorKind,
    ExactTerminal,
    FixedTimeProblem,
    OcpSolver,
    ShrinkingHorizonMpc,
    ShrinkingHorizonSettings,
    SoftTerminal,
    run_scenario,
)
from robotmpc.control.backends import PinnedSqp
from robotmpc.errors import ConfigError
from robotmpc.models import Bounds, OdeModel
from robotmpc.ocp.sqp import SqpOptions

__all__ = [
    "DQ_MAX",
    "EKF_PROCESS_STD",
    "GRAVITY",
    "LENGTHS",
    "MASSES",
    "NOISE_STD",
    "START",
    "TARGET",
    "U_MAX",
    "closed_loop",
    "closed_loop_settings",
    "lagrangian_terms",
    "mismatched_three_link_arm",
    "three_link_arm",
]

MASSES = (1.2, 1.0, 0.8)
"""Link masses in kg (before ``mass_scale``)."""
LENGTHS = (0.5, 0.5, 0.4)
"""Link lengths in m; each link is a uniform rod (centre of mass at mid-length, J = m l^2 / 12)."""
GRAVITY = 9.81
"""Gravitational acceleration in m/s^2, along -y."""
U_MAX = (40.0, 20.0, 8.0)
"""Joint torque limits |u_i| <= U_MAX[i] in N m."""
DQ_MAX = (2.5, 3.0, 4.0)
"""Joint speed limits |dq_i| <= DQ_MAX[i] in rad/s."""
START = (-1.2, 0.6, 0.4)
"""Joint angles (rad) of the default start; the arm rests there (dq = 0)."""
TARGET = (0.8, 0.6, -0.5)
"""Joint angles (rad) of the default target; the arm rests there (dq = 0)."""


def lagrangian_terms(q: Any, dq: Any, masses: tuple[float, float, float]) -> tuple[Any, Any]:
    """Kinetic energy T(q, dq) and potential energy V(q) in J of the arm, as CasADi expressions.

    ``q`` are relative joint angles: link i points at the absolute angle q1 + ... + qi from
    the horizontal x-axis (counter-clockwise), gravity acts along -y, joint 1 is at the origin.
    """
    kinetic: Any = 0
    potential: Any = 0
    joint = ca.vertcat(0, 0)  # position of the link's proximal joint
    absolute: Any = 0
    for i in range(3):
        absolute = absolute + q[i]
        mass, length = masses[i], LENGTHS[i]
        direction = ca.vertcat(ca.cos(absolute), ca.sin(absolute))
        centre = joint + length / 2 * direction
        velocity = ca.jtimes(centre, q, dq)  # d(centre)/dt = d(centre)/dq dq
        spin = ca.jtimes(absolute, q, dq)
        kinetic += 0.5 * mass * ca.dot(velocity, velocity) + 0.5 * (mass * length**2 / 12) * spin**2
        potential += mass * GRAVITY * centre[1]
        joint = joint + length * direction
    return kinetic, potential


def three_link_arm(mass_scale: float = 1.0) -> OdeModel:
    r"""A planar three-link arm in a vertical plane, with three revolute joints and torques.

    State x = [q1, q2, q3, dq1, dq2, dq3] (rad, rad/s; relative angles, q1 from the
    horizontal), input u = [u1, u2, u3] (N m, joint torques). Links are uniform rods of
    masses 1.2, 1.0, 0.8 kg (each times ``mass_scale``) and lengths 0.5, 0.5, 0.4 m,
    inertia m l^2 / 12 about their centres; g = 9.81 m/s^2.

    Dynamics by CasADi from T(q, dq) and V(q) (``lagrangian_terms``): the mass matrix
    M(q) = d^2 T / d dq^2 (``ca.hessian``), the gravity torques G(q) = dV/dq, and the velocity
    terms C(q, dq) dq = d/dq (dT/d dq) dq - dT/dq (``ca.jtimes``), from Lagrange's equations
    d/dt dT/d(dq) - dT/dq + dV/dq = u. Then dx/dt = [dq, M^-1 (u - C dq - G)] (``ca.solve``).

    Bounds: |u| <= (40, 20, 8) N m, |dq| <= (2.5, 3, 4) rad/s, angles free. Task: rest at
    q = (-1.2, 0.6, 0.4) to rest at q = (0.8, 0.6, -0.5) rad; gravity torques are non-zero
    at both, so the target's input is its gravity torque.
    """
    if isinstance(mass_scale, bool) or not isinstance(mass_scale, (int, float)):
        raise ConfigError(f"`mass_scale` must be a number > 0, got {mass_scale!r}")
    if not (math.isfinite(mass_scale) and mass_scale > 0):
        raise ConfigError(f"`mass_scale` must be a finite number > 0, got {mass_scale}")
    masses = (MASSES[0] * mass_scale, MASSES[1] * mass_scale, MASSES[2] * mass_scale)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 3)
    q, dq = x[:3], x[3:]
    kinetic, potential = lagrangian_terms(q, dq, masses)
    mass_matrix, momentum = ca.hessian(kinetic, dq)  # M(q) and dT/d(dq) = M dq
    velocity_terms = ca.jtimes(momentum, q, dq) - ca.gradient(kinetic, q)  # C(q, dq) dq
    gravity = ca.gradient(potential, q)  # G(q)
    ddq = ca.solve(mass_matrix, u - velocity_terms - gravity)
    scale_name = "" if mass_scale == 1.0 else f" (masses x{mass_scale:g})"
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(dq, ddq),
        name=f"three_link_arm{scale_name}",
        x_names=("q1", "q2", "q3", "dq1", "dq2", "dq3"),
        u_names=("u1", "u2", "u3"),
        x_units=("rad",) * 3 + ("rad/s",) * 3,
        u_units=("N m",) * 3,
        bounds=Bounds.arm(u_max=U_MAX, dq_max=DQ_MAX),
        nq=3,
        default_start=(*START, 0.0, 0.0, 0.0),
        default_target=(*TARGET, 0.0, 0.0, 0.0),
    )


def mismatched_three_link_arm() -> OdeModel:
    """The controller's model of the closed-loop example: every link mass 10 % low."""
    return three_link_arm(mass_scale=0.9)


NOISE_STD = (0.002, 0.002, 0.002, 0.01, 0.01, 0.01)
"""The sensor's standard deviation per state (rad, rad/s) in the closed-loop example."""
EKF_PROCESS_STD = 1.0
"""The EKF's model-error intensity (rad/sqrt(s), rad/s/sqrt(s)): large enough to cover the 10 %
mass error (about 1 rad/s^2 of acceleration); with the default 0.05 the filter trusts its
wrong model and its estimate drifts to 6 times the sensor's error."""


def closed_loop_settings(*, delta: float = 0.1, max_sqp_iterations: int = 30) -> ShrinkingHorizonSettings:
    """Shrinking-horizon NMPC of the rest-to-rest task (tf = 2 s, h = 0.1 s) on the compiled SQP.

    The soft terminal weight is 1e5 and R = 1. The exact Hessian of this arm's RK4 map is
    indefinite on parts of the path (the engine then takes Gauss-Newton steps), so the SQP is
    given up to ``max_sqp_iterations`` before it falls back to IPOPT.
    """
    return ShrinkingHorizonSettings(
        model=mismatched_three_link_arm(),
        tf=2.0,
        h=0.1,
        delta=delta,
        R=1.0,
        terminal=SoftTerminal(1e5),
        backend=PinnedSqp(sqp=SqpOptions(max_iter=max_sqp_iterations)),
    )


def closed_loop(
    controller: ShrinkingHorizonMpc | None = None, *, seed: int = 1, noisy: bool = True
) -> ClosedLoopResult:
    """One closed loop on the true arm: EKF on noisy measurements (``noisy``), or the exact state."""
    settings = controller.settings if controller is not None else closed_loop_settings()
    scenario = ClosedLoopScenario(
        settings=settings,
        plant_model=three_link_arm(),
        estimator=EstimatorKind.EKF if noisy else EstimatorKind.EXACT,
        noise_std=NOISE_STD if noisy else 0.0,
        ekf_process_std=EKF_PROCESS_STD,
        seed=seed,
    )
    return run_scenario(scenario, controller)


def main() -> None:
    model = three_link_arm()
    hold = model.equilibrium_input(np.asarray(model.default_target))
    print(f"gravity torque at the target: {np.round(hold, 4).tolist()} N m")
    for N in (30, 60):
        started = time.perf_counter()
        problem = FixedTimeProblem(model=model, tf=2.0, N=N, R=(1.0, 1.0, 1.0), terminal=ExactTerminal())
        result = OcpSolver(problem).solve().raise_for_status()
        print(
            f"fixed time tf = {problem.tf:g} s, N = {N}: cost {result.cost:.6g} N^2 m^2 s, "
            f"{result.iterations} iterations, {time.perf_counter() - started:.2f} s"
        )
    started = time.perf_counter()
    controller = ShrinkingHorizonMpc(closed_loop_settings())
    controller.prebuild()
    print(f"closed loop: controller built in {time.perf_counter() - started:.1f} s (compile included)")
    open_loop = closed_loop(ShrinkingHorizonMpc(closed_loop_settings(delta=2.0)), noisy=False)
    closed = closed_loop(controller)
    by_sqp = sum(step.solver_status.startswith("SQP converged") for step in closed.steps)
    times = closed.solve_times[1:]
    print(
        f"  open loop, masses 10 % low: |q(tf) - q*| max {np.abs(open_loop.terminal_error[:3]).max():.3g} rad"
    )
    print(
        f"  closed loop with EKF: |q(tf) - q*| max {np.abs(closed.terminal_error[:3]).max():.3g} rad, "
        f"|dq(tf)| max {np.abs(closed.terminal_error[3:]).max():.3g} rad/s, {closed.failures} failed steps, "
        f"{by_sqp} of {len(closed.steps)} steps by SQP, median step {np.median(times) * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()
