"""The arms' dynamics against two independent implementations: Pinocchio and MuJoCo.

Both are built from the same URDF text the arm was read from (``tests/arm_references.py``),
joints matched by name, on 100 seeded random states per arm. Every comparison is relative:
max |ours - reference| / max(1, max |reference|), per quantity and per state, below 1e-9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from arm_references import (
    GRAVITY,
    HANDMADE_MJCF,
    MujocoArm,
    OurNumbers,
    PinocchioArm,
    States,
    exact_mjcf,
    mapped,
    mujoco_arm,
    mujoco_urdf_text,
    our_frame_poses,
    our_numbers,
    pinocchio_arm,
    random_states,
    relative_error,
    worst_error,
)
from robotmpc.models.arms import ARMS, RobotArm, load_arm
from robotmpc.models.arms.catalogue import arm_file

TOL = 1e-9  # relative to max(1, |reference|) per quantity and state (see relative_error)
N_STATES = 100
DAMPED_ARMS = ("xarm7", "z1", "double_pendulum")  # their URDFs have <dynamics damping>


@dataclass
class Case:
    """One catalogue arm, its random states, our numbers there and both references."""

    arm: RobotArm
    states: States
    ours: OurNumbers
    pinocchio: PinocchioArm
    mujoco: MujocoArm


@pytest.fixture(scope="module", params=list(ARMS))
def case(request: pytest.FixtureRequest) -> Case:
    arm = load_arm(request.param)
    states = random_states(arm, N_STATES, seed=sum(map(ord, request.param)))
    return Case(arm, states, our_numbers(arm, states), pinocchio_arm(arm), mujoco_arm(arm))


def _frames_error(arm: RobotArm, names: list[str], q: np.ndarray, reference: list[dict]) -> float:
    """The worst relative error of position and rotation over the named frames and states."""
    ours = our_frame_poses(arm, names, q)
    return max(
        max(relative_error(ours[n][0][i], ref[n][0]), relative_error(ours[n][1][i], ref[n][1]))
        for n in names
        for i, ref in enumerate(reference)
    )


def _pinocchio_errors(arm: RobotArm, ref: PinocchioArm, states: States) -> dict[str, float]:
    """aba, rnea, crba, gravity and frames of ``arm`` against ``ref`` at ``states``."""
    ours = our_numbers(arm, states)
    (tau,) = mapped(arm.inverse, states.x, states.ddq)
    rows = list(zip(states.q, states.dq, states.tau, states.ddq, strict=True))
    names = sorted(ref.frames)
    return {
        "aba": worst_error(ours.ddq, [ref.aba(q, dq, u) for q, dq, u, _ in rows]),
        "rnea": worst_error(tau, [ref.rnea(q, dq, a) for q, dq, _, a in rows]),
        "crba": worst_error(ours.mass, [ref.crba(q) for q in states.q]),
        "gravity": worst_error(ours.gravity, [ref.gravity(q) for q in states.q]),
        "frames": _frames_error(arm, names, states.q, [ref.frame_poses(q) for q in states.q]),
    }


# -- Pinocchio ------------------------------------------------------------------------------
def test_forward_dynamics_match_pinocchio_aba(case: Case) -> None:
    s, ref = case.states, case.pinocchio
    expected = [ref.aba(q, dq, u) for q, dq, u in zip(s.q, s.dq, s.tau, strict=True)]
    assert worst_error(case.ours.ddq, expected) < TOL


def test_inverse_dynamics_match_pinocchio_rnea(case: Case) -> None:
    s, ref = case.states, case.pinocchio
    (tau,) = mapped(case.arm.inverse, s.x, s.ddq)
    expected = [ref.rnea(q, dq, a) for q, dq, a in zip(s.q, s.dq, s.ddq, strict=True)]
    assert worst_error(tau, expected) < TOL


def test_mass_matrix_matches_pinocchio_crba(case: Case) -> None:
    expected = [case.pinocchio.crba(q) for q in case.states.q]
    assert worst_error(case.ours.mass, expected) < TOL
    assert all(np.linalg.eigvalsh(m).min() > 0 for m in case.ours.mass)


def test_gravity_matches_pinocchio(case: Case) -> None:
    expected = [case.pinocchio.gravity(q) for q in case.states.q]
    assert worst_error(case.ours.gravity, expected) < TOL


def test_every_frame_matches_pinocchio_body_frames(case: Case) -> None:
    """Every chain frame is a URDF link, so Pinocchio has each as a BODY frame."""
    ref = case.pinocchio
    assert set(ref.frames) == set(case.arm.frame_names)
    reference = [ref.frame_poses(q) for q in case.states.q]
    assert _frames_error(case.arm, sorted(ref.frames), case.states.q, reference) < TOL


def test_continuous_joints_are_cos_sin_in_pinocchio() -> None:
    """kinova's three continuous joints take two coordinates each in Pinocchio (and none of
    ours has limits there): the mapping above handles both kinds."""
    arm = load_arm("kinova")
    ref = pinocchio_arm(arm)
    unlimited = [j for j in arm.chain.joints if math.isinf(j.lower) and math.isinf(j.upper)]
    assert len(unlimited) == 3
    assert ref.model.nq == arm.nq + len(unlimited)
    assert ref.model.nv == arm.nq


# -- MuJoCo ---------------------------------------------------------------------------------
def test_mujoco_orders_joints_as_the_chain(case: Case) -> None:
    assert case.mujoco.joint_names == case.arm.joint_names
    assert list(case.mujoco.dof) == list(range(case.arm.nq))


def test_mujoco_reference_has_no_extra_forces(case: Case) -> None:
    """Gravity -9.81 z, no damping, armature or friction, limits only where the chain has them
    (continuous joints are unlimited hinges)."""
    m = case.mujoco.model
    np.testing.assert_array_equal(m.opt.gravity, GRAVITY)
    assert not m.dof_damping.any() and not m.dof_armature.any() and not m.dof_frictionloss.any()
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    for j, joint in enumerate(case.arm.chain.joints):
        assert bool(m.jnt_limited[j]) == math.isfinite(joint.lower)
        if m.jnt_limited[j]:
            np.testing.assert_allclose(m.jnt_range[j], (joint.lower, joint.upper), rtol=1e-15)


def test_mass_matrix_matches_mujoco(case: Case) -> None:
    expected = [case.mujoco.mass(q) for q in case.states.q]
    assert worst_error(case.ours.mass, expected) < TOL


def test_bias_matches_mujoco(case: Case) -> None:
    s = case.states
    expected = [case.mujoco.bias(q, dq) for q, dq in zip(s.q, s.dq, strict=True)]
    assert worst_error(case.ours.bias, expected) < TOL


def test_accelerations_match_mujoco(case: Case) -> None:
    s = case.states
    expected = [case.mujoco.acceleration(q, dq, u) for q, dq, u in zip(s.q, s.dq, s.tau, strict=True)]
    assert worst_error(case.ours.ddq, expected) < TOL


def test_body_poses_match_mujoco(case: Case) -> None:
    """MuJoCo's bodies are the URDF's links (its world body stands for a link called world)."""
    names = sorted(case.mujoco.bodies)
    assert set(case.arm.frame_names) - set(names) <= {"world"}
    reference = [case.mujoco.body_poses(q) for q in case.states.q]
    assert _frames_error(case.arm, names, case.states.q, reference) < TOL


# -- MJCF -----------------------------------------------------------------------------------
def _dynamics_error(arm: RobotArm, other: RobotArm, states: States) -> float:
    a, b = our_numbers(arm, states), our_numbers(other, states)
    return max(worst_error(a.ddq, b.ddq), worst_error(a.mass, b.mass), worst_error(a.bias, b.bias))


def _mujoco_errors(arm: RobotArm, ref: MujocoArm, states: States) -> dict[str, float]:
    ours = our_numbers(arm, states)
    rows = list(zip(states.q, states.dq, states.tau, strict=True))
    return {
        "qM": worst_error(ours.mass, [ref.mass(q) for q in states.q]),
        "bias": worst_error(ours.bias, [ref.bias(q, dq) for q, dq, _ in rows]),
        "qacc": worst_error(ours.ddq, [ref.acceleration(q, dq, u) for q, dq, u in rows]),
    }


@pytest.mark.parametrize("name", ["panda", "kinova", "z1"])
def test_mjcf_written_from_the_urdf_gives_the_same_arm(name: str, tmp_path: Path) -> None:
    """MuJoCo's URDF import written back as MJCF in full precision, read by ``load_arm``."""
    arm = load_arm(name)
    path = tmp_path / f"{name}.xml"
    path.write_text(exact_mjcf(mujoco.MjModel.from_xml_string(mujoco_urdf_text(arm))))
    mjcf_arm = load_arm(str(path))
    assert mjcf_arm.joint_names == arm.joint_names
    limits = [(j.lower, j.upper) for j in mjcf_arm.chain.joints]
    np.testing.assert_allclose(limits, [(j.lower, j.upper) for j in arm.chain.joints], rtol=1e-15)
    assert _dynamics_error(mjcf_arm, arm, random_states(arm, 30, seed=4)) < TOL


@pytest.mark.parametrize("name", ["panda", "kinova"])
def test_mjcf_saved_by_mujoco_matches_mujoco(name: str, tmp_path: Path) -> None:
    """``mj_saveLastXML`` keeps 6 significant digits, so the saved arm is checked to 1e-9
    against MuJoCo loading the same file, and only to 1e-4 against the URDF arm."""
    arm = load_arm(name)
    path = tmp_path / f"{name}.xml"
    mujoco.mj_saveLastXML(str(path), mujoco.MjModel.from_xml_string(mujoco_urdf_text(arm)))
    mjcf_arm = load_arm(str(path))
    states = random_states(arm, 30, seed=5)
    assert max(_mujoco_errors(mjcf_arm, mujoco_arm(mjcf_arm, path=path), states).values()) < TOL
    assert _dynamics_error(mjcf_arm, arm, states) < 1e-4


@pytest.fixture(scope="module")
def handmade(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An MJCF with joint anchors off the body origins, a slide joint on a general axis, a
    hinge on a general axis, rotated bodies (euler and quat), a jointless body merged into
    its parent, armature, damping and a site."""
    path = tmp_path_factory.mktemp("mjcf") / "handmade.xml"
    path.write_text(HANDMADE_MJCF)
    return path


def test_handmade_mjcf_reads_joints_armature_and_damping(handmade: Path) -> None:
    arm = load_arm(str(handmade))
    model = mujoco.MjModel.from_xml_path(str(handmade))
    assert arm.joint_names == ("shoulder", "extend", "wrist")
    assert [j.kind for j in arm.chain.joints] == ["revolute", "prismatic", "revolute"]
    np.testing.assert_array_equal([j.armature for j in arm.chain.joints], model.dof_armature)
    np.testing.assert_array_equal([j.damping for j in arm.chain.joints], model.dof_damping)
    assert {"tool", "bracket"} <= set(arm.frame_names)


def test_handmade_mjcf_matches_mujoco_undamped(handmade: Path) -> None:
    arm = load_arm(str(handmade))
    ref = mujoco_arm(arm, path=handmade)
    states = random_states(arm, N_STATES, seed=7)
    assert max(_mujoco_errors(arm, ref, states).values()) < TOL
    names = sorted(ref.bodies)
    reference = [ref.body_poses(q) for q in states.q]
    assert _frames_error(arm, names, states.q, reference) < TOL


def test_handmade_mjcf_site_matches_mujoco(handmade: Path) -> None:
    arm = load_arm(str(handmade))
    ref = mujoco_arm(arm, path=handmade)
    states = random_states(arm, 20, seed=8)
    p, r = mapped(arm.frame_function("tool"), states.q)
    for i, q in enumerate(states.q):
        ref.forward(q, np.zeros_like(q))
        assert relative_error(p[i], ref.data.site_xpos[0]) < TOL
        assert relative_error(r[i], ref.data.site_xmat[0].reshape(3, 3)) < TOL


def test_handmade_mjcf_damping_matches_mujoco_passive_force(handmade: Path) -> None:
    """With damping, our bias is MuJoCo's qfrc_bias minus its passive force -D dq."""
    arm = load_arm(str(handmade), damping=True)
    ref = mujoco_arm(arm, path=handmade, damping=True)
    states = random_states(arm, N_STATES, seed=9)
    ours = our_numbers(arm, states)
    rows = list(zip(states.q, states.dq, states.tau, strict=True))
    qacc = [ref.acceleration(q, dq, u) for q, dq, u in rows]
    assert worst_error(ours.ddq, qacc) < TOL
    expected_bias = []
    for q, dq, _ in rows:
        ref.forward(q, dq)
        expected_bias.append(ref.data.qfrc_bias[ref.dof] - ref.data.qfrc_passive[ref.dof])
    assert worst_error(ours.bias, expected_bias) < TOL
    undamped = our_numbers(load_arm(str(handmade)), states)
    assert worst_error(undamped.ddq, qacc) > 1e-3  # the damping is there and matters


# -- damping from URDF files ----------------------------------------------------------------
@pytest.mark.parametrize("name", DAMPED_ARMS)
def test_urdf_damping_matches_mujoco(name: str) -> None:
    """MuJoCo's URDF import reads <dynamics damping> into dof_damping, as our reader does."""
    arm = load_arm(name, damping=True)
    ref = mujoco_arm(arm, damping=True)
    np.testing.assert_array_equal(ref.model.dof_damping, [j.damping for j in arm.chain.joints])
    assert ref.model.dof_damping.min() > 0
    states = random_states(arm, N_STATES, seed=10)
    rows = list(zip(states.q, states.dq, states.tau, strict=True))
    qacc = [ref.acceleration(q, dq, u) for q, dq, u in rows]
    assert worst_error(our_numbers(arm, states).ddq, qacc) < TOL
    undamped = our_numbers(load_arm(name), states)
    assert worst_error(undamped.ddq, qacc) > 1e-3


# -- payload, trees, other bases, locked positions ------------------------------------------
def _pinocchio_with_payload(arm: RobotArm, mass: float, com: tuple[float, float, float]) -> PinocchioArm:
    """Pinocchio's model with a point mass at ``com`` in the tip frame, added to the inertia
    of the joint that carries the tip."""
    ref = pinocchio_arm(arm)
    frame = ref.model.frames[ref.model.getFrameId(arm.tip, pin.FrameType.BODY)]
    load = frame.placement.act(pin.Inertia(mass, np.array(com), np.zeros((3, 3))))
    ref.model.inertias[frame.parentJoint] = ref.model.inertias[frame.parentJoint] + load
    ref.data = ref.model.createData()
    return ref


@pytest.mark.parametrize("name", ["panda", "ur5", "so100", "kinova"])
def test_payload_matches_pinocchio(name: str) -> None:
    arm = load_arm(name)
    loaded = arm.with_payload(1.0, com=(0.0, 0.0, 0.05))
    ref = _pinocchio_with_payload(arm, 1.0, (0.0, 0.0, 0.05))
    states = random_states(arm, N_STATES, seed=12)
    ours = our_numbers(loaded, states)
    rows = list(zip(states.q, states.dq, states.tau, strict=True))
    expected = [ref.aba(q, dq, u) for q, dq, u in rows]
    assert worst_error(ours.ddq, expected) < TOL
    assert worst_error(our_numbers(arm, states).ddq, expected) > 1e-3


def test_panda_with_free_fingers_is_a_tree_matching_pinocchio() -> None:
    """Without a tip and without locks, both finger joints move: 9 joints, two children of
    the last arm joint. Pinocchio's full model (mimic ignored) is the reference."""
    arm = load_arm(str(arm_file("panda")))
    assert arm.nq == 9
    parents = [j.parent for j in arm.chain.joints]
    assert parents[-2:] == [6, 6]
    ref = pinocchio_arm(arm)
    assert ref.model.nv == 9
    errors = _pinocchio_errors(arm, ref, random_states(arm, N_STATES, seed=13))
    assert max(errors.values()) < TOL, errors
    errors = _mujoco_errors(arm, mujoco_arm(arm), random_states(arm, N_STATES, seed=14))
    assert max(errors.values()) < TOL, errors


@pytest.mark.parametrize(
    ("name", "base"), [("ur5", "base_link"), ("ur5", "upper_arm_link"), ("panda", "panda_link2")]
)
def test_other_base_matches_pinocchio(name: str, base: str) -> None:
    """A chain from a link below the root: gravity (0, 0, -9.81) in that link's frame, the
    joints above it held at 0 in Pinocchio, frames compared in the base frame."""
    arm = load_arm(name, base=base)
    assert arm.chain.frames[0].name == base
    ref = pinocchio_arm(arm)
    np.testing.assert_allclose(ref.base.rotation.T @ ref.model.gravity.linear, GRAVITY, atol=1e-12)
    errors = _pinocchio_errors(arm, ref, random_states(arm, N_STATES, seed=15))
    assert max(errors.values()) < TOL, errors


@pytest.mark.parametrize(
    ("name", "locked"),
    [
        ("panda", {"panda_finger_joint1": 0.03, "panda_finger_joint2": 0.01}),
        ("ur5", {"elbow_joint": -1.1, "wrist_3_joint": 0.7}),
        ("so100", {"gripper": 0.5}),  # a joint named like a link
    ],
)
def test_joints_locked_away_from_zero_match_pinocchio(name: str, locked: dict[str, float]) -> None:
    arm = load_arm(name, lock=locked)
    assert not set(locked) & set(arm.joint_names)
    states = random_states(arm, N_STATES, seed=16)
    errors = _pinocchio_errors(arm, pinocchio_arm(arm, locked=locked), states)
    assert max(errors.values()) < TOL, errors
    at_zero = _pinocchio_errors(arm, pinocchio_arm(arm), states)
    assert at_zero["crba"] > 1e-6  # where the joints are held matters
