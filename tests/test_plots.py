"""Tests of robotmpc.reports.figures and .animation: the figures carry the solution's data, bounds
and labels, for the two-link arm and for models of other dimensions (names and units from the model)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import StepPatch

from robotmpc import ConfigError, FixedTimeProblem, OcpResult, OcpSolver
from robotmpc.control.loop import ClosedLoopResult
from robotmpc.control.receding import RegionOfAttraction
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.models import ArmParameters, Bounds, Model, OdeModel, arm_model
from robotmpc.models.two_link import REPORT_BOUNDS, REPORT_START, REPORT_TARGET
from robotmpc.reports.animation import animate_arm, arm_points, has_nominal_lengths
from robotmpc.reports.figures import (
    plot_closed_loop,
    plot_region_of_attraction,
    plot_series,
    plot_trajectories,
    quantity_label,
    save_figure,
)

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
    fig = plot_trajectories([result], bounds=REPORT_BOUNDS)
    ax_q, ax_dq, ax_u = fig.axes
    dq_max = 3 * math.pi / 2
    assert _horizontal_lines(ax_q, "--") == []  # the angles are free
    assert _horizontal_lines(ax_dq, "--") == pytest.approx([-dq_max, dq_max])
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-1000.0, 1000.0])
    assert {r"$\pm \dot q_{\max}$", r"$\pm u_{\max}$"} <= set(_legend_texts(fig))


def test_no_bound_lines_without_bounds(result: OcpResult) -> None:
    _, ax_dq, ax_u = plot_trajectories([result]).axes
    assert _horizontal_lines(ax_dq, "--") == []
    assert _horizontal_lines(ax_u, "--") == []


def test_per_joint_bounds_are_drawn_per_joint(result: OcpResult) -> None:
    bounds = Bounds.arm(u_max=(1000.0, 800.0), dq_max=(1.5 * math.pi, 1.5 * math.pi))
    ax_u = plot_trajectories([result], bounds=bounds).axes[2]
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-1000.0, -800.0, 800.0, 1000.0])
    labels = ax_u.get_legend_handles_labels()[1]
    assert r"$\pm u_{\max,1}$" in labels and r"$\pm u_{\max,2}$" in labels


def test_asymmetric_bounds_are_drawn_on_both_sides(result: OcpResult) -> None:
    bounds = Bounds(
        u_min=(-200.0, -300.0),
        u_max=(900.0, 900.0),
        x_min=(-6.0, -math.inf, -1.0, -1.0),
        x_max=(2.0, math.inf, 4.0, 4.0),
    )
    ax_q, ax_dq, ax_u = plot_trajectories([result], bounds=bounds).axes
    assert _horizontal_lines(ax_q, "--") == pytest.approx([-6.0, 2.0])  # q2 free: no line of its own
    assert _horizontal_lines(ax_dq, "--") == pytest.approx([-1.0, 4.0])
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-300.0, -200.0, 900.0, 900.0])
    assert {r"$\dot q_{\min}$", r"$\dot q_{\max}$"} <= set(ax_dq.get_legend_handles_labels()[1])
    assert {r"$q_{\min,1}$", r"$q_{\max,1}$"} <= set(ax_q.get_legend_handles_labels()[1])


def test_bounds_must_fit_the_model(result: OcpResult) -> None:
    with pytest.raises(ConfigError, match=r"`bounds` bound 3 states and 1 inputs; the model has 4 and 2"):
        plot_trajectories([result], bounds=Bounds.unbounded(3, 1))


def test_targets_are_dotted_lines_on_every_state_row(result: OcpResult) -> None:
    fig = plot_trajectories([result], x_target=REPORT_TARGET)
    assert _horizontal_lines(fig.axes[0], ":") == pytest.approx([0.0, math.pi / 2])
    assert _horizontal_lines(fig.axes[1], ":") == pytest.approx([0.0, 0.0])
    assert _horizontal_lines(fig.axes[2], ":") == []  # inputs have no target
    assert "target" in _legend_texts(fig)
    assert _horizontal_lines(plot_trajectories([result]).axes[0], ":") == []


def test_two_link_labels_and_legends_are_the_arms(result: OcpResult) -> None:
    fig = plot_trajectories([result])
    assert [ax.get_ylabel() for ax in fig.axes] == ["angle (rad)", "velocity (rad/s)", "torque (N m)"]
    legends = [ax.get_legend_handles_labels()[1] for ax in fig.axes]
    assert legends == [["$q_1$", "$q_2$"], [r"$\dot q_1$", r"$\dot q_2$"], ["$u_1$", "$u_2$"]]


def test_a_result_without_names_gets_generic_ones(result: OcpResult) -> None:
    fig = plot_trajectories([dataclasses.replace(result, variables=None)])
    assert [ax.get_ylabel() for ax in fig.axes] == ["value", "value"]  # no units: one row each
    assert fig.axes[0].get_legend_handles_labels()[1] == ["$x_1$", "$x_2$", "$x_3$", "$x_4$"]
    assert fig.axes[1].get_legend_handles_labels()[1] == ["$u_1$", "$u_2$"]


def test_quantity_labels() -> None:
    assert quantity_label("rad") == "angle (rad)"
    assert quantity_label("rad/s") == "velocity (rad/s)"
    assert quantity_label("m") == "position (m)"
    assert quantity_label("m/s") == "velocity (m/s)"
    assert quantity_label("N") == "force (N)"
    assert quantity_label("N m", prefix="applied ") == "applied torque (N m)"
    assert quantity_label("") == "value"
    assert quantity_label("furlong", fallback="state") == "state (furlong)"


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
    fig = plot_trajectories([result], bounds=REPORT_BOUNDS, x_target=REPORT_TARGET)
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
    # Categories are not joined by lines as if continuous: markers only.
    (line,) = fig.axes[0].get_lines()
    assert line.get_linestyle() == "None" and line.get_marker() == "o"
    with pytest.raises(ConfigError, match=r"`logx=True` needs numeric `x_values`"):
        plot_series(["Euler", "RK4"], {"cost": [2.0, 1.0]}, xlabel="integrator", ylabel="cost", logx=True)


def test_long_category_names_do_not_overlap() -> None:
    names = ["euler", "heun", "rk4", "collocation-legendre-3", "collocation-radau-3"]
    fig = plot_series(
        names, {"cost": [5.96e6, 6.22e6, 6.15e6, 6.15e6, 6.15e6]}, xlabel="integrator", ylabel="cost"
    )
    (ax,) = fig.axes
    assert [tick.get_text() for tick in ax.get_xticklabels()][3:] == [
        "collocation-\nlegendre-3",
        "collocation-\nradau-3",
    ]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    boxes = [tick.get_window_extent(renderer) for tick in ax.get_xticklabels()]
    assert all(a.x1 < b.x0 for a, b in itertools.pairwise(boxes))
    assert boxes[0].x0 >= 0 and boxes[-1].x1 <= fig.bbox.x1


def _inside_the_figure(fig: Figure) -> list[str]:
    """The texts of the figure's title and legends that reach beyond its edges once drawn."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    outside = []
    artists = [*fig.findobj(Legend), *([fig._suptitle] if fig._suptitle is not None else [])]
    for artist in artists:
        box = artist.get_window_extent(renderer)
        if box.x0 < -0.5 or box.x1 > fig.bbox.x1 + 0.5 or box.y1 > fig.bbox.y1 + 0.5:
            outside.append(str(getattr(artist, "get_text", lambda: "legend")()))
    return outside


def test_overlaid_results_fit_their_legend_and_show_a_hidden_result(result: OcpResult) -> None:
    """Figure 3's defects: the results' legend clipped at both edges, the exact-terminal
    solution hidden under a soft one that coincides with it."""
    near = dataclasses.replace(result, x=result.x + 1e-3)
    far = dataclasses.replace(result, x=result.x[::-1].copy())
    labels = [
        "exact terminal state",
        "soft terminal, w = 1e6",
        "soft terminal, w = 1e8",
        "a fourth result, longer",
    ]
    fig = plot_trajectories(
        [result, far, near, far],
        labels=labels,
        bounds=REPORT_BOUNDS,
        x_target=REPORT_TARGET,
        title="Figure 3",
    )
    assert _inside_the_figure(fig) == []
    assert set(labels) <= set(_legend_texts(fig))
    lines = fig.axes[0].get_lines()  # q1 and q2 of each result, in order
    widths = [lines[2 * i].get_linewidth() for i in range(4)]
    # The first is drawn wide under the third, which follows it; the second under the fourth.
    assert widths[0] == widths[1] > 2 * widths[2] and widths[2] == widths[3]


def test_long_titles_are_broken_into_lines_that_fit(result: OcpResult) -> None:
    """Figure 10's defect: a long title clipped at both edges."""
    model = arm_model(ArmParameters.benchmark())
    title = (
        "Figure 10: plans coincide without noise or mismatch (report's settings (w = 1e7)), "
        "max deviation 0.055 N m and some more words to make it long"
    )
    fig = plot_closed_loop(_closed_loop(model, result, REPORT_TARGET), title=title)
    assert "\n" in fig.get_suptitle() and " ".join(fig.get_suptitle().split()) == title
    assert _inside_the_figure(fig) == []


def test_plot_series_checks_lengths() -> None:
    with pytest.raises(ConfigError, match=r"`series\['RK4'\]` must have one value per x value \(3\)"):
        plot_series([1, 2, 3], {"RK4": [1.0, 2.0]}, xlabel="N", ylabel="cost")
    with pytest.raises(ConfigError, match=r"`series` must contain at least one"):
        plot_series([1, 2, 3], {}, xlabel="N", ylabel="cost")
    with pytest.raises(ConfigError, match=r"`x_values` must not be empty"):
        plot_series([], {"RK4": []}, xlabel="N", ylabel="cost")


# -- models of other dimensions ------------------------------------------------------------------

UNICYCLE_TARGET = (1.0, 1.0, math.pi / 2)
TRIPLE_TARGET = (0.5, -0.3, 0.2, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def unicycle() -> Model:
    """3 states in two units (x, y in m; theta in rad), 1 input (omega in rad/s); y >= -0.5 and
    -1 <= omega <= 2 (asymmetric), everything else free."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(ca.cos(x[2]), ca.sin(x[2]), u[0]),
        name="unicycle",
        x_names=("x", "y", "theta"),
        x_units=("m", "m", "rad"),
        u_names=("omega",),
        u_units=("rad/s",),
        bounds=Bounds(u_min=(-1.0,), u_max=(2.0,), x_min=(-math.inf, -0.5, -math.inf), x_max=(math.inf,) * 3),
    )


@pytest.fixture(scope="module")
def triple() -> Model:
    """6 states, 3 inputs: three joints as double integrators (rad, rad/s, N m), per-joint bounds."""
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 3)
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(x[3:], u),
        name="triple",
        nq=3,
        x_names=("q1", "q2", "q3", "dq1", "dq2", "dq3"),
        x_units=("rad",) * 3 + ("rad/s",) * 3,
        u_names=("u1", "u2", "u3"),
        u_units=("N m",) * 3,
        bounds=Bounds.arm(u_max=(40.0, 20.0, 8.0), dq_max=(2.5, 3.0, 4.0)),
    )


@pytest.fixture(scope="module")
def unicycle_result(unicycle: Model) -> OcpResult:
    problem = FixedTimeProblem(
        model=unicycle, x0=(0.0, 0.0, 0.0), x_target=UNICYCLE_TARGET, tf=2.0, N=10, R=1.0
    )
    return OcpSolver(problem).solve().raise_for_status()


@pytest.fixture(scope="module")
def triple_result(triple: Model) -> OcpResult:
    problem = FixedTimeProblem(model=triple, x0=(0.0,) * 6, x_target=TRIPLE_TARGET, tf=2.0, N=10, R=1.0)
    return OcpSolver(problem).solve().raise_for_status()


def _legend_labels(ax: Axes) -> list[str]:
    return ax.get_legend_handles_labels()[1]


def test_trajectories_of_three_states_and_one_input(unicycle: Model, unicycle_result: OcpResult) -> None:
    fig = plot_trajectories([unicycle_result], bounds=unicycle.bounds, x_target=UNICYCLE_TARGET)
    assert [ax.get_ylabel() for ax in fig.axes] == ["position (m)", "angle (rad)", "velocity (rad/s)"]
    ax_p, ax_theta, ax_omega = fig.axes
    assert _legend_labels(ax_p)[:2] == ["$x$", "$y$"]
    assert _legend_labels(ax_theta)[0] == r"$\theta$"
    assert _legend_labels(ax_omega)[0] == r"$\omega$"
    lines = [line for line in ax_p.get_lines() if np.asarray(line.get_xdata()).size == unicycle_result.t.size]
    for line, column in zip(lines, (0, 1), strict=True):
        np.testing.assert_array_equal(line.get_ydata(), unicycle_result.x[:, column])
    # y >= -0.5 is drawn, x and theta are free; omega's bounds on both sides, not symmetric.
    assert _horizontal_lines(ax_p, "--") == pytest.approx([-0.5])
    assert r"$y_{\min}$" in _legend_labels(ax_p)
    assert _horizontal_lines(ax_theta, "--") == []
    assert _horizontal_lines(ax_omega, "--") == pytest.approx([-1.0, 2.0])
    assert {r"$\omega_{\min}$", r"$\omega_{\max}$"} <= set(_legend_labels(ax_omega))
    assert _horizontal_lines(ax_p, ":") == pytest.approx([1.0, 1.0])
    assert _horizontal_lines(ax_theta, ":") == pytest.approx([math.pi / 2])
    (stairs,) = [patch for patch in ax_omega.patches if isinstance(patch, StepPatch)]
    np.testing.assert_array_equal(stairs.get_data()[0], unicycle_result.u[:, 0])
    with pytest.raises(ConfigError, match=r"`x_target` must have shape \(3,\), got \(4,\)"):
        plot_trajectories([unicycle_result], x_target=REPORT_TARGET)


def test_trajectories_of_six_states_and_three_inputs(triple: Model, triple_result: OcpResult) -> None:
    fig = plot_trajectories([triple_result], bounds=triple.bounds, x_target=TRIPLE_TARGET)
    assert [ax.get_ylabel() for ax in fig.axes] == ["angle (rad)", "velocity (rad/s)", "torque (N m)"]
    ax_q, ax_dq, ax_u = fig.axes
    assert _legend_labels(ax_q)[:3] == ["$q_1$", "$q_2$", "$q_3$"]
    assert _legend_labels(ax_dq)[:3] == [r"$\dot q_1$", r"$\dot q_2$", r"$\dot q_3$"]
    assert _legend_labels(ax_u)[:3] == ["$u_1$", "$u_2$", "$u_3$"]
    assert _horizontal_lines(ax_q, "--") == []
    assert _horizontal_lines(ax_dq, "--") == pytest.approx([-4.0, -3.0, -2.5, 2.5, 3.0, 4.0])
    assert _horizontal_lines(ax_u, "--") == pytest.approx([-40.0, -20.0, -8.0, 8.0, 20.0, 40.0])
    assert r"$\pm u_{\max,3}$" in _legend_labels(ax_u)
    assert _horizontal_lines(ax_q, ":") == pytest.approx([-0.3, 0.2, 0.5])
    assert len([p for p in ax_u.patches if isinstance(p, StepPatch)]) == 3


def test_overlaid_results_of_six_states(triple: Model, triple_result: OcpResult, tmp_path: Path) -> None:
    other = dataclasses.replace(triple_result, u=-triple_result.u)
    fig = plot_trajectories([triple_result, other], labels=["a", "b"], bounds=triple.bounds)
    assert len(fig.axes) == 3
    assert len(fig.axes[2].patches) == 6  # two results, three inputs each
    assert {"a", "b", "$q_3$", "$u_3$"} <= set(_legend_texts(fig))
    assert save_figure(fig, tmp_path / "triple.png").stat().st_size > 1000


def _closed_loop(model: Model, plan: OcpResult, x_target: tuple[float, ...]) -> ClosedLoopResult:
    """A closed loop that followed ``plan`` (every second grid point a sample), without solving."""
    h = plan.tf / plan.u.shape[0]
    settings = ShrinkingHorizonSettings(model=model, x_target=x_target, tf=plan.tf, h=h, delta=2 * h, R=1.0)
    samples = slice(0, plan.u.shape[0], settings.intervals_per_step)
    return ClosedLoopResult(
        settings=settings,
        t=plan.t,
        x=plan.x,
        u=plan.u,
        u_plant=plan.u,
        t_dense=plan.t,
        x_dense=plan.x,
        t_samples=plan.t[samples],
        y=plan.x[samples],
        x_hat=plan.x[samples],
        plans=(plan, plan),
        steps=(),
        terminal_error=plan.x[-1] - np.asarray(x_target),
        energy=0.0,
    )


def test_closed_loop_of_three_states_and_one_input(unicycle: Model, unicycle_result: OcpResult) -> None:
    loop = _closed_loop(unicycle, unicycle_result, UNICYCLE_TARGET)
    fig = plot_closed_loop(loop, title="unicycle")
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "position (m)",
        "angle (rad)",
        "applied velocity (rad/s)",
        "planned velocity (rad/s)",
    ]
    ax_p, ax_theta, ax_applied, ax_planned = fig.axes
    assert {"$x$", "$y$", "estimate", "target"} <= set(_legend_labels(ax_p))
    assert r"plans, $\omega$" in _legend_labels(ax_planned)
    # The targets come from the settings without being passed.
    assert _horizontal_lines(ax_p, ":") == pytest.approx([1.0, 1.0])
    assert _horizontal_lines(ax_theta, ":") == pytest.approx([math.pi / 2])
    assert _horizontal_lines(ax_p, "--") == pytest.approx([-0.5])
    assert _horizontal_lines(ax_theta, "--") == []
    for ax in (ax_applied, ax_planned):
        assert _horizontal_lines(ax, "--") == pytest.approx([-1.0, 2.0])
    assert len([p for p in ax_planned.patches if isinstance(p, StepPatch)]) == 2  # one per plan
    assert fig.get_suptitle() == "unicycle"
    assert ax_planned.get_xlim() == pytest.approx((0.0, unicycle_result.tf))


def test_closed_loop_of_six_states_and_three_inputs(triple: Model, triple_result: OcpResult) -> None:
    fig = plot_closed_loop(_closed_loop(triple, triple_result, TRIPLE_TARGET))
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "angle (rad)",
        "velocity (rad/s)",
        "applied torque (N m)",
        "planned torque (N m)",
    ]
    ax_q, ax_dq, ax_applied, ax_planned = fig.axes
    assert _horizontal_lines(ax_q, "--") == []
    assert _horizontal_lines(ax_dq, "--") == pytest.approx([-4.0, -3.0, -2.5, 2.5, 3.0, 4.0])
    assert _horizontal_lines(ax_applied, "--") == pytest.approx([-40.0, -20.0, -8.0, 8.0, 20.0, 40.0])
    assert _horizontal_lines(ax_q, ":") == pytest.approx([-0.3, 0.2, 0.5])
    assert _horizontal_lines(ax_dq, ":") == pytest.approx([0.0, 0.0, 0.0])
    assert "plans, joint 3" in _legend_labels(ax_planned)
    assert len([p for p in ax_applied.patches if isinstance(p, StepPatch)]) == 3


def test_closed_loop_of_the_two_link_arm_keeps_its_layout(result: OcpResult) -> None:
    model = arm_model(ArmParameters.benchmark())
    fig = plot_closed_loop(_closed_loop(model, result, REPORT_TARGET))
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "angle (rad)",
        "velocity (rad/s)",
        "applied torque (N m)",
        "planned torque (N m)",
    ]
    assert _horizontal_lines(fig.axes[0], ":") == pytest.approx([0.0, math.pi / 2])
    assert _horizontal_lines(fig.axes[1], "--") == pytest.approx([-1.5 * math.pi, 1.5 * math.pi])
    for ax in fig.axes[2:]:
        assert _horizontal_lines(ax, "--") == pytest.approx([-1000.0, 1000.0])
    assert {"plans, joint 1", "plans, joint 2"} <= set(_legend_labels(fig.axes[3]))
    with pytest.raises(ConfigError, match=r"`result` must be a ClosedLoopResult"):
        plot_closed_loop(result)  # type: ignore[arg-type]


def test_an_open_loop_lists_no_estimate_and_the_target_comes_from_the_result(result: OcpResult) -> None:
    """Figure 11's defect: an open loop (one sample, its start) listed an "estimate" that was
    not drawn; the target lines come from the result's settings without ``x_target``."""
    model = arm_model(ArmParameters.benchmark())
    loop = _closed_loop(model, result, REPORT_TARGET)
    single = dataclasses.replace(loop, t_samples=loop.t_samples[:1], y=loop.y[:1], x_hat=loop.x_hat[:1])
    fig = plot_closed_loop(single)
    assert "estimate" not in _legend_texts(fig)
    markers = [line for line in fig.axes[0].get_lines() if line.get_marker() == "o"]
    assert markers == []
    assert _horizontal_lines(fig.axes[0], ":") == pytest.approx([0.0, math.pi / 2])
    assert _horizontal_lines(fig.axes[1], ":") == pytest.approx([0.0, 0.0])
    assert "estimate" in _legend_texts(plot_closed_loop(loop))


def test_region_of_attraction_map_names_the_arms_angles() -> None:
    q1, q2 = np.linspace(0.0, 3.0, 4), np.linspace(-1.0, 1.0, 3)
    feasible = np.zeros((3, 4), dtype=bool)
    feasible[1, 1:3] = True
    region = RegionOfAttraction(
        q1=q1,
        q2=q2,
        feasible=feasible,
        values=np.where(feasible, 1.0, np.nan),
        status=np.where(feasible, "solved", "infeasible"),
        iterations=np.ones((3, 4), dtype=np.int64),
        horizon=1.0,
        alpha=1.0,
        wall_time_s=0.0,
        workers=1,
    )
    fig = plot_region_of_attraction(region, x_target=REPORT_TARGET, start=REPORT_START)
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("$q_1$ (rad)", "$q_2$ (rad)")
    assert "rest states (q1, q2, 0, 0)" in ax.get_title()
    assert "2 of 12 grid points feasible" in ax.get_title()
    assert {"target", "start (-5, -4)"} <= set(_legend_texts(fig))
    fig = plot_region_of_attraction(region, start=REPORT_START, start_label="report's start")
    assert "report's start (-5, -4)" in _legend_texts(fig)


def test_receding_horizon_rows_follow_the_model() -> None:
    from robotmpc.control.plant import Plant
    from robotmpc.control.receding import RecedingHorizonMpc, RecedingHorizonSettings, run_receding_horizon
    from robotmpc.control.terminal import design_terminal
    from robotmpc.reports.figures import plot_receding_horizon

    settings = RecedingHorizonSettings(design_terminal(), horizon=1.0, h=0.1, delta=0.2)
    loop = run_receding_horizon(
        RecedingHorizonMpc(settings), Plant(ArmParameters.benchmark()), x0=(1.3, 0.2, 0.0, 0.0), duration=0.4
    )
    fig = plot_receding_horizon(loop)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "angle (rad)",
        "velocity (rad/s)",
        "torque (N m)",
        "value, cost, level",
    ]
    assert _horizontal_lines(fig.axes[0], ":") == pytest.approx([0.0, math.pi / 2])
    assert _horizontal_lines(fig.axes[0], "--") == []
    assert _horizontal_lines(fig.axes[1], "--") == pytest.approx([-1.5 * math.pi, 1.5 * math.pi])
    assert _horizontal_lines(fig.axes[2], "--") == pytest.approx([-1000.0, 1000.0])


# -- animation -----------------------------------------------------------------------------------


def test_arm_points_come_from_the_model() -> None:
    physical = arm_model(ArmParameters.from_physical(1.0, 1.0, 0.5, 0.1, 0.1, 0.6, 0.4))
    points = arm_points(np.array([[0.0, 0.0], [math.pi / 2, -math.pi / 2]]), physical)
    assert points.shape == (2, 3, 2)
    np.testing.assert_allclose(points[0], [[0.0, 0.0], [0.6, 0.0], [1.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(points[1], [[0.0, 0.0], [0.0, 0.6], [0.4, 0.6]], atol=1e-12)
    assert not has_nominal_lengths(physical)
    assert has_nominal_lengths(arm_model(ArmParameters.benchmark()))  # the eight parameters fix no lengths
    default = arm_points(np.array([[0.0, 0.0]]))  # the benchmark arm, nominal 1 m links
    np.testing.assert_allclose(default[0, -1], [2.0, 0.0])


def test_animate_arm_writes_a_gif(result: OcpResult, tmp_path: Path) -> None:
    from PIL import Image

    path = animate_arm(
        result.t, result.x, tmp_path / "gifs" / "arm.gif", title="arm", target=REPORT_TARGET, fps=4
    )
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == round(result.tf * 4) + 1


def test_animation_needs_the_models_kinematics(
    unicycle: Model, unicycle_result: OcpResult, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match=r"model `unicycle` has no `link_points\(q\)`"):
        animate_arm(unicycle_result.t, unicycle_result.x, tmp_path / "u.gif", model=unicycle)
    assert not (tmp_path / "u.gif").exists()
    with pytest.raises(ConfigError, match=r"`x` \(n, 4\)"):
        animate_arm(unicycle_result.t, unicycle_result.x, tmp_path / "u.gif")
