"""Tests of robotmpc.reports.figures: the figures carry the solution's data, bounds and labels."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import StepPatch

from robotmpc import Bounds, ConfigError, FixedTimeProblem, OcpResult, OcpSolver
from robotmpc.ocp.problems import REPORT_TARGET
from robotmpc.reports.figures import plot_series, plot_trajectories, save_figure

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def result() -> OcpResult:
    return OcpSolver(FixedTimeProblem(N=10)).solve().raise_for_status()


def _legend_texts(fig: Figure) -> list[str]:
    return [text.get_text() for legend in fig.findobj(Legend) for text in legend.get_texts()]


def _horizontal_lines(ax: Axes, linestyle: str) -> list[float]:
    """The y values of the constant lines of the given style drawn on ``ax``."""
    values = []
    for line in ax.get_lines():
        y = np.asarray(line.get_ydata(), dtype=float)
        if line.get_linestyle() == linestyle and y.size == 2 and y[0] == y[1]:
            values.append(float(y[0]))
    return sorted(values)


def test_three_axes_on_an_agg_canvas(result: OcpResult) -> None:
    fig = plot_trajectories([result])
    assert isinstance(fig, Figure)
    assert isinstance(fig.canvas, FigureCanvasAgg)
    assert len(fig.axes) == 3
    ax_q, ax_dq, ax_u = fig.axes
    assert "rad" in ax_q.get_ylabel()
    assert "rad/s" in ax_dq.get_ylabel()
    assert "N m" in ax_u.get_ylabel()
    assert "(s)" in ax_u.get_xlabel()
    assert ax_u.get_xlim() == pytest.approx((0.0, result.tf))


def test_state_lines_carry_the_trajectory(result: OcpResult) -> None:
    ax_q, ax_dq, _ = plot_trajectories([result]).axes
    for ax, columns in ((ax_q, (0, 1)), (ax_dq, (2, 3))):
        lines = [line for line in ax.get_lines() if np.asarray(line.get_xdata()).size == result.t.size]
        assert len(lines) == 2
        for line, column in zip(lines, columns, strict=True):
            np.testing.assert_array_equal(line.get_xdata(), result.t)
            np.testing.assert_array_equal(line.get_ydata(), result.x[:, column])


def test_inputs_are_stairs_over_the_whole_horizon(result: OcpResult) -> None:
    ax_u = plot_trajectories([result]).axes[2]
    stairs = [patch for patch in ax_u.patches if isinstance(patch, StepPatch)]
    assert len(stairs) == 2
    for j, patch in enumerate(stairs):
        values, edges, baseline = patch.get_data()
        np.testing.assert_array_equal(values, result.u[:, j])
        np.testing.assert_array_equal(edges, result.t)
        assert edges[-1] == pytest.approx(result.tf)  # the last interval reaches tf
        assert baseline is None  # a line, not a filled area down to zero


def test_bounds_are_dashed_lines_at_plus_minus_the_limits(result: OcpResult) -> None:
    _, ax_dq, ax_u = plot_trajectories([result], bounds=Bounds()).axes
    dq_max = 3 * math.pi / 2
    assert _horizontal_lines(ax_dq, "--") == pytest.approx([-dq_max, dq_max])
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-1000.0, 1000.0])


def test_no_bound_lines_without_bounds(result: OcpResult) -> None:
    _, ax_dq, ax_u = plot_trajectories([result]).axes
    assert _horizontal_lines(ax_dq, "--") == []
    assert _horizontal_lines(ax_u, "--") == []


def test_per_joint_bounds_are_drawn_per_joint(result: OcpResult) -> None:
    ax_u = plot_trajectories([result], bounds=Bounds(u_max=(1000.0, 800.0))).axes[2]
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-1000.0, 1000.0])
    assert _horizontal_lines(ax_u, ":") == pytest.approx([-800.0, 800.0])


def test_target_angles_are_dotted_lines(result: OcpResult) -> None:
    fig = plot_trajectories([result], x_target=REPORT_TARGET)
    assert _horizontal_lines(fig.axes[0], ":") == pytest.approx([0.0, math.pi / 2])
    assert "target" in _legend_texts(fig)
    assert _horizontal_lines(plot_trajectories([result]).axes[0], ":") == []


def test_labels_appear_in_the_legend(result: OcpResult) -> None:
    other = dataclasses.replace(result, u=-result.u)
    fig = plot_trajectories([result, other], labels=["first run", "second run"], title="two runs")
    texts = _legend_texts(fig)
    assert "first run" in texts
    assert "second run" in texts
    assert fig.get_suptitle() == "two runs"
    assert len(fig.axes[2].patches) == 4  # two results, two inputs each


def test_default_labels_name_cost_or_end_time(result: OcpResult) -> None:
    assert f"cost {result.cost:.4g}" in _legend_texts(plot_trajectories([result]))
    longer = dataclasses.replace(result, tf=2 * result.tf, t=2 * result.t)
    texts = _legend_texts(plot_trajectories([result, longer]))
    assert f"tf {result.tf:.3f} s" in texts
    assert f"tf {2 * result.tf:.3f} s" in texts


def test_save_figure_writes_a_png_with_content(result: OcpResult, tmp_path: Path) -> None:
    fig = plot_trajectories([result], bounds=Bounds(), x_target=REPORT_TARGET)
    path = save_figure(fig, tmp_path / "new" / "dir" / "trajectories.png")
    assert path == tmp_path / "new" / "dir" / "trajectories.png"
    data = path.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 1000
    image = imread(path)
    assert image.ndim == 3
    assert image.shape[0] > 400 and image.shape[1] > 400
    assert float(np.std(image[..., :3])) > 0.0  # not a single colour


def test_save_figure_rejects_other_formats(result: OcpResult, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"`path` must end in \.png"):
        save_figure(plot_trajectories([result]), tmp_path / "figure.pdf")
    assert not (tmp_path / "figure.pdf").exists()


def test_empty_results_are_rejected() -> None:
    with pytest.raises(ConfigError, match=r"`results` must contain at least one OcpResult"):
        plot_trajectories([])


def test_a_bare_result_is_rejected(result: OcpResult) -> None:
    with pytest.raises(ConfigError, match=r"wrap a single result in a list"):
        plot_trajectories(result)  # type: ignore[arg-type]


def test_labels_must_match_results(result: OcpResult) -> None:
    with pytest.raises(ConfigError, match=r"`labels` must have one entry per result \(2\), got 1"):
        plot_trajectories([result, result], labels=["only one"])
    with pytest.raises(ConfigError, match=r"`labels` must be a sequence of strings"):
        plot_trajectories([result, result], labels="ab")


def test_x_target_must_be_a_full_state(result: OcpResult) -> None:
    with pytest.raises(ConfigError, match=r"`x_target` must have shape \(4,\), got \(2,\)"):
        plot_trajectories([result], x_target=(1.0, 0.0))


def test_plot_series_draws_one_line_per_series() -> None:
    n = [10, 20, 40]
    fig = plot_series(
        n,
        {"RK4": [3.0, 2.0, 1.0], "Euler": [4.0, math.nan, 2.0]},
        xlabel="intervals N",
        ylabel="cost",
        title="cost over N",
        logx=True,
    )
    (ax,) = fig.axes
    lines = [line for line in ax.get_lines() if isinstance(line, Line2D)]
    assert len(lines) == 2
    np.testing.assert_array_equal(lines[0].get_xdata(), n)
    np.testing.assert_array_equal(lines[0].get_ydata(), [3.0, 2.0, 1.0])
    assert ax.get_xscale() == "log"
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_title()) == ("intervals N", "cost", "cost over N")
    assert {"RK4", "Euler"} <= set(_legend_texts(fig))


def test_plot_series_takes_category_names() -> None:
    fig = plot_series(["Euler", "RK4"], {"cost": [2.0, 1.0]}, xlabel="integrator", ylabel="cost")
    labels = [tick.get_text() for tick in fig.axes[0].get_xticklabels()]
    assert labels == ["Euler", "RK4"]
    with pytest.raises(ConfigError, match=r"`logx=True` needs numeric `x_values`"):
        plot_series(["Euler", "RK4"], {"cost": [2.0, 1.0]}, xlabel="integrator", ylabel="cost", logx=True)


def test_plot_series_checks_lengths() -> None:
    with pytest.raises(ConfigError, match=r"`series\['RK4'\]` must have one value per x value \(3\)"):
        plot_series([1, 2, 3], {"RK4": [1.0, 2.0]}, xlabel="N", ylabel="cost")
    with pytest.raises(ConfigError, match=r"`series` must contain at least one"):
        plot_series([1, 2, 3], {}, xlabel="N", ylabel="cost")
    with pytest.raises(ConfigError, match=r"`x_values` must not be empty"):
        plot_series([], {"RK4": []}, xlabel="N", ylabel="cost")
