"""Figures and 3D animations of real arms: one row of panels per joint, the arm drawn in 3D.

The trajectories here are made up (a smooth rest-to-rest profile between the arm's home and
target), not solved: the figures are tested, not the solver, and a 7-joint solve takes long.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.patches import StepPatch
from PIL import Image

from robotmpc import ConfigError, OcpResult
from robotmpc.control.loop import ClosedLoopResult
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.models import ArmParameters, Variables, arm_model
from robotmpc.models.arms import RobotArm, load_arm
from robotmpc.ocp.results import SolveStatus
from robotmpc.reports.animation import ARM_FRAMES, animate_arm, animate_arm_3d, arm_scene
from robotmpc.reports.arm_figures import COLUMNS, joint_names_of
from robotmpc.reports.figures import plot_closed_loop, plot_trajectories, save_figure


@pytest.fixture(scope="module")
def panda() -> RobotArm:
    return load_arm("panda")


@pytest.fixture(scope="module")
def twodofs() -> RobotArm:
    return load_arm("twodofs")


def _motion(arm: RobotArm, n: int = 12, tf: float = 2.0) -> OcpResult:
    """A rest-to-rest motion home -> target along s(t) = (1 - cos(pi t / tf)) / 2, inputs a
    made-up smooth profile of about 5 % of each joint's effort limit."""
    t = np.linspace(0.0, tf, n + 1)
    start, goal = np.asarray(arm.home), np.asarray(arm.target)
    s = (1.0 - np.cos(np.pi * t / tf)) / 2.0
    ds = np.pi / (2.0 * tf) * np.sin(np.pi * t / tf)
    x = np.hstack([start + np.outer(s, goal - start), np.outer(ds, goal - start)])
    effort = np.array([j.effort for j in arm.chain.joints])
    u = 0.05 * effort * np.cos(np.pi * t[:-1, None] / tf)
    return OcpResult(
        status=SolveStatus.SOLVED,
        message="made up",
        solver_status="none",
        cost=1.0,
        stage_cost=1.0,
        terminal_cost=0.0,
        tf=tf,
        t=t,
        x=x,
        u=u,
        iterations=0,
        solve_time_s=0.0,
        terminal_error=x[-1] - np.asarray(arm.default_target),
        variables=Variables.of(arm),
    )


def _dotted(ax: Axes) -> list[float]:
    return sorted(float(line.get_ydata()[0]) for line in ax.get_lines() if line.get_linestyle() == ":")


def _dashed(ax: Axes) -> list[float]:
    return sorted(float(line.get_ydata()[0]) for line in ax.get_lines() if line.get_linestyle() == "--")


def test_joint_names_follow_the_arm_convention(panda: RobotArm) -> None:
    assert joint_names_of(Variables.of(panda)) == tuple(j.name for j in panda.chain.joints)
    # The two-link arm's names (q1, dq1, u1) keep the layout by units.
    assert joint_names_of(Variables.of(arm_model(ArmParameters.benchmark()))) is None


def test_seven_joints_get_seven_rows_of_three_panels(panda: RobotArm) -> None:
    result = _motion(panda)
    fig = plot_trajectories([result], bounds=panda.bounds, title="panda")
    assert len(fig.axes) == 7 * len(COLUMNS)
    for j, joint in enumerate(panda.chain.joints):
        row = fig.axes[3 * j : 3 * j + 3]
        titles = [ax.get_title(loc="left") for ax in row]
        assert titles[0].startswith(f"q:{joint.name} (rad)")
        assert titles[1].startswith(f"dq:{joint.name} (rad/s)")
        assert titles[2].startswith(f"tau:{joint.name} (N m)")
        position = [line for line in row[0].get_lines() if len(line.get_xdata()) == result.t.size]
        np.testing.assert_array_equal(position[0].get_ydata(), result.x[:, j])
        (stairs,) = [p for p in row[2].patches if isinstance(p, StepPatch)]
        np.testing.assert_array_equal(stairs.get_data()[0], result.u[:, j])
    # One shared time axis, labelled on the bottom row only.
    bottom = fig.axes[-3:]
    assert all(ax.get_xlabel() == "time t (s)" for ax in bottom)
    assert all(ax.get_xlabel() == "" for ax in fig.axes[:-3])
    assert fig.axes[0].get_shared_x_axes().joined(fig.axes[0], fig.axes[-1])
    assert fig.axes[-1].get_xlim() == pytest.approx((0.0, result.tf))


def test_targets_are_the_results_own_or_the_given_ones(panda: RobotArm) -> None:
    result = _motion(panda)
    fig = plot_trajectories([result])  # no x_target: the result's x(tf) - terminal_error
    for j in range(panda.nq):
        assert _dotted(fig.axes[3 * j]) == pytest.approx([panda.target[j]])
        assert _dotted(fig.axes[3 * j + 1]) == pytest.approx([0.0])
        assert _dotted(fig.axes[3 * j + 2]) == []  # no target for an input
    moved = np.asarray(panda.default_target) + 0.1
    given = plot_trajectories([result], x_target=moved)
    assert _dotted(given.axes[0]) == pytest.approx([moved[0]])


def test_bounds_are_drawn_where_finite_and_the_range_follows_the_motion(panda: RobotArm) -> None:
    result = _motion(panda)
    fig = plot_trajectories([result], bounds=panda.bounds)
    joint4 = panda.chain.joints[3]
    ax_q4, ax_dq4, ax_u4 = fig.axes[9:12]
    assert _dashed(ax_q4) == pytest.approx([joint4.lower, joint4.upper])
    assert _dashed(ax_dq4) == pytest.approx([-joint4.velocity, joint4.velocity])
    assert _dashed(ax_u4) == pytest.approx([-joint4.effort, joint4.effort])
    assert f"bounds [{joint4.lower:.3g}, {joint4.upper:.3g}]" in ax_q4.get_title(loc="left")
    assert f"±{joint4.effort:.3g}" in ax_u4.get_title(loc="left")
    # Inputs of 5 % of the limit: the limit stays off the view instead of flattening the motion.
    low, high = ax_u4.get_ylim()
    assert -joint4.effort < low <= result.u[:, 3].min() and result.u[:, 3].max() <= high < joint4.effort
    no_bounds = plot_trajectories([result])
    assert _dashed(no_bounds.axes[9]) == []


def test_two_results_have_one_colour_each_and_a_legend(twodofs: RobotArm) -> None:
    first = _motion(twodofs)
    second = _motion(twodofs, n=8, tf=1.5)
    fig = plot_trajectories([first, second], labels=["slow", "fast"], bounds=twodofs.bounds)
    colours = [line.get_color() for line in fig.axes[0].get_lines() if line.get_linestyle() == "-"]
    assert colours == ["C0", "C1"]
    texts = [t.get_text() for legend in fig.findobj(Legend) for t in legend.get_texts()]
    assert {"slow", "fast", "target", "bounds"} <= set(texts)
    # The results' targets agree: drawn without being given.
    assert _dotted(fig.axes[0]) == pytest.approx([twodofs.target[0]])


def test_the_layout_can_be_chosen(twodofs: RobotArm) -> None:
    result = _motion(twodofs)
    assert len(plot_trajectories([result], layout="units").axes) == 3  # rows by unit
    benchmark = arm_model(ArmParameters.benchmark())
    two_link = _motion(twodofs)
    two_link = OcpResult(**{**two_link.__dict__, "variables": Variables.of(benchmark)})
    assert len(plot_trajectories([two_link]).axes) == 3  # the report's layout stays the default
    fig = plot_trajectories([two_link], layout="joints")
    assert len(fig.axes) == 6
    assert fig.axes[0].get_title(loc="left").startswith("$q_1$ (rad)")
    with pytest.raises(ConfigError, match=r"`layout` must be one of auto, units, joints"):
        plot_trajectories([result], layout="rows")
    unknown = OcpResult(**{**result.__dict__, "variables": None})
    with pytest.raises(ConfigError, match=r"`layout='joints'` needs an arm"):
        plot_trajectories([unknown], layout="joints")


def _text_boxes_inside(fig: Figure) -> None:
    """Every panel title, the suptitle and the legend lie inside the figure, and no panel
    title overlaps another panel."""
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    fig.canvas.draw()
    page = fig.bbox
    titles = [ax.title if ax.get_title() else ax._left_title for ax in fig.axes]  # type: ignore[attr-defined]
    boxes = [title.get_window_extent(renderer) for title in titles]
    boxes += [legend.get_window_extent(renderer) for legend in fig.legends]
    boxes.append(fig._suptitle.get_window_extent(renderer))  # type: ignore[union-attr]
    for box in boxes:
        assert page.x0 - 0.5 <= box.x0 and box.x1 <= page.x1 + 0.5
        assert page.y0 - 0.5 <= box.y0 and box.y1 <= page.y1 + 0.5
    for k, box in enumerate(boxes[: len(fig.axes)]):
        for m, ax in enumerate(fig.axes):
            if m != k:
                assert not box.overlaps(ax.get_window_extent(renderer)), (k, m)


def test_nothing_is_clipped_and_the_height_grows_with_the_joints(
    panda: RobotArm, twodofs: RobotArm, tmp_path: Path
) -> None:
    tall = plot_trajectories([_motion(panda)], bounds=panda.bounds, title="panda")
    short = plot_trajectories([_motion(twodofs)], bounds=twodofs.bounds, title="twodofs")
    assert tall.get_figheight() > 2.5 * short.get_figheight()
    assert tall.get_figwidth() == short.get_figwidth()
    _text_boxes_inside(tall)
    _text_boxes_inside(short)
    assert save_figure(tall, tmp_path / "panda.png").stat().st_size > 10_000


def _closed_loop(arm: RobotArm, plan: OcpResult) -> ClosedLoopResult:
    """A closed loop that followed ``plan`` (every second grid point a sample), without solving."""
    h = plan.tf / plan.u.shape[0]
    settings = ShrinkingHorizonSettings(
        model=arm, x_target=arm.default_target, tf=plan.tf, h=h, delta=2 * h, R=1.0
    )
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
        x_hat=plan.x[samples] + 0.01,
        plans=(plan, plan, plan),
        steps=(),
        terminal_error=plan.x[-1] - np.asarray(arm.default_target),
        energy=0.0,
    )


def test_closed_loop_of_an_arm_has_a_row_per_joint(twodofs: RobotArm) -> None:
    plan = _motion(twodofs)
    loop = _closed_loop(twodofs, plan)
    fig = plot_closed_loop(loop, title="loop")
    assert len(fig.axes) == 2 * 3
    for j, joint in enumerate(twodofs.chain.joints):
        ax_q, ax_dq, ax_u = fig.axes[3 * j : 3 * j + 3]
        assert joint.name in ax_q.get_title(loc="left") and joint.name in ax_u.get_title(loc="left")
        assert _dotted(ax_q) == pytest.approx([twodofs.target[j]])  # from the settings
        assert _dotted(ax_dq) == pytest.approx([0.0])
        markers = [line for line in ax_q.get_lines() if line.get_marker() == "o"]
        np.testing.assert_array_equal(markers[0].get_ydata(), loop.x_hat[:, j])
        assert len([p for p in ax_u.patches if isinstance(p, StepPatch)]) == 3 + 1  # plans, applied
        assert _dashed(ax_u) == pytest.approx([-joint.effort, joint.effort])
    assert fig.get_suptitle() == "loop"
    _text_boxes_inside(fig)


# -- the arm in 3D -------------------------------------------------------------------------------


def test_the_scene_starts_at_the_start_pose(panda: RobotArm) -> None:
    result = _motion(panda)
    scene = arm_scene(result.t, result.x, panda, title="panda", target=panda.target)
    assert scene.frames == ARM_FRAMES
    expected = panda.joint_positions(result.x[0, : panda.nq])
    assert expected.shape == (panda.nq + 2, 3)
    np.testing.assert_allclose(np.column_stack(scene.links.get_data_3d()), expected, atol=1e-12)
    np.testing.assert_allclose(np.column_stack(scene.joints.get_data_3d()), expected[:-1], atol=1e-12)
    np.testing.assert_allclose(np.column_stack(scene.tip.get_data_3d()), expected[-1:], atol=1e-12)
    assert "t = 0.00 s" in scene.clock.get_text() and "panda" in scene.clock.get_text()
    scene.show(scene.frames - 1)
    final = panda.joint_positions(result.x[-1, : panda.nq])
    np.testing.assert_allclose(np.column_stack(scene.links.get_data_3d()), final, atol=1e-12)
    trace = np.column_stack(scene.trace.get_data_3d())
    assert trace.shape == (scene.frames, 3)
    np.testing.assert_allclose(trace[0], expected[-1], atol=1e-12)
    assert f"t = {result.tf:.2f} s" in scene.clock.get_text()
    # Equal scaling in m on all three axes, with the base frame at the origin inside.
    ax = scene.axes
    spans = [np.diff(limits)[0] for limits in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim())]
    assert spans == pytest.approx([spans[0]] * 3)
    assert all(low < 0.0 + 1e-9 <= high for low, high in (ax.get_xlim(), ax.get_ylim(), ax.get_zlim()))
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (m)", "y (m)", "z (m)")
    with pytest.raises(ConfigError, match=r"frame `i` must lie in 0\.\.47"):
        scene.show(ARM_FRAMES)


def test_the_gif_has_the_chosen_frame_count_and_stays_small(panda: RobotArm, tmp_path: Path) -> None:
    result = _motion(panda)
    path = animate_arm(result.t, result.x, tmp_path / "panda.gif", model=panda, title="panda")
    assert path.stat().st_size < 1_000_000
    with Image.open(path) as gif:
        assert gif.n_frames == ARM_FRAMES
        first = np.asarray(gif.convert("RGB"), dtype=float)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"), dtype=float)
    assert np.abs(first - last).mean() > 0.1  # the arm moved
    few = animate_arm_3d(result.t, result.x, tmp_path / "few.gif", arm=panda, frames=5)
    with Image.open(few) as gif:
        assert gif.n_frames == 5
        assert gif.info["duration"] == pytest.approx(1000 * result.tf / 4, abs=10)


def test_3d_animation_refuses_bad_input(twodofs: RobotArm, tmp_path: Path) -> None:
    result = _motion(twodofs)
    with pytest.raises(ConfigError, match=r"`path` must end in \.gif"):
        animate_arm_3d(result.t, result.x, tmp_path / "a.png", arm=twodofs)
    with pytest.raises(ConfigError, match=r"`x` \(n, 4\)"):
        animate_arm_3d(result.t, result.x[:, :2], tmp_path / "a.gif", arm=twodofs)
    with pytest.raises(ConfigError, match=r"`frames` must be an integer in 2\.\.1000"):
        animate_arm_3d(result.t, result.x, tmp_path / "a.gif", arm=twodofs, frames=1)
    with pytest.raises(ConfigError, match=r"`target` must have 2 joint positions or 4 states"):
        animate_arm_3d(result.t, result.x, tmp_path / "a.gif", arm=twodofs, target=(0.0, 0.0, 0.0))
    bad = result.x.copy()
    bad[3, 0] = math.nan
    with pytest.raises(ConfigError, match="must be finite"):
        animate_arm_3d(result.t, bad, tmp_path / "a.gif", arm=twodofs)
    assert not list(tmp_path.glob("*.gif"))
