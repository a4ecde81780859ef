"""Figures of estimated model parameters (offset-free and adaptive NMPC).

``plot_parameter_estimates`` draws, for each parameter of a ``ParametricModel``
(``robotmpc.models.parametric``), the estimate over time with a band of +-2 standard
deviations and, when known, the true value as a dashed line, as the
``AugmentedKalmanFilter`` of ``robotmpc.control.adaptation`` produced them. Like
``robotmpc.reports.figures``, it builds a fresh Agg figure and never touches pyplot.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_array
from robotmpc.errors import ConfigError
from robotmpc.models.parametric import ModelParameters
from robotmpc.reports.figures import _new_figure, save_figure, set_title

__all__ = ["plot_parameter_estimates"]

_BAND_SIGMAS = 2.0
_BAND_ALPHA = 0.22
_COLOUR = "C0"
_TRUTH_COLOUR = "0.2"
_PANEL_HEIGHT_IN = 1.9
_WIDTH_IN = 8.0
_MARGIN = 0.25
"""The y range of a panel: the estimates and the truth, widened by this share of their span."""


def _unit_text(unit: str) -> str:
    """A unit for an axis label: ``kg m^2`` -> ``kg m$^2$``."""
    return unit.replace("^2", "$^2$").replace("^3", "$^3$")


def _series(
    t: ArrayLike, theta_hat: ArrayLike, theta_std: ArrayLike | None, n_theta: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    times = finite_array(t, (None,), "t")
    estimates = finite_array(theta_hat, (times.shape[0], n_theta), "theta_hat")
    if theta_std is None:
        return times, estimates, None
    std = finite_array(theta_std, (times.shape[0], n_theta), "theta_std")
    if np.any(std < 0):
        raise ConfigError("`theta_std` must be >= 0 (standard deviations)")
    return times, estimates, std


def _truth(truth: ArrayLike | None, n_theta: int) -> NDArray[np.float64] | None:
    """The true values (n_theta,), NaN where unknown; None when none is known."""
    if truth is None:
        return None
    try:
        values = np.asarray(truth, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ConfigError(f"`truth` must be {n_theta} numbers (NaN where unknown), got {truth!r}") from None
    if values.shape != (n_theta,) or np.any(np.isinf(values)):
        raise ConfigError(
            f"`truth` must be {n_theta} finite numbers (NaN where unknown), got {values.tolist()}"
        )
    return values


def _y_limits(values: NDArray[np.float64]) -> tuple[float, float]:
    """The range of ``values`` (the estimates, the truth and the last band), widened by
    ``_MARGIN`` of the span (of the magnitude, or 1, when the span is 0): the early, wide
    band may leave the panel."""
    low, high = float(np.nanmin(values)), float(np.nanmax(values))
    span = high - low or abs(high) or 1.0
    return low - _MARGIN * span, high + _MARGIN * span


def _draw_panel(
    axes: Axes,
    i: int,
    parameters: ModelParameters,
    data: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None],
    truth: NDArray[np.float64] | None,
) -> None:
    times, estimates, std = data
    estimate = estimates[:, i]
    axes.plot(times, estimate, color=_COLOUR, linewidth=1.6)
    shown = estimate
    if std is not None:
        lower = np.maximum(estimate - _BAND_SIGMAS * std[:, i], parameters.lower[i])
        upper = np.minimum(estimate + _BAND_SIGMAS * std[:, i], parameters.upper[i])
        axes.fill_between(times, lower, upper, color=_COLOUR, alpha=_BAND_ALPHA, linewidth=0)
        shown = np.append(shown, [lower[-1], upper[-1]])
    if truth is not None and np.isfinite(truth[i]):
        axes.axhline(truth[i], color=_TRUTH_COLOUR, linestyle="--", linewidth=1.2)
        shown = np.append(shown, truth[i])
    axes.set_ylim(*_y_limits(shown))
    unit = parameters.units[i]
    axes.set_ylabel(f"{parameters.names[i]} ({_unit_text(unit)})" if unit else parameters.names[i])
    axes.grid(True, alpha=0.4)


def plot_parameter_estimates(
    t: ArrayLike,
    theta_hat: ArrayLike,
    theta_std: ArrayLike | None,
    parameters: ModelParameters,
    *,
    truth: ArrayLike | None = None,
    title: str | None = None,
    path: str | os.PathLike[str] | None = None,
) -> Figure:
    """One panel per parameter: its estimate over time, a +-2 std band, the true value dashed.

    Parameters
    ----------
    t:
        Sample times, s, shape (K,).
    theta_hat:
        The estimates, shape (K, n_theta), in the parameters' units (e.g. the ``theta`` of
        each ``EstimatorState``; ``robotmpc.control.adaptation.parameter_history``).
    theta_std:
        Their standard deviations, shape (K, n_theta), >= 0, or None for no band. The band
        is cut at the parameters' [lower, upper] (a mass stays >= 0).
    parameters:
        The ``ModelParameters`` (names and units label the panels; ``parameters.size`` is n_theta).
    truth:
        The true values, (n_theta,), NaN where unknown, or None: dashed lines.
    title:
        Figure title.
    path:
        When given, the figure is also written there as PNG (``save_figure``).

    Returns
    -------
    matplotlib.figure.Figure
        With n_theta axes over a shared time axis. The y range of a panel covers the
        estimates and the truth, so an early, wide band may leave it.

    Raises
    ------
    ConfigError
        For no parameters, or arrays of other shapes, non-finite values, negative stds.
    """
    if not isinstance(parameters, ModelParameters) or parameters.size == 0:
        raise ConfigError(
            f"`parameters` must be ModelParameters with at least one parameter, got {parameters!r}"
        )
    n_theta = parameters.size
    data = _series(t, theta_hat, theta_std, n_theta)
    true_values = _truth(truth, n_theta)
    fig = _new_figure((_WIDTH_IN, 1.0 + _PANEL_HEIGHT_IN * n_theta))
    grid = fig.subplots(n_theta, 1, sharex=True, squeeze=False)
    for i in range(n_theta):
        _draw_panel(grid[i, 0], i, parameters, data, true_values)
    grid[-1, 0].set_xlabel("time (s)")
    handles: list[Artist] = [Line2D([], [], color=_COLOUR, linewidth=1.6, label="estimate")]
    if data[2] is not None:
        handles.append(Patch(color=_COLOUR, alpha=_BAND_ALPHA, linewidth=0, label="±2 std"))
    if true_values is not None and np.isfinite(true_values).any():
        handles.append(Line2D([], [], color=_TRUTH_COLOUR, linestyle="--", linewidth=1.2, label="true value"))
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize="small")
    if title is not None:
        set_title(fig, title)
    if path is not None:
        save_figure(fig, path)
    return fig
