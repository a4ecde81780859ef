"""Figures of optimal-control solutions, drawn on non-interactive Agg figures.

Every function builds and returns a fresh ``matplotlib.figure.Figure`` with an Agg canvas;
nothing touches pyplot's global state, so the functions are safe in scripts, tests and
worker processes alike. ``save_figure`` writes a figure to a PNG file.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D

from robotmpc.errors import ConfigError
from robotmpc.ocp.problems import Bounds
from robotmpc.ocp.results import OcpResult

if TYPE_CHECKING:
    from robotmpc.control.loop import ClosedLoopResult

__all__ = ["plot_closed_loop", "plot_series", "plot_trajectories", "save_figure"]

_LineStyle = Literal["-", "--", "-.", ":"]
_BOUND_COLOUR = "0.35"
_BOUND_STYLES: tuple[_LineStyle, _LineStyle] = ("--", ":")
_TARGET_COLOUR = "0.2"
# With one result the joints are told apart by colour; with several, colour marks the result
# and the line style the joint.
_JOINT_COLOURS = ("C0", "C1")
_JOINT_STYLES: tuple[_LineStyle, _LineStyle] = ("-", "-.")


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _check_results(results: Sequence[OcpResult]) -> list[OcpResult]:
    if isinstance(results, OcpResult):
        raise ConfigError("`results` must be a sequence of OcpResult; wrap a single result in a list")
    checked = list(results)
    if not checked:
        raise ConfigError("`results` must contain at least one OcpResult, got an empty sequence")
    for i, result in enumerate(checked):
        if not isinstance(result, OcpResult):
            raise ConfigError(f"`results[{i}]` must be an OcpResult, got {type(result).__name__}")
        n = result.t.shape[0] - 1
        if result.t.ndim != 1 or n < 1:
            raise ConfigError(f"`results[{i}].t` must have shape (N+1,) with N >= 1, got {result.t.shape}")
        if result.x.shape != (n + 1, 4):
            raise ConfigError(f"`results[{i}].x` must have shape ({n + 1}, 4), got {result.x.shape}")
        if result.u.shape != (n, 2):
            raise ConfigError(f"`results[{i}].u` must have shape ({n}, 2), got {result.u.shape}")
    return checked


def _default_labels(results: Sequence[OcpResult]) -> list[str]:
    tfs = [r.tf for r in results]
    differ = any(not math.isclose(tf, tfs[0], rel_tol=1e-9, abs_tol=1e-12) for tf in tfs)
    labels = [f"tf {r.tf:.3f} s" if differ else f"cost {r.cost:.4g}" for r in results]
    return [
        label if r.success else f"{label} [{r.status.value}]"
        for label, r in zip(labels, results, strict=True)
    ]


def _check_labels(labels: Sequence[str] | None, results: Sequence[OcpResult]) -> list[str]:
    if labels is None:
        return _default_labels(results)
    if isinstance(labels, str):
        raise ConfigError("`labels` must be a sequence of strings, one per result, not a single string")
    checked = [str(label) for label in labels]
    if len(checked) != len(results):
        raise ConfigError(f"`labels` must have one entry per result ({len(results)}), got {len(checked)}")
    return checked


def _draw_bound_pairs(ax: Axes, limits: tuple[float, float], symbol: str) -> None:
    """Lines at +-limit: one dashed pair if both joints share the limit, else dashed for joint 1
    and dotted for joint 2."""
    pairs: list[tuple[float, str, _LineStyle]]
    if math.isclose(limits[0], limits[1]):
        pairs = [(limits[0], rf"$\pm {symbol}_{{\max}}$", "--")]
    else:
        pairs = [
            (limit, rf"$\pm {symbol}_{{\max,{j + 1}}}$", style)
            for j, (limit, style) in enumerate(zip(limits, _BOUND_STYLES, strict=True))
        ]
    for limit, label, style in pairs:
        for value in (limit, -limit):
            ax.axhline(value, color=_BOUND_COLOUR, linestyle=style, linewidth=1.0, label=label)
            label = "_nolegend_"


def plot_trajectories(
    results: Sequence[OcpResult],
    *,
    labels: Sequence[str] | None = None,
    bounds: Bounds | None = None,
    x_target: Sequence[float] | None = None,
    title: str | None = None,
) -> Figure:
    """Joint angles, velocities and input torques of open-loop solutions over time.

    Three rows share the time axis (s): angles q1, q2 (rad); velocities dq1, dq2 (rad/s);
    torques u1, u2 (N m) as stairs, u[k] held on [t[k], t[k+1]) up to tf. With one result
    the joints are told apart by colour; with several, each result has its colour and
    joint 2 is drawn dash-dotted.

    Parameters
    ----------
    results:
        One or more solutions, overlaid; each needs t (N+1,), x (N+1, 4), u (N, 2).
    labels:
        One legend entry per result. Default: ``"cost ..."``, or ``"tf ... s"`` when the
        end times differ; a failed solve's default label names its status.
    bounds:
        When given, +-dq_max (rad/s) and +-u_max (N m) are drawn as dashed lines.
    x_target:
        The results' common target state, shape (4,) (rad, rad/s); its angles are drawn as
        dotted lines on the angle plot.
    title:
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        With three axes (angles, velocities, torques), top to bottom.

    Raises
    ------
    ConfigError
        If ``results`` is empty or malformed, ``labels`` does not match it in length, or
        ``x_target`` does not have shape (4,).
    """
    checked = _check_results(results)
    names = _check_labels(labels, checked)
    if bounds is not None and not isinstance(bounds, Bounds):
        raise ConfigError(f"`bounds` must be Bounds or None, got {type(bounds).__name__}")
    target: np.ndarray | None = None
    if x_target is not None:
        target = np.asarray(x_target, dtype=float)
        if target.shape != (4,):
            raise ConfigError(f"`x_target` must have shape (4,), got {target.shape}")

    fig = _new_figure((8.0, 8.0))
    axes = fig.subplots(3, 1, sharex=True)
    ax_q, ax_dq, ax_u = axes
    single = len(checked) == 1

    for i, result in enumerate(checked):
        for j in range(2):
            colour = _JOINT_COLOURS[j] if single else f"C{i % 10}"
            style: _LineStyle = "-" if single else _JOINT_STYLES[j]
            ax_q.plot(
                result.t,
                result.x[:, j],
                color=colour,
                linestyle=style,
                linewidth=1.6,
                label=f"$q_{j + 1}$" if single else "_nolegend_",
            )
            ax_dq.plot(
                result.t,
                result.x[:, 2 + j],
                color=colour,
                linestyle=style,
                linewidth=1.6,
                label=rf"$\dot q_{j + 1}$" if single else "_nolegend_",
            )
            ax_u.stairs(
                result.u[:, j],
                result.t,
                baseline=None,
                color=colour,
                linestyle=style,
                linewidth=1.6,
                label=f"$u_{j + 1}$" if single else "_nolegend_",
            )

    if target is not None:
        for j, label in enumerate(("target", "_nolegend_")):
            ax_q.axhline(target[j], color=_TARGET_COLOUR, linestyle=":", linewidth=1.4, label=label)
    if bounds is not None:
        _draw_bound_pairs(ax_dq, bounds.dq_max, r"\dot q")
        _draw_bound_pairs(ax_u, bounds.u_max, "u")

    if not single:
        # Joint entries as black proxies of the line styles, ahead of the bound/target entries.
        symbols = ("q_{}", r"\dot q_{}", "u_{}")
        for ax, symbol in zip(axes, symbols, strict=True):
            proxies = [
                Line2D([], [], color="k", linestyle=_JOINT_STYLES[j], label=f"${symbol.format(j + 1)}$")
                for j in range(2)
            ]
            handles, _ = ax.get_legend_handles_labels()
            ax.legend(handles=[*proxies, *handles], loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        for ax in axes:
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5))

    if single:
        result_handles = [Line2D([], [], linestyle="none")]
    else:
        result_handles = [Line2D([], [], color=f"C{i % 10}", linewidth=2.0) for i in range(len(checked))]
    # The results' legend sits above the angle plot, beside the joints' legend of that axes.
    results_legend = Legend(
        ax_q,
        result_handles,
        names,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncols=min(len(names), 4),
        handlelength=0.0 if single else 2.0,
        frameon=False,
    )
    ax_q.add_artist(results_legend)
    results_legend.set_clip_on(False)  # else the layout takes it for clipped and leaves no room

    ax_q.set_ylabel("angle (rad)")
    ax_dq.set_ylabel("velocity (rad/s)")
    ax_u.set_ylabel("torque (N m)")
    ax_u.set_xlabel("time t (s)")
    t_start = min(float(r.t[0]) for r in checked)
    t_end = max(float(r.t[-1]) for r in checked)
    ax_u.set_xlim(t_start, t_end)
    for ax in axes:
        ax.grid(True, alpha=0.4)
    if title is not None:
        fig.suptitle(title)
    return fig


def plot_series(
    x_values: Sequence[float] | Sequence[str],
    series: Mapping[str, Sequence[float]],
    *,
    xlabel: str,
    ylabel: str,
    title: str | None = None,
    logx: bool = False,
) -> Figure:
    """One line with markers per named series over common x values (e.g. cost over N).

    Parameters
    ----------
    x_values:
        The abscissae, shape (M,): numbers (e.g. N) or category names (e.g. integrators).
    series:
        Name -> values, each of shape (M,); NaN leaves a gap (e.g. a failed solve).
    xlabel, ylabel:
        Axis labels, with units.
    title:
        Figure title.
    logx:
        Logarithmic x axis (numeric ``x_values`` only).

    Returns
    -------
    matplotlib.figure.Figure
        With one axes.

    Raises
    ------
    ConfigError
        If ``x_values`` or ``series`` is empty, a series' length differs from ``x_values``',
        or ``logx`` is asked of category names.
    """
    xs: list[float | str] = list(x_values)
    if not xs:
        raise ConfigError("`x_values` must not be empty")
    if not series:
        raise ConfigError("`series` must contain at least one named sequence of values")
    categorical = any(isinstance(x, str) for x in xs)
    if categorical and logx:
        raise ConfigError("`logx=True` needs numeric `x_values`, got category names")
    if categorical and not all(isinstance(x, str) for x in xs):
        raise ConfigError("`x_values` must be all numbers or all strings, not a mix")
    data: dict[str, np.ndarray] = {}
    for name, values in series.items():
        array = np.asarray(values, dtype=float)
        if array.shape != (len(xs),):
            raise ConfigError(
                f"`series[{name!r}]` must have one value per x value ({len(xs)}), got shape {array.shape}"
            )
        data[name] = array

    fig = _new_figure((7.0, 4.5))
    ax = fig.subplots()
    markers = ("o", "s", "^", "D", "v", "P", "X", "*")
    for k, (name, array) in enumerate(data.items()):
        ax.plot(xs, array, marker=markers[k % len(markers)], linewidth=1.5, label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)
    ax.legend()
    if title is not None:
        ax.set_title(title)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` as PNG, creating parent directories; return the path.

    Raises
    ------
    ConfigError
        If ``path`` does not end in ``.png``.
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise ConfigError(f"`path` must end in .png, got {str(target)!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, format="png", dpi=dpi)
    return target


def plot_closed_loop(
    result: ClosedLoopResult,
    *,
    bounds: Bounds | None = None,
    x_target: Sequence[float] | None = None,
    title: str | None = None,
) -> Figure:
    """The report's closed-loop layout (figures 10 to 12) in four rows.

    Angles (rad) with the estimates at the sampling times as markers; velocities (rad/s)
    with their bounds; the applied inputs (N m) as stairs; and every step's planned inputs
    overlaid as thin stairs (they coincide without noise or mismatch, figure 10).
    """
    from robotmpc.control.loop import ClosedLoopResult as _ClosedLoopResult

    if not isinstance(result, _ClosedLoopResult):
        raise ConfigError(f"`result` must be a ClosedLoopResult, got {type(result).__name__}")
    bounds = bounds or result.settings.bounds
    fig = _new_figure((8.0, 10.0))
    axes = fig.subplots(4, 1, sharex=True)
    for j in range(2):
        colour = _JOINT_COLOURS[j]
        axes[0].plot(result.t_dense, result.x_dense[:, j], color=colour, label=f"$q_{j + 1}$")
        axes[0].plot(result.t_samples, result.x_hat[:, j], "o", ms=3, color=colour, alpha=0.6)
        axes[1].plot(result.t_dense, result.x_dense[:, 2 + j], color=colour, label=rf"$\dot q_{j + 1}$")
        axes[1].plot(result.t_samples, result.x_hat[:, 2 + j], "o", ms=3, color=colour, alpha=0.6)
        if result.u.shape[0]:
            axes[2].stairs(
                result.u[:, j],
                result.t[: result.u.shape[0] + 1],
                baseline=None,
                color=colour,
                label=f"$u_{j + 1}$",
            )
        for plan in result.plans:
            axes[3].stairs(plan.u[:, j], plan.t, baseline=None, color=colour, alpha=0.35, linewidth=0.8)
    axes[0].plot([], [], "o", ms=3, color="0.4", label="estimate")
    if x_target is not None:
        for value in list(x_target)[:2]:
            axes[0].axhline(value, color=_TARGET_COLOUR, linestyle=":", linewidth=1.0)
    _draw_bound_pairs(axes[1], bounds.dq_max, r"\dot q")
    for ax in axes[2:]:
        _draw_bound_pairs(ax, bounds.u_max, "u")
    axes[3].plot([], [], color="C0", alpha=0.5, label="plans, joint 1")
    axes[3].plot([], [], color="C1", alpha=0.5, label="plans, joint 2")
    labels = ("angle (rad)", "velocity (rad/s)", "applied torque (N m)", "planned torque (N m)")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.4)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    axes[-1].set_xlabel("time t (s)")
    axes[-1].set_xlim(0.0, float(result.settings.tf))
    if title:
        fig.suptitle(title)
    return fig


# -- stability (issue 4): the region-of-attraction map and the receding-horizon loop ------------

if TYPE_CHECKING:
    from robotmpc.control.receding import RecedingHorizonResult, RegionOfAttraction

__all__ += ["plot_receding_horizon", "plot_region_of_attraction"]


def plot_region_of_attraction(
    region: RegionOfAttraction,
    *,
    x_target: Sequence[float] | None = None,
    start: Sequence[float] | None = None,
    title: str | None = None,
) -> Figure:
    """The region-of-attraction map of the receding-horizon controller over rest states.

    One square per grid point (q1, q2) in rad: feasible (the controller's problem with
    horizon T reaches Omega_alpha), infeasible (IPOPT declared it), or undecided (the solver
    stopped without a verdict). The target and, when given, the start state (the report's
    x0) are marked.

    Parameters
    ----------
    region: the map (``robotmpc.control.receding.region_of_attraction``).
    x_target: the target state, shape (4,); its angles are marked with a star.
    start: a start state to mark (its first two entries, rad), e.g. the report's x0.
    title: figure title (default: the horizon and the count of feasible points).
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from robotmpc.control.receding import RegionOfAttraction as _Region

    if not isinstance(region, _Region):
        raise ConfigError(f"`region` must be a RegionOfAttraction, got {type(region).__name__}")
    codes = np.where(region.feasible, 0, np.where(region.status == "infeasible", 1, 2))
    colours = ("#4daf4a", "#e41a1c", "#bdbdbd")
    names = ("feasible: reaches $\\Omega_\\alpha$", "infeasible (IPOPT)", "undecided (solver stopped)")

    def edges(centres: np.ndarray) -> np.ndarray:
        if centres.size == 1:
            return np.array([centres[0] - 0.5, centres[0] + 0.5])
        mids = 0.5 * (centres[1:] + centres[:-1])
        return np.concatenate([[2 * centres[0] - mids[0]], mids, [2 * centres[-1] - mids[-1]]])

    fig = _new_figure((7.0, 7.4))
    ax = fig.subplots()
    ax.pcolormesh(
        edges(region.q1),
        edges(region.q2),
        codes,
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=2.5,
        edgecolors="white",
        linewidth=0.5,
    )
    handles: list[Patch | Line2D] = [
        Patch(facecolor=colour, label=name)
        for code, (colour, name) in enumerate(zip(colours, names, strict=True))
        if np.any(codes == code)
    ]
    if x_target is not None:
        target = np.asarray(x_target, dtype=float)
        ax.plot(target[0], target[1], marker="*", ms=16, color="gold", mec="black", linestyle="none")
        handles.append(
            Line2D([], [], marker="*", ms=12, color="gold", mec="black", linestyle="none", label="target")
        )
    if start is not None:
        x0 = np.asarray(start, dtype=float)
        ax.plot(x0[0], x0[1], marker="X", ms=13, color="black", mec="white", linestyle="none")
        handles.append(
            Line2D(
                [],
                [],
                marker="X",
                ms=11,
                color="black",
                mec="white",
                linestyle="none",
                label=f"report's start ({x0[0]:g}, {x0[1]:g})",
            )
        )
    ax.set_xlabel("$q_1$ (rad)")
    ax.set_ylabel("$q_2$ (rad)")
    ax.set_aspect("equal")
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="small")
    ax.set_title(
        title
        or (
            f"rest states (q1, q2, 0, 0) from which the NMPC with T = {region.horizon:g} s "
            f"reaches $\\Omega_\\alpha$\n{region.count} of {region.size} grid points feasible"
        ),
        fontsize="medium",
    )
    return fig


def plot_receding_horizon(result: RecedingHorizonResult, *, title: str | None = None) -> Figure:
    """A receding-horizon closed loop: angles, velocities, inputs, and the Lyapunov view.

    Rows: angles (rad) with the target, velocities (rad/s) with their bounds, applied
    torques (N m) with their bounds, and on a log scale the optimal value V_k, the stage
    cost accrued per sample l_k and the level (x - x_f)'P(x - x_f) against alpha (the
    entry into Omega_alpha marked).
    """
    from robotmpc.control.receding import RecedingHorizonResult as _Result

    if not isinstance(result, _Result):
        raise ConfigError(f"`result` must be a RecedingHorizonResult, got {type(result).__name__}")
    settings = result.settings
    bounds = settings.terminal.design.bounds
    target = settings.terminal.x_target
    fig = _new_figure((8.0, 10.0))
    axes = fig.subplots(4, 1, sharex=True)
    for j in range(2):
        colour = _JOINT_COLOURS[j]
        axes[0].plot(result.t, result.x[:, j], color=colour, label=f"$q_{j + 1}$")
        axes[0].axhline(target[j], color=colour, linestyle=":", linewidth=1.0)
        axes[1].plot(result.t, result.x[:, 2 + j], color=colour, label=rf"$\dot q_{j + 1}$")
        if result.u.shape[0]:
            axes[2].stairs(
                result.u[:, j],
                result.t[: result.u.shape[0] + 1],
                baseline=None,
                color=colour,
                label=f"$u_{j + 1}$",
            )
    _draw_bound_pairs(axes[1], bounds.dq_max, r"\dot q")
    _draw_bound_pairs(axes[2], bounds.u_max, "u")
    ax = axes[3]
    positive = np.isfinite(result.values) & (result.values > 0)
    ax.semilogy(result.t_samples[positive], result.values[positive], "o-", ms=3, label="value $V_k$")
    ax.semilogy(
        result.t_samples, np.maximum(result.stage_costs, 1e-300), "s-", ms=3, label="stage cost $l_k$"
    )
    ax.semilogy(result.t_samples, result.levels, "^-", ms=3, label="level $e'Pe$")
    ax.axhline(settings.terminal.alpha, color="0.3", linestyle="--", linewidth=1.0, label=r"$\alpha$")
    if result.entered_time is not None:
        for a in axes:
            a.axvline(result.entered_time, color="0.5", linestyle="-.", linewidth=0.9)
        ax.plot([], [], color="0.5", linestyle="-.", label=r"enters $\Omega_\alpha$")
    labels = ("angle (rad)", "velocity (rad/s)", "torque (N m)", "value, cost, level")
    for a, label in zip(axes, labels, strict=True):
        a.set_ylabel(label)
        a.grid(True, alpha=0.4)
        a.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    axes[-1].set_xlabel("time t (s)")
    axes[-1].set_xlim(0.0, float(result.t[-1]))
    fig.suptitle(
        title
        or (
            f"receding-horizon NMPC, T = {settings.horizon:g} s, delta = {settings.delta:g} s; "
            f"worst decrease margin {result.worst_relative_margin:.2e} V_k"
        ),
        fontsize="medium",
    )
    return fig
