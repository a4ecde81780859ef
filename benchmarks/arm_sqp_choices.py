"""The measurements behind the SQP options of a many-joint arm (``arm_sqp_options``).

Prints, for an arm of the catalogue (default the Panda, h = 0.05 s):

1. SX instruction counts of one stage in each derivative form: the ODE (ABA), its Jacobian
   by differentiating the ABA and by the inverse dynamics (``RobotArm.ode_jacobian``), RNEA,
   one RK4 / Heun / Euler step, the step's flattened Jacobian and exact Hessian;
2. the accuracy each integrator loses against an accurate simulation (RK4 at 1 ms) of the
   same inputs: over one interval (worst along the move) and over the open-loop move, for
   the optimal inputs of the bench task without payload (IPOPT on the controller's NLP).

    python benchmarks/arm_sqp_choices.py [ARM]

Timings are not printed here: ``robotmpc bench --model ARM`` measures the steps.
"""

from __future__ import annotations

import sys

import casadi as ca
import numpy as np

from robotmpc.control.plant import CompiledRK4, Plant
from robotmpc.experiments.bench import ArmTask
from robotmpc.models.integrators import RK4, ExplicitEuler, Heun, Integrator
from robotmpc.ocp.nlpsol import IpoptOptions
from robotmpc.ocp.tail_solvers import PinnedNlpSolver, transcribe_pinned


def _count(inputs: list[ca.SX], outputs: list[ca.SX]) -> int:
    return int(ca.Function("count", inputs, outputs).n_instructions())


def instruction_counts(task: ArmTask) -> dict[str, int]:
    """SX instructions of one stage's pieces (the controllers' model of ``task``)."""
    arm = task.arm()
    x, u = ca.SX.sym("x", arm.nx), ca.SX.sym("u", arm.nu)
    lam = ca.SX.sym("lam", arm.nx)
    z = ca.vertcat(x, u)
    xdot = arm.ode(x, u)
    a = ca.SX.sym("a", arm.nq)
    tau = arm.dynamics.rnea(x[: arm.nq], x[arm.nq :], a)
    counts = {
        "ODE (ABA)": _count([x, u], [xdot]),
        "ODE + Jacobian, differentiating the ABA": _count([x, u], [xdot, ca.jacobian(xdot, z)]),
        "ODE + Jacobian, by the inverse dynamics": int(arm.ode_jacobian.n_instructions()),
        "RNEA": _count([x, a], [tau]),
    }
    for integrator in (ExplicitEuler(), Heun(), RK4()):
        step = integrator.step_function(arm.ode, task.h)(x, u)
        counts[f"{integrator.name} step"] = _count([x, u], [step])
        counts[f"{integrator.name} step + flattened Jacobian"] = _count([x, u], [step, ca.jacobian(step, z)])
        if not isinstance(integrator, RK4):  # (RK4's: about 1.1 million, a minute to build)
            hessian = ca.hessian(ca.dot(lam, step), z)[0]
            counts[f"{integrator.name} exact Hessian of lambda' F"] = _count([x, u, lam], [hessian])
    return counts


def integrator_errors(task: ArmTask, integrator: Integrator) -> tuple[float, float]:
    """(worst one-interval error, open-loop end error) of ``integrator`` on the optimal
    inputs of ``task`` without payload, against RK4 at 1 ms substeps (max norm)."""
    nominal = ArmTask(model=task.model, N=task.N, h=task.h, R=task.R, payload_kg=0.0, integrator=integrator)
    settings = nominal.settings()
    nlp = transcribe_pinned(settings.problem(settings.intervals_total, t0=0.0), integrator)
    x0, target = settings.nominal_start(), np.asarray(settings.x_target)
    p = nlp.parameters(x0, target, nominal.weight, 0)
    raw = PinnedNlpSolver(nlp, IpoptOptions()).solve(p, 0, nlp.default_guess(x0, target, 0))
    x, u, _, _ = nlp.layout.unpack(raw.w)
    plant = Plant(nominal.plant_model(), method=CompiledRK4())
    simulated = plant.simulate(x0, u, settings.h).x
    one_step = max(
        float(np.abs(plant.simulate(x[k], u[k : k + 1], settings.h).x[-1] - x[k + 1]).max())
        for k in range(settings.intervals_total)
    )
    return one_step, float(np.abs(simulated[-1] - x[-1]).max())


def main(arm: str = "panda") -> None:
    task = ArmTask(model=arm)
    print(f"{arm}: SX instructions of one stage (h = {task.h:g} s)")
    for name, count in instruction_counts(task).items():
        print(f"  {name:<48} {count:>10,}")
    print("accuracy lost against RK4 at 1 ms on the same inputs (max |x error|, rad or rad/s):")
    for integrator in (ExplicitEuler(), Heun(), RK4()):
        one, end = integrator_errors(task, integrator)
        print(f"  {integrator.name:<6} one interval {one:.1e}, open-loop move {end:.1e}")


if __name__ == "__main__":
    main(*sys.argv[1:2])
