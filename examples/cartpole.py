"""The cart-pole as a user model (``OdeModel``), and its swing-up in fixed and in minimum time.

Run: python examples/cartpole.py
"""

from __future__ import annotations

import math
import time

import casadi as ca

from robotmpc import ExactTerminal, FixedTimeProblem, MinimumTimeProblem, OcpSolver
from robotmpc.models import Bounds, OdeModel

__all__ = [
    "CART_MASS",
    "F_MAX",
    "GRAVITY",
    "POLE_LENGTH",
    "POLE_MASS",
    "P_MAX",
    "cartpole",
]

CART_MASS = 1.0
"""Cart mass M in kg."""
POLE_MASS = 0.2
"""Pole mass m in kg (a uniform rod)."""
POLE_LENGTH = 0.5
"""Full length L of the pole in m; its centre of mass lies at L/2 from the pivot."""
GRAVITY = 9.81
"""Gravitational acceleration g in m/s^2."""
F_MAX = 10.0
"""Bound on the force on the cart, |F| <= F_MAX, in N."""
P_MAX = 0.4
"""Bound on the cart position, |p| <= P_MAX, in m."""


def cartpole() -> OdeModel:
    r"""The cart-pole: a cart on a horizontal rail, pushed by a force F, carrying a pole on a
    frictionless pivot.

    State x = [p, theta, dp, dtheta] (m, rad, m/s, rad/s), theta = 0 with the pole hanging
    down, positive counter-clockwise; input u = [F] (N) on the cart, along p.
    Cart mass M = 1 kg; the pole is a uniform rod of mass m = 0.2 kg and full length
    L = 0.5 m, its centre of mass at lc = L/2 = 0.25 m from the pivot, its inertia about
    the centre of mass J = m L^2 / 12, about the pivot I = m lc^2 + J = m L^2 / 3; g = 9.81.

    Lagrangian. The pole's centre of mass is at (p + lc sin theta, -lc cos theta), so

        T = 1/2 (M + m) dp^2 + m lc cos(theta) dp dtheta + 1/2 I dtheta^2,
        V = -m g lc cos(theta),

    and d/dt dL/d(dq) - dL/dq = [F, 0] for q = [p, theta] gives

        (M + m) ddp + m lc cos(theta) ddtheta - m lc sin(theta) dtheta^2 = F,
        m lc cos(theta) ddp + I ddtheta + m g lc sin(theta) = 0,

    i.e. M(q) ddq = b with M(q) = [[M + m, m lc c], [m lc c, I]] (c = cos theta, s = sin
    theta) and b = [F + m lc s dtheta^2, -m g lc s]. With det = (M + m) I - (m lc c)^2 > 0,

        ddp     = (I (F + m lc s dtheta^2) + m^2 lc^2 g s c) / det,
        ddtheta = -(m lc c (F + m lc s dtheta^2) + (M + m) m g lc s) / det.

    Bounds: |F| <= 10 N, |p| <= 0.4 m (velocities free). Task: from hanging down at rest at
    p = 0 to upright at rest (theta = pi) at p = 0.
    """
    big_m, m, lc = CART_MASS, POLE_MASS, POLE_LENGTH / 2
    inertia = m * lc**2 + m * POLE_LENGTH**2 / 12
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 1)
    theta, dp, dtheta = x[1], x[2], x[3]
    s, c = ca.sin(theta), ca.cos(theta)
    det = (big_m + m) * inertia - (m * lc * c) ** 2
    b1 = u[0] + m * lc * s * dtheta**2
    ddp = (inertia * b1 + m**2 * lc**2 * GRAVITY * s * c) / det
    ddtheta = -(m * lc * c * b1 + (big_m + m) * m * GRAVITY * lc * s) / det
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(dp, dtheta, ddp, ddtheta),
        name="cartpole",
        x_names=("p", "theta", "dp", "dtheta"),
        u_names=("F",),
        x_units=("m", "rad", "m/s", "rad/s"),
        u_units=("N",),
        bounds=Bounds.symmetric(u_max=(F_MAX,), x_max=(P_MAX, math.inf, math.inf, math.inf)),
        nq=2,
        default_start=(0.0, 0.0, 0.0, 0.0),
        default_target=(0.0, math.pi, 0.0, 0.0),
    )


def main() -> None:
    model = cartpole()
    fixed = FixedTimeProblem(model=model, tf=2.5, N=50, R=(1.0,), terminal=ExactTerminal())
    started = time.perf_counter()
    result = OcpSolver(fixed).solve().raise_for_status()
    print(
        f"fixed time tf = {fixed.tf:g} s, N = {fixed.N}: cost {result.cost:.6g} N^2 s, "
        f"max |F| = {abs(result.u).max():.3g} N, max |p| = {abs(result.x[:, 0]).max():.3g} m, "
        f"{result.iterations} iterations, {time.perf_counter() - started:.2f} s"
    )
    minimum = MinimumTimeProblem(model=model, N=50, R=(0.0,), tf_guess=2.0, tf_min=0.5, tf_max=5.0)
    started = time.perf_counter()
    fastest = OcpSolver(minimum).solve().raise_for_status()
    print(
        f"minimum time, N = {minimum.N}: tf = {fastest.tf:.6g} s, "
        f"{fastest.iterations} iterations, {time.perf_counter() - started:.2f} s"
    )


if __name__ == "__main__":
    main()
