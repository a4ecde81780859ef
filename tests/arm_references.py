"""Independent references for the arm tests: Pinocchio and MuJoCo built from the URDF (or
MJCF) text a ``RobotArm`` was read from, seeded random states, and a batched evaluator.

Every reference answers in the arm's joint order, matched by joint name (never assumed), and
in the arm's base frame. Imported by ``tests/test_arms_*.py`` and
``benchmarks/arm_reference_table.py``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import mujoco
import numpy as np
import pinocchio as pin

from robotmpc.models.arms import RobotArm

GRAVITY = np.array([0.0, 0.0, -9.81])
MUJOCO_COMPILER = '<compiler discardvisual="true" fusestatic="false" balanceinertia="false"/>'

# An MJCF with joint anchors off the body origins, a slide joint and a hinge on general axes,
# rotated bodies (euler and quat), a jointless body merged into its parent, armature, damping
# and a site.
HANDMADE_MJCF = """
<mujoco model="handmade">
  <compiler angle="radian"/>
  <worldbody>
    <body name="upper" pos="0.1 -0.05 0.5" euler="0.3 -0.2 0.5">
      <joint name="shoulder" type="hinge" axis="0 1 0" pos="0 0.02 0.05" range="-2 2"
             damping="0.4" armature="0.02"/>
      <inertial pos="0.2 0.01 0" quat="0.9 0.1 -0.2 0.3" mass="1.5" diaginertia="0.01 0.02 0.015"/>
      <body name="slider" pos="0.4 0 0" quat="0.9 0.1 0.3 0.2">
        <joint name="extend" type="slide" axis="1 0.2 0" range="-0.1 0.3" damping="2.0" armature="0.1"/>
        <inertial pos="0.05 0 0.02" mass="0.8" fullinertia="0.004 0.005 0.006 0.0005 -0.0003 0.0002"/>
        <body name="bracket" pos="0.1 0 0.02" euler="0.2 0 0.1">
          <inertial pos="0.01 0 0" mass="0.3" diaginertia="0.001 0.001 0.001"/>
          <body name="hand" pos="0.1 0.05 0" euler="0 0.4 0">
            <joint name="wrist" axis="0.3 0 1" pos="0.02 -0.01 0.03" damping="0.1"/>
            <inertial pos="0.05 0.01 -0.01" mass="0.5" diaginertia="0.002 0.003 0.001"/>
            <site name="tool" pos="0.1 0 0" euler="0.1 0.2 0.3"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def relative_error(ours: Any, reference: Any) -> float:
    """max |ours - reference| / max(1, max |reference|): the error relative to the size of the
    quantity (absolute where the quantity is below 1)."""
    a, b = np.asarray(ours, dtype=float), np.asarray(reference, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def worst_error(ours: Any, reference: Any) -> float:
    """The largest ``relative_error`` over the states along the first axis (each state is
    scaled by its own reference)."""
    return max(relative_error(a, b) for a, b in zip(ours, reference, strict=True))


@dataclass(frozen=True)
class States:
    """``count`` states of an arm: q, dq, tau and accelerations ddq, each (count, dof), in
    rad or m, /s, N m or N, /s^2."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    ddq: np.ndarray

    @property
    def x(self) -> np.ndarray:
        return np.hstack([self.q, self.dq])

    def __len__(self) -> int:
        return self.q.shape[0]


def random_states(arm: RobotArm, count: int, seed: int) -> States:
    """q uniform within each joint's limits (uniform in [-pi, pi] where a side is unlimited),
    dq uniform in [-2, 2] rad/s (0.2 m/s for prismatic joints), tau uniform within
    +-min(effort, 50), ddq uniform in [-5, 5] rad/s^2 (0.5 m/s^2)."""
    rng = np.random.default_rng(seed)
    joints = arm.chain.joints
    low = np.array([j.lower if math.isfinite(j.lower) else -math.pi for j in joints])
    high = np.array([j.upper if math.isfinite(j.upper) else math.pi for j in joints])
    speed = np.array([2.0 if j.kind == "revolute" else 0.2 for j in joints])
    effort = np.array([min(j.effort, 50.0) for j in joints])
    shape = (count, arm.nq)
    return States(
        rng.uniform(low, high, shape),
        rng.uniform(-1.0, 1.0, shape) * speed,
        rng.uniform(-1.0, 1.0, shape) * effort,
        rng.uniform(-1.0, 1.0, shape) * 2.5 * speed,
    )


def mapped(function: ca.Function, *inputs: np.ndarray) -> list[np.ndarray]:
    """``function`` at every row of the (n, k) ``inputs`` in one mapped call: one array per
    output, (n, rows) for a column output and (n, rows, cols) for a matrix."""
    n = np.asarray(inputs[0]).shape[0]
    outputs = function.map(n)(*[np.asarray(a, dtype=float).T for a in inputs])
    outputs = outputs if isinstance(outputs, tuple) else (outputs,)
    result = []
    for k, out in enumerate(outputs):
        rows, cols = function.size_out(k)
        stacked = np.asarray(out).reshape(rows, n, cols).transpose(1, 0, 2)
        result.append(stacked[:, :, 0] if cols == 1 else stacked)
    return result


def base_link(arm: RobotArm) -> str:
    """The link the chain starts from: its first frame, fixed to the base at the identity."""
    first = arm.chain.frames[0]
    assert first.body == -1 and np.allclose(first.placement.matrix, np.eye(4))
    return first.name


# -- Pinocchio ------------------------------------------------------------------------------
@dataclass
class PinocchioArm:
    """A Pinocchio model of an arm's moving joints (the others locked), with gravity and frame
    poses expressed in the arm's base frame."""

    model: Any
    data: Any
    q_address: list[tuple[int, int]]  # (idx_q, nq) of each of the arm's joints
    v_index: np.ndarray  # idx_v of each of the arm's joints
    base: Any  # the arm's base frame in Pinocchio's world, pin.SE3
    frames: dict[str, int]  # chain frames that Pinocchio has as BODY frames -> frame id

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector for the arm's q (continuous joints: cos, sin)."""
        out = np.zeros(self.model.nq)
        for value, (start, size) in zip(q, self.q_address, strict=True):
            out[start : start + size] = [value] if size == 1 else [math.cos(value), math.sin(value)]
        return out

    def velocity(self, dq: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nv)
        out[self.v_index] = dq
        return out

    def aba(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        args = (self.configuration(q), self.velocity(dq), self.velocity(tau))
        return np.array(pin.aba(self.model, self.data, *args))[self.v_index]

    def rnea(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        args = (self.configuration(q), self.velocity(dq), self.velocity(ddq))
        return np.array(pin.rnea(self.model, self.data, *args))[self.v_index]

    def crba(self, q: np.ndarray) -> np.ndarray:
        """The mass matrix, Pinocchio's upper triangle symmetrised."""
        upper = np.triu(np.array(pin.crba(self.model, self.data, self.configuration(q))))
        full = upper + np.triu(upper, 1).T
        return full[np.ix_(self.v_index, self.v_index)]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        g = pin.computeGeneralizedGravity(self.model, self.data, self.configuration(q))
        return np.array(g)[self.v_index]

    def frame_poses(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every BODY frame that the chain has: (position (3,), rotation (3, 3)) in the base."""
        pin.framesForwardKinematics(self.model, self.data, self.configuration(q))
        out = {}
        for name, fid in self.frames.items():
            pose = self.base.actInv(self.data.oMf[fid])
            out[name] = (np.array(pose.translation), np.array(pose.rotation))
        return out


def pinocchio_arm(
    arm: RobotArm, *, urdf: str | Path | None = None, locked: Mapping[str, float] | None = None
) -> PinocchioArm:
    """Pinocchio's model of ``urdf`` (default the arm's source file) with every joint that is
    not one of the arm's locked at 0 (or at ``locked[name]``), gravity (0, 0, -9.81) in the
    arm's base frame."""
    keep, locked = set(arm.joint_names), dict(locked or {})
    text, renamed = _pinocchio_urdf_text(Path(urdf or arm.chain.source), keep)
    full = pin.buildModelFromXML(text)
    lock_ids = [full.getJointId(n) for n in list(full.names)[1:] if n not in keep]
    q_locked = pin.neutral(full)
    for name, value in locked.items():
        joint = full.joints[full.getJointId(renamed.get(name, name))]
        assert joint.nq == 1, f"locking continuous joint {name} at {value} is not supported here"
        q_locked[joint.idx_q] = value
    model = pin.buildReducedModel(full, lock_ids, q_locked) if lock_ids else full
    ids = [model.getJointId(n) for n in arm.joint_names]
    assert all(0 < i < model.njoints for i in ids), "a joint of the arm is not in Pinocchio's model"
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    base = data.oMf[model.getFrameId(base_link(arm), pin.FrameType.BODY)].copy()
    model.gravity.linear = base.rotation @ np.array(arm.chain.gravity)
    frames = {
        name: model.getFrameId(name, pin.FrameType.BODY)
        for name in arm.frame_names
        if model.existFrame(name, pin.FrameType.BODY)
    }
    return PinocchioArm(
        model,
        model.createData(),
        [(model.joints[i].idx_q, model.joints[i].nq) for i in ids],
        np.array([model.joints[i].idx_v for i in ids]),
        base,
        frames,
    )


def _pinocchio_urdf_text(path: Path, keep: set[str]) -> tuple[str, dict[str, str]]:
    """The URDF text with each joint to lock that shares its name with a link renamed
    (Pinocchio's buildReducedModel cannot tell a FIXED_JOINT frame from a BODY frame of the
    same name, as so100's `gripper`), and the new names."""
    root = ET.parse(str(path)).getroot()
    links = {link.get("name") for link in root.findall("link")}
    renamed = {}
    for joint in root.findall("joint"):
        name = joint.get("name", "")
        if name in links:
            assert name not in keep, f"joint {name} of the arm has a link's name"
            renamed[name] = f"{name}__joint"
            joint.set("name", renamed[name])
    return ET.tostring(root, encoding="unicode"), renamed


# -- MuJoCo ---------------------------------------------------------------------------------
def mujoco_urdf_text(arm: RobotArm, *, urdf: str | Path | None = None) -> str:
    """The arm's URDF text for MuJoCo: no visual or collision elements (no meshes needed),
    every joint that is not one of the arm's made fixed (held at 0), and a MuJoCo compiler element that
    keeps every link a body and the inertias as given."""
    root = ET.parse(str(urdf or arm.chain.source)).getroot()
    for element in root.findall("mujoco"):
        root.remove(element)
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
    keep = set(arm.joint_names)
    for joint in root.findall("joint"):
        if joint.get("type") != "fixed" and joint.get("name") not in keep:
            joint.set("type", "fixed")
    root.insert(0, ET.fromstring(f"<mujoco>{MUJOCO_COMPILER}</mujoco>"))
    return ET.tostring(root, encoding="unicode")


@dataclass
class MujocoArm:
    """A MuJoCo model of an arm, its limits (constraints) switched off, read in the arm's
    joint order."""

    model: Any
    data: Any
    qpos: np.ndarray  # qpos address of each of the arm's joints
    dof: np.ndarray  # dof address of each of the arm's joints
    bodies: dict[str, int]  # bodies named like chain frames -> body id

    @property
    def joint_names(self) -> tuple[str, ...]:
        """MuJoCo's joints in its own order."""
        m = self.model
        return tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt))

    def forward(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray | None = None) -> None:
        d = self.data
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = 0.0, 0.0, 0.0
        d.qpos[self.qpos], d.qvel[self.dof] = q, dq
        if tau is not None:
            d.qfrc_applied[self.dof] = tau
        mujoco.mj_forward(self.model, d)

    def mass(self, q: np.ndarray) -> np.ndarray:
        self.forward(q, np.zeros_like(q))
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self.dof, self.dof)]

    def bias(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """MuJoCo's qfrc_bias: Coriolis, centrifugal and gravity forces (no passive forces)."""
        self.forward(q, dq)
        return np.array(self.data.qfrc_bias)[self.dof]

    def acceleration(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qacc with qfrc_applied = tau after mj_forward (passive forces included)."""
        self.forward(q, dq, tau)
        return np.array(self.data.qacc)[self.dof]

    def body_poses(self, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """xpos (3,) and xmat (3, 3) of every body named like a chain frame."""
        self.forward(q, np.zeros_like(q))
        d = self.data
        return {n: (np.array(d.xpos[b]), np.array(d.xmat[b]).reshape(3, 3)) for n, b in self.bodies.items()}


def mujoco_arm(
    arm: RobotArm, *, damping: bool = False, xml: str | None = None, path: str | Path | None = None
) -> MujocoArm:
    """MuJoCo's model of the arm: from ``path`` (an MJCF file), from ``xml`` text, or from the
    arm's URDF (``mujoco_urdf_text``). Constraints (joint limits, friction loss) are disabled;
    without ``damping`` the joints' viscous damping is set to 0."""
    if path is not None:
        model = mujoco.MjModel.from_xml_path(str(path))
    else:
        model = mujoco.MjModel.from_xml_string(xml or mujoco_urdf_text(arm))
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    model.dof_frictionloss[:] = 0.0
    if not damping:
        model.dof_damping[:] = 0.0
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in arm.joint_names]
    assert min(ids) >= 0 and model.njnt == arm.nq, "MuJoCo's joints are not the arm's"
    names = set(arm.frame_names)
    bodies = {
        name: b
        for b in range(1, model.nbody)
        if (name := mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)) in names
    }
    return MujocoArm(
        model,
        mujoco.MjData(model),
        np.array([model.jnt_qposadr[j] for j in ids]),
        np.array([model.jnt_dofadr[j] for j in ids]),
        bodies,
    )


# -- the arm's own numbers --------------------------------------------------------------------
@dataclass(frozen=True)
class OurNumbers:
    """The arm's dynamics at ``States``: ddq = aba(q, dq, tau) (n, dof), M (n, dof, dof),
    g (n, dof) and bias (n, dof)."""

    ddq: np.ndarray
    mass: np.ndarray
    gravity: np.ndarray
    bias: np.ndarray


def our_numbers(arm: RobotArm, states: States) -> OurNumbers:
    """ode accelerations, mass matrix, gravity and bias at every state, mapped."""
    (xdot,) = mapped(arm.ode, states.x, states.tau)
    (mass,) = mapped(arm.mass, states.q)
    (gravity,) = mapped(arm.gravity, states.q)
    (bias,) = mapped(arm.bias, states.q, states.dq)
    return OurNumbers(xdot[:, arm.nq :], mass, gravity, bias)


def our_frame_poses(
    arm: RobotArm, names: list[str], q: np.ndarray
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``frame_function`` of each name at every row of q: name -> (p (n, 3), R (n, 3, 3))."""
    out = {}
    for name in names:
        p, r = mapped(arm.frame_function(name), q)
        out[name] = (p, r)
    return out


# -- MJCF files -------------------------------------------------------------------------------
def _numbers(values: Any) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def exact_mjcf(model: Any) -> str:
    """An MJCF text of ``model``'s bodies, inertials and hinge or slide joints, every number
    written in full precision (MuJoCo's own writer keeps 6 significant digits)."""
    root = ET.Element("mujoco", model="exact")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", gravity=_numbers(model.opt.gravity))
    elements = {0: ET.SubElement(root, "worldbody")}
    kinds = {int(mujoco.mjtJoint.mjJNT_HINGE): "hinge", int(mujoco.mjtJoint.mjJNT_SLIDE): "slide"}
    for b in range(1, model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        body = ET.SubElement(
            elements[int(model.body_parentid[b])],
            "body",
            name=name,
            pos=_numbers(model.body_pos[b]),
            quat=_numbers(model.body_quat[b]),
        )
        elements[b] = body
        ET.SubElement(
            body,
            "inertial",
            pos=_numbers(model.body_ipos[b]),
            quat=_numbers(model.body_iquat[b]),
            mass=_numbers(model.body_mass[b]),
            diaginertia=_numbers(model.body_inertia[b]),
        )
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            dof = model.jnt_dofadr[j]
            joint = ET.SubElement(
                body,
                "joint",
                name=mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j),
                type=kinds[int(model.jnt_type[j])],
                pos=_numbers(model.jnt_pos[j]),
                axis=_numbers(model.jnt_axis[j]),
                damping=_numbers(model.dof_damping[dof]),
                armature=_numbers(model.dof_armature[dof]),
            )
            if model.jnt_limited[j]:
                joint.set("range", _numbers(model.jnt_range[j]))
    return ET.tostring(root, encoding="unicode")
