"""``RobotArm``: a ``Chain`` as a robotmpc model, x = [q, dq] (nx = 2 dof), u = joint forces.

The forward dynamics are the articulated-body algorithm in CasADi SX; the URDF's position,
velocity and effort limits are the default bounds. An arm equals, hashes and pickles as its
chain and options; the CasADi functions are built on first use.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_vector
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import BodyInertia, Chain
from robotmpc.models.arms.dynamics import ArmDynamics
from robotmpc.models.base import batched_call
from robotmpc.models.bounds import Bounds

__all__ = ["RobotArm", "ode_and_jacobian"]


def _spd_inverse(matrix: Any) -> Any:
    """The inverse of a symmetric positive definite SX matrix (n, n) by an unrolled Cholesky
    factorisation M = L L' (no pivoting: a mass matrix is positive definite)."""
    n = matrix.size1()
    lower: list[list[Any]] = [[None] * n for _ in range(n)]
    for j in range(n):
        diagonal = matrix[j, j] - sum((lower[j][k] ** 2 for k in range(j)), ca.SX(0))
        lower[j][j] = ca.sqrt(diagonal)
        for i in range(j + 1, n):
            off = matrix[i, j] - sum((lower[i][k] * lower[j][k] for k in range(j)), ca.SX(0))
            lower[i][j] = off / lower[j][j]
    # L^-1 by forward substitution, then M^-1 = L^-T L^-1.
    inv_lower: list[list[Any]] = [[ca.SX(0)] * n for _ in range(n)]
    for j in range(n):
        inv_lower[j][j] = 1 / lower[j][j]
        for i in range(j + 1, n):
            total = sum((lower[i][k] * inv_lower[k][j] for k in range(j, i)), ca.SX(0))
            inv_lower[i][j] = -total / lower[i][i]
    li = ca.vertcat(*[ca.horzcat(*row) for row in inv_lower])
    return ca.mtimes(li.T, li)


def ode_and_jacobian(
    dynamics: ArmDynamics, x: Any, u: Any, compensation: Callable[[Any], Any] | None = None
) -> tuple[Any, Any]:
    """xdot = [dq, ddq] (2 dof,) and d xdot / d(x, u) (2 dof, 3 dof) of ``dynamics`` at the
    SX symbols x (2 dof,) and u (dof,), by the inverse dynamics (``RobotArm.ode_jacobian``);
    ``compensation`` q -> the torque the robot adds to u itself (its gravity compensation)."""
    n = dynamics.dof
    q, dq = x[:n], x[n:]
    zero = ca.SX.zeros(n)
    added = ca.SX.zeros(n) if compensation is None else compensation(q)
    inverse_mass = _spd_inverse(dynamics.crba(q))
    ddq = ca.mtimes(inverse_mass, u + added - dynamics.rnea(q, dq, zero))
    # RNEA (less the compensation) differentiated at a fixed acceleration symbol, then
    # evaluated at ddq.
    a = ca.SX.sym("a", n)
    tau_x = ca.substitute(ca.jacobian(dynamics.rnea(q, dq, a) - added, x), a, ddq)
    rows = ca.horzcat(-ca.mtimes(inverse_mass, tau_x), inverse_mass)
    top = ca.horzcat(ca.SX.zeros(n, n), ca.SX.eye(n), ca.SX.zeros(n, n))
    return ca.vertcat(dq, ddq), ca.densify(ca.vertcat(top, rows))


@dataclass(frozen=True)
class RobotArm:
    """A fixed-base arm of ``chain.dof`` joints.

    ``home``: the rest pose used as the default start (dof,), rad or m; ``target``: the
    default target pose (dof,) or None; ``damping``: include the file's viscous joint damping
    in the dynamics; ``label``: what reports call the arm (default the chain's name).

    ``compensation``: the chain whose gravity the robot compensates itself, as the torque
    interface of an arm such as Franka's adds g(q) of its nominal model to every command
    (``gravity_compensated()``); the input u is then the torque on top of it, and a payload
    the robot is not told of (``with_payload``) stays uncompensated. None: u is the joint
    torque itself.
    """

    chain: Chain
    home: tuple[float, ...]
    target: tuple[float, ...] | None = None
    damping: bool = False
    label: str = ""
    compensation: Chain | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.chain, Chain):
            raise ConfigError(f"`chain` must be a Chain, got {type(self.chain).__name__}")
        if self.compensation is not None and not (
            isinstance(self.compensation, Chain) and self.compensation.dof == self.chain.dof
        ):
            raise ConfigError(f"`compensation` must be a Chain of the arm's {self.chain.dof} joints or None")
        if not isinstance(self.damping, bool):
            raise ConfigError(f"`damping` must be true or false, got {self.damping!r}")
        object.__setattr__(self, "home", finite_vector(self.home, self.chain.dof, "home"))
        if self.target is not None:
            object.__setattr__(self, "target", finite_vector(self.target, self.chain.dof, "target"))

    def __getstate__(self) -> dict[str, Any]:
        return {
            k: v
            for k, v in self.__dict__.items()
            if k in ("chain", "home", "target", "damping", "label", "compensation")
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # -- the Model protocol --------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.label or self.chain.name

    @property
    def nq(self) -> int:
        return self.chain.dof

    @property
    def nx(self) -> int:
        return 2 * self.chain.dof

    @property
    def nu(self) -> int:
        return self.chain.dof

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.chain.joints)

    @property
    def x_names(self) -> tuple[str, ...]:
        return tuple(f"q:{n}" for n in self.joint_names) + tuple(f"dq:{n}" for n in self.joint_names)

    @property
    def u_names(self) -> tuple[str, ...]:
        return tuple(f"tau:{n}" for n in self.joint_names)

    @property
    def x_units(self) -> tuple[str, ...]:
        units = tuple(j.unit for j in self.chain.joints)
        return units + tuple(f"{u}/s" for u in units)

    @property
    def u_units(self) -> tuple[str, ...]:
        return tuple(j.effort_unit for j in self.chain.joints)

    @functools.cached_property
    def bounds(self) -> Bounds:
        """The file's limits: |u| <= effort, lower <= q <= upper, |dq| <= velocity."""
        joints = self.chain.joints
        effort = tuple(j.effort for j in joints)
        velocity = tuple(j.velocity for j in joints)
        return Bounds(
            u_min=tuple(-e for e in effort),
            u_max=effort,
            x_min=tuple(j.lower for j in joints) + tuple(-v for v in velocity),
            x_max=tuple(j.upper for j in joints) + velocity,
        )

    @property
    def default_start(self) -> tuple[float, ...]:
        return tuple(self.home) + (0.0,) * self.nq

    @property
    def default_target(self) -> tuple[float, ...] | None:
        return None if self.target is None else tuple(self.target) + (0.0,) * self.nq

    @functools.cached_property
    def dynamics(self) -> ArmDynamics:
        return ArmDynamics(self.chain, damping=self.damping)

    def compensation_torque(self, q: Any) -> Any:
        """The torque the robot adds to the command itself, g(q) of ``compensation`` (SX, (dof,);
        zero without compensation)."""
        if self.compensation is None:
            return ca.SX.zeros(self.nq)
        zero = ca.SX.zeros(self.nq)
        return ArmDynamics(self.compensation).rnea(q, zero, zero)

    @property
    def _fully_compensated(self) -> bool:
        return self.compensation is not None and self.compensation == self.chain

    @functools.cached_property
    def _motion_dynamics(self) -> ArmDynamics:
        """The dynamics the input drives: without gravity when the robot compensates all of it
        (the same accelerations, fewer operations)."""
        if self._fully_compensated:
            return ArmDynamics(replace(self.chain, gravity=(0.0, 0.0, 0.0)), damping=self.damping)
        return self.dynamics

    def _added(self) -> Callable[[Any], Any] | None:
        """The compensation as ``ode_and_jacobian`` takes it (None when it needs none)."""
        return None if self.compensation is None or self._fully_compensated else self.compensation_torque

    @functools.cached_property
    def ode(self) -> ca.Function:
        """(x[2 dof], u[dof]) -> dx/dt = [dq, ddq], ddq by the articulated-body algorithm."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        q, dq = x[: self.nq], x[self.nq :]
        added = self._added()
        torque = u if added is None else u + added(q)
        ddq = self._motion_dynamics.aba(q, dq, torque)
        return ca.Function("f", [x, u], [ca.vertcat(dq, ddq)], ["x", "u"], ["xdot"])

    @functools.cached_property
    def ode_jacobian(self) -> ca.Function:
        """(x[2 dof], u[dof]) -> (xdot (2 dof,), d xdot / d(x, u) (2 dof, 3 dof)), by the
        inverse dynamics instead of differentiating the articulated-body algorithm.

        With M(q) the mass matrix and b(q, dq) = RNEA(q, dq, 0), ddq = M^-1 (u - b), and
        since RNEA(q, dq, ddq(q, dq, u)) = u for all (q, dq, u), d ddq / d(q, dq) =
        -M^-1 d RNEA / d(q, dq) at that ddq and d ddq / du = M^-1 (Carpentier and Mansard's
        identity). M^-1 comes from a symbolic Cholesky factorisation. For the Panda this is
        about 17,000 SX instructions against 46,000 for the Jacobian of the ABA expression;
        xdot agrees with ``ode`` to rounding.
        """
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        xdot, jac = ode_and_jacobian(self._motion_dynamics, x, u, self._added())
        return ca.Function("f_jac", [x, u], [xdot, jac], ["x", "u"], ["xdot", "jac"], {"cse": True})

    @functools.cached_property
    def inverse(self) -> ca.Function:
        """(x[2 dof], ddq[dof]) -> u[dof], the recursive Newton-Euler algorithm."""
        x, ddq = ca.SX.sym("x", self.nx), ca.SX.sym("ddq", self.nq)
        q = x[: self.nq]
        tau = self.dynamics.rnea(q, x[self.nq :], ddq) - self.compensation_torque(q)
        return ca.Function("inverse_dynamics", [x, ddq], [tau], ["x", "ddq"], ["u"])

    @functools.cached_property
    def mass(self) -> ca.Function:
        """q[dof] -> M(q) (dof, dof), kg m^2 / kg."""
        q = ca.SX.sym("q", self.nq)
        return ca.Function("M", [q], [self.dynamics.crba(q)], ["q"], ["M"])

    @functools.cached_property
    def gravity(self) -> ca.Function:
        """q[dof] -> the input that holds the arm at rest at q (dof,): g(q), less what the
        robot compensates itself."""
        q = ca.SX.sym("q", self.nq)
        zero = ca.SX.zeros(self.nq)
        held = self.dynamics.rnea(q, zero, zero) - self.compensation_torque(q)
        return ca.Function("g", [q], [held], ["q"], ["g"])

    @functools.cached_property
    def bias(self) -> ca.Function:
        """(q, dq) -> C(q, dq) dq + g(q) (+ damping dq when switched on), less the robot's own
        compensation, (dof,)."""
        q, dq = ca.SX.sym("q", self.nq), ca.SX.sym("dq", self.nq)
        zero = ca.SX.zeros(self.nq)
        bias = self.dynamics.rnea(q, dq, zero) - self.compensation_torque(q)
        return ca.Function("b", [q, dq], [bias], ["q", "dq"], ["b"])

    @functools.lru_cache(maxsize=32)  # noqa: B019 - arms are immutable and few
    def frame_function(self, frame: str) -> ca.Function:
        """q[dof] -> (position (3,), rotation (3, 3)) of ``frame`` in the base frame, m."""
        q = ca.SX.sym("q", self.nq)
        rotation, position = self.dynamics.frame_pose(q, frame)
        return ca.Function(f"pose_{frame}", [q], [position, rotation], ["q"], ["p", "R"])

    @property
    def frame_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.chain.frames)

    @property
    def tip(self) -> str:
        return self.chain.tip

    @property
    def tip_arm(self) -> RobotArm:
        """The arm whose tip results report: this one."""
        return self

    def tip_error(self, q: ArrayLike, q_target: ArrayLike) -> float:
        """|p_tip(q) - p_tip(q_target)|, m."""
        return float(np.linalg.norm(self.frame_position(q) - self.frame_position(q_target)))

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Numeric dx/dt for x (nx,) or (n, nx) and u (nu,) or (n, nu)."""
        return batched_call(self.ode, x, u)

    def equilibrium_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """The gravity forces g(q) for a state at rest; ConfigError for a moving state."""
        state = np.asarray(finite_vector(x, self.nx, "x"))
        if np.any(state[self.nq :] != 0.0):
            raise ConfigError(f"the arm is at rest only with dq = 0, got dq = {state[self.nq :].tolist()}")
        return np.asarray(self.gravity(state[: self.nq]), dtype=float).ravel()

    def guide_expression(self, x: Any) -> None:
        """A general arm offers no guiding constraints."""
        return None

    # -- numbers and variants ------------------------------------------------------------
    def frame_position(self, q: ArrayLike, frame: str | None = None) -> NDArray[np.float64]:
        """Position (3,) of ``frame`` (default the tip) at joint positions q (dof,), m."""
        p, _ = self.frame_function(frame or self.tip)(finite_vector(q, self.nq, "q"))
        return np.asarray(p, dtype=float).ravel()

    def joint_positions(self, q: ArrayLike) -> NDArray[np.float64]:
        """Base origin, every joint frame's origin and the tip, shape (dof + 2, 3), m: the
        points a drawing joins by links."""
        qv = np.asarray(finite_vector(q, self.nq, "q"))
        origins = np.asarray(self._origins(qv), dtype=float).T
        return np.vstack([np.zeros(3), origins, self.frame_position(qv)])

    @functools.cached_property
    def _origins(self) -> ca.Function:
        q = ca.SX.sym("q", self.nq)
        return ca.Function("origins", [q], [ca.horzcat(*[p for _, p in self.dynamics.joint_poses(q)])])

    def with_payload(
        self,
        mass: float,
        com: ArrayLike = (0.0, 0.0, 0.0),
        inertia: ArrayLike | None = None,
        frame: str | None = None,
    ) -> RobotArm:
        """The arm carrying a payload of ``mass`` kg at ``com`` (3,, m, in the tip frame or
        ``frame``), with rotational inertia ``inertia`` (3x3 about its centre, kg m^2;
        default: a point mass)."""
        if not (isinstance(mass, (int, float)) and math.isfinite(mass) and mass >= 0):
            raise ConfigError(f"payload mass must be a finite number >= 0 kg, got {mass!r}")
        centre = finite_vector(com, 3, "payload com")
        rot = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float).reshape(3, 3)
        load = BodyInertia.of(float(mass), np.asarray(centre), rot)
        # The robot is not told of the load: its compensation stays the chain it had.
        return replace(self, chain=self.chain.with_tip_load(load, frame), label=f"{self.name}+{mass:g}kg")

    def gravity_compensated(self) -> RobotArm:
        """The arm as a torque-controlled robot drives it: it adds g(q) of its own chain to
        every command (``compensation``), so u = 0 holds it at rest anywhere."""
        if self.compensation is not None:
            return self
        return replace(self, compensation=self.chain, label=f"{self.name} (gravity-compensated)")
