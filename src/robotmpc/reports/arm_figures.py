"""Figures of an arm's motion with one row of panels per joint (position, velocity, input).

The per-unit layout of ``robotmpc.reports.figures`` puts every joint of a row in one axes:
readable for two or three joints, a tangle for seven. Here each joint has its own row, and
the columns are its position (rad or m), velocity (rad/s or m/s) and input (N m or N). Every
panel is titled with the variable's name and unit (``q:panda_joint1 (rad)``) and its bounds;
finite bounds are drawn as dashed lines, the target as a dotted line, and the time axis is
shared. The y range follows the motion: a bound more than one data span away from the
motion stays off the visible range (its value is in the panel's title) so that a torque of
5 N m under a limit of 87 N m is not drawn as a flat line.

``plot_trajectories`` and ``plot_closed_loop`` choose this layout by themselves for an arm
whose variables follow the joint convention (``q:NAME``, ``dq:NAME``, and one input per
joint), and for any arm with ``layout="joints"``. With obstacle constraints a panel across the
columns below the joints shows the clearance (``robotmpc.reports.clearance_figures``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.base import Variables
from robotmpc.models.bounds import Bounds
from robotmpc.ocp.results import OcpResult
from robotmpc.reports.clearance_figures import CLEARANCE_HEIGHT, ClearanceSeries, draw_clearance

if TYPE_CHECKING:
    from robotmpc.control.loop import ClosedLoopResult

__all__ = [
    "COLUMNS",
    "joint_figure_height",
    "joint_layout_applies",
    "joint_names_of",
    "plot_joint_closed_loop",
    "plot_joint_trajectories",
    "results_target",
]

COLUMNS = ("position", "velocity", "input")
"""The columns of the joint layout, left to right."""

_BOUND_COLOUR = "0.45"
_TARGET_COLOUR = "0.15"
_WIDTH_IN = 11.0


def joint_names_of(variables: Variables) -> tuple[str, ...] | None:
    """The joint names of an arm in the joint convention (x = ``q:NAME``.., ``dq:NAME``..,
    one input per joint), else None."""
    nq = variables.nq
    if nq is None or variables.nx != 2 * nq or variables.nu != nq:
        return None
    names = []
    for position, velocity in zip(variables.x_names[:nq], variables.x_names[nq:], strict=True):
        kind, _, joint = position.partition(":")
        if kind != "q" or not joint or velocity != f"dq:{joint}":
            return None
        names.append(joint)
    return tuple(names)


def joint_layout_applies(variables: Variables, layout: str) -> bool:
    """Whether a figure of ``variables`` takes the joint layout under ``layout``.

    ``"auto"``: for an arm in the joint convention (``joint_names_of``); ``"joints"``: for
    any arm (x = [q, dq], one input per joint), else ConfigError; ``"units"``: never.
    """
    if layout == "units":
        return False
    if layout == "auto":
        return joint_names_of(variables) is not None
    if layout == "joints":
        nq = variables.nq
        if nq is None or variables.nx != 2 * nq or variables.nu != nq:
            raise ConfigError(
                "`layout='joints'` needs an arm: x = [q, dq] (nx = 2 nq) and one input per joint; "
                f"got nx = {variables.nx}, nu = {variables.nu}, nq = {nq}"
            )
        return True
    raise ConfigError(f"`layout` must be one of auto, units, joints; got {layout!r}")


def joint_figure_height(joints: int) -> float:
    """Inches: 1.45 per joint row plus room for the title, legend and time axis."""
    return 1.6 + 1.45 * joints


def _bounds_text(low: float, high: float) -> str:
    """``±87``, ``[-3.07, -0.0698]``, ``>= -0.5`` or ``""`` for the panel's title."""
    if math.isfinite(low) and math.isfinite(high):
        if math.isclose(low, -high):
            return f"±{high:.3g}"
        return f"[{low:.3g}, {high:.3g}]"
    if math.isfinite(low):
        return f"≥ {low:.3g}"
    if math.isfinite(high):
        return f"≤ {high:.3g}"
    return ""


def _panel_title(label: str, unit: str, low: float, high: float) -> str:
    text = f"{label} ({unit})" if unit else label
    bounds = _bounds_text(low, high)
    return f"{text}, bounds {bounds}" if bounds else text


def _focus(ax: Axes, data: Sequence[NDArray[np.float64]], lines: Sequence[float]) -> None:
    """Set the y range to the data and the near lines (bounds, target) with a margin.

    A line counts as near when it lies within one data span of the data; the others stay
    drawn but outside the view.
    """
    values = np.concatenate([np.ravel(d) for d in data]) if data else np.zeros(0)
    values = values[np.isfinite(values)]
    if values.size == 0:
        return
    low, high = float(values.min()), float(values.max())
    span = high - low
    if span <= 1e-12 * max(1.0, abs(high)):
        span = max(0.1 * abs(high), 1e-3)
    for value in lines:
        if math.isfinite(value) and low - span <= value <= high + span:
            low, high = min(low, value), max(high, value)
    margin = 0.06 * (high - low) if high > low else 0.5 * span
    ax.set_ylim(low - margin, high + margin)


def _decorate(
    ax: Axes,
    title: str,
    low: float,
    high: float,
    target: float | None,
    data: Sequence[NDArray[np.float64]],
) -> None:
    """Bounds (dashed), target (dotted), title, grid and the focused y range of one panel."""
    for value in (low, high):
        if math.isfinite(value):
            ax.axhline(value, color=_BOUND_COLOUR, linestyle="--", linewidth=1.0)
    if target is not None and math.isfinite(target):
        ax.axhline(target, color=_TARGET_COLOUR, linestyle=":", linewidth=1.4)
    ax.set_title(title, fontsize="small", loc="left")
    ax.grid(True, alpha=0.4)
    ax.tick_params(labelsize="small")
    _focus(ax, data, [low, high] if target is None else [low, high, target])


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_PanelData = tuple[list[list[NDArray[np.float64]]], list[list[NDArray[np.float64]]]]
"""The data drawn in each state panel and each input panel (a list of arrays per panel)."""


def _grid(fig: Figure, joints: int, panel: bool) -> tuple[NDArray[np.object_], Axes | None]:
    """The (joints, 3) axes over a shared time axis and, with ``panel``, one more axes across
    the columns below them (the clearance)."""
    if not panel:
        return np.asarray(fig.subplots(joints, len(COLUMNS), sharex=True, squeeze=False), dtype=object), None
    axes = fig.subplots(
        joints + 1, len(COLUMNS), sharex=True, squeeze=False, height_ratios=[1.0] * joints + [1.3]
    )
    spec = axes[-1, 0].get_subplotspec().get_gridspec()
    for ax in axes[-1]:
        ax.remove()
    below = fig.add_subplot(spec[joints, :], sharex=axes[0, 0])
    return np.asarray(axes[:-1], dtype=object), below


def _limits(
    bounds: Bounds | None, nx: int, nu: int
) -> tuple[list[float], list[float], list[float], list[float]]:
    if bounds is None:
        inf = math.inf
        return [-inf] * nx, [inf] * nx, [-inf] * nu, [inf] * nu
    return list(bounds.x_min), list(bounds.x_max), list(bounds.u_min), list(bounds.u_max)


def _decorate_grid(
    grid: NDArray[np.object_],
    variables: Variables,
    labels: tuple[Sequence[str], Sequence[str]],
    bounds: Bounds | None,
    target: NDArray[np.float64] | None,
    data: _PanelData,
    panel: Axes | None = None,
) -> None:
    """Every panel's bounds, target and title; ``data`` the drawn x columns and u columns;
    the time axis's label on the bottom row, or on ``panel`` below the grid."""
    nq = grid.shape[0]
    x_low, x_high, u_low, u_high = _limits(bounds, variables.nx, variables.nu)
    x_labels, u_labels = labels
    x_data, u_data = data
    for j in range(nq):
        for column, i in ((0, j), (1, nq + j)):
            _decorate(
                grid[j, column],
                _panel_title(x_labels[i], variables.x_units[i], x_low[i], x_high[i]),
                x_low[i],
                x_high[i],
                None if target is None else float(target[i]),
                x_data[i],
            )
        _decorate(
            grid[j, 2],
            _panel_title(u_labels[j], variables.u_units[j], u_low[j], u_high[j]),
            u_low[j],
            u_high[j],
            None,
            u_data[j],
        )
    for ax in grid[-1, :] if panel is None else [panel]:
        ax.set_xlabel("time t (s)")


def _legend(fig: Figure, handles: list[Line2D], title: str | None) -> None:
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4), fontsize="small")
    if title:
        fig.suptitle(title)


def _guides(bounds: Bounds | None, target: NDArray[np.float64] | None) -> list[Line2D]:
    """Legend entries of the target and bound lines, when drawn."""
    handles = []
    if target is not None:
        handles.append(Line2D([], [], color=_TARGET_COLOUR, linestyle=":", linewidth=1.4, label="target"))
    if bounds is not None and any(
        math.isfinite(v) for v in (*bounds.x_min, *bounds.x_max, *bounds.u_min, *bounds.u_max)
    ):
        handles.append(Line2D([], [], color=_BOUND_COLOUR, linestyle="--", linewidth=1.0, label="bounds"))
    return handles


def results_target(results: Sequence[OcpResult]) -> NDArray[np.float64] | None:
    """The target the results share, x(tf) - terminal_error (nx,), or None when they do not
    agree (or a result's numbers are not finite)."""
    targets = [np.asarray(r.x[-1] - r.terminal_error, dtype=float) for r in results]
    first = targets[0]
    if first.shape != results[0].x[-1].shape or not np.all(np.isfinite(first)):
        return None
    if all(t.shape == first.shape and np.allclose(t, first, rtol=1e-9, atol=1e-9) for t in targets):
        return first
    return None


def _joint_canvas(
    variables: Variables, clearance: Sequence[ClearanceSeries] = ()
) -> tuple[int, Figure, NDArray[np.object_], _PanelData, Axes | None]:
    """An empty joint figure: nq, the figure, its (nq, 3) grid of axes, one empty list per
    state and per input for the plotted data (what ``_decorate_grid`` scales the panels to),
    and with ``clearance`` the panel below the grid where it is drawn (else None)."""
    nq = variables.nq
    assert nq is not None  # joint_layout_applies checked it
    height = joint_figure_height(nq) + (CLEARANCE_HEIGHT if clearance else 0.0)
    fig = _new_figure((_WIDTH_IN, height))
    x_data: list[list[NDArray[np.float64]]] = [[] for _ in range(variables.nx)]
    u_data: list[list[NDArray[np.float64]]] = [[] for _ in range(variables.nu)]
    grid, panel = _grid(fig, nq, bool(clearance))
    if panel is not None:
        draw_clearance(panel, clearance)
    return nq, fig, grid, (x_data, u_data), panel


def _finish_joint_figure(
    fig: Figure,
    grid: NDArray[np.object_],
    variables: Variables,
    labels: tuple[Sequence[str], Sequence[str]],
    bounds: Bounds | None,
    target: NDArray[np.float64] | None,
    data: _PanelData,
    span: tuple[float, float],
    handles: list[Line2D],
    title: str | None,
    panel: Axes | None = None,
) -> None:
    """Titles, bounds and targets on the panels, the time axis over ``span`` (s), and the
    legend: ``handles`` then the bounds' and target's guides; ``panel`` the clearance below."""
    _decorate_grid(grid, variables, labels, bounds, target, data, panel)
    grid[-1, 0].set_xlim(*span)
    _legend(fig, [*handles, *_guides(bounds, target)], title)


def plot_joint_trajectories(
    results: Sequence[OcpResult],
    legend_names: Sequence[str],
    variables: Variables,
    labels: tuple[Sequence[str], Sequence[str]],
    *,
    bounds: Bounds | None,
    target: NDArray[np.float64] | None,
    title: str | None,
    clearance: Sequence[ClearanceSeries] = (),
) -> Figure:
    """Open-loop solutions of an arm, one row per joint; ``labels`` the states' and inputs'
    names for the panels' titles, ``clearance`` the obstacle panel's series (none: no panel)
    (checked inputs: see ``robotmpc.reports.figures.plot_trajectories``, which calls this)."""
    nq, fig, grid, (x_data, u_data), panel = _joint_canvas(variables, clearance)
    handles = []
    for k, result in enumerate(results):
        colour = f"C{k % 10}"
        for j in range(nq):
            for column, i in ((0, j), (1, nq + j)):
                grid[j, column].plot(result.t, result.x[:, i], color=colour, linewidth=1.6)
                x_data[i].append(result.x[:, i])
            grid[j, 2].stairs(result.u[:, j], result.t, baseline=None, color=colour, linewidth=1.6)
            u_data[j].append(result.u[:, j])
        handles.append(Line2D([], [], color=colour, linewidth=2.0, label=legend_names[k]))
    span = (min(float(r.t[0]) for r in results), max(float(r.t[-1]) for r in results))
    _finish_joint_figure(
        fig, grid, variables, labels, bounds, target, (x_data, u_data), span, handles, title, panel
    )
    return fig


def plot_joint_closed_loop(
    result: ClosedLoopResult,
    variables: Variables,
    labels: tuple[Sequence[str], Sequence[str]],
    *,
    bounds: Bounds | None,
    target: NDArray[np.float64] | None,
    title: str | None,
    clearance: Sequence[ClearanceSeries] = (),
) -> Figure:
    """A closed loop of an arm, one row per joint: the plant's states with the estimates at
    the sampling times, the applied inputs with every step's plan; ``labels`` and
    ``clearance`` as for ``plot_joint_trajectories`` (checked inputs: see
    ``robotmpc.reports.figures.plot_closed_loop``, which calls this)."""
    nq, fig, grid, (x_data, u_data), panel = _joint_canvas(variables, clearance)
    applied = result.u.shape[0]
    estimates = result.t_samples.shape[0] > 1  # an open loop's one sample is its start
    for j in range(nq):
        for column, i in ((0, j), (1, nq + j)):
            ax = grid[j, column]
            ax.plot(result.t_dense, result.x_dense[:, i], color="C0", linewidth=1.6)
            x_data[i].append(result.x_dense[:, i])
            if estimates:
                ax.plot(result.t_samples, result.x_hat[:, i], "o", ms=3, color="C1", alpha=0.7)
                x_data[i].append(result.x_hat[:, i])
        ax = grid[j, 2]
        for plan in result.plans:
            ax.stairs(plan.u[:, j], plan.t, baseline=None, color="0.55", alpha=0.45, linewidth=0.8)
            u_data[j].append(plan.u[:, j])
        if applied:
            ax.stairs(result.u[:, j], result.t[: applied + 1], baseline=None, color="C0", linewidth=1.6)
            u_data[j].append(result.u[:, j])
    handles = [
        Line2D([], [], color="C0", linewidth=2.0, label="plant (states, applied input)"),
        *(
            [Line2D([], [], color="C1", marker="o", ms=4, linestyle="none", label="estimate")]
            if estimates
            else []
        ),
        Line2D([], [], color="0.55", alpha=0.6, linewidth=1.0, label="plans"),
    ]
    span = (0.0, float(result.settings.tf))
    _finish_joint_figure(
        fig, grid, variables, labels, bounds, target, (x_data, u_data), span, handles, title, panel
    )
    return fig
