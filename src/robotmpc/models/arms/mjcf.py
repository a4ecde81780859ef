"""Reading a MuJoCo model (MJCF ``.xml``) into a ``Chain``, through MuJoCo's own compiler.

Hinge and slide joints move (one per body), bodies without joints are merged into the moving
body above, sites and bodies are frames. Needs the ``mujoco`` package (``robotmpc[arms]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import PRISMATIC, REVOLUTE, BodyInertia, Chain, ChainJoint, Frame, Placement

__all__ = ["chain_from_mjcf"]


def _quat_matrix(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = quat / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError:
        raise ConfigError("MJCF files need the mujoco package: pip install 'robotmpc[arms]'") from None
    return mujoco


def chain_from_mjcf(
    path: str | Path, *, tip: str | None = None, locked: Mapping[str, float] | None = None
) -> Chain:
    """The chain of the MJCF file at ``path``; joints in ``locked`` are held at 0."""
    mujoco = _mujoco()
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except Exception as exc:  # MuJoCo's compiler raises ValueError with its own message
        raise ConfigError(f"cannot load MJCF `{path}`: {exc}") from None
    locked = dict(locked or {})
    builder = _MjcfBuilder(mujoco, model, locked)
    for body in range(1, model.nbody):
        builder.add_body(body)
    unknown = sorted(set(locked) - builder.joint_names)
    if unknown:
        raise ConfigError(f"joints to lock {unknown} are not joints of `{path}`")
    frames = builder.frames + builder.sites()
    return Chain(
        name=Path(path).stem,
        joints=tuple(builder.joints),
        frames=tuple(frames),
        gravity=tuple(float(g) for g in model.opt.gravity),  # type: ignore[arg-type]
        tip=tip or builder.frames[-1].name,
        source=str(path),
    )


class _MjcfBuilder:
    """Walks MuJoCo's bodies (parents come first) and records, for each, the moving body that
    carries it (-1: the world) and its placement in that body's joint frame."""

    def __init__(self, mujoco: Any, model: Any, locked: dict[str, float]):
        self.mj, self.model, self.locked = mujoco, model, locked
        self.carrier = {0: (-1, Placement())}
        self.joints: list[ChainJoint] = []
        self.frames: list[Frame] = [Frame(self._name(mujoco.mjtObj.mjOBJ_BODY, 0, "world"), -1)]
        self.joint_names: set[str] = set()

    def _name(self, kind: Any, index: int, fallback: str) -> str:
        return self.mj.mj_id2name(self.model, kind, index) or fallback

    def add_body(self, body: int) -> None:
        m = self.model
        parent_body, parent_place = self.carrier[int(m.body_parentid[body])]
        local = Placement.of(_quat_matrix(m.body_quat[body]), m.body_pos[body])
        place = parent_place.then(local)  # body frame in the carrier's joint frame
        moving = self._moving_joint(body)
        carrier = parent_body
        if moving is not None:
            anchor = Placement.of(np.eye(3), m.jnt_pos[moving])
            self.joints.append(self._joint(moving, parent_body, place.then(anchor)))
            carrier, place = len(self.joints) - 1, anchor.inverse()
        self.carrier[body] = (carrier, place)
        name = self._name(self.mj.mjtObj.mjOBJ_BODY, body, f"body{body}")
        self.frames.append(Frame(name, carrier, place))
        inertia = _quat_matrix(m.body_iquat[body])
        about_com = inertia @ np.diag(m.body_inertia[body]) @ inertia.T
        com = np.array(place.translation) + np.array(place.rotation) @ m.body_ipos[body]
        rotation = np.array(place.rotation)
        own = BodyInertia.of(m.body_mass[body], com, rotation @ about_com @ rotation.T)
        if carrier >= 0:
            old = self.joints[carrier]
            self.joints[carrier] = old.carrying(own)

    def _moving_joint(self, body: int) -> int | None:
        m, mj = self.model, self.mj
        first, count = int(m.body_jntadr[body]), int(m.body_jntnum[body])
        moving = []
        for j in range(first, first + count):
            name = self._name(mj.mjtObj.mjOBJ_JOINT, j, f"joint{j}")
            self.joint_names.add(name)
            if int(m.jnt_type[j]) not in (int(mj.mjtJoint.mjJNT_HINGE), int(mj.mjtJoint.mjJNT_SLIDE)):
                raise ConfigError(
                    f"joint `{name}`: only hinge and slide joints are supported (a fixed-base chain)"
                )
            if name not in self.locked:
                moving.append(j)
        if len(moving) > 1:
            raise ConfigError(f"body {body} has {len(moving)} moving joints; give each joint its own body")
        return moving[0] if moving else None

    def _joint(self, j: int, parent: int, placement: Placement) -> ChainJoint:
        m, mj = self.model, self.mj
        kind = PRISMATIC if int(m.jnt_type[j]) == int(mj.mjtJoint.mjJNT_SLIDE) else REVOLUTE
        lower, upper = (
            (float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1]))
            if m.jnt_limited[j]
            else (-math.inf, math.inf)
        )
        effort = float(np.abs(m.jnt_actfrcrange[j]).max()) if m.jnt_actfrclimited[j] else math.inf
        dof = int(m.jnt_dofadr[j])
        axis = np.asarray(m.jnt_axis[j], dtype=float)
        return ChainJoint(
            name=self._name(mj.mjtObj.mjOBJ_JOINT, j, f"joint{j}"),
            kind=kind,
            parent=parent,
            placement=placement,
            axis=_unit(axis),
            body=BodyInertia(),
            lower=lower,
            upper=upper,
            effort=effort,
            damping=float(m.dof_damping[dof]),
            armature=float(m.dof_armature[dof]),
        )

    def sites(self) -> list[Frame]:
        m = self.model
        out = []
        for s in range(m.nsite):
            carrier, place = self.carrier[int(m.site_bodyid[s])]
            local = Placement.of(_quat_matrix(m.site_quat[s]), m.site_pos[s])
            out.append(
                Frame(self._name(self.mj.mjtObj.mjOBJ_SITE, s, f"site{s}"), carrier, place.then(local))
            )
        return out


def _unit(axis: np.ndarray) -> tuple[float, float, float]:
    a = axis / np.linalg.norm(axis)
    return (float(a[0]), float(a[1]), float(a[2]))
