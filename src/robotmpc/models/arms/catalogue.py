"""The real arms of the ``example-robot-data`` package, by name (``robotmpc robots``).

The package (BSD-3, ``pip install robotmpc[arms]``) ships URDFs with inertials; robotmpc only
reads their files, offline. Each entry says which file, which joints are locked (grippers),
which frame is the tip, and a home pose (the default start) and a target pose, in rad or m.
"""

from __future__ import annotations

import sys
import sysconfig
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from robotmpc.errors import ConfigError

__all__ = ["ARMS", "CatalogueArm", "arm_file", "robots_folder"]

ROBOTS_SUBFOLDER = Path("cmeel.prefix", "share", "example-robot-data", "robots")


@dataclass(frozen=True)
class CatalogueArm:
    """One shipped arm: ``path`` inside the robots folder, joints held at 0 (``locked``),
    the ``tip`` frame, the ``home`` and ``target`` poses (one value per moving joint)."""

    name: str
    path: str
    tip: str
    home: tuple[float, ...]
    target: tuple[float, ...]
    locked: tuple[str, ...] = ()
    description: str = ""


_UR_HOME = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
_UR_TARGET = (0.8, -1.2, 1.2, -1.4, -1.5708, 0.4)

ARMS: dict[str, CatalogueArm] = {
    arm.name: arm
    for arm in (
        CatalogueArm(
            "panda",
            "panda_description/urdf/panda.urdf",
            "panda_hand",
            (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
            (0.6, -0.3, 0.3, -1.9, 0.2, 1.9, 0.5),
            ("panda_finger_joint1", "panda_finger_joint2"),
            "Franka Emika Panda, 7 joints, fingers locked",
        ),
        CatalogueArm(
            "ur3",
            "ur_description/urdf/ur3_robot.urdf",
            "tool0",
            _UR_HOME,
            _UR_TARGET,
            description="Universal Robots UR3, 6 joints",
        ),
        CatalogueArm(
            "ur5",
            "ur_description/urdf/ur5_robot.urdf",
            "tool0",
            _UR_HOME,
            _UR_TARGET,
            description="Universal Robots UR5, 6 joints",
        ),
        CatalogueArm(
            "ur10",
            "ur_description/urdf/ur10_robot.urdf",
            "tool0",
            _UR_HOME,
            _UR_TARGET,
            description="Universal Robots UR10, 6 joints",
        ),
        CatalogueArm(
            "xarm7",
            "xarm_description/urdf/xarm7.urdf",
            "link_eef",
            (0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0),
            (0.6, 0.3, 0.2, 1.4, 0.1, 0.8, 0.3),
            description="UFactory xArm7, 7 joints",
        ),
        CatalogueArm(
            "kinova",
            "kinova_description/robots/kinova.urdf",
            "j2s6s200_end_effector",
            (0.0, 2.9, 1.3, 0.0, 2.0, 0.0),
            (0.6, 3.2, 1.6, 0.3, 2.2, 0.3),
            description="Kinova Jaco2 j2s6s200, 6 joints (three continuous)",
        ),
        CatalogueArm(
            "z1",
            "z1_description/urdf/z1.urdf",
            "gripperStator",
            (0.0, 1.0, -1.0, 0.0, 0.0, 0.0),
            (0.6, 1.4, -1.2, 0.3, 0.3, 0.3),
            ("jointGripper",),
            "Unitree Z1, 6 joints, gripper locked",
        ),
        CatalogueArm(
            "so100",
            "so_arm_description/urdf/so100.urdf",
            "gripper",
            (0.0, 1.5, -1.5, 0.0, 0.0),
            (0.5, 1.8, -1.2, 0.3, 0.3),
            ("gripper",),
            "SO-100 arm, 5 joints, jaw locked",
        ),
        CatalogueArm(
            "twodofs",
            "asr_twodof_description/urdf/TwoDofs.urdf",
            "Tip",
            (0.0, 0.0),
            (0.8, -0.6),
            description="ASR two-DoF planar arm (horizontal plane)",
        ),
        CatalogueArm(
            "double_pendulum",
            "double_pendulum_description/urdf/double_pendulum.urdf",
            "link2",
            (0.0, 0.0),
            (0.8, -0.6),
            description="double pendulum, 2 joints, no position limits",
        ),
    )
}


@lru_cache(maxsize=1)
def robots_folder() -> Path:
    """Where example-robot-data's robots are (ConfigError saying how to install it)."""
    places = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *sys.path]
    for place in places:
        folder = Path(place) / ROBOTS_SUBFOLDER
        if folder.is_dir():
            return folder
    raise ConfigError(
        "the named arms come from the example-robot-data package, which is not installed: "
        "pip install 'robotmpc[arms]' (or give a URDF or MJCF file)"
    )


def arm_file(name: str) -> Path:
    """The URDF of a catalogue arm."""
    if name not in ARMS:
        raise ConfigError(f"no arm called `{name}`; the arms are: {', '.join(ARMS)}")
    return robots_folder() / ARMS[name].path
