"""MJCF text for a ``Chain``: the same rigid bodies as robotmpc's own dynamics, for MuJoCo.

``chain_mjcf(chain, options)`` writes one body per moving joint, nested as the chain's
parents say, with the chain's placements, axes, inertias, armature and (optionally) damping,
every named frame as a site, and a massless body ``TIP_BODY`` welded at the tip (a force
MuJoCo applies to it through ``xfrc_applied`` acts at the tip point itself). Every number is
written with ``repr``, which round-trips a float exactly (MuJoCo's own ``mj_saveLastXML``
rounds to 6 significant digits). Joint limits are written only when asked for, so by
default MuJoCo's joint-limit constraints are off; there are no geoms (no contacts).

``MjcfOptions`` adds what a simulated arm has beyond the chain: per joint extra viscous
damping and Coulomb friction (MuJoCo ``damping`` and ``frictionloss``), and series
elasticity. A series-elastic joint gets a motor rotor: a second hinge (or slide) named
``motor_joint_name(joint)`` on a massless body fixed to the joint's parent at the joint's
origin and axis, with the rotor inertia as its ``armature``, coupled to the link joint by a
fixed tendon ``motor - link`` whose ``stiffness`` and ``damping`` are the spring and damper
(Spong's model of an elastic joint: the rotor's own gyroscopic terms are neglected). The
controller's torque then drives the motor hinge, and the link joint moves only through the
spring.

``rigid_two_link_chain(params)`` is the chain of a rigid two-link arm whose eight parameters
are ``params`` (``ArmParameters.from_physical``): two hinges about -y in the vertical x-z
plane, q1 from the horizontal (+x) and q2 relative to link 1, as in the report. The
benchmark's eight-parameter set is not a rigid body (c1 = -b4, b5 != b3) and is refused.

MuJoCo refuses moving bodies whose mass or inertia is below its ``mjMINVAL`` (1e-15); the
writer raises a body's mass to ``MIN_MASS`` (1e-12 kg) and adds ``MIN_INERTIA`` (1e-12 kg m^2)
to the rotational inertia of a body whose smallest principal moment is below it, a change of
about 1e-11 N m in any joint torque. This module only writes text: it does not need the
``mujoco`` package.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import PRISMATIC, BodyInertia, Chain, ChainJoint, Frame, Placement
from robotmpc.models.two_link import ArmParameters

__all__ = [
    "INTEGRATORS",
    "MIN_INERTIA",
    "MIN_MASS",
    "TIP_BODY",
    "MjcfOptions",
    "SeriesElasticJoint",
    "body_name",
    "chain_mjcf",
    "motor_joint_name",
    "rigid_two_link_chain",
]

MIN_MASS = 1e-12
"""The smallest body mass written, kg (MuJoCo refuses moving bodies below 1e-15)."""
MIN_INERTIA = 1e-12
"""Added to a body's rotational inertia (kg m^2) when its smallest principal moment is below it."""
TIP_BODY = "robotmpc_tip"
"""The massless body welded at the chain's tip frame."""
INTEGRATORS = ("RK4", "implicitfast", "implicit", "Euler")
"""MuJoCo's integrators by their MJCF names."""


def body_name(joint: ChainJoint) -> str:
    """The MuJoCo body that joint ``joint`` moves."""
    return f"body:{joint.name}"


def motor_joint_name(joint: str) -> str:
    """The rotor hinge of a series-elastic joint."""
    return f"motor:{joint}"


@dataclass(frozen=True)
class SeriesElasticJoint:
    """A spring (``stiffness``, N m/rad or N/m, > 0) and damper (``damping``, N m s/rad or
    N s/m, >= 0) between a rotor of inertia ``rotor_inertia`` (kg m^2 or kg, > 0) and the link."""

    stiffness: float
    damping: float
    rotor_inertia: float

    def __post_init__(self) -> None:
        for name, low, strict in (
            ("stiffness", 0.0, True),
            ("damping", 0.0, False),
            ("rotor_inertia", 0.0, True),
        ):
            value = getattr(self, name)
            ok = (
                isinstance(value, (int, float))
                and math.isfinite(value)
                and (value > low if strict else value >= low)
            )
            if not ok:
                sign = ">" if strict else ">="
                raise ConfigError(
                    f"elastic joint `{name}` must be a finite number {sign} {low:g}, got {value!r}"
                )


@dataclass(frozen=True)
class MjcfOptions:
    """What the written model adds to the chain.

    ``timestep`` (s, > 0) and ``integrator`` (one of ``INTEGRATORS``) go into ``<option>``;
    ``damping``: the chain joints' own viscous damping is written when True (as
    ``RobotArm(damping=True)`` includes it); ``extra_damping`` and ``frictionloss`` map joint
    names to an extra viscous coefficient and a Coulomb friction force (N m or N, >= 0);
    ``friction_solref``/``friction_solimp``: MuJoCo's ``solreffriction`` and ``solimpfriction``
    of those joints (how stiffly the dry friction holds); ``joint_limits``: write the chain's
    position limits (MuJoCo then enforces them as constraints); ``elastic``: joint name ->
    ``SeriesElasticJoint``; ``gravity_compensation``: every link body compensates its own
    weight (MuJoCo ``gravcomp="1"``: a torque-controlled robot's compensation of its nominal
    gravity); ``loads``: (joint index, inertia in that joint's frame) pairs, each a body
    welded to that link and not compensated (a payload the robot is not told of).
    """

    timestep: float = 1e-3
    integrator: str = "RK4"
    damping: bool = False
    extra_damping: Mapping[str, float] = field(default_factory=dict)
    frictionloss: Mapping[str, float] = field(default_factory=dict)
    friction_solref: tuple[float, float] = (0.002, 1.0)
    friction_solimp: tuple[float, float, float] = (0.9999, 0.9999, 0.001)
    joint_limits: bool = False
    elastic: Mapping[str, SeriesElasticJoint] = field(default_factory=dict)
    gravity_compensation: bool = False
    loads: tuple[tuple[int, BodyInertia], ...] = ()

    def __post_init__(self) -> None:
        step = self.timestep
        if not (isinstance(step, (int, float)) and math.isfinite(step) and 0 < step <= 1.0):
            raise ConfigError(f"`timestep` must be a number in (0, 1] s, got {step!r}")
        if self.integrator not in INTEGRATORS:
            raise ConfigError(
                f"`integrator` must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}"
            )
        for what in ("extra_damping", "frictionloss"):
            for joint, value in getattr(self, what).items():
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                    raise ConfigError(
                        f"`{what}` of joint `{joint}` must be a finite number >= 0, got {value!r}"
                    )


# -- numbers as text ------------------------------------------------------------------------------


def _num(value: float) -> str:
    number = float(value)
    if not math.isfinite(number):
        raise ConfigError(f"cannot write a non-finite number ({number}) into MJCF")
    return repr(number)


def _nums(values: NDArray[np.float64] | tuple[float, ...]) -> str:
    return " ".join(_num(v) for v in np.asarray(values, dtype=float).ravel())


def _quaternion(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    """The unit quaternion (w, x, y, z) of a rotation matrix (3, 3), by Shepperd's method
    (the largest of the four squared components first, so no cancellation)."""
    r = np.asarray(rotation, dtype=float)
    trace = float(np.trace(r))
    candidates = [trace, r[0, 0], r[1, 1], r[2, 2]]
    i = int(np.argmax(candidates))
    if i == 0:
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif i == 1:
        s = 2.0 * math.sqrt(max(1.0 + r[0, 0] - r[1, 1] - r[2, 2], 0.0))
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif i == 2:
        s = 2.0 * math.sqrt(max(1.0 + r[1, 1] - r[0, 0] - r[2, 2], 0.0))
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 + r[2, 2] - r[0, 0] - r[1, 1], 0.0))
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    quat = np.array(q)
    return quat / np.linalg.norm(quat)


def _pose(placement: Placement) -> str:
    """``pos`` and ``quat`` attributes of a placement (``quat`` left out for no rotation)."""
    text = f'pos="{_nums(placement.translation)}"'
    rotation = np.array(placement.rotation)
    if not np.array_equal(rotation, np.eye(3)):
        text += f' quat="{_nums(_quaternion(rotation))}"'
    return text


def _inertial(body: BodyInertia) -> str:
    mass = max(float(body.mass), MIN_MASS)
    inertia = np.array(body.inertia, dtype=float)
    inertia = (inertia + inertia.T) / 2
    if float(np.linalg.eigvalsh(inertia).min()) < MIN_INERTIA:
        inertia = inertia + MIN_INERTIA * np.eye(3)
    full = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    return f'<inertial pos="{_nums(body.com)}" mass="{_num(mass)}" fullinertia="{_nums(tuple(full))}"/>'


# -- the writer -----------------------------------------------------------------------------------


class _Writer:
    def __init__(self, chain: Chain, options: MjcfOptions) -> None:
        self.chain, self.options = chain, options
        names = {j.name for j in chain.joints}
        for what in ("extra_damping", "frictionloss", "elastic"):
            unknown = sorted(set(getattr(options, what)) - names)
            if unknown:
                raise ConfigError(f"`{what}` names joints {unknown} that arm `{chain.name}` does not have")
        self.children: dict[int, list[int]] = {-1: []}
        for i, joint in enumerate(chain.joints):
            self.children.setdefault(i, [])
            self.children[joint.parent].append(i)
        self.lines: list[str] = []
        self.site_names: set[str] = set()

    def _joint_xml(self, joint: ChainJoint) -> str:
        o = self.options
        kind = "slide" if joint.kind == PRISMATIC else "hinge"
        damping = (joint.damping if o.damping else 0.0) + float(o.extra_damping.get(joint.name, 0.0))
        attributes = [
            f"name={quoteattr(joint.name)}",
            f'type="{kind}"',
            f'axis="{_nums(joint.axis)}"',
            f'damping="{_num(damping)}"',
            f'armature="{_num(joint.armature)}"',
        ]
        friction = float(o.frictionloss.get(joint.name, 0.0))
        if friction > 0:
            attributes += [
                f'frictionloss="{_num(friction)}"',
                f'solreffriction="{_nums(o.friction_solref)}"',
                f'solimpfriction="{_nums(o.friction_solimp)}"',
            ]
        limited = o.joint_limits and math.isfinite(joint.lower) and math.isfinite(joint.upper)
        if limited:
            attributes += ['limited="true"', f'range="{_num(joint.lower)} {_num(joint.upper)}"']
        else:
            attributes.append('limited="false"')
        return f"<joint {' '.join(attributes)}/>"

    def _sites(self, body: int, indent: str) -> None:
        for frame in self.chain.frames:
            if frame.body == body and frame.name not in self.site_names:
                self.site_names.add(frame.name)
                self.lines.append(f"{indent}<site name={quoteattr(frame.name)} {_pose(frame.placement)}/>")
        tip = self._tip_frame()
        if tip is not None and tip.body == body:
            self.lines += [
                f"{indent}<body name={quoteattr(TIP_BODY)} {_pose(tip.placement)}>",
                f'{indent}  <inertial pos="0.0 0.0 0.0" mass="0.0" diaginertia="0.0 0.0 0.0"/>',
                f"{indent}</body>",
            ]

    def _tip_frame(self) -> Frame | None:
        chain = self.chain
        name = chain.tip or (chain.frames[-1].name if chain.frames else "")
        return chain.frame(name) if name else None

    def _rotor(self, i: int, indent: str) -> None:
        joint = self.chain.joints[i]
        spec = self.options.elastic[joint.name]
        kind = "slide" if joint.kind == PRISMATIC else "hinge"
        self.lines += [
            f"{indent}<body name={quoteattr('rotor:' + joint.name)} {_pose(joint.placement)}>",
            f"{indent}  {_inertial(BodyInertia())}",
            f'{indent}  <joint name={quoteattr(motor_joint_name(joint.name))} type="{kind}" '
            f'axis="{_nums(joint.axis)}" damping="0.0" armature="{_num(spec.rotor_inertia)}" limited="false"/>',
            f"{indent}</body>",
        ]

    def _body(self, i: int, indent: str) -> None:
        joint = self.chain.joints[i]
        compensated = ' gravcomp="1"' if self.options.gravity_compensation else ""
        self.lines += [
            f"{indent}<body name={quoteattr(body_name(joint))} {_pose(joint.placement)}{compensated}>",
            f"{indent}  {self._joint_xml(joint)}",
            f"{indent}  {_inertial(joint.body)}",
        ]
        for k, (body, load) in enumerate(self.options.loads):
            if body == i:
                self.lines += [
                    f'{indent}  <body name="load:{k}" pos="0.0 0.0 0.0">',
                    f"{indent}    {_inertial(load)}",
                    f"{indent}  </body>",
                ]
        self._sites(i, indent + "  ")
        self._children(i, indent + "  ")
        self.lines.append(f"{indent}</body>")

    def _children(self, parent: int, indent: str) -> None:
        # Link bodies first, rotors after: MuJoCo numbers joints depth-first, so a serial
        # chain's joints come first, in the chain's order.
        for child in self.children[parent]:
            self._body(child, indent)
        for child in self.children[parent]:
            if self.chain.joints[child].name in self.options.elastic:
                self._rotor(child, indent)

    def _tendons(self) -> list[str]:
        if not self.options.elastic:
            return []
        lines = ["  <tendon>"]
        for name, spec in self.options.elastic.items():
            lines += [
                f'    <fixed name={quoteattr("elastic:" + name)} stiffness="{_num(spec.stiffness)}" '
                f'damping="{_num(spec.damping)}" springlength="0 0">',
                f'      <joint joint={quoteattr(motor_joint_name(name))} coef="1"/>',
                f'      <joint joint={quoteattr(name)} coef="-1"/>',
                "    </fixed>",
            ]
        return [*lines, "  </tendon>"]

    def text(self) -> str:
        o, chain = self.options, self.chain
        head = [
            f"<mujoco model={quoteattr(chain.name)}>",
            '  <compiler angle="radian" inertiafromgeom="false" balanceinertia="false" '
            'boundmass="0" boundinertia="0" autolimits="false"/>',
            f'  <option timestep="{_num(o.timestep)}" integrator="{o.integrator}" '
            f'gravity="{_nums(chain.gravity)}"/>',
            "  <worldbody>",
        ]
        self.lines = head
        self._sites(-1, "    ")
        self._children(-1, "    ")
        self.lines.append("  </worldbody>")
        self.lines += self._tendons()
        self.lines.append("</mujoco>")
        return "\n".join(self.lines) + "\n"


def chain_mjcf(chain: Chain, options: MjcfOptions | None = None) -> str:
    """The MJCF text of ``chain`` (see the module docstring); every float written exactly."""
    if not isinstance(chain, Chain):
        raise ConfigError(f"`chain` must be a Chain, got {type(chain).__name__}")
    return _Writer(chain, options or MjcfOptions()).text()


# -- the physical two-link arm -------------------------------------------------------------------

_AXIS = (0.0, -1.0, 0.0)  # a positive angle turns +x towards +z: q1 from the horizontal, upwards


def _two_link_masses(params: ArmParameters) -> tuple[float, float, float, float, float]:
    """(g, M2, c2, s1, I1): gravity, link 2's mass and centre, link 1's first moment M1 c1 and
    inertia about joint 1, from the eight parameters and the lengths.

    With I2 = b3 (link 2 about joint 2) and s2 = M2 c2 = b2 / (2 l1): b1 = I1 + b3 + M2 l1^2,
    g1 = g (s1 + M2 l1), g2 = g s2. The dynamics fix only I1, s1, s2 and I2, so M2 is free
    within [s2^2 / b3, (b1 - b3) / l1^2] (link 2's own inertia and I1 >= 0): the middle.
    """
    l1, _ = params.link_lengths
    b1, b2, b3, g1, g2 = params.b1, params.b2, params.b3, params.g1, params.g2
    s2 = b2 / (2 * l1)
    if s2 < 0 or b3 <= 0:
        raise ConfigError(
            f"arm `{params.name}` is not a rigid two-link arm: it needs b2 >= 0 and b3 > 0, got b2 = {b2:g}, b3 = {b3:g}"
        )
    if s2 > 0:
        gravity = g2 / s2
    elif g2 == 0:
        gravity = 9.81  # link 2 has no first moment: only g s1 = g1 matters, for any g
    else:
        raise ConfigError(f"arm `{params.name}`: b2 = 0 (no mass beyond joint 2) but g2 = {g2:g} != 0")
    if gravity < 0:
        raise ConfigError(f"arm `{params.name}`: g2 / (b2 / 2 l1) = {gravity:g} is a negative gravity")
    low, high = s2 * s2 / b3, (b1 - b3) / (l1 * l1)
    if not low < high:
        raise ConfigError(
            f"arm `{params.name}` is not a rigid two-link arm with lengths {params.lengths}: link 2's first "
            f"moment b2 / (2 l1) = {s2:g} needs a mass >= {low:g} kg, link 1's inertia one < {high:g} kg"
        )
    m2 = (low + high) / 2
    if gravity > 0:
        s1 = g1 / gravity - m2 * l1
    elif g1 == 0:
        s1 = 0.0
    else:
        raise ConfigError(f"arm `{params.name}`: gravity 0 (g2 = 0 with b2 > 0) but g1 = {g1:g} != 0")
    return gravity, m2, s2 / m2, s1, b1 - b3 - m2 * l1 * l1


def _rod(mass: float, centre: float, inertia: float) -> BodyInertia:
    """A link along x with its centre at ``centre`` and inertia ``inertia`` about it (every axis:
    planar motion about y feels only the y moment, and a diagonal J I is a valid body)."""
    return BodyInertia.of(
        mass, np.array([centre, 0.0, 0.0]), np.asarray(inertia * np.eye(3), dtype=np.float64)
    )


def rigid_two_link_chain(params: ArmParameters) -> Chain:
    """The chain of the rigid two-link arm with the eight parameters ``params``.

    Joints ``q1`` and ``q2`` (hinges about -y, so q1 is measured from the horizontal +x
    upwards and q2 from link 1), gravity -z, frames ``link1``, ``link2`` and the tip ``tip``
    (l2 along link 2). ``ConfigError`` unless ``params`` is a rigid body with link lengths
    (``ArmParameters.from_physical``); the benchmark set is not (c1 = -b4 and b5 != b3).
    """
    if not isinstance(params, ArmParameters):
        raise ConfigError(f"`params` must be ArmParameters, got {type(params).__name__}")
    if not params.is_rigid_body:
        raise ConfigError(
            f"arm `{params.name}` is not a rigid body (it needs b4 = c1 = b2 / 2 and b5 = b3; the "
            "benchmark's eight parameters have c1 = -b4 and b5 != b3): it has no MuJoCo model and "
            "stays on robotmpc's own Plant; for MuJoCo use ArmParameters.from_physical(...)"
        )
    if params.lengths is None:
        raise ConfigError(
            f"arm `{params.name}` has no link lengths: a MuJoCo model needs them (ArmParameters.from_physical)"
        )
    l1, l2 = params.link_lengths
    gravity, m2, c2, s1, inertia1 = _two_link_masses(params)
    m1 = max(2 * s1 * s1 / inertia1, inertia1 / (l1 * l1))  # any M1 with J1 = I1 - s1^2 / M1 > 0
    c1 = s1 / m1
    joint1 = ChainJoint("q1", "revolute", -1, Placement(), _AXIS, _rod(m1, c1, inertia1 - m1 * c1 * c1))
    joint2 = ChainJoint(
        "q2",
        "revolute",
        0,
        Placement(translation=(l1, 0.0, 0.0)),
        _AXIS,
        _rod(m2, c2, params.b3 - m2 * c2 * c2),
    )
    frames = (
        Frame("link1", 0),
        Frame("link2", 1),
        Frame("tip", 1, Placement(translation=(l2, 0.0, 0.0))),
    )
    return Chain(
        name=params.name,
        joints=(joint1, joint2),
        frames=frames,
        gravity=(0.0, 0.0, -gravity),
        tip="tip",
        source=f"ArmParameters {params.name}",
    )
