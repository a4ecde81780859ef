"""The report's section-2 figures (2 to 7), drawn from a reproduction's solutions."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from robotmpc.plots import plot_series, plot_trajectories, save_figure
from robotmpc.problems import REPORT_TARGET, Bounds
from robotmpc.reproduction.open_loop import OpenLoopReproduction

__all__ = ["write_open_loop_figures"]


def write_open_loop_figures(reproduction: OpenLoopReproduction, folder: Path) -> list[Path]:
    """Write figures 2 to 7 as PNG files into ``folder``; returns their paths."""
    folder = Path(folder)
    solutions = reproduction.solutions
    bounds = Bounds()
    written: list[Path] = []

    def overlay(name: str, keys: Sequence[str], labels: Sequence[str], title: str) -> None:
        present = [(key, label) for key, label in zip(keys, labels, strict=True) if key in solutions]
        if not present:
            return
        figure = plot_trajectories(
            [solutions[key] for key, _ in present],
            labels=[label for _, label in present],
            bounds=bounds,
            title=title,
            x_target=REPORT_TARGET,
        )
        written.append(save_figure(figure, folder / name))

    def optimum_label(key: str) -> str:
        result = solutions[key]
        return f"{key}: cost {result.cost:.4e}"

    guides = [key for key in ("guide joint2-earlier", "guide joint2-later") if key in solutions]
    overlay(
        "figure2_local_optima.png",
        guides,
        [optimum_label(key) for key in guides],
        "Figure 2: two local optima of the fixed-end-time problem (tf = 3 s, N = 30)",
    )
    soft = [key for key in solutions if key.startswith("soft terminal")]
    overlay(
        "figure3_soft_terminal.png",
        ["exact terminal", *soft],
        ["exact terminal", *soft],
        "Figure 3: terminal penalty weight w (P = I)",
    )
    if reproduction.cost_over_N:
        Ns = sorted(reproduction.cost_over_N)
        figure = plot_series(
            Ns,
            {"cost": [reproduction.cost_over_N[N].cost for N in Ns]},
            xlabel="number of intervals N",
            ylabel="cost [N^2 m^2 s]",
            title="Figure 4: cost over N (RK4, exact terminal state)",
            logx=True,
        )
        written.append(save_figure(figure, folder / "figure4_cost_over_N.png"))
        figure = plot_series(
            Ns,
            {"iterations": [float(reproduction.cost_over_N[N].iterations) for N in Ns]},
            xlabel="number of intervals N",
            ylabel="IPOPT iterations",
            title="Figure 4: iterations over N",
            logx=True,
        )
        written.append(save_figure(figure, folder / "figure4_iterations_over_N.png"))
    if reproduction.cost_over_integrator:
        names = list(reproduction.cost_over_integrator)
        figure = plot_series(
            names,
            {"cost": [reproduction.cost_over_integrator[name].cost for name in names]},
            xlabel="integrator (N = 30)",
            ylabel="cost [N^2 m^2 s]",
            title="Figure 5: cost over integrators",
        )
        written.append(save_figure(figure, folder / "figure5_cost_over_integrator.png"))
    minimum = [key for key in solutions if key.startswith("minimum time R=")]
    if minimum:
        overlay(
            "figure6_minimum_time.png",
            minimum[:1],
            [f"R = 0: tf = {solutions[minimum[0]].tf:.3f} s"],
            "Figure 6: minimum-time solution, R = 0",
        )
        overlay(
            "figure7_minimum_time_regularised.png",
            minimum,
            [f"R2 = {key.split(', ')[-1].rstrip(')')}: tf = {solutions[key].tf:.3f} s" for key in minimum],
            "Figure 7: minimum time with an input regulariser on joint 2",
        )
    return written
