"""The UR5 under receding-horizon NMPC with a sphere moving across its path (issue 15).

The arm turns from its home pose to its catalogue target; a ball of radius 5 cm falls at
0.4 m/s through the point its forearm and wrist sweep through at about t = 0.5 s
(``studies/obstacles/ur5_moving_sphere.toml``). The loop runs twice, on the same plant: without
the obstacle constraint (the arm runs into the ball) and with it (every solve at t_k sees the
ball where it will be at t_k + j h). The smallest distance is measured along the plant's true
motion (10 points per OCP interval), not only at the plans' nodes.

Run: python examples/ur5_moving_sphere.py [OUTPUT_DIR] [--quick]
(``--quick``: 0.6 s of loop instead of 2 s, enough to pass the crossing.)
The same from the command line:
    robotmpc mpc --model ur5 --mode receding --horizon 1 --h 0.1 --delta 0.1 --duration 2 \
        --obstacles studies/obstacles/ur5_moving_sphere.toml
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from robotmpc.control.plant import Plant
from robotmpc.control.receding import (
    RecedingHorizonMpc,
    RecedingHorizonResult,
    RecedingHorizonSettings,
    run_receding_horizon,
)
from robotmpc.control.terminal import TerminalDesign, TerminalIngredients, design_terminal
from robotmpc.models.arms.loading import load_arm
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.geometry import read_obstacles
from robotmpc.ocp.obstacles import Clearance, clearance, obstacle_constraint
from robotmpc.ocp.problems import StateConstraint

OBSTACLES = Path(__file__).resolve().parents[1] / "studies" / "obstacles" / "ur5_moving_sphere.toml"
"""The ball's file (a sphere at constant velocity)."""
HORIZON, H, DELTA = 1.0, 0.1, 0.1
"""Prediction horizon T, OCP interval h and sampling interval delta, s."""
MARGIN = 0.01
"""The distance every plan keeps to the ball, m."""


def terminal_ingredients(arm: RobotArm) -> TerminalIngredients:
    """Chen and Allgower's terminal cost and set at the UR5's target (both runs share them)."""
    q_weight = (1e3,) * arm.nq + (1e2,) * arm.nq  # per joint angle, per joint velocity
    return design_terminal(TerminalDesign(model=arm, Q=q_weight, directions=2000, starts=2))


def run(
    arm: RobotArm,
    ingredients: TerminalIngredients,
    constraints: tuple[StateConstraint, ...],
    duration: float,
) -> tuple[RecedingHorizonResult, float]:
    """The UR5's receding-horizon loop from home with the given path constraints for
    ``duration`` s; the result and its wall time in s (the solver's build included)."""
    started = time.perf_counter()
    settings = RecedingHorizonSettings(
        ingredients, horizon=HORIZON, h=H, delta=DELTA, constraints=constraints
    )
    result = run_receding_horizon(RecedingHorizonMpc(settings), Plant(arm), duration=duration)
    return result, time.perf_counter() - started


def describe(label: str, result: RecedingHorizonResult, near: Clearance, seconds: float) -> str:
    state = "penetrates" if near.distance < 0 else "clear"
    return (
        f"{label:<18} closest {near.distance * 1e3:+7.2f} mm ({state}; {near.pair} at t = {near.t:.2f} s), "
        f"{len(result.steps)} steps, {result.failures} failed, {seconds:.1f} s wall"
    )


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    duration = 0.6 if quick else 2.0
    arm = load_arm("ur5")
    constraint = obstacle_constraint(arm, read_obstacles(OBSTACLES), margin=MARGIN)
    print(f"UR5, T = {HORIZON:g} s, h = {H:g} s, delta = {DELTA:g} s, {duration:g} s of loop")
    started = time.perf_counter()
    ingredients = terminal_ingredients(arm)
    print(f"terminal set designed in {time.perf_counter() - started:.1f} s (alpha = {ingredients.alpha:.4g})")
    for label, constraints in (("without obstacle", ()), ("with obstacle", (constraint,))):
        result, seconds = run(arm, ingredients, constraints, duration)
        near = clearance(constraint, result.t_dense, result.x_dense)
        print(describe(label, result, near, seconds))


if __name__ == "__main__":
    main()
