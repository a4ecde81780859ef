"""Print a Markdown table of how far each catalogue arm's dynamics are from Pinocchio's and
MuJoCo's on the same URDF text: the largest relative error, max |ours - reference| /
max(1, max |reference|) per quantity and state, over seeded random states.

    .venv/bin/python benchmarks/arm_reference_table.py [--states 100] [--seed 0]

The references are those of ``tests/arm_references.py`` (needs ``pin`` and ``mujoco``).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

from robotmpc.models.arms import ARMS, load_arm

HELPER = Path(__file__).resolve().parents[1] / "tests" / "arm_references.py"
COLUMNS = ("aba", "rnea", "crba", "frames", "qM", "bias", "qacc", "xpos")


def _references() -> ModuleType:
    spec = importlib.util.spec_from_file_location("arm_references", HELPER)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _pose_error(ref: ModuleType, ours: dict, reference: list[dict]) -> float:
    return max(
        max(ref.relative_error(ours[n][0][i], r[n][0]), ref.relative_error(ours[n][1][i], r[n][1]))
        for n in ours
        for i, r in enumerate(reference)
    )


def arm_errors(ref: ModuleType, name: str, count: int, seed: int) -> dict[str, float]:
    """The largest relative error of each column for the catalogue arm ``name``."""
    arm = load_arm(name)
    s = ref.random_states(arm, count, seed)
    ours = ref.our_numbers(arm, s)
    (tau,) = ref.mapped(arm.inverse, s.x, s.ddq)
    pin_arm, mj_arm = ref.pinocchio_arm(arm), ref.mujoco_arm(arm)
    rows = list(zip(s.q, s.dq, s.tau, s.ddq, strict=True))
    worst = ref.worst_error
    pin_frames = ref.our_frame_poses(arm, sorted(pin_arm.frames), s.q)
    mj_frames = ref.our_frame_poses(arm, sorted(mj_arm.bodies), s.q)
    return {
        "aba": worst(ours.ddq, [pin_arm.aba(q, dq, u) for q, dq, u, _ in rows]),
        "rnea": worst(tau, [pin_arm.rnea(q, dq, a) for q, dq, _, a in rows]),
        "crba": worst(ours.mass, [pin_arm.crba(q) for q in s.q]),
        "frames": _pose_error(ref, pin_frames, [pin_arm.frame_poses(q) for q in s.q]),
        "qM": worst(ours.mass, [mj_arm.mass(q) for q in s.q]),
        "bias": worst(ours.bias, [mj_arm.bias(q, dq) for q, dq, _, _ in rows]),
        "qacc": worst(ours.ddq, [mj_arm.acceleration(q, dq, u) for q, dq, u, _ in rows]),
        "xpos": _pose_error(ref, mj_frames, [mj_arm.body_poses(q) for q in s.q]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=100, help="random states per arm")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random states")
    args = parser.parse_args()
    ref = _references()
    print(f"Largest relative error over {args.states} random states per arm (seed {args.seed}).\n")
    print("| arm | joints | " + " | ".join(f"Pinocchio {c}" for c in COLUMNS[:4]) + " | ", end="")
    print(" | ".join(f"MuJoCo {c}" for c in COLUMNS[4:]) + " |")
    print("|---|---:|" + "---:|" * len(COLUMNS))
    for name in ARMS:
        errors = arm_errors(ref, name, args.states, args.seed)
        cells = " | ".join(f"{errors[c]:.1e}" for c in COLUMNS)
        print(f"| {name} | {load_arm(name).nq} | {cells} |")


if __name__ == "__main__":
    main()
