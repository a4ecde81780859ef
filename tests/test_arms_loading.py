"""Loading arms: every bad input is a ``ConfigError`` naming the field, before any dynamics
are built; and the good paths (arm TOML, ``robotmpc.models.load``, massless links, equal
limits, pickling and hashing)."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from robotmpc.errors import ConfigError
from robotmpc.models import load
from robotmpc.models.arms import RobotArm, load_arm
from robotmpc.models.arms.catalogue import arm_file

UPPER_INERTIAL = """<inertial><origin xyz="0 0 0.2" rpy="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.001"/></inertial>"""
LOWER_INERTIAL = """<inertial><origin xyz="0 0 0.15" rpy="0 0 0"/><mass value="0.5"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.0005"/></inertial>"""
TWO_LINK_URDF = f"""<robot name="two">
  <link name="base"/>
  <link name="upper">{UPPER_INERTIAL}</link>
  <link name="lower">{LOWER_INERTIAL}</link>
  <link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="30" velocity="3"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="lower"/><origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="20" velocity="4"/>
  </joint>
  <joint name="tool" type="fixed">
    <parent link="lower"/><child link="tip"/><origin xyz="0 0 0.3" rpy="0 0 0"/>
  </joint>
</robot>
"""


def _write(folder: Path, name: str, text: str) -> str:
    path = folder / name
    path.write_text(text)
    return str(path)


def _variant(folder: Path, old: str, new: str) -> str:
    """The two-link URDF with the first ``old`` replaced by ``new``, as a file."""
    assert old in TWO_LINK_URDF
    return _write(folder, "variant.urdf", TWO_LINK_URDF.replace(old, new, 1))


@pytest.fixture
def two_link(tmp_path: Path) -> str:
    return _write(tmp_path, "two.urdf", TWO_LINK_URDF)


# -- bad files ------------------------------------------------------------------------------
def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"arm file `.*none\.urdf` does not exist"):
        load_arm(str(tmp_path / "none.urdf"))


def test_not_a_urdf(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"is not a URDF file \(its root element is <mujoco>\)"):
        load_arm(_write(tmp_path, "x.urdf", "<mujoco/>"))


def test_not_xml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read URDF"):
        load_arm(_write(tmp_path, "x.urdf", "<robot>"))


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ('xyz="0 0 0.4"', 'xyz="0 0 zero"', r"joint `elbow`: `xyz` must be 3 numbers, got '0 0 zero'"),
        ('xyz="0 0 0.4"', 'xyz="0 0"', r"joint `elbow`: `xyz` must be 3 finite numbers"),
        ('value="0.5"', 'value="half"', r"link `lower`: `value` must be 1 number, got 'half'"),
        ('lower="-2"', 'lower="-inf"', r"joint `shoulder`: `lower` must be 1 finite number"),
        ('ixx="0.004"', 'ixx="0,004"', r"link `lower`: `ixx` must be 1 number"),
    ],
)
def test_malformed_number(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_arm(_variant(tmp_path, old, new))


@pytest.mark.parametrize("kind", ["floating", "planar", "ball"])
def test_unsupported_joint_type(tmp_path: Path, kind: str) -> None:
    with pytest.raises(ConfigError, match=rf"joint `shoulder`: type `{kind}` is not supported"):
        load_arm(_variant(tmp_path, 'type="revolute"', f'type="{kind}"'))


def test_zero_axis(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="joint `shoulder`: the axis must not be zero"):
        load_arm(_variant(tmp_path, 'xyz="0 1 0"', 'xyz="0 0 0"'))


def test_swapped_limits(tmp_path: Path) -> None:
    """lower > upper is an error (lower == upper means unlimited, see below)."""
    with pytest.raises(ConfigError, match=r"joint `shoulder`: limit `lower` \(2.0\) must not exceed `upper`"):
        load_arm(_variant(tmp_path, 'lower="-2" upper="2"', 'lower="2" upper="-2"'))


def test_negative_mass(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"link `lower`: mass must be >= 0, got -0\.5"):
        load_arm(_variant(tmp_path, 'value="0.5"', 'value="-0.5"'))


def test_repeated_joint_name(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"joint names must be unique, repeated: \['shoulder'\]"):
        load_arm(_variant(tmp_path, 'name="elbow"', 'name="shoulder"'))


def test_repeated_link_name(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"link names must be unique, repeated: \['tip'\]"):
        load_arm(_variant(tmp_path, '<link name="tip"/>', '<link name="tip"/><link name="tip"/>'))


def test_joint_to_an_undefined_link(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="joint `elbow`: child link `forearm` is not a link of `two`"):
        load_arm(_variant(tmp_path, '<child link="lower"/>', '<child link="forearm"/>'))


def test_link_with_two_parents(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="link `lower` is the child of more than one joint"):
        load_arm(_variant(tmp_path, '<child link="tip"/>', '<child link="lower"/>'))


def test_joint_moving_no_mass(tmp_path: Path) -> None:
    """A moving joint whose links have no inertial would give NaN accelerations."""
    with pytest.raises(ConfigError, match="joint `elbow` moves no mass"):
        load_arm(_variant(tmp_path, LOWER_INERTIAL, ""))


# -- bad options ----------------------------------------------------------------------------
def test_lock_unknown_joint(two_link: str) -> None:
    with pytest.raises(ConfigError, match=r"joints to lock \['wrist'\] are not joints of `two`"):
        load_arm(two_link, lock=["wrist"])


def test_lock_unknown_joint_of_a_catalogue_arm() -> None:
    with pytest.raises(ConfigError, match=r"joints to lock \['wrist_4_joint'\]"):
        load_arm("ur5", lock=["wrist_4_joint"])


@pytest.mark.parametrize(
    ("lock", "message"),
    [
        (5, r"`lock` must be a list of joint names or a table of joint = position, got 5"),
        ("elbow", r"`lock` must be a list of joint names .* got 'elbow'"),
        ({"elbow": "up"}, r"`lock.elbow` must be a finite position \(rad or m\), got 'up'"),
        ({"elbow": math.nan}, r"`lock.elbow` must be a finite position"),
        ({"elbow": True}, r"`lock.elbow` must be a finite position"),
    ],
)
def test_bad_lock_value(two_link: str, lock: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_arm(two_link, lock=lock)


def test_tip_not_below_base(two_link: str) -> None:
    with pytest.raises(ConfigError, match="tip link `upper` is not below the base link `lower`"):
        load_arm(two_link, base="lower", tip="upper")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"tip": "hand"}, "tip link `hand` is not a link of `two`"),
        ({"base": "floor"}, "base link `floor` is not a link of `two`"),
        ({"base": ["base"]}, r"`base` must be a link name, got \['base'\]"),
    ],
)
def test_unknown_tip_or_base(two_link: str, options: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_arm(two_link, **options)


def test_unknown_frame(two_link: str) -> None:
    arm = load_arm(two_link)
    with pytest.raises(ConfigError, match="arm `two` has no frame `hand`; its frames are: base, upper"):
        arm.frame_position([0.0, 0.0], "hand")
    with pytest.raises(ConfigError, match="has no frame `hand`"):
        arm.with_payload(1.0, frame="hand")
    with pytest.raises(ConfigError, match="frame `base` is fixed to the base"):
        arm.with_payload(1.0, frame="base")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"home": [0.0]}, r"`home` must have shape \(6,\), got \(1,\)"),
        ({"target": [0.0] * 5}, r"`target` must have shape \(6,\), got \(5,\)"),
        ({"home": [0.0, math.inf, 0, 0, 0, 0]}, "`home`"),
    ],
)
def test_bad_home_or_target(options: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load_arm("ur5", **options)


def test_bad_payload() -> None:
    arm = load_arm("twodofs")
    with pytest.raises(ConfigError, match=r"payload mass must be a finite number >= 0 kg, got -1.0"):
        arm.with_payload(-1.0)
    with pytest.raises(ConfigError, match="payload com"):
        arm.with_payload(1.0, com=(0.0, 0.0))


# -- arm TOML -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('name = "ur5"\ntipp = "tool0"\n', r"unknown keys \['tipp'\] in \[arm\]"),
        (
            'name = "ur5"\nfile = "two.urdf"\n',
            r"\[arm\] needs exactly one of `file` \(URDF or MJCF\) and `name`",
        ),
        ('tip = "tool0"\n', r"\[arm\] needs exactly one of `file`"),
        ('name = "ur6"\n', r"no arm called `ur6`; the arms are: panda"),
        ('name = "ur5"\nlock = 3\n', r"`lock` must be a list of joint names"),
        ('name = "ur5"\nhome = [0, 1]\n', r"`home` must have shape \(6,\), got \(2,\)"),
        ('name = "ur5"\ndamping = "yes"\n', r"`damping` must be true or false"),
        ('file = "none.urdf"\n', r"arm file `.*none\.urdf` does not exist"),
    ],
)
def test_bad_arm_toml(tmp_path: Path, body: str, message: str) -> None:
    path = _write(tmp_path, "arm.toml", "[arm]\n" + body)
    with pytest.raises(ConfigError, match=message):
        load_arm(path)
    with pytest.raises(ConfigError, match=message):
        load(path)


def test_arm_toml_without_arm_table(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"must have an \[arm\] table"):
        load_arm(_write(tmp_path, "arm.toml", "arm = 3\n"))


def test_arm_toml_with_name_tip_lock_and_home(tmp_path: Path) -> None:
    text = '[arm]\nname = "ur5"\ntip = "wrist_3_link"\nlock = ["wrist_3_joint"]\nhome = [0, -1, 1, 0, 0]\n'
    arm = load(_write(tmp_path, "arm.toml", text))
    assert isinstance(arm, RobotArm)
    assert arm.joint_names == load_arm("ur5").joint_names[:5]
    assert arm.tip == "wrist_3_link"
    assert arm.home == (0.0, -1.0, 1.0, 0.0, 0.0)
    assert arm.default_start == arm.home + (0.0,) * 5


def test_arm_toml_with_a_file_relative_to_it(tmp_path: Path) -> None:
    _write(tmp_path, "two.urdf", TWO_LINK_URDF)
    arm = load(_write(tmp_path, "arm.toml", '[arm]\nfile = "two.urdf"\nlock = {elbow = 0.5}\n'))
    assert isinstance(arm, RobotArm)
    assert arm.joint_names == ("shoulder",)
    # the elbow is held at 0.5 rad: the tip is off the shoulder's line by 0.3 sin 0.5
    np.testing.assert_allclose(
        arm.frame_position([0.0]), [0.3 * math.sin(0.5), 0.0, 0.5 + 0.3 * math.cos(0.5)]
    )


# -- good paths -----------------------------------------------------------------------------
def test_load_by_name_and_by_file(two_link: str) -> None:
    by_name = load("ur5")
    assert isinstance(by_name, RobotArm)
    assert by_name == load_arm("ur5")
    by_file = load(two_link)
    assert isinstance(by_file, RobotArm)
    assert by_file.joint_names == ("shoulder", "elbow")
    assert by_file.tip == "tip"
    catalogue_file = load(str(arm_file("ur5")))
    assert isinstance(catalogue_file, RobotArm)
    assert catalogue_file.chain == by_name.chain


def test_two_link_urdf_numbers(two_link: str) -> None:
    """Facts of the two-link file: straight up, the tip is 0.1 + 0.4 + 0.3 m high; bounds come
    from the limits; the gravity torque at the shoulder tilted by a is g sin(a) sum m_i l_i."""
    arm = load_arm(two_link)
    np.testing.assert_allclose(arm.frame_position([0.0, 0.0]), [0.0, 0.0, 0.8], atol=1e-15)
    assert arm.bounds.u_max == (30.0, 20.0)
    assert arm.bounds.x_max == (2.0, 2.5, 3.0, 4.0)
    a = 0.3
    moment = 1.0 * 0.2 + 0.5 * (0.4 + 0.15)
    assert float(arm.gravity([a, 0.0])[0]) == pytest.approx(-9.81 * math.sin(a) * moment, rel=1e-12)


def test_link_without_inertial_is_massless(tmp_path: Path) -> None:
    """A link without <inertial> is merged as zero mass: removing the upper link's inertial
    (elbow still carries the lower link) leaves the shoulder moving only the lower link."""
    arm = load_arm(_variant(tmp_path, UPPER_INERTIAL, ""))
    assert arm.chain.joints[0].body.mass == 0.0
    assert arm.chain.joints[1].body.mass == 0.5
    moment = 0.5 * (0.4 + 0.15)
    assert float(arm.gravity([0.3, 0.0])[0]) == pytest.approx(-9.81 * math.sin(0.3) * moment, rel=1e-12)


def test_equal_limits_mean_unlimited(tmp_path: Path) -> None:
    """lower == upper (double_pendulum.urdf has 0 and 0) is read as no position limit."""
    arm = load_arm(_variant(tmp_path, 'lower="-2" upper="2"', 'lower="0" upper="0"'))
    assert math.isinf(arm.chain.joints[0].lower) and math.isinf(arm.chain.joints[0].upper)
    assert arm.bounds.x_min[0] == -math.inf and arm.bounds.x_max[0] == math.inf
    pendulum = load_arm("double_pendulum")
    assert all(math.isinf(j.lower) and math.isinf(j.upper) for j in pendulum.chain.joints)


def test_continuous_joints_are_unlimited() -> None:
    arm = load_arm("kinova")
    continuous = [j.name for j in arm.chain.joints if math.isinf(j.upper)]
    assert continuous == ["j2s6s200_joint_1", "j2s6s200_joint_4", "j2s6s200_joint_6"]


def test_pickle_round_trip_and_hash() -> None:
    arm = load_arm("panda", damping=True)
    x = np.linspace(-0.5, 0.5, arm.nx)
    u = np.linspace(1.0, -1.0, arm.nu)
    before = arm.state_derivative(x, u)  # builds the CasADi functions before pickling
    copy = pickle.loads(pickle.dumps(arm))
    assert copy == arm
    assert hash(copy) == hash(arm)
    np.testing.assert_array_equal(copy.state_derivative(x, u), before)
    assert {arm: 1}[load_arm("panda", damping=True)] == 1
    assert arm != load_arm("panda")
    assert hash(arm.with_payload(1.0)) != hash(arm)


def test_mjcf_errors(tmp_path: Path) -> None:
    free = '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
    with pytest.raises(ConfigError, match="only hinge and slide joints are supported"):
        load_arm(_write(tmp_path, "free.xml", free))
    twice = '<mujoco><worldbody><body><joint name="a"/><joint name="b" axis="1 0 0"/><geom size="0.1"/></body></worldbody></mujoco>'
    with pytest.raises(ConfigError, match="body 1 has 2 moving joints"):
        load_arm(_write(tmp_path, "twice.xml", twice))
    with pytest.raises(ConfigError, match="cannot load MJCF"):
        load_arm(_write(tmp_path, "broken.xml", "<mujoco><worldbody>"))
    one = '<mujoco><worldbody><body name="b"><joint name="a"/><geom size="0.1"/></body></worldbody></mujoco>'
    path = _write(tmp_path, "one.xml", one)
    with pytest.raises(ConfigError, match=r"joints to lock \['c'\]"):
        load_arm(path, lock=["c"])
    with pytest.raises(ConfigError, match="`base` is not supported for MJCF files"):
        load_arm(path, base="b")
    with pytest.raises(ConfigError, match="tip frame `x` is not one of its frames"):
        load_arm(path, tip="x")


def test_a_two_link_parameter_file_with_an_arm_table_stays_two_link(tmp_path: Path) -> None:
    """The README allows b1 ... g2 in an ``[arm]`` table: such a file is not an arm file."""
    from robotmpc.models.two_link import PARAMETER_NAMES, ArmParameters, TwoLinkArm

    values = ArmParameters.named("benchmark")
    body = "".join(f"{name} = {getattr(values, name)!r}\n" for name in PARAMETER_NAMES)
    model = load(str(_write(tmp_path, "params.toml", "[arm]\n" + body)))
    assert isinstance(model, TwoLinkArm)
    assert all(getattr(model.params, n) == getattr(values, n) for n in PARAMETER_NAMES)


def test_damping_must_be_a_bool() -> None:
    """``damping="yes"`` is refused by name instead of being read as true."""
    with pytest.raises(ConfigError, match=r"`damping` must be true or false, got 'yes'"):
        load_arm("twodofs", damping="yes")  # type: ignore[arg-type]
