"""A physical two-link arm on the report's rest-to-rest task, past a sphere in its plane.

The unconstrained optimum swings the forearm through the sphere; with the sphere as a path
constraint (10 mm margin, checked at the nodes and 4 points inside every interval) the plan
goes around it. Both plans are replayed in MuJoCo (the arm stepped from every node under the
plan's torque, the sphere a geom): MuJoCo's smallest distance and penetration.

Run: python examples/obstacle_two_link.py [FOLDER]  (FOLDER gets the GIF)
"""

from __future__ import annotations

import sys
from pathlib import Path

from robotmpc import FixedTimeProblem, OcpSolver
from robotmpc.control.mujoco_replay import replay_plan
from robotmpc.models.geometry import read_obstacles
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import clearance, collision_model, obstacle_constraint
from robotmpc.ocp.results import InitialGuess

ROOT = Path(__file__).resolve().parents[1]


def main(folder: Path) -> None:
    arm = arm_model(ArmParameters.from_toml(ROOT / "studies" / "arms" / "two_link_physical.toml"))
    obstacles = read_obstacles(ROOT / "studies" / "obstacles" / "two_link_sphere.toml")
    constraint = obstacle_constraint(arm, obstacles, margin=0.01, intermediate=4)
    collision = collision_model(arm)
    free = OcpSolver(FixedTimeProblem(model=arm)).solve().raise_for_status()
    # From the free optimum: the default straight-line guess leads IPOPT into an infeasible corner.
    guess = InitialGuess(x=free.x, u=free.u)
    plan = OcpSolver(FixedTimeProblem(model=arm, constraints=(constraint,))).solve(initial_guess=guess)
    plan.raise_for_status()
    for label, result in (("without the sphere", free), ("with the sphere", plan)):
        nodes = clearance(constraint, result.t, result.x)
        replay = replay_plan(arm, collision, obstacles, result.t, result.x, result.u).clearance
        print(
            f"{label:<19} cost {result.cost:10.1f}; closest at the nodes {nodes.distance * 1e3:7.2f} mm; "
            f"in MuJoCo {replay.min_distance * 1e3:7.2f} mm at t = {replay.t:.2f} s "
            f"(penetration {replay.penetration * 1e3:.2f} mm)"
        )
    from robotmpc.reports.animation import animate_arm

    gif = animate_arm(plan.t, plan.x, folder / "obstacle_two_link.gif", model=arm, obstacles=obstacles)
    print(f"wrote {gif}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path.cwd())
