"""The compiled SQP with path constraints on the Panda bench task, against IPOPT and fatrop.

The task is ``robotmpc bench --model panda``'s (``ArmTask``: N = 30, h = delta = 0.05 s,
Heun, gravity-compensated input, a 0.5 kg payload on the plant) with obstacle constraints
standing in for link distances: the hand frame's position p(q) outside three spheres,
|p - o_i|^2 >= r_i^2, and above a table plane, p_z >= z0, at every node after the start
(``--intermediate K`` adds K points per interval). The first sphere sits on the
unconstrained path, so that it is active.

One closed loop per backend, in one process: the constrained SQP (``PinnedSqp`` with the
arm options), IPOPT warm-started on the same pinned NLP (``PinnedIpopt``) and fatrop
(``PinnedFatrop``); and, for reference, the SQP on the task without obstacles. Printed per backend: the median, 95th percentile and max per-step
solve time over the warm steps (step 0 excluded), the iterations, how many steps were
solved by SQP, the smallest obstacle margin on the plan's nodes and the closed loop's
terminal error; then the ratio IPOPT / SQP of the median step.

    python benchmarks/sqp_constraints.py [--intermediate K] [--skip-fatrop]

A benchmark, not a test: timings depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import casadi as ca
import numpy as np

from robotmpc.control.backends import PinnedFatrop, PinnedIpopt, PinnedSqp
from robotmpc.control.loop import simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, Plant
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.experiments.bench import ArmTask
from robotmpc.models.arms.model import RobotArm
from robotmpc.ocp.problems import StateConstraint

SPHERES = (((0.30, 0.20, 0.53), 0.08), ((0.45, 0.35, 0.60), 0.06), ((0.20, -0.20, 0.80), 0.05))
"""(centre (m), radius (m)) of the three obstacles; the hand's unconstrained path passes
0.05 m from the first one's centre."""
TABLE_Z = 0.45
"""The table plane's height, m."""


def obstacle_constraints(arm: RobotArm, intermediate: int) -> tuple[StateConstraint, ...]:
    """The hand outside the spheres (squared distances, m^2) and above the table (m)."""
    x = ca.SX.sym("x", arm.nx)
    t = ca.SX.sym("t")
    p = arm.frame_function(arm.tip)(x[: arm.nq])[0]
    rows = [ca.sumsqr(p - ca.DM(centre)) - radius**2 for centre, radius in SPHERES] + [p[2] - TABLE_Z]
    function = ca.Function("obstacles", [x, t], [ca.vertcat(*rows)])
    names = ("sphere1", "sphere2", "sphere3", "table")
    return (StateConstraint(function, lower=0.0, intermediate=intermediate, names=names),)


def margins(arm: RobotArm, x: np.ndarray) -> np.ndarray:
    """The constraint rows at each state of x (n, nx): (n, 4)."""
    constraint = obstacle_constraints(arm, 0)[0].function
    return np.array([np.asarray(constraint(state, 0.0)).ravel() for state in x])


def run(name: str, task: ArmTask, backend, intermediate: int | None) -> dict:
    """One closed loop of ``backend`` (``intermediate`` None: without the obstacles)."""
    settings = task.settings()
    arm = settings.model
    assert isinstance(arm, RobotArm)
    constraints = () if intermediate is None else obstacle_constraints(arm, intermediate)
    settings = dataclasses.replace(settings, backend=backend, constraints=constraints)
    started = time.perf_counter()
    controller = ShrinkingHorizonMpc(settings)
    controller.prepare()
    build = time.perf_counter() - started
    plant = Plant(task.plant_model(), method=CompiledRK4())
    result = simulate_closed_loop(controller, plant, settings.nominal_start())
    warm = result.steps[1:]
    times = np.array([s.solve_time_s for s in warm]) * 1e3
    sqp_steps = sum("SQP converged" in s.solver_status for s in warm)
    plan_margin = min(float(margins(arm, plan.x[1:]).min()) for plan in result.plans)
    return {
        "name": name,
        "build_s": build,
        "median_ms": float(np.median(times)),
        "p95_ms": float(np.percentile(times, 95)),
        "max_ms": float(times.max()),
        "iterations": [s.iterations for s in warm],
        "times_ms": [round(float(v), 2) for v in times],
        "sqp_steps": sqp_steps,
        "steps": len(warm),
        "failed": sum(s.failed for s in result.steps),
        "plan_margin": plan_margin,
        "loop_margin": float(margins(arm, result.x[1:]).min()),
        "terminal_error": float(np.abs(result.terminal_error).max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--intermediate", type=int, default=0)
    parser.add_argument("--skip-fatrop", action="store_true")
    args = parser.parse_args()
    task = ArmTask()
    sqp = task.sqp_options()
    assert sqp is not None
    backends = [("sqp", PinnedSqp(sqp=sqp)), ("ipopt-pinned", PinnedIpopt())]
    if not args.skip_fatrop:
        backends.append(("fatrop-pinned", PinnedFatrop()))
    reference = run("sqp, no obstacles", task, PinnedSqp(sqp=sqp), None)
    rows = []
    for name, backend in backends:
        try:
            rows.append(run(name, task, backend, args.intermediate))
        except Exception as exc:  # a backend that cannot take the problem: say so, go on
            print(f"{name}: {type(exc).__name__}: {str(exc).splitlines()[-1][:200]}")
    rows.append(reference)
    print(f"{task.describe()}; 3 spheres + table, {args.intermediate} intermediate points")
    for row in rows:
        print(
            f"{row['name']:>17}: median {row['median_ms']:8.2f} ms, p95 {row['p95_ms']:8.2f}, "
            f"max {row['max_ms']:8.2f}; iterations {row['iterations']}; SQP steps "
            f"{row['sqp_steps']}/{row['steps']}; failed {row['failed']}; min margin plans "
            f"{row['plan_margin']:.2e} loop {row['loop_margin']:.2e}; terminal error "
            f"{row['terminal_error']:.2e}; build {row['build_s']:.1f} s"
        )
        print(f"{'':>19}per step (ms): {row['times_ms']}")
    by_name = {row["name"]: row for row in rows}
    if "sqp" in by_name and "ipopt-pinned" in by_name:
        ratio = by_name["ipopt-pinned"]["median_ms"] / by_name["sqp"]["median_ms"]
        print(f"median step IPOPT / SQP: {ratio:.1f}x")
    if "sqp" in by_name and "fatrop-pinned" in by_name:
        ratio = by_name["fatrop-pinned"]["median_ms"] / by_name["sqp"]["median_ms"]
        print(f"median step fatrop / SQP: {ratio:.1f}x")


if __name__ == "__main__":
    main()
