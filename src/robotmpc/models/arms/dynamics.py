"""Rigid-body dynamics of a ``Chain`` as CasADi expressions (Featherstone's spatial algebra).

Spatial vectors are 6x1 in [angular; linear] order. ``rnea`` is the recursive Newton-Euler
inverse dynamics, ``crba`` the composite-rigid-body mass matrix, ``aba`` the articulated-body
forward dynamics; all take and return SX (or MX) column vectors of length ``dof``. Viscous
damping (when switched on) and armature act at each joint: tau = M ddq + b + armature ddq +
damping dq.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from robotmpc.models.arms.chain import PRISMATIC, Chain, ChainJoint, skew

__all__ = ["ArmDynamics"]

Sym = Any  # ca.SX or ca.MX


def _skew(v: Sym) -> Sym:
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def _axis_rotation(axis: tuple[float, float, float], angle: Sym) -> Sym:
    """Rotation by ``angle`` about the unit ``axis`` (exact entries for a coordinate axis)."""
    c, s = ca.cos(angle), ca.sin(angle)
    a = np.asarray(axis, dtype=float)
    nonzero = np.flatnonzero(a)
    if len(nonzero) == 1 and abs(abs(a[nonzero[0]]) - 1.0) < 1e-15:
        k, sign = int(nonzero[0]), float(np.sign(a[nonzero[0]]))
        i, j = (k + 1) % 3, (k + 2) % 3
        out = ca.SX(3, 3) if isinstance(angle, ca.SX) else ca.MX(3, 3)
        out[k, k] = 1
        out[i, i], out[j, j] = c, c
        out[i, j], out[j, i] = -sign * s, sign * s
        return out
    cross = skew(a)
    return ca.DM.eye(3) + s * ca.DM(cross) + (1 - c) * ca.DM(cross @ cross)


@dataclass
class _Transform:
    """Featherstone's Plücker transform from the parent frame to a joint frame: ``rotation``
    (the joint frame's axes in parent coordinates, 3x3) and ``origin`` (its origin there)."""

    rotation: Sym
    origin: Sym

    def motion(self, m: Sym) -> Sym:
        """A motion vector from parent to joint coordinates."""
        w, v = m[:3], m[3:]
        et = self.rotation.T
        return ca.vertcat(et @ w, et @ (v - ca.cross(self.origin, w)))

    def force_to_parent(self, f: Sym) -> Sym:
        """A force vector from joint to parent coordinates (X^T f)."""
        n, lin = self.rotation @ f[:3], self.rotation @ f[3:]
        return ca.vertcat(n + ca.cross(self.origin, lin), lin)

    def matrix(self) -> Sym:
        """The 6x6 motion transform."""
        et = self.rotation.T
        # a prismatic joint's rotation is a constant DM: the symbol type comes from either part
        symbolic_mx = isinstance(self.rotation, ca.MX) or isinstance(self.origin, ca.MX)
        zero = ca.MX(3, 3) if symbolic_mx else ca.SX(3, 3)
        return ca.vertcat(ca.horzcat(et, zero), ca.horzcat(-et @ _skew(self.origin), et))


def _motion_cross(v: Sym, m: Sym) -> Sym:
    w, lin = v[:3], v[3:]
    return ca.vertcat(ca.cross(w, m[:3]), ca.cross(w, m[3:]) + ca.cross(lin, m[:3]))


def _force_cross(v: Sym, f: Sym) -> Sym:
    w, lin = v[:3], v[3:]
    return ca.vertcat(ca.cross(w, f[:3]) + ca.cross(lin, f[3:]), ca.cross(w, f[3:]))


def _like(q: Sym, value: ca.DM) -> Sym:
    return ca.SX(value) if isinstance(q, ca.SX) else ca.MX(value)


def _motion_subspace(joint: ChainJoint) -> ca.DM:
    axis = list(joint.axis)
    return ca.DM([0.0, 0.0, 0.0, *axis] if joint.kind == PRISMATIC else [*axis, 0.0, 0.0, 0.0])


class ArmDynamics:
    """The dynamics of ``chain`` as expressions; ``damping`` switches the joints' viscous
    damping in (N m s/rad or N s/m, from the file). ``extra_inertia`` maps a joint's index to
    a 6x6 spatial inertia (in its frame, possibly symbolic: a payload whose mass and centre
    are parameters) added to the body it carries."""

    def __init__(self, chain: Chain, *, damping: bool = False, extra_inertia: dict[int, Sym] | None = None):
        self.chain = chain
        self.dof = chain.dof
        self.subspaces = [_motion_subspace(j) for j in chain.joints]
        self.inertias: list[Sym] = [ca.DM(j.body.spatial) for j in chain.joints]
        for body, inertia in (extra_inertia or {}).items():
            self.inertias[body] = self.inertias[body] + inertia
        self.damping = ca.DM([j.damping if damping else 0.0 for j in chain.joints])
        self.armature = ca.DM([j.armature for j in chain.joints])
        self.base_acceleration = ca.DM([0.0, 0.0, 0.0, *(-np.asarray(chain.gravity))])

    def transforms(self, q: Sym) -> list[_Transform]:
        """The parent-to-joint transforms at joint positions q (dof,)."""
        out = []
        for i, joint in enumerate(self.chain.joints):
            rotation = ca.DM(np.array(joint.placement.rotation))
            origin = ca.DM(np.array(joint.placement.translation))
            if joint.kind == PRISMATIC:
                origin = origin + rotation @ ca.DM(joint.axis) * q[i]
            else:
                rotation = rotation @ _axis_rotation(joint.axis, q[i])
            out.append(_Transform(rotation, origin))
        return out

    def _velocities(self, q: Sym, dq: Sym, transforms: list[_Transform]) -> list[Sym]:
        velocities: list[Sym] = []
        for i, joint in enumerate(self.chain.joints):
            through = self.subspaces[i] * dq[i]
            velocities.append(
                through if joint.parent < 0 else transforms[i].motion(velocities[joint.parent]) + through
            )
        return velocities

    def rnea(self, q: Sym, dq: Sym, ddq: Sym) -> Sym:
        """Joint forces tau (dof,) that give accelerations ddq at (q, dq), gravity included."""
        transforms = self.transforms(q)
        velocities = self._velocities(q, dq, transforms)
        forces: list[Sym] = []
        accelerations: list[Sym] = []
        for i, joint in enumerate(self.chain.joints):
            parent = self.base_acceleration if joint.parent < 0 else accelerations[joint.parent]
            s, v = self.subspaces[i], velocities[i]
            a = transforms[i].motion(parent) + s * ddq[i] + _motion_cross(v, s * dq[i])
            accelerations.append(a)
            forces.append(self.inertias[i] @ a + _force_cross(v, self.inertias[i] @ v))
        tau: list[Any] = [None] * self.dof
        for i in reversed(range(self.dof)):
            joint = self.chain.joints[i]
            tau[i] = self.subspaces[i].T @ forces[i] + self.armature[i] * ddq[i] + self.damping[i] * dq[i]
            if joint.parent >= 0:
                forces[joint.parent] = forces[joint.parent] + transforms[i].force_to_parent(forces[i])
        return ca.vertcat(*tau)

    def crba(self, q: Sym) -> Sym:
        """The joint-space mass matrix M(q), (dof, dof), armature included."""
        transforms = self.transforms(q)
        composite = [_like(q, inertia) for inertia in self.inertias]
        for i in reversed(range(self.dof)):
            parent = self.chain.joints[i].parent
            if parent >= 0:
                x = transforms[i].matrix()
                composite[parent] = composite[parent] + x.T @ composite[i] @ x
        rows: list[list[Any]] = [[None] * self.dof for _ in range(self.dof)]
        for i in range(self.dof):
            force = composite[i] @ self.subspaces[i]
            rows[i][i] = self.subspaces[i].T @ force + self.armature[i]
            j = i
            while self.chain.joints[j].parent >= 0:
                force = transforms[j].force_to_parent(force)
                j = self.chain.joints[j].parent
                rows[i][j] = rows[j][i] = self.subspaces[j].T @ force
        zero: Any = ca.SX(1, 1) if isinstance(q, ca.SX) else ca.MX(1, 1)
        filled: list[Any] = [[zero if e is None else e for e in row] for row in rows]
        return ca.vertcat(*[ca.horzcat(*row) for row in filled])

    def aba(self, q: Sym, dq: Sym, tau: Sym) -> Sym:
        """Joint accelerations ddq (dof,) under joint forces tau at (q, dq)."""
        transforms = self.transforms(q)
        velocities = self._velocities(q, dq, transforms)
        chain = self.chain.joints
        bias = [_motion_cross(velocities[i], self.subspaces[i] * dq[i]) for i in range(self.dof)]
        articulated = [_like(q, self.inertias[i]) for i in range(self.dof)]
        pressure = [_force_cross(velocities[i], self.inertias[i] @ velocities[i]) for i in range(self.dof)]
        handles: list[Any] = [None] * self.dof
        pivots: list[Any] = [None] * self.dof
        efforts: list[Any] = [None] * self.dof
        for i in reversed(range(self.dof)):
            s = self.subspaces[i]
            handles[i] = articulated[i] @ s
            pivots[i] = s.T @ handles[i] + self.armature[i]
            efforts[i] = tau[i] - s.T @ pressure[i] - self.damping[i] * dq[i]
            parent = chain[i].parent
            if parent >= 0:
                reduced = articulated[i] - handles[i] @ handles[i].T / pivots[i]
                passed = pressure[i] + reduced @ bias[i] + handles[i] * (efforts[i] / pivots[i])
                x = transforms[i].matrix()
                articulated[parent] = articulated[parent] + x.T @ reduced @ x
                pressure[parent] = pressure[parent] + transforms[i].force_to_parent(passed)
        accelerations: list[Any] = []
        ddq: list[Any] = [None] * self.dof
        for i in range(self.dof):
            above = self.base_acceleration if chain[i].parent < 0 else accelerations[chain[i].parent]
            a = transforms[i].motion(above) + bias[i]
            ddq[i] = (efforts[i] - handles[i].T @ a) / pivots[i]
            accelerations.append(a + self.subspaces[i] * ddq[i])
        return ca.vertcat(*ddq)

    def joint_poses(self, q: Sym) -> list[tuple[Sym, Sym]]:
        """Every joint frame's (rotation 3x3, position 3x1) in the base frame."""
        poses: list[tuple[Sym, Sym]] = []
        for i, transform in enumerate(self.transforms(q)):
            parent = self.chain.joints[i].parent
            if parent < 0:
                poses.append((transform.rotation, transform.origin))
            else:
                r, p = poses[parent]
                poses.append((r @ transform.rotation, p + r @ transform.origin))
        return poses

    def frame_pose(self, q: Sym, name: str) -> tuple[Sym, Sym]:
        """The named frame's (rotation 3x3, position 3x1) in the base frame."""
        frame = self.chain.frame(name)
        rotation = ca.DM(np.array(frame.placement.rotation))
        offset = ca.DM(np.array(frame.placement.translation))
        if frame.body < 0:
            return rotation, offset
        r, p = self.joint_poses(q)[frame.body]
        return r @ rotation, p + r @ offset
