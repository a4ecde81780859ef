"""Where a converged SQP step of the arm bench goes, with and without ``frozen_start``.

Runs the bench's sqp-mode closed loop (``ArmTask``, default the Panda) a few times per
variant, in one process and interleaved, and prints per variant: the median step (the
bench's solve time, wall clock), the mean solve and its compiled part, the compiled calls per
step by function (linearisation ``robotmpc_sqp_kkt``, step on the stored factorisation
``robotmpc_sqp_frozen``, convergence test ``robotmpc_sqp_check``) with their mean times, the
Python time around them, the SQP iterations per run and the terminal state.

    python benchmarks/arm_sqp_profile.py [ARM] [LOOPS]

A measurement, not a test: on a shared machine the wall-clock figures move with the load;
the call counts do not.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from dataclasses import replace

import numpy as np

from robotmpc.control.loop import simulate_closed_loop
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.experiments.bench import COMPILED_PLANT, ArmTask, BenchSetup
from robotmpc.ocp.sqp import buffers


def _controller(task: ArmTask, frozen_start: bool) -> tuple[ShrinkingHorizonMpc, BenchSetup]:
    settings = task.settings()
    setup = BenchSetup(settings, task.plant_model(), task.arm().default_start, task)
    backend = setup.sqp_backend()
    assert backend is not None
    backend = replace(backend, sqp=replace(backend.sqp, frozen_start=frozen_start))
    controller = ShrinkingHorizonMpc(replace(settings, backend=backend))
    controller.prebuild()
    controller.prepare()
    return controller, setup


def main(arm: str = "panda", loops: int = 4) -> None:
    task = ArmTask(model=arm)
    variants = {name: _controller(task, name == "frozen_start") for name in ("fresh", "frozen_start")}
    calls: dict[str, list[float]] = defaultdict(list)
    evaluate = buffers.FunctionBuffer.__call__

    def timed(self: buffers.FunctionBuffer) -> None:
        started = time.perf_counter()
        evaluate(self)
        calls[self.function.name()].append(time.perf_counter() - started)

    buffers.FunctionBuffer.__call__ = timed  # type: ignore[method-assign]
    figures: dict[str, dict[str, list[float]]] = {name: defaultdict(list) for name in variants}
    for _ in range(loops):
        for name, (controller, setup) in variants.items():
            calls.clear()
            result = simulate_closed_loop(controller, setup.plant(COMPILED_PLANT), setup.x0)
            record = figures[name]
            record["steps"] += list(result.solve_times[1:])
            record["solve"].append(float(sum(result.solve_times)))
            record["iterations"].append(sum(p.stats.get("sqp_iterations", 0) for p in result.plans))
            for function, times in calls.items():
                record[function + " n"].append(len(times))
                record[function + " s"].append(sum(times))
            record["x_final"] = list(result.x_final)
    buffers.FunctionBuffer.__call__ = evaluate  # type: ignore[method-assign]
    steps = task.N  # solves per loop
    for name, record in figures.items():
        compiled = sum(sum(v) for k, v in record.items() if k.endswith(" s"))
        print(
            f"{name}: median step {np.median(record['steps']) * 1e3:.3f} ms, "
            f"solve {sum(record['solve']) / (loops * steps) * 1e3:.3f} ms a step of which compiled "
            f"{compiled / (loops * steps) * 1e3:.3f} ms; SQP iterations per run {record['iterations']}"
        )
        for key in sorted(k for k in record if k.endswith(" n")):
            function = key[:-2]
            count = sum(record[key])
            mean = sum(record[function + " s"]) / count
            print(f"  {function:24s} {count / (loops * steps):5.2f} calls a step, {mean * 1e6:7.1f} us each")
    difference = np.abs(np.subtract(figures["fresh"]["x_final"], figures["frozen_start"]["x_final"])).max()
    print(f"terminal states differ by {difference:.1e}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "panda", int(sys.argv[2]) if len(sys.argv) > 2 else 4)
