"""The clearance panel of the trajectory figures: how close the arm comes to the obstacles.

When a plan or a closed loop has obstacle constraints
(``robotmpc.ocp.obstacles.ObstacleConstraint``), ``plot_trajectories``, ``plot_closed_loop``
and ``plot_receding_horizon`` (``robotmpc.reports.figures``) add one panel: the smallest signed
distance over every (link shape, obstacle) pair against time, in mm, at the plan's nodes
(markers) and along the plant's dense motion (a line), the margin dashed and contact (0)
solid, the closest pair in the panel's title. The distances are the constraints' own
(``clearance_profile``), the values the solver kept.

The y axis is linear near contact (within +-max(20 mm, 2 margins)) and logarithmic beyond
(matplotlib's ``symlog``), so that a 10 mm margin stays readable beside a motion that is a
metre away most of the time.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.ticker import FuncFormatter, NullLocator
from numpy.typing import ArrayLike

from robotmpc.ocp.obstacles import ClearanceProfile, clearance_profile, obstacle_constraints
from robotmpc.ocp.problems import StateConstraint

__all__ = [
    "CLEARANCE_HEIGHT",
    "ClearanceSeries",
    "distance_axis",
    "draw_clearance",
    "merged_profile",
    "motion_series",
]

CLEARANCE_HEIGHT = 2.0
"""Inches a figure grows by for its clearance panel."""

_LINEAR_MM = 20.0  # the y axis is linear at least within +-this, mm
_MARGIN_COLOUR = "C3"


@dataclass(frozen=True)
class ClearanceSeries:
    """One motion's smallest distance over time (``profile``, m) as the panel draws it:
    markers (a plan's nodes, a closed loop's plans' nodes) or, ``dense``, a line (the plant's
    motion); its colour and label."""

    profile: ClearanceProfile
    dense: bool
    colour: str
    label: str


def merged_profile(constraints: Sequence[StateConstraint], t: ArrayLike, x: ArrayLike) -> ClearanceProfile:
    """The smallest row of every constraint at each sample, one profile: the rows' names and
    margins in the constraints' order (``clearance_profile`` of each)."""
    profiles = [clearance_profile(c, t, x) for c in constraints]
    offsets = np.cumsum([0] + [len(p.names) for p in profiles[:-1]])
    distances = np.array([p.distance for p in profiles])
    rows = np.array([p.row + offset for p, offset in zip(profiles, offsets, strict=True)])
    which = np.argmin(distances, axis=0)
    columns = np.arange(distances.shape[1])
    return ClearanceProfile(
        profiles[0].t,
        distances[which, columns],
        rows[which, columns],
        tuple(name for p in profiles for name in p.names),
        tuple(margin for p in profiles for margin in p.margins),
    )


def motion_series(
    constraints: Sequence[StateConstraint], motions: Sequence[tuple[ArrayLike, ArrayLike, bool, str, str]]
) -> list[ClearanceSeries]:
    """The series of the obstacle constraints among ``constraints`` along ``motions`` (t (n,)
    s, x (n, nx), dense, colour, label); [] without an obstacle constraint (no panel)."""
    obstacles = obstacle_constraints(tuple(constraints))
    if not obstacles:
        return []
    return [
        ClearanceSeries(merged_profile(obstacles, t, x), dense, colour, label)
        for t, x, dense, colour, label in motions
    ]


def _closest_text(series: ClearanceSeries) -> str:
    near = series.profile.closest()
    return f"{series.label} {near.distance * 1e3:.2f} mm ({near.pair}, t = {near.t:.2f} s)"


def _nice_step(rough: float) -> float:
    """1, 2 or 5 times a power of ten, the nearest at or below ``rough`` (> 0)."""
    power = 10.0 ** np.floor(np.log10(rough))
    return float(max(m * power for m in (1.0, 2.0, 5.0) if m * power <= rough))


def distance_axis(
    ax: Axes, values_mm: ArrayLike, margins: Sequence[float], *, headroom: float = 2.5
) -> float:
    """A y axis of distances (mm) linear within +-L (L = max(20 mm, 2 margins), m) and
    logarithmic beyond (``symlog``), ticks at 0, the margins, +-L and the powers of ten past it,
    the view over ``values_mm`` with ``headroom`` (a factor) above; returns L in mm."""
    values = np.asarray(values_mm, dtype=float).ravel()
    values = values[np.isfinite(values)] if np.isfinite(values).any() else np.zeros(1)  # a failed plan's NaN
    linear = max(_LINEAR_MM, 2e3 * max(margins, default=0.0))
    ax.set_yscale("symlog", linthresh=linear, linscale=1.5)
    low, high = min(float(values.min()), 0.0), max(float(values.max()), linear)
    decades = [10.0**k for k in range(int(np.ceil(np.log10(linear * 1.01))), int(np.log10(high)) + 2)]
    step = _nice_step(linear / 4)
    inside = [k * step for k in range(1, int(linear / step) + 1)]  # the linear range's ticks
    ticks = {0.0, *inside, *(1e3 * m for m in margins), *(d for d in decades if d <= 1.5 * high)}
    if low < 0:
        ticks |= {-t for t in inside if t <= 1.5 * -low} | {-d for d in decades if d <= 1.5 * -low}
    ax.set_yticks(sorted(ticks))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_locator(NullLocator())
    bottom = low * 1.3 if low < -linear else low - 0.15 * linear
    ax.set_ylim(bottom, high * headroom)
    return linear


def draw_clearance(ax: Axes, series: Sequence[ClearanceSeries], *, legend_outside: bool = False) -> None:
    """The panel: each series in mm (markers or a line), the margins dashed, 0 solid; the
    closest approach of each series in the title; the legend inside at the top, or with
    ``legend_outside`` right of the panel (the units layout's rows)."""
    margins = sorted({m for s in series for m in s.profile.margins})
    for s in series:
        mm = 1e3 * s.profile.distance
        if s.dense:
            ax.plot(s.profile.t, mm, color=s.colour, linewidth=1.4, label=s.label)
        else:
            ax.plot(s.profile.t, mm, "o", ms=3.5, color=s.colour, label=s.label, zorder=3)
    for margin in margins:
        ax.axhline(
            1e3 * margin,
            color=_MARGIN_COLOUR,
            linestyle="--",
            linewidth=1.0,
            label=f"margin {1e3 * margin:g} mm",
        )
    ax.axhline(0.0, color="k", linewidth=0.9, label="contact (0)")
    values = np.concatenate([1e3 * s.profile.distance for s in series])
    linear = distance_axis(
        ax, values, margins, headroom=1.5 if legend_outside else 2.5
    )  # room for the legend
    named = series if len(series) <= 2 else [min(series, key=lambda s: float(s.profile.distance.min()))]
    title = "smallest link-obstacle distance; closest: " + "; ".join(_closest_text(s) for s in named)
    # about 0.55 em per character of the small (8.3 pt) font, across the axes (~80 % of the figure)
    inches = ax.get_figure(root=True).get_figwidth()  # type: ignore[union-attr]
    width = int(0.8 * inches * 72 / (0.55 * 8.3))
    ax.set_title(textwrap.fill(title, width), fontsize="small", loc="left")
    ax.set_ylabel(f"distance (mm)\nlog beyond {linear:g}")
    ax.grid(True, alpha=0.4)
    handles, labels = ax.get_legend_handles_labels()
    if legend_outside:
        ax.legend(handles, labels, loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    else:
        ax.legend(handles, labels, loc="upper right", ncols=len(handles), fontsize="small", framealpha=0.85)
