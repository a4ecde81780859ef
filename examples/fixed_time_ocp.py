"""Solve the report's fixed-end-time problem, then its soft-terminal variant, with one solver each.

Run: python examples/fixed_time_ocp.py [OUTPUT_FOLDER]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from robotmpc import ArmParameters, FixedTimeProblem, OcpSolver, SoftTerminal
from robotmpc.reports.figures import plot_trajectories, save_figure


def main(out: Path) -> None:
    exact = FixedTimeProblem(model=ArmParameters.benchmark(), tf=3.0, N=30, R=(10.0, 10.0))
    result = OcpSolver(exact).solve().raise_for_status()
    print(f"exact terminal: cost {result.cost:.4e}, {result.iterations} iterations")

    soft_solver = OcpSolver(FixedTimeProblem(terminal=SoftTerminal(weight=1e7)))
    soft = [soft_solver.solve(terminal_weight=w) for w in (1e6, 1e7, 1e8)]  # one NLP, three weights
    for w, r in zip((1e6, 1e7, 1e8), soft, strict=True):
        print(
            f"soft w={w:.0e}: stage cost {r.stage_cost:.4e}, |error| {np.linalg.norm(r.terminal_error):.3e}"
        )

    figure = plot_trajectories(
        [result, *soft], labels=["exact", "w=1e6", "w=1e7", "w=1e8"], bounds=exact.bounds
    )
    print(f"wrote {save_figure(figure, out / 'fixed_time_ocp.png')}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("."))
