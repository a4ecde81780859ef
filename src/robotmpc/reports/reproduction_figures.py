"""The report's figures 2 to 12, drawn from the reproductions' solutions."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from robotmpc.experiments.reproduction.closed_loop import ClosedLoopReproduction
from robotmpc.experiments.reproduction.open_loop import OpenLoopReproduction
from robotmpc.models.two_link import REPORT_BOUNDS, ArmParameters, arm_model
from robotmpc.ocp.problems import REPORT_TARGET
from robotmpc.reports.figures import plot_closed_loop, plot_series, plot_trajectories, save_figure, set_title

__all__ = ["write_closed_loop_figures", "write_open_loop_figures"]


def _saver(folder: Path, before_write: Callable[[Path], object] | None) -> Callable[[Figure, str], Path]:
    """``save(figure, name)``: ``before_write(path)`` (when given), then the PNG file."""

    def save(figure: Figure, name: str) -> Path:
        path = folder / name
        if before_write is not None:
            before_write(path)
        return save_figure(figure, path)

    return save


def write_open_loop_figures(
    reproduction: OpenLoopReproduction,
    folder: Path,
    *,
    before_write: Callable[[Path], object] | None = None,
) -> list[Path]:
    """Write figures 2 to 7 as PNG files into ``folder``; returns their paths.

    ``before_write(path)`` is called before each file is written (a run records it)."""
    folder = Path(folder)
    save = _saver(folder, before_write)
    solutions = reproduction.solutions
    bounds = REPORT_BOUNDS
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
        written.append(save(figure, name))

    def optimum_label(key: str) -> str:
        result = solutions[key]
        return f"{key}: cost {result.cost:.4e}"

    guides = [key for key in ("guide joint2-earlier", "guide joint2-later") if key in solutions]
    if guides:
        first = solutions[guides[0]]
        overlay(
            "figure2_local_optima.png",
            guides,
            [optimum_label(key) for key in guides],
            f"Figure 2: two local optima of the fixed-end-time problem (tf = {first.tf:g} s, "
            f"N = {first.u.shape[0]})",
        )
    soft = [key for key in solutions if key.startswith("soft terminal")]
    overlay(
        "figure3_soft_terminal.png",
        ["exact terminal", *soft],
        ["exact terminal state", *(_weight_label(key) for key in soft)],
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
        written.append(save(figure, "figure4_cost_over_N.png"))
        figure = plot_series(
            Ns,
            {"iterations": [float(reproduction.cost_over_N[N].iterations) for N in Ns]},
            xlabel="number of intervals N",
            ylabel="IPOPT iterations",
            title="Figure 4: iterations over N",
            logx=True,
        )
        written.append(save(figure, "figure4_iterations_over_N.png"))
    if reproduction.cost_over_integrator:
        names = list(reproduction.cost_over_integrator)
        figure = plot_series(
            names,
            {"cost": [reproduction.cost_over_integrator[name].cost for name in names]},
            xlabel="integrator (N = 30)",
            ylabel="cost [N^2 m^2 s]",
            title="Figure 5: cost over integrators",
        )
        written.append(save(figure, "figure5_cost_over_integrator.png"))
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


def _weight_label(key: str) -> str:
    """``"soft terminal w=1e+06"`` as ``"soft terminal, w = 1e6"``."""
    head, _, weight = key.partition("w=")
    try:
        mantissa, _, exponent = f"{float(weight):g}".partition("e")
    except ValueError:
        return key
    compact = f"{mantissa}e{int(exponent)}" if exponent else mantissa
    return f"{head.strip()}, w = {compact}"


def write_closed_loop_figures(
    reproduction: ClosedLoopReproduction,
    folder: Path,
    *,
    before_write: Callable[[Path], object] | None = None,
) -> list[Path]:
    """Write figures 9 to 12 as PNG files into ``folder``; returns their paths.

    ``before_write(path)`` is called before each file is written (a run records it)."""
    folder = Path(folder)
    save = _saver(folder, before_write)
    written: list[Path] = []
    written.append(save(_figure9(), "figure9_input_hold.png"))
    for label, result in reproduction.figure10.items():
        slug = "report_settings" if "report" in label else "robotmpc_settings"
        figure = plot_closed_loop(
            result,
            x_target=REPORT_TARGET,
            title=f"Figure 10: plans coincide without noise or mismatch\n{label}; "
            f"consecutive plans differ by at most {result.max_plan_deviation():.2g} N m",
        )
        written.append(save(figure, f"figure10_plans_{slug}.png"))
    for label, columns in reproduction.table3.items():
        slug = "report_settings" if "report" in label else "robotmpc_settings"
        for name, key in (
            ("a_open_loop", "open loop, mismatched"),
            ("b_closed_loop", "closed loop, mismatched, 0.2 s"),
        ):
            if key in columns:
                result = columns[key]
                error = ", ".join(f"{v:+.4f}" for v in result.terminal_error)
                figure = plot_closed_loop(
                    result,
                    x_target=REPORT_TARGET,
                    title=f"Figure 11: {key}; {label}\nx(tf) - xf = [{error}]",
                )
                written.append(save(figure, f"figure11{name}_{slug}.png"))
    if reproduction.noisy:
        written.append(save(_figure12_summary(reproduction), "figure12_statistics.png"))
    return written


def _figure9() -> Figure:
    """The open-loop optimum applied to the plant with zero-order hold and with linear interpolation."""
    from robotmpc.control.plant import InputHold, Plant
    from robotmpc.ocp.problems import FixedTimeProblem
    from robotmpc.ocp.solver import OcpSolver

    ocp = OcpSolver(FixedTimeProblem()).solve()
    h = float(ocp.t[1] - ocp.t[0])
    runs = {
        "plant, zero-order hold": Plant(arm_model(ArmParameters.benchmark())).simulate(ocp.x[0], ocp.u, h),
        "plant, linear interpolation": Plant(
            arm_model(ArmParameters.benchmark()), hold=InputHold.LINEAR
        ).simulate(ocp.x[0], ocp.u, h),
    }
    fig = Figure(figsize=(8.0, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    nq = ocp.names.nq or 0
    for i, (ax, unit) in enumerate(zip(axes, ("angle (rad)", "velocity (rad/s)"), strict=True)):
        for j in range(nq):
            column = nq * i + j
            ax.plot(ocp.t, ocp.x[:, column], "o", ms=4, color=f"C{j}", label=f"OCP (RK4), state {column + 1}")
            for (label, run), style in zip(runs.items(), ("-", "--"), strict=True):
                error = float(np.max(np.abs(run.x - ocp.x)))
                ax.plot(
                    run.t_dense,
                    run.x_dense[:, column],
                    style,
                    color=f"C{j}",
                    lw=1.2,
                    label=f"{label} (max error {error:.2g})" if j == 0 else None,
                )
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize="small", loc="best")
    axes[-1].set_xlabel("time t (s)")
    set_title(fig, "Figure 9: the OCP's inputs are stairs; only the zero-order hold reproduces its states")
    return fig


def _figure12_summary(reproduction: ClosedLoopReproduction) -> Figure:
    """Median and worst |terminal error| and input trembling per noisy configuration."""
    fig = Figure(figsize=(10.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax_error, ax_variation = fig.subplots(2, 1)
    labels = [
        f"delta {c.delta:g} s\nnoise {c.noise_std:g}\n{c.schedule.value}"
        for c in (stats.configuration for stats in reproduction.noisy)
    ]
    positions = np.arange(len(labels))
    width = 0.2
    for i, state in enumerate(("q1", "q2", "dq1", "dq2")):
        medians = [stats.median_error[i] for stats in reproduction.noisy]
        worst = [stats.worst_error[i] for stats in reproduction.noisy]
        offset = (i - 1.5) * width
        ax_error.bar(positions + offset, medians, width, color=f"C{i}", label=f"|error {state}| median")
        ax_error.scatter(positions + offset, worst, marker="v", color=f"C{i}", s=18)
    ax_error.scatter([], [], marker="v", color="0.3", label="worst")
    ax_error.set_ylabel("|x(tf) - x_target| (rad, rad/s)")
    ax_error.set_xticks(positions, labels, fontsize="small")
    ax_error.legend(fontsize="small", ncols=5, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    ax_error.grid(True, axis="y", alpha=0.4)
    for j in range(len(reproduction.noisy[0].median_variation)):
        values = [stats.median_variation[j] for stats in reproduction.noisy]
        ax_variation.bar(positions + (j - 0.5) * 0.35, values, 0.35, color=f"C{j}", label=f"u{j + 1}")
    ax_variation.set_ylabel("input total variation,\nlast 1 s (N m), median")
    ax_variation.set_xticks(positions, labels, fontsize="small")
    ax_variation.legend(fontsize="small")
    ax_variation.grid(True, axis="y", alpha=0.4)
    seeds = len(reproduction.noisy[0].seeds)
    fig.suptitle(
        f"Figure 12 as statistics: {seeds} seeds per configuration (the report showed one draw each)"
    )
    return fig
