"""Figures of optimal-control solutions, drawn on non-interactive Agg figures.

Every function builds and returns a fresh ``matplotlib.figure.Figure`` with an Agg canvas;
nothing touches pyplot's global state, so the functions are safe in scripts, tests and
worker processes alike. ``save_figure`` writes a figure to a PNG file.

The figures work for any model: the states are drawn in one row per unit (in order of first
appearance: for the two-link arm angles in rad, then velocities in rad/s), the inputs in one
row per unit (torques in N m); names, units and counts come from the results' ``names``
(``robotmpc.models.Variables``) or the controller's model. A real arm (``RobotArm``, names
``q:JOINT``) gets one row per joint instead, with the columns position, velocity and input
(``robotmpc.reports.arm_figures``; ``layout=`` chooses). With obstacle constraints a last panel
shows the smallest link-obstacle distance over time (``robotmpc.reports.clearance_figures``).
"""

from __future__ import annotations

import math
import os
import re
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from robotmpc.errors import ConfigError, OutputError
from robotmpc.models.base import Model, Variables
from robotmpc.models.bounds import Bounds
from robotmpc.ocp.problems import StateConstraint, checked_constraints
from robotmpc.ocp.results import OcpResult
from robotmpc.reports.arm_figures import (
    joint_layout_applies,
    plot_joint_closed_loop,
    plot_joint_trajectories,
    results_target,
)
from robotmpc.reports.clearance_figures import (
    CLEARANCE_HEIGHT,
    ClearanceSeries,
    draw_clearance,
    motion_series,
)

if TYPE_CHECKING:
    from robotmpc.control.loop import ClosedLoopResult

__all__ = ["plot_closed_loop", "plot_series", "plot_trajectories", "save_figure", "set_title"]

_LineStyle = Literal["-", "--", "-.", ":"] | tuple[float, tuple[float, ...]]
_BOUND_COLOUR = "0.35"
# Bounds that differ between the variables of a row, with several results (colour marks the result).
_BOUND_GREYS = ("0.35", "0.6", "0.15", "0.75")
_TARGET_COLOUR = "0.2"
# With one result the variables of a row are told apart by colour; with several, colour marks
# the result and the line style the variable.
_VARIABLE_STYLES: tuple[_LineStyle, ...] = ("-", "-.", (0, (3, 1, 1, 1, 1, 1)), (0, (8, 2)))

_QUANTITIES: Mapping[str, str] = {
    "": "value",
    "rad": "angle",
    "deg": "angle",
    "rad/s": "velocity",
    "deg/s": "velocity",
    "rad/s^2": "acceleration",
    "m": "position",
    "m/s": "velocity",
    "m/s^2": "acceleration",
    "N": "force",
    "N m": "torque",
    "Nm": "torque",
    "kg": "mass",
    "s": "time",
    "J": "energy",
    "W": "power",
    "V": "voltage",
    "A": "current",
    "K": "temperature",
}
"""The quantity a unit measures, for the rows' y labels."""

_GREEK = frozenset(
    [
        "alpha",
        "beta",
        "gamma",
        "delta",
        "epsilon",
        "zeta",
        "eta",
        "theta",
        "iota",
        "kappa",
        "lambda",
        "mu",
        "nu",
        "xi",
        "pi",
        "rho",
        "sigma",
        "tau",
        "upsilon",
        "phi",
        "chi",
        "psi",
        "omega",
        "Gamma",
        "Delta",
        "Theta",
        "Lambda",
        "Xi",
        "Pi",
        "Sigma",
        "Upsilon",
        "Phi",
        "Psi",
        "Omega",
    ]
)
_ACCENTS = (r"\dot", r"\ddot")


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _fitting_lines(text: str, width_in: float, points: float) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``points`` pt (its own line
    breaks kept): about 0.55 em per character of a sans-serif font."""
    chars = max(20, int(width_in * 72 / (0.55 * points)))
    return "\n".join(textwrap.fill(line, chars) for line in text.split("\n"))


def set_title(fig: Figure, title: str, *, fontsize: float | str = "large") -> None:
    """The figure's title, broken into lines that fit its width (a long title is never
    clipped at the figure's edges)."""
    from matplotlib.font_manager import FontProperties

    points = FontProperties(size=fontsize).get_size_in_points()
    fig.suptitle(_fitting_lines(title, 0.96 * fig.get_figwidth(), points), fontsize=fontsize)


def _row_axes(fig: Figure, rows: int) -> list[Axes]:
    """``rows`` axes stacked over a shared time axis."""
    grid = fig.subplots(rows, 1, sharex=True, squeeze=False)
    return [grid[r, 0] for r in range(rows)]


def _figure_height(rows: int) -> float:
    """8 in for three rows, 10 in for four (the two-link arm's figures), 2 in more per row."""
    return 2.0 + 2.0 * rows


# -- names, units and rows ---------------------------------------------------------------------


def quantity_label(unit: str, *, prefix: str = "", fallback: str = "value") -> str:
    """A row's y label: the quantity a unit measures and the unit, e.g. ``"angle (rad)"``.

    ``prefix`` goes before the quantity (``"applied "``); units not in the table are called
    ``fallback``; a dimensionless row is ``"value"``.
    """
    quantity = _QUANTITIES.get(unit, fallback)
    return f"{prefix}{quantity} ({unit})" if unit else f"{prefix}{quantity}"


@dataclass(frozen=True)
class _Symbol:
    """A name in mathtext: ``tex`` with subscript ``sub`` (``"dq1"`` -> ``\\dot q`` and ``1``)."""

    tex: str
    sub: str

    def label(self) -> str:
        if not self.sub:
            return f"${self.tex}$"
        return f"${self.tex}_{self.sub}$" if len(self.sub) == 1 else f"${self.tex}_{{{self.sub}}}$"

    def limit(self, which: str, *, plus_minus: bool, indexed: bool) -> str:
        """``$\\pm u_{\\max,1}$`` and the like; ``indexed`` adds the subscript after the kind."""
        sub = "\\" + which + (f",{self.sub}" if indexed and self.sub else "")
        sign = "\\pm " if plus_minus else ""
        return f"${sign}{self.tex}_{{{sub}}}$"


def _symbol(name: str, names: frozenset[str]) -> _Symbol | None:
    """The mathtext of a name when it is easy: letters with a numeric or ``_`` subscript, Greek
    letters spelled out, and ``d`` (``dd``) before another name as its (second) derivative."""
    order, base = 0, name
    while order < len(_ACCENTS) and base.startswith("d") and base[1:] in names:
        base, order = base[1:], order + 1
    match = (
        re.fullmatch(r"([A-Za-z]+?)_?(\d+)", base)
        or re.fullmatch(r"([A-Za-z]+)_([A-Za-z0-9]+)", base)
        or re.fullmatch(r"([A-Za-z]+)()", base)
    )
    if match is None:
        return None
    letters, sub = match.groups()
    if letters in _GREEK:
        tex = "\\" + letters
    elif len(letters) == 1:
        tex = letters
    else:
        tex = rf"\mathrm{{{letters}}}"
    if order:
        accent = _ACCENTS[order - 1]
        tex = f"{accent} {tex}" if len(letters) == 1 else f"{accent}{{{tex}}}"
    return _Symbol(tex, sub)


def _plain(name: str) -> str:
    return name.replace("$", r"\$")


@dataclass(frozen=True)
class _Row:
    """One row of a figure: the states or inputs (``indices``) of one unit."""

    unit: str
    indices: tuple[int, ...]


def _rows(units: Sequence[str]) -> list[_Row]:
    """The variables grouped by unit, in order of first appearance."""
    groups: dict[str, list[int]] = {}
    for i, unit in enumerate(units):
        groups.setdefault(unit, []).append(i)
    return [_Row(unit, tuple(indices)) for unit, indices in groups.items()]


@dataclass(frozen=True)
class _Names:
    """Legend labels and symbols of a model's states and inputs."""

    variables: Variables
    x_symbols: tuple[_Symbol | None, ...]
    u_symbols: tuple[_Symbol | None, ...]

    @classmethod
    def of(cls, variables: Variables) -> _Names:
        x_set = frozenset(variables.x_names)
        return cls(
            variables,
            tuple(_symbol(name, x_set) for name in variables.x_names),
            tuple(_symbol(name, frozenset(variables.u_names)) for name in variables.u_names),
        )

    @property
    def x_rows(self) -> list[_Row]:
        return _rows(self.variables.x_units)

    @property
    def u_rows(self) -> list[_Row]:
        return _rows(self.variables.u_units)

    def x_label(self, i: int) -> str:
        symbol = self.x_symbols[i]
        return symbol.label() if symbol is not None else _plain(self.variables.x_names[i])

    def u_label(self, i: int) -> str:
        symbol = self.u_symbols[i]
        return symbol.label() if symbol is not None else _plain(self.variables.u_names[i])


def _panel_labels(names: _Names) -> tuple[list[str], list[str]]:
    """The states' and the inputs' labels (for the joint layout's panel titles)."""
    variables = names.variables
    return [names.x_label(i) for i in range(variables.nx)], [names.u_label(j) for j in range(variables.nu)]


def _variables(value: Variables | None, nx: int, nu: int) -> Variables:
    """``value`` if it matches the arrays' dimensions, else generic names."""
    if value is not None and (value.nx, value.nu) == (nx, nu):
        return value
    return Variables.generic(nx, nu)


def _model_variables(model: Any, nx: int, nu: int) -> Variables:
    return _variables(Variables.of(model) if isinstance(model, Model) else None, nx, nu)


# -- bounds and targets ------------------------------------------------------------------------


def _limit_lines(
    low: float, high: float, symbol: _Symbol | None, name: str, *, indexed: bool
) -> list[tuple[float, str]]:
    """(value, legend label) of a variable's finite limits: one +- label when symmetric."""
    if math.isfinite(high) and math.isclose(low, -high):
        label = symbol.limit("max", plus_minus=True, indexed=indexed) if symbol else f"±{name} max"
        return [(high, label), (low, "_nolegend_")]
    lines = []
    for value, which in ((low, "min"), (high, "max")):
        if math.isfinite(value):
            lines.append(
                (
                    value,
                    symbol.limit(which, plus_minus=False, indexed=indexed) if symbol else f"{name} {which}",
                )
            )
    return lines


def _draw_bounds(
    ax: Axes,
    indices: Sequence[int],
    lower: Sequence[float],
    upper: Sequence[float],
    symbols: Sequence[_Symbol | None],
    names: Sequence[str],
    colours: Sequence[str] | None,
) -> None:
    """Dashed lines at the finite bounds of the variables ``indices`` of one row.

    When every variable of the row has the same bounds, one set of lines is drawn (labelled
    ``$\\pm \\dot q_{\\max}$`` for the arm's velocities); else each variable's own, in its
    colour (``colours``, one per variable of the row) or in shades of grey.
    """
    if not any(math.isfinite(lower[i]) or math.isfinite(upper[i]) for i in indices):
        return
    row_symbols = [symbols[i] for i in indices]
    shared = len({lower[i] for i in indices}) == 1 and len({upper[i] for i in indices}) == 1
    lines: list[tuple[float, str, str]]
    if shared:
        first = row_symbols[0]
        common = (
            _Symbol(first.tex, "")
            if first is not None and all(s is not None and s.tex == first.tex for s in row_symbols)
            else None
        )
        i = indices[0]
        found = _limit_lines(lower[i], upper[i], common, "", indexed=False)
        if common is None:  # names without a common symbol: one "bounds" entry
            found = [(value, "bounds" if k == 0 else "_nolegend_") for k, (value, _) in enumerate(found)]
        lines = [(value, label, _BOUND_COLOUR) for value, label in found]
    else:
        lines = []
        for k, i in enumerate(indices):
            colour = colours[k] if colours is not None else _BOUND_GREYS[k % len(_BOUND_GREYS)]
            lines.extend(
                (value, label, colour)
                for value, label in _limit_lines(
                    lower[i], upper[i], symbols[i], _plain(names[i]), indexed=True
                )
            )
    for value, label, colour in lines:
        ax.axhline(value, color=colour, linestyle="--", linewidth=1.0, label=label)


def _draw_x_bounds(ax: Axes, row: _Row, names: _Names, bounds: Bounds, colours: Sequence[str] | None) -> None:
    _draw_bounds(
        ax, row.indices, bounds.x_min, bounds.x_max, names.x_symbols, names.variables.x_names, colours
    )


def _draw_u_bounds(ax: Axes, row: _Row, names: _Names, bounds: Bounds, colours: Sequence[str] | None) -> None:
    _draw_bounds(
        ax, row.indices, bounds.u_min, bounds.u_max, names.u_symbols, names.variables.u_names, colours
    )


def _draw_targets(
    ax: Axes,
    row: _Row,
    target: NDArray[np.float64],
    *,
    colours: Sequence[str] | None = None,
    linewidth: float = 1.4,
    label: str = "target",
) -> None:
    """Dotted lines at the target of every state of the row (one legend entry ``label``)."""
    for k, i in enumerate(row.indices):
        ax.axhline(
            float(target[i]),
            color=_TARGET_COLOUR if colours is None else colours[k],
            linestyle=":",
            linewidth=linewidth,
            label=label if k == 0 else "_nolegend_",
        )


def _row_colours(row: _Row) -> list[str]:
    return [f"C{k % 10}" for k in range(len(row.indices))]


def _check_bounds(bounds: Any, nx: int, nu: int) -> Bounds | None:
    if bounds is None:
        return None
    if not isinstance(bounds, Bounds):
        raise ConfigError(f"`bounds` must be Bounds or None, got {type(bounds).__name__}")
    return bounds.check_dimensions(nx, nu)


def _check_target(x_target: Any, nx: int) -> NDArray[np.float64] | None:
    if x_target is None:
        return None
    try:
        target = np.asarray(x_target, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`x_target` must be a sequence of numbers, got {x_target!r}") from None
    if target.shape != (nx,):
        raise ConfigError(f"`x_target` must have shape ({nx},), got {target.shape}")
    return target


def _finish_rows(axes: Sequence[Axes], labels: Sequence[str], *, fontsize: str | None = None) -> None:
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.4)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=fontsize)


# -- open-loop solutions -----------------------------------------------------------------------


def _check_results(results: Sequence[OcpResult]) -> list[OcpResult]:
    if isinstance(results, OcpResult):
        raise ConfigError("`results` must be a sequence of OcpResult; wrap a single result in a list")
    checked = list(results)
    if not checked:
        raise ConfigError("`results` must contain at least one OcpResult, got an empty sequence")
    for i, result in enumerate(checked):
        if not isinstance(result, OcpResult):
            raise ConfigError(f"`results[{i}]` must be an OcpResult, got {type(result).__name__}")
    first = checked[0]
    if first.x.ndim != 2 or first.u.ndim != 2:
        raise ConfigError(
            f"`results[0].x` and `.u` must be 2-D, got shapes {first.x.shape} and {first.u.shape}"
        )
    nx, nu = first.x.shape[1], first.u.shape[1]
    for i, result in enumerate(checked):
        n = result.t.shape[0] - 1
        if result.t.ndim != 1 or n < 1:
            raise ConfigError(f"`results[{i}].t` must have shape (N+1,) with N >= 1, got {result.t.shape}")
        if result.x.shape != (n + 1, nx):
            raise ConfigError(f"`results[{i}].x` must have shape ({n + 1}, {nx}), got {result.x.shape}")
        if result.u.shape != (n, nu):
            raise ConfigError(f"`results[{i}].u` must have shape ({n}, {nu}), got {result.u.shape}")
    return checked


def _results_variables(results: Sequence[OcpResult]) -> Variables:
    """The first result's names that know their model, else generic ones."""
    nx, nu = results[0].x.shape[1], results[0].u.shape[1]
    known = next((r.variables for r in results if r.variables is not None), None)
    return _variables(known, nx, nu)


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


def plot_trajectories(
    results: Sequence[OcpResult],
    *,
    labels: Sequence[str] | None = None,
    bounds: Bounds | None = None,
    x_target: Sequence[float] | None = None,
    title: str | None = None,
    layout: str = "auto",
    constraints: Sequence[StateConstraint] = (),
) -> Figure:
    """States and inputs of open-loop solutions over time, one row per unit.

    The rows share the time axis (s): the states grouped by unit in order of first
    appearance, then the inputs grouped by unit, drawn as stairs (u[k] held on
    [t[k], t[k+1]) up to tf). For the two-link arm: angles q1, q2 (rad); velocities dq1,
    dq2 (rad/s); torques u1, u2 (N m). Names and units are the results' ``names``. With one
    result the variables of a row are told apart by colour; with several, each result has
    its colour and the variables their line styles (solid, dash-dotted, ...).

    Parameters
    ----------
    results:
        One or more solutions of the same model, overlaid; each needs t (N+1,),
        x (N+1, nx), u (N, nu).
    labels:
        One legend entry per result. Default: ``"cost ..."``, or ``"tf ... s"`` when the
        end times differ; a failed solve's default label names its status.
    bounds:
        When given, its finite limits (u_min, u_max, x_min, x_max) are drawn as dashed lines.
    x_target:
        The results' common target state, shape (nx,); drawn as dotted lines on every state row.
    title:
        Figure title.
    layout:
        ``"units"``: the rows described above. ``"joints"`` (an arm, x = [q, dq]): one row
        per joint, the columns position, velocity and input
        (``robotmpc.reports.arm_figures``); without ``x_target`` the results' own target
        (x(tf) - terminal_error) is drawn when they share it. ``"auto"`` (default): joints
        for an arm whose names follow the joint convention (``q:NAME``, a ``RobotArm``),
        else units.
    constraints:
        The problem's path constraints; its obstacle constraints
        (``robotmpc.ocp.obstacles.ObstacleConstraint``) add a last panel, the smallest
        link-obstacle distance at each result's nodes in mm
        (``robotmpc.reports.clearance_figures``). Without one the figure is as before.

    Returns
    -------
    matplotlib.figure.Figure
        With one axes per row, top to bottom (states, then inputs, then the clearance); in
        the joint layout nq x 3 axes, row by row, then the clearance panel.

    Raises
    ------
    ConfigError
        If ``results`` is empty or malformed, ``labels`` does not match it in length,
        ``bounds`` does not fit the model or ``x_target`` does not have shape (nx,).
    """
    checked = _check_results(results)
    legend_names = _check_labels(labels, checked)
    names = _Names.of(_results_variables(checked))
    nx, nu = names.variables.nx, names.variables.nu
    limits = _check_bounds(bounds, nx, nu)
    target = _check_target(x_target, nx)
    clearance = _plan_clearance(constraints, checked, legend_names, nx)
    if joint_layout_applies(names.variables, layout):
        return plot_joint_trajectories(
            checked,
            legend_names,
            names.variables,
            _panel_labels(names),
            bounds=limits,
            target=target if target is not None else results_target(checked),
            title=title,
            clearance=clearance,
        )

    x_rows, u_rows = names.x_rows, names.u_rows
    rows = [*x_rows, *u_rows]
    fig, axes, panel = _rows_with_panel(len(rows), bool(clearance))
    x_axes, u_axes = axes[: len(x_rows)], axes[len(x_rows) :]
    single = len(checked) == 1

    def look(i: int, k: int) -> tuple[str, _LineStyle]:
        """Colour and line style of variable k of a row in result i."""
        if single:
            return f"C{k % 10}", "-"
        return f"C{i % 10}", _VARIABLE_STYLES[k % len(_VARIABLE_STYLES)]

    widths = _overlay_widths(checked)

    for i, result in enumerate(checked):
        for ax, row in zip(x_axes, x_rows, strict=True):
            for k, j in enumerate(row.indices):
                colour, style = look(i, k)
                ax.plot(
                    result.t,
                    result.x[:, j],
                    color=colour,
                    linestyle=style,
                    linewidth=widths[i],
                    label=names.x_label(j) if single else "_nolegend_",
                )
        for ax, row in zip(u_axes, u_rows, strict=True):
            for k, j in enumerate(row.indices):
                colour, style = look(i, k)
                ax.stairs(
                    result.u[:, j],
                    result.t,
                    baseline=None,
                    color=colour,
                    linestyle=style,
                    linewidth=widths[i],
                    label=names.u_label(j) if single else "_nolegend_",
                )

    if target is not None:
        for ax, row in zip(x_axes, x_rows, strict=True):
            _draw_targets(ax, row, target)
    if limits is not None:
        for ax, row in zip(x_axes, x_rows, strict=True):
            _draw_x_bounds(ax, row, names, limits, _row_colours(row) if single else None)
        for ax, row in zip(u_axes, u_rows, strict=True):
            _draw_u_bounds(ax, row, names, limits, _row_colours(row) if single else None)

    if not single:
        # The variables' entries as black proxies of the line styles, ahead of the bound/target entries.
        row_labels = [
            *([names.x_label(j) for j in row.indices] for row in x_rows),
            *([names.u_label(j) for j in row.indices] for row in u_rows),
        ]
        for ax, entries in zip(axes, row_labels, strict=True):
            proxies = [
                Line2D([], [], color="k", linestyle=_VARIABLE_STYLES[k % len(_VARIABLE_STYLES)], label=label)
                for k, label in enumerate(entries)
            ]
            handles, _ = ax.get_legend_handles_labels()
            ax.legend(handles=[*proxies, *handles], loc="center left", bbox_to_anchor=(1.01, 0.5))
    else:
        for ax in axes:
            ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5))

    if single:
        result_handles = [Line2D([], [], linestyle="none")]
    else:
        result_handles = [
            Line2D([], [], color=f"C{i % 10}", linewidth=widths[i]) for i in range(len(checked))
        ]
    # The results' legend sits above the first row, in as many columns as fit the figure.
    top = axes[0]
    results_legend = Legend(
        top,
        result_handles,
        legend_names,
        loc="lower center",
        bbox_to_anchor=(0.5, 1.0),
        ncols=_legend_columns(legend_names, 0.8 * fig.get_figwidth()),
        handlelength=0.0 if single else 2.0,
        frameon=False,
    )
    top.add_artist(results_legend)
    results_legend.set_clip_on(False)  # else the layout takes it for clipped and leaves no room

    for ax, row in zip(x_axes, x_rows, strict=True):
        ax.set_ylabel(quantity_label(row.unit, fallback="state"))
    for ax, row in zip(u_axes, u_rows, strict=True):
        ax.set_ylabel(quantity_label(row.unit, fallback="input"))
    if panel is not None:
        draw_clearance(panel, clearance, legend_outside=True)
    bottom = panel or axes[-1]
    bottom.set_xlabel("time t (s)")
    t_start = min(float(r.t[0]) for r in checked)
    t_end = max(float(r.t[-1]) for r in checked)
    bottom.set_xlim(t_start, t_end)
    for ax in axes:
        ax.grid(True, alpha=0.4)
    if title is not None:
        set_title(fig, title)
    return fig


def _rows_with_panel(rows: int, panel: bool) -> tuple[Figure, list[Axes], Axes | None]:
    """A figure of ``rows`` rows over a shared time axis, and with ``panel`` one more at the
    bottom for the clearance (``CLEARANCE_HEIGHT`` in taller)."""
    extra = CLEARANCE_HEIGHT if panel else 0.0
    fig = _new_figure((8.0, _figure_height(rows) + extra))
    axes = _row_axes(fig, rows + int(panel))
    return fig, axes[:rows], axes[rows] if panel else None


def _plan_clearance(
    constraints: Sequence[StateConstraint], results: Sequence[OcpResult], labels: Sequence[str], nx: int
) -> list[ClearanceSeries]:
    """The clearance at each result's nodes (markers in its colour; labelled "at the nodes"
    for one result, by the results' labels for several); [] without obstacle constraints."""
    checked = checked_constraints(tuple(constraints), nx)
    single = len(results) == 1
    motions = [
        (r.t, r.x, False, f"C{i % 10}", "at the nodes" if single else labels[i])
        for i, r in enumerate(results)
    ]
    return motion_series(checked, motions)


def _overlay_widths(results: Sequence[OcpResult]) -> list[float]:
    """Line widths of overlaid results: 1.6, and 3.6 for a result whose states a later one
    (drawn over it) follows within 2 % of each state's range, so that it still shows on
    both sides of that one."""
    widths = [1.6] * len(results)
    for i, result in enumerate(results):
        for later in results[i + 1 :]:
            if later.x.shape != result.x.shape or not np.allclose(later.t, result.t):
                continue
            span = np.ptp(np.concatenate([result.x, later.x]), axis=0)
            if np.all(np.abs(later.x - result.x).max(axis=0) <= 0.02 * np.maximum(span, 1e-12)):
                widths[i] = 3.6
                break
    return widths


def _legend_columns(labels: Sequence[str], width_in: float) -> int:
    """How many legend entries fit side by side in ``width_in`` inches (10 pt text, a 2 em
    handle and spacing each)."""
    room = width_in * 72 / (0.55 * 10)  # characters of 10 pt text across the figure
    longest = max(len(label) for label in labels) + 7
    return max(1, min(len(labels), int(room // longest)))


def _category_label(name: str, width: int = 12) -> str:
    """A category's tick label, broken at a ``-`` or a space near its middle when long."""
    if len(name) <= width:
        return name
    breaks = [i for i, c in enumerate(name) if c in "- "]
    if not breaks:
        return name
    at = min(breaks, key=lambda i: abs(i - len(name) / 2))
    head, tail = name[: at + 1].rstrip(), name[at + 1 :]
    return f"{head}\n{_category_label(tail, width)}"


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
    if categorical:
        # Categories have no order or distance between them: markers only, one per category.
        positions = np.arange(len(xs), dtype=float)
        for k, (name, array) in enumerate(data.items()):
            ax.plot(positions, array, marker=markers[k % len(markers)], ms=8, linestyle="none", label=name)
        ax.set_xticks(positions, [_category_label(str(x)) for x in xs])
        ax.set_xlim(-0.5, len(xs) - 0.5)
    else:
        for k, (name, array) in enumerate(data.items()):
            ax.plot(xs, array, marker=markers[k % len(markers)], linewidth=1.5, label=name)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, axis="y" if categorical else "both", alpha=0.4)
    ax.legend()
    if title is not None:
        ax.set_title(_fitting_lines(title, 0.9 * fig.get_figwidth(), 12.0))
    return fig


def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` as PNG, creating parent directories; return the path.

    Raises
    ------
    ConfigError
        If ``path`` does not end in ``.png`` or is a directory.
    OutputError
        If the file cannot be written.
    """
    target = Path(path)
    if target.suffix.lower() != ".png":
        raise ConfigError(f"`path` must end in .png, got {str(target)!r}")
    try:
        if target.is_dir():
            raise ConfigError(f"`path` {str(target)!r} is a directory; give a file name ending in .png")
        target.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(target, format="png", dpi=dpi)
    except OSError as exc:
        raise OutputError(f"cannot write the figure {str(target)!r}: {exc.strerror or exc}") from None
    return target


# -- closed loops ------------------------------------------------------------------------------


def _plans_label(names: _Names, j: int) -> str:
    """The legend entry of input j's plans: ``"plans, joint 1"`` for an arm's joint torques."""
    variables = names.variables
    if variables.nq is not None and variables.nq == variables.nu:
        return f"plans, joint {j + 1}"
    return f"plans, {names.u_label(j)}"


def plot_closed_loop(
    result: ClosedLoopResult,
    *,
    bounds: Bounds | None = None,
    x_target: Sequence[float] | None = None,
    title: str | None = None,
    layout: str = "auto",
) -> Figure:
    """The report's closed-loop layout (figures 10 to 12), one row per unit.

    The states by unit (for the arm: angles in rad, velocities in rad/s) with the estimates
    at the sampling times as markers, their bounds and the target; the applied inputs by
    unit as stairs; and every step's planned inputs overlaid as thin stairs (they coincide
    without noise or mismatch, figure 10). Names and units come from the controller's model
    (``result.settings.model``).

    Parameters
    ----------
    result: the closed loop (``robotmpc.control.loop.simulate_closed_loop``).
    bounds: the bounds to draw (default the controller's, ``result.settings.bounds``).
    x_target: the target state, shape (nx,) (default the controller's, ``settings.x_target``).
    title: figure title.
    layout: ``"units"`` (the rows above), ``"joints"`` (an arm: one row per joint, columns
        position, velocity and input, the plans drawn with the applied input) or
        ``"auto"`` (default: joints for an arm in the joint convention, a ``RobotArm``).

    With obstacle constraints in the settings (``ObstacleConstraint``) a last panel shows the
    smallest link-obstacle distance (mm) at the nodes of every plan's applied part (markers)
    and along the plant's dense motion (a line), the margin dashed, contact at 0
    (``robotmpc.reports.clearance_figures``).
    """
    from robotmpc.control.loop import ClosedLoopResult as _ClosedLoopResult

    if not isinstance(result, _ClosedLoopResult):
        raise ConfigError(f"`result` must be a ClosedLoopResult, got {type(result).__name__}")
    settings = result.settings
    nx, nu = result.x.shape[1], result.u.shape[1]
    names = _Names.of(_model_variables(settings.model, nx, nu))
    limits = _check_bounds(bounds if bounds is not None else settings.bounds, nx, nu)
    target = _check_target(x_target if x_target is not None else settings.x_target, nx)
    clearance = loop_clearance(
        settings.constraints, result.plans, settings.intervals_per_step, (result.t_dense, result.x_dense)
    )
    if joint_layout_applies(names.variables, layout):
        return plot_joint_closed_loop(
            result,
            names.variables,
            _panel_labels(names),
            bounds=limits,
            target=target,
            title=title,
            clearance=clearance,
        )

    x_rows, u_rows = names.x_rows, names.u_rows
    fig, axes, panel = _rows_with_panel(len(x_rows) + 2 * len(u_rows), bool(clearance))
    x_axes = axes[: len(x_rows)]
    applied_axes = axes[len(x_rows) : len(x_rows) + len(u_rows)]
    planned_axes = axes[len(x_rows) + len(u_rows) :]
    # An open loop (one sample, at the start) has no estimate to show: its x0 is the start.
    estimates = result.t_samples.shape[0] > 1
    for ax, row in zip(x_axes, x_rows, strict=True):
        for k, j in enumerate(row.indices):
            colour = f"C{k % 10}"
            ax.plot(result.t_dense, result.x_dense[:, j], color=colour, label=names.x_label(j))
            if estimates:
                ax.plot(result.t_samples, result.x_hat[:, j], "o", ms=3, color=colour, alpha=0.6)
    if x_axes and estimates:
        x_axes[0].plot([], [], "o", ms=3, color="0.4", label="estimate")
    for ax, row in zip(applied_axes, u_rows, strict=True):
        for k, j in enumerate(row.indices):
            if result.u.shape[0]:
                ax.stairs(
                    result.u[:, j],
                    result.t[: result.u.shape[0] + 1],
                    baseline=None,
                    color=f"C{k % 10}",
                    label=names.u_label(j),
                )
    for ax, row in zip(planned_axes, u_rows, strict=True):
        for k, j in enumerate(row.indices):
            colour = f"C{k % 10}"
            for plan in result.plans:
                ax.stairs(plan.u[:, j], plan.t, baseline=None, color=colour, alpha=0.35, linewidth=0.8)
    if target is not None:
        for ax, row in zip(x_axes, x_rows, strict=True):
            _draw_targets(ax, row, target, linewidth=1.0)
    if limits is not None:
        for ax, row in zip(x_axes, x_rows, strict=True):
            _draw_x_bounds(ax, row, names, limits, _row_colours(row))
        for row_axes in (applied_axes, planned_axes):
            for ax, row in zip(row_axes, u_rows, strict=True):
                _draw_u_bounds(ax, row, names, limits, _row_colours(row))
    for ax, row in zip(planned_axes, u_rows, strict=True):
        for k, j in enumerate(row.indices):
            ax.plot([], [], color=f"C{k % 10}", alpha=0.5, label=_plans_label(names, j))
    labels = [
        *(quantity_label(row.unit, fallback="state") for row in x_rows),
        *(quantity_label(row.unit, prefix="applied ", fallback="input") for row in u_rows),
        *(quantity_label(row.unit, prefix="planned ", fallback="input") for row in u_rows),
    ]
    _finish_rows(axes, labels, fontsize="small")
    if panel is not None:
        draw_clearance(panel, clearance, legend_outside=True)
    bottom = panel or axes[-1]
    bottom.set_xlabel("time t (s)")
    bottom.set_xlim(0.0, float(settings.tf))
    if title:
        set_title(fig, title)
    return fig


def loop_clearance(
    constraints: Sequence[StateConstraint],
    plans: Sequence[OcpResult],
    per_step: int,
    dense: tuple[Any, Any] | None,
) -> list[ClearanceSeries]:
    """A closed loop's clearance: the nodes of every plan's applied part (nodes 1 to
    ``per_step``: the ones after its start that the plant follows) as markers, the plant's
    ``dense`` motion (t, x) as a line; [] without obstacle constraints."""
    motions: list[tuple[Any, Any, bool, str, str]] = []
    if dense is not None:
        motions.append((*dense, True, "C0", "plant's motion"))
    applied = [(plan.t[1 : per_step + 1], plan.x[1 : per_step + 1]) for plan in plans]
    if any(len(t) for t, _ in applied):
        t = np.concatenate([t for t, _ in applied])
        x = np.vstack([x for _, x in applied])
        motions.append((t, x, False, "C1", "plans' nodes"))
    return motion_series(constraints, motions) if motions else []


# -- stability (issue 4): the region-of-attraction map and the receding-horizon loop ------------

if TYPE_CHECKING:
    from robotmpc.control.receding import RecedingHorizonResult, RegionOfAttraction

__all__ += ["plot_receding_horizon", "plot_region_of_attraction", "quantity_label"]


def plot_region_of_attraction(
    region: RegionOfAttraction,
    *,
    x_target: Sequence[float] | None = None,
    start: Sequence[float] | None = None,
    start_label: str = "start",
    title: str | None = None,
) -> Figure:
    """The region-of-attraction map of the receding-horizon controller over rest states.

    One square per grid point of the two swept states (for the arm: q1, q2 in rad):
    feasible (the controller's problem with horizon T reaches Omega_alpha), infeasible
    (IPOPT declared it), or undecided (the solver stopped without a verdict). The target
    and, when given, the start state (the report's x0) are marked. The axes' names and units
    are the region's model's (``region.variables``).

    Parameters
    ----------
    region: the map (``robotmpc.control.receding.region_of_attraction``).
    x_target: the target state, shape (nx,); its swept entries are marked with a star.
    start: a start state to mark (its swept entries), e.g. the report's x0.
    start_label: its legend entry, followed by its swept entries (``"report's start"``).
    title: figure title (default: the horizon and the count of feasible points).
    """
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from robotmpc.control.receding import RegionOfAttraction as _Region

    if not isinstance(region, _Region):
        raise ConfigError(f"`region` must be a RegionOfAttraction, got {type(region).__name__}")
    variables = region.variables
    grids = (np.asarray(region.q1, dtype=float), np.asarray(region.q2, dtype=float))
    swept = (0, 1)  # the map sweeps the first two joints
    names = _Names.of(variables)
    codes = np.where(region.feasible, 0, np.where(region.status == "infeasible", 1, 2))
    colours = ("#4daf4a", "#e41a1c", "#bdbdbd")
    legend_names = ("feasible: reaches $\\Omega_\\alpha$", "infeasible (IPOPT)", "undecided (solver stopped)")

    def edges(centres: np.ndarray) -> np.ndarray:
        if centres.size == 1:
            return np.array([centres[0] - 0.5, centres[0] + 0.5])
        mids = 0.5 * (centres[1:] + centres[:-1])
        return np.concatenate([[2 * centres[0] - mids[0]], mids, [2 * centres[-1] - mids[-1]]])

    def point(state: Sequence[float]) -> list[float]:
        values = np.asarray(state, dtype=float).ravel()
        return [float(values[i]) for i in swept]

    fig = _new_figure((7.0, 7.4))
    ax = fig.subplots()
    ax.pcolormesh(
        *(edges(grid) for grid in grids),
        codes,
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=2.5,
        edgecolors="white",
        linewidth=0.5,
    )
    handles: list[Patch | Line2D] = [
        Patch(facecolor=colour, label=name)
        for code, (colour, name) in enumerate(zip(colours, legend_names, strict=True))
        if np.any(codes == code)
    ]
    if x_target is not None:
        ax.plot(*point(x_target), marker="*", ms=16, color="gold", mec="black", linestyle="none")
        handles.append(
            Line2D([], [], marker="*", ms=12, color="gold", mec="black", linestyle="none", label="target")
        )
    if start is not None:
        x0 = point(start)
        ax.plot(*x0, marker="X", ms=13, color="black", mec="white", linestyle="none")
        handles.append(
            Line2D(
                [],
                [],
                marker="X",
                ms=11,
                color="black",
                mec="white",
                linestyle="none",
                label=f"{start_label} ({', '.join(f'{v:g}' for v in x0)})",
            )
        )
    x_label, y_label = (
        f"{names.x_label(i)} ({variables.x_units[i]})" if variables.x_units[i] else names.x_label(i)
        for i in swept
    )
    ax.set_xlabel(x_label)
    ax.set_ylabel(y_label)
    if len({variables.x_units[i] for i in swept}) == 1:
        ax.set_aspect("equal")
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize="small")
    rest = ", ".join(variables.x_names[i] if i in swept else "0" for i in range(variables.nx))
    ax.set_title(
        title
        or (
            f"rest states ({rest}) from which the NMPC with T = {region.horizon:g} s "
            f"reaches $\\Omega_\\alpha$\n{region.count} of {region.size} grid points feasible"
        ),
        fontsize="medium",
    )
    return fig


def plot_receding_horizon(result: RecedingHorizonResult, *, title: str | None = None) -> Figure:
    """A receding-horizon closed loop: states, inputs, and the Lyapunov view.

    Rows: the states by unit (for the arm: angles in rad, velocities in rad/s) with the
    target and their bounds, the applied inputs by unit (torques in N m) with their bounds,
    and on a log scale the optimal value V_k, the stage cost accrued per sample l_k and the
    level (x - x_f)'P(x - x_f) against alpha (the entry into Omega_alpha marked); with
    obstacle constraints the clearance (mm) at the plans' applied nodes and along the plant's
    dense motion (``robotmpc.reports.clearance_figures``).
    """
    from robotmpc.control.receding import RecedingHorizonResult as _Result

    if not isinstance(result, _Result):
        raise ConfigError(f"`result` must be a RecedingHorizonResult, got {type(result).__name__}")
    settings = result.settings
    nx, nu = result.x.shape[1], result.u.shape[1]
    names = _Names.of(_model_variables(settings.model, nx, nu))
    limits = _check_bounds(settings.terminal.design.bounds, nx, nu)
    target = _check_target(settings.terminal.x_target, nx)
    x_rows, u_rows = names.x_rows, names.u_rows
    dense = None if result.t_dense is None or result.x_dense is None else (result.t_dense, result.x_dense)
    clearance = loop_clearance(settings.constraints, result.plans, settings.intervals_per_step, dense)
    fig, axes, panel = _rows_with_panel(len(x_rows) + len(u_rows) + 1, bool(clearance))
    x_axes, u_axes = axes[: len(x_rows)], axes[len(x_rows) : -1]
    for ax, row in zip(x_axes, x_rows, strict=True):
        colours = _row_colours(row)
        for k, j in enumerate(row.indices):
            ax.plot(result.t, result.x[:, j], color=colours[k], label=names.x_label(j))
        if target is not None:
            _draw_targets(ax, row, target, colours=colours, linewidth=1.0, label="_nolegend_")
        if limits is not None:
            _draw_x_bounds(ax, row, names, limits, colours)
    for ax, row in zip(u_axes, u_rows, strict=True):
        colours = _row_colours(row)
        for k, j in enumerate(row.indices):
            if result.u.shape[0]:
                ax.stairs(
                    result.u[:, j],
                    result.t[: result.u.shape[0] + 1],
                    baseline=None,
                    color=colours[k],
                    label=names.u_label(j),
                )
        if limits is not None:
            _draw_u_bounds(ax, row, names, limits, colours)
    ax = axes[-1]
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
    labels = [
        *(quantity_label(row.unit, fallback="state") for row in x_rows),
        *(quantity_label(row.unit, fallback="input") for row in u_rows),
        "value, cost, level",
    ]
    _finish_rows(axes, labels, fontsize="small")
    if panel is not None:
        draw_clearance(panel, clearance, legend_outside=True)
    bottom = panel or axes[-1]
    bottom.set_xlabel("time t (s)")
    bottom.set_xlim(0.0, float(result.t[-1]))
    fig.suptitle(
        title
        or (
            f"receding-horizon NMPC, T = {settings.horizon:g} s, delta = {settings.delta:g} s; "
            f"worst decrease margin {result.worst_relative_margin:.2e} V_k"
        ),
        fontsize="medium",
    )
    return fig
