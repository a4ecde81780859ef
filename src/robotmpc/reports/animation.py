"""Animations of an arm as GIF files (frames drawn by matplotlib's Agg, written by Pillow).

Planar arms: the drawing kinematics come from the model: ``model.link_points(q)`` gives the
base, the joints and the tip in the arm's plane (``TwoLinkArm`` has it). The eight-parameter
benchmark arm has no link lengths; its drawing uses nominal lengths (1 m each), which
changes the picture's scale, not the motion's angles, and the axis labels say so.

Real arms (``robotmpc.models.arms.RobotArm``) are drawn in 3D (``animate_arm_3d``, which
``animate_arm`` calls for them): the links join the points ``arm.joint_positions(q)`` (base,
every joint origin, tip; m), with the base frame's axes at the origin, the tip's trace and
the target pose, on equally scaled axes, in a fixed number of frames (``ARM_FRAMES``) so
that a 7-joint arm's GIF stays small. Any other model without ``link_points`` cannot be
drawn.

Both take ``obstacles`` (``robotmpc.models.geometry.Obstacles``): drawn as wireframes in 3D
(spheres, capsules, boxes; a half-space as a grid patch of its boundary), projected onto the
arm's x-z plane for a planar arm (``robotmpc.reports.obstacle_drawing``); a moving obstacle
is drawn where it is at each frame's time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.text import Text
from mpl_toolkits.mplot3d.art3d import Line3D
from mpl_toolkits.mplot3d.axes3d import Axes3D
from numpy.typing import ArrayLike, NDArray
from PIL import Image

from robotmpc.errors import ConfigError
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.geometry import Obstacles
from robotmpc.models.two_link import ArmParameters, arm_model, as_model
from robotmpc.reports.clearance_figures import distance_axis
from robotmpc.reports.obstacle_drawing import outline_3d, outline_plane, shift

__all__ = [
    "ARM_FRAMES",
    "ArmScene",
    "animate_arm",
    "animate_arm_3d",
    "arm_points",
    "arm_scene",
    "has_nominal_lengths",
    "obstacle_snapshot",
]

ARM_FRAMES = 48
"""Frames of a 3D arm animation (a Panda's GIF is then about half a megabyte)."""
_MIN_FRAME_MS = 40  # browsers play shorter GIF delays slower, not faster


def _drawing_model(model: Model | ArmParameters | None) -> Model:
    """``model`` (default the benchmark two-link arm), checked for ``link_points``."""
    resolved: Model = arm_model(ArmParameters.benchmark()) if model is None else as_model(model)
    if not callable(getattr(resolved, "link_points", None)):
        raise ConfigError(
            f"model `{resolved.name}` has no `link_points(q)`: the arm animation needs its "
            "drawing kinematics (base, joints and tip in the plane)"
        )
    return resolved


def _joint_count(model: Model) -> int:
    """The entries of the state that ``link_points`` takes: nq for an arm, else all of them."""
    return model.nq if model.nq is not None else model.nx


def has_nominal_lengths(model: Model) -> bool:
    """True when the model's drawing uses nominal link lengths (``ArmParameters.lengths is None``)."""
    params = getattr(model, "params", None)
    return isinstance(params, ArmParameters) and params.lengths is None


def arm_points(q: ArrayLike, model: Model | ArmParameters | None = None) -> NDArray[np.float64]:
    """Base, joints and tip (m) of the arm at the joint angles q (n, nq) or states (n, nx).

    The kinematics are ``model.link_points`` (default the benchmark two-link arm, q1 from
    the horizontal, q2 relative). Returns shape (n, points, 2): (x, y) of every point, base
    first, tip last.
    """
    drawing = _drawing_model(model)
    nq = _joint_count(drawing)
    angles = np.asarray(q, dtype=float)
    if angles.ndim != 2 or angles.shape[1] != nq:
        raise ConfigError(f"`q` must have shape (n, {nq}) for model `{drawing.name}`, got {angles.shape}")
    link_points: Callable[[NDArray[np.float64]], Any] = drawing.link_points  # type: ignore[attr-defined]
    points = [np.asarray(link_points(row), dtype=float) for row in angles]
    if not points:
        return np.zeros((0, 0, 2))
    shape = points[0].shape
    if len(shape) != 2 or shape[1] != 2 or shape[0] < 2 or any(p.shape != shape for p in points):
        raise ConfigError(
            f"`link_points(q)` of model `{drawing.name}` must return (points, 2) with at least "
            f"two points, the same for every q; got {[p.shape for p in points[:3]]}"
        )
    return np.stack(points)


def animate_arm(
    t: ArrayLike,
    x: ArrayLike,
    path: str | Path,
    *,
    title: str = "",
    target: ArrayLike | None = None,
    model: Model | ArmParameters | None = None,
    fps: int = 12,
    duration_s: float | None = None,
    obstacles: Obstacles | None = None,
) -> Path:
    """Write a GIF of the arm moving along the states x (n, nx) at the times t (n,) in s.

    Links, joints and the tip payload are drawn, with the tip's trace so far and the
    target pose (a state, or its nq joint angles) as a faint outline. The kinematics are
    ``model.link_points`` (default the benchmark two-link arm; ``ArmParameters`` are taken
    as the two-link arm of that set); a model without it is a ``ConfigError``. Frames are
    resampled to ``fps`` over the motion's own duration (or ``duration_s`` of real time);
    returns the path. A ``RobotArm`` is drawn in 3D by ``animate_arm_3d`` (``ARM_FRAMES``
    frames; ``fps`` does not apply). ``obstacles``: drawn projected onto the arm's plane
    (x, z of the base frame: the plane of a physical two-link arm), in grey.
    """
    if isinstance(model, RobotArm):
        return animate_arm_3d(
            t, x, path, arm=model, title=title, target=target, duration_s=duration_s, obstacles=obstacles
        )
    drawing = _drawing_model(model)
    nq = _joint_count(drawing)
    times = np.asarray(t, dtype=float)
    states = np.asarray(x, dtype=float)
    if times.ndim != 1 or states.shape != (times.shape[0], drawing.nx) or times.shape[0] < 2:
        raise ConfigError(
            f"`t` (n,) and `x` (n, {drawing.nx}) with n >= 2 are needed, got {times.shape} and {states.shape}"
        )
    if not np.all(np.diff(times) >= 0):
        raise ConfigError("`t` must be non-decreasing")
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ConfigError(f"`path` must end in .gif, got `{path.name}`")
    target_points: NDArray[np.float64] | None = None
    if target is not None:
        target_q = np.asarray(target, dtype=float).ravel()
        if target_q.size not in (nq, drawing.nx):
            raise ConfigError(
                f"`target` must have {nq} joint angles or {drawing.nx} states, got {target_q.size}"
            )
        target_points = arm_points(target_q[None, :nq], drawing)[0]
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot make the folder of `{path}`: {exc.strerror or exc}") from None

    span = float(times[-1] - times[0])
    frames = max(2, round((duration_s or span) * fps) + 1)
    frame_times = np.linspace(times[0], times[-1], frames)
    q = np.column_stack([np.interp(frame_times, times, states[:, j]) for j in range(nq)])
    points = arm_points(q, drawing)
    lengths = getattr(drawing, "link_lengths", None)
    if lengths is not None:
        reach = 1.1 * float(np.sum(lengths))
    else:
        drawn = points if target_points is None else np.concatenate([points, target_points[None]])
        reach = 1.1 * max(float(np.max(np.linalg.norm(drawn - drawn[:, :1], axis=-1))), 1e-9)

    fig = Figure(figsize=(4.2, 4.2), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.15, right=0.97, bottom=0.12, top=0.92)
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    nominal = has_nominal_lengths(drawing)
    unit = "m, nominal link lengths" if nominal else "m"
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    if title:
        ax.set_title(title, fontsize="small")
    if target_points is not None:
        ax.plot(target_points[:, 0], target_points[:, 1], color="0.75", lw=3, ls="--", label="target")
    base = points[0, 0]
    ax.plot([base[0]], [base[1]], "ks", ms=8)
    (links,) = ax.plot([], [], "-", color="C0", lw=4, solid_capstyle="round")
    (joints,) = ax.plot([], [], "o", color="0.2", ms=7)
    (payload,) = ax.plot([], [], "o", color="C3", ms=10, label="payload")
    (trace,) = ax.plot([], [], "-", color="C3", lw=1, alpha=0.6, label="tip trace")
    clock = ax.text(0.02, 0.96, "", transform=ax.transAxes, va="top", fontsize="small")
    drawn_obstacles = _plane_obstacles(ax, obstacles, reach)
    ax.legend(loc="lower right", fontsize="x-small")

    # The static parts are drawn once; each frame restores them and draws the moving artists.
    moving = (links, joints, payload, trace, clock, *[line for line, _, _ in drawn_obstacles])
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    tip = points[:, -1]
    images = []
    for i in range(frames):
        links.set_data(points[i, :, 0], points[i, :, 1])
        joints.set_data(points[i, :-1, 0], points[i, :-1, 1])
        payload.set_data([tip[i, 0]], [tip[i, 1]])
        trace.set_data(tip[: i + 1, 0], tip[: i + 1, 1])
        clock.set_text(f"t = {frame_times[i]:.2f} s")
        for line, outline, obstacle in drawn_obstacles:
            move = shift(obstacle, float(frame_times[i]))[[0, 2]]
            line.set_data(outline[:, 0] + move[0], outline[:, 1] + move[1])
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        images.append(_gif_frame(canvas))
    _write_gif(images, path, round(1000 / fps))
    return path


def _plane_obstacles(ax: Any, obstacles: Obstacles | None, reach: float) -> list[tuple[Any, Any, Any]]:
    """Draw the obstacles projected onto the x-z plane; the moving ones' (line, outline at
    t = 0, obstacle), to move at each frame."""
    if obstacles is None:
        return []
    if not isinstance(obstacles, Obstacles):
        raise ConfigError(f"`obstacles` must be Obstacles or None, got {type(obstacles).__name__}")
    moving = []
    for k, obstacle in enumerate(obstacles):
        outline = outline_plane(obstacle, reach)
        if outline.shape[0] == 0:
            continue
        style = {"color": "0.35", "lw": 1.5, "label": "obstacles" if k == 0 else None}
        if obstacle.kind != "halfspace":
            ax.fill(outline[:, 0], outline[:, 1], color="0.85", zorder=0)
        (line,) = ax.plot(outline[:, 0], outline[:, 1], **style)
        if obstacle.motion is not None:
            moving.append((line, outline, obstacle))
    return moving


def _write_gif(images: list[Image.Image], path: Path, frame_ms: int) -> None:
    try:
        images[0].save(path, save_all=True, append_images=images[1:], duration=frame_ms, loop=0)
    except OSError as exc:
        raise ConfigError(f"cannot write the animation `{path}`: {exc.strerror or exc}") from None


def _gif_frame(canvas: FigureCanvasAgg, *, octree: bool = False) -> Image.Image:
    """The canvas as a 64-colour frame; ``octree`` keeps small saturated details (the 3D
    scene's base frame axes) that the median-cut palette merges into grey."""
    image = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3])
    if octree:
        return image.quantize(colors=64, method=Image.Quantize.FASTOCTREE)
    return image.convert("P", palette=Image.Palette.ADAPTIVE, colors=64)


def _check_motion(t: ArrayLike, x: ArrayLike, nx: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """t (n,) non-decreasing and x (n, nx) with n >= 2, as float arrays."""
    times = np.asarray(t, dtype=float)
    states = np.asarray(x, dtype=float)
    if times.ndim != 1 or states.shape != (times.shape[0], nx) or times.shape[0] < 2:
        raise ConfigError(
            f"`t` (n,) and `x` (n, {nx}) with n >= 2 are needed, got {times.shape} and {states.shape}"
        )
    if not np.all(np.isfinite(times)) or not np.all(np.isfinite(states)):
        raise ConfigError("`t` and `x` must be finite numbers")
    if not np.all(np.diff(times) >= 0):
        raise ConfigError("`t` must be non-decreasing")
    return times, states


def _gif_path(path: str | Path) -> Path:
    target = Path(path)
    if target.suffix.lower() != ".gif":
        raise ConfigError(f"`path` must end in .gif, got `{target.name}`")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot make the folder of `{target}`: {exc.strerror or exc}") from None
    return target


@dataclass(frozen=True)
class ArmScene:
    """A 3D drawing of an arm's motion, one frame at a time (``show(i)``).

    ``frame_times`` (frames,) in s; ``points`` (frames, dof + 2, 3): base, joint origins and
    tip at each frame, m (``RobotArm.joint_positions``); the moving artists: ``links`` (a
    line through the points), ``joints`` (dots at the base and joint origins), ``tip`` (a dot),
    ``trace`` (the tip's path so far) and ``clock`` (the title with the time).
    """

    figure: Figure
    axes: Axes3D
    frame_times: NDArray[np.float64]
    points: NDArray[np.float64]
    links: Line3D
    joints: Line3D
    tip: Line3D
    trace: Line3D
    clock: Text
    title: str
    obstacle_lines: tuple[tuple[Line3D, NDArray[np.float64], Any], ...] = ()

    @property
    def frames(self) -> int:
        return int(self.frame_times.shape[0])

    @property
    def moving(self) -> tuple[Line3D | Text, ...]:
        return (
            self.links,
            self.joints,
            self.tip,
            self.trace,
            self.clock,
            *[m[0] for m in self.obstacle_lines],
        )

    def show(self, i: int) -> None:
        """Put the moving artists at frame ``i`` (0 <= i < frames)."""
        if not 0 <= i < self.frames:
            raise ConfigError(f"frame `i` must lie in 0..{self.frames - 1}, got {i}")
        points, tips = self.points[i], self.points[: i + 1, -1]
        self.links.set_data_3d(points[:, 0], points[:, 1], points[:, 2])
        self.joints.set_data_3d(points[:-1, 0], points[:-1, 1], points[:-1, 2])
        self.tip.set_data_3d(points[-1:, 0], points[-1:, 1], points[-1:, 2])
        self.trace.set_data_3d(tips[:, 0], tips[:, 1], tips[:, 2])
        time_text = f"t = {self.frame_times[i]:.2f} s"
        self.clock.set_text(f"{self.title}\n{time_text}" if self.title else time_text)
        for line, base, obstacle in self.obstacle_lines:
            moved = base + shift(obstacle, float(self.frame_times[i]))
            line.set_data_3d(moved[:, 0], moved[:, 1], moved[:, 2])


def _cube(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Centre (3,) and half-width (m) of a cube around ``points`` (k, 3) and the origin."""
    every = np.vstack([points.reshape(-1, 3), np.zeros((1, 3))])
    low, high = every.min(axis=0), every.max(axis=0)
    half = 0.55 * float(np.max(high - low))
    return 0.5 * (low + high), max(half, 1e-3)


def _draw_base_frame(ax: Axes3D, length: float) -> None:
    """The base frame's x, y, z axes at the origin, in red, green and blue."""
    for k, colour in enumerate(("tab:red", "tab:green", "tab:blue")):
        end = np.zeros(3)
        end[k] = length
        ax.plot([0.0, end[0]], [0.0, end[1]], [0.0, end[2]], color=colour, lw=2)
    ax.plot([], [], [], color="tab:red", lw=2, label="base frame\n(x red, y green, z blue)")


def arm_scene(
    t: ArrayLike,
    x: ArrayLike,
    arm: RobotArm,
    *,
    frames: int = ARM_FRAMES,
    title: str = "",
    target: ArrayLike | None = None,
    obstacles: Obstacles | None = None,
) -> ArmScene:
    """The 3D scene of ``arm`` moving along the states x (n, nx) at the times t (n,), s,
    resampled (linear interpolation of q) at ``frames`` equally spaced times from t[0] to
    t[-1]; ``target`` (nq joint positions or nx states) is drawn as a dashed outline;
    ``obstacles`` as grey wireframes (a moving one where it is at each frame). The scene
    shows frame 0."""
    if not isinstance(arm, RobotArm):
        raise ConfigError(f"`arm` must be a RobotArm, got {type(arm).__name__}")
    if isinstance(frames, bool) or not isinstance(frames, int) or not 2 <= frames <= 1000:
        raise ConfigError(f"`frames` must be an integer in 2..1000, got {frames!r}")
    times, states = _check_motion(t, x, arm.nx)
    nq = arm.nq
    frame_times = np.linspace(times[0], times[-1], frames)
    q = np.column_stack([np.interp(frame_times, times, states[:, j]) for j in range(nq)])
    points = np.stack([arm.joint_positions(row) for row in q])
    drawn = points
    target_points = None
    if target is not None:
        goal = np.asarray(target, dtype=float).ravel()
        if goal.size not in (nq, arm.nx):
            raise ConfigError(f"`target` must have {nq} joint positions or {arm.nx} states, got {goal.size}")
        target_points = arm.joint_positions(goal[:nq])
        drawn = np.concatenate([points, target_points[None]])
    centre, half = _cube(drawn)

    fig = Figure(figsize=(6.4, 4.8), dpi=80)
    FigureCanvasAgg(fig)
    ax: Axes3D = fig.add_axes((0.0, 0.06, 0.68, 0.82), projection="3d")
    for setter, middle in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(middle - half, middle + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.tick_params(labelsize="x-small")
    _draw_base_frame(ax, 0.25 * half)
    if target_points is not None:
        ax.plot(*target_points.T, color="0.6", lw=2, ls="--", label="target pose")
    (links,) = ax.plot([], [], [], "-", color="C0", lw=4, solid_capstyle="round", label=arm.name)
    (joints,) = ax.plot([], [], [], "o", color="0.15", ms=5, linestyle="none")
    (tip,) = ax.plot([], [], [], "o", color="C3", ms=7, linestyle="none")
    (trace,) = ax.plot([], [], [], "-", color="C3", lw=1.2, alpha=0.8, label="tip trace")
    moving = _wireframes(ax, obstacles, centre, half)
    fig.legend(loc="center right", fontsize="x-small", frameon=False)
    clock = fig.text(0.34, 0.97, "", ha="center", va="top", fontsize="small")
    scene = ArmScene(fig, ax, frame_times, points, links, joints, tip, trace, clock, title, moving)
    scene.show(0)
    return scene


def _wireframes(
    ax: Axes3D, obstacles: Obstacles | None, centre: NDArray[np.float64], half: float
) -> tuple[tuple[Line3D, NDArray[np.float64], Any], ...]:
    """Draw the obstacles' wireframes; the moving ones' (line, points at t = 0, obstacle)."""
    if obstacles is None:
        return ()
    if not isinstance(obstacles, Obstacles):
        raise ConfigError(f"`obstacles` must be Obstacles or None, got {type(obstacles).__name__}")
    moving = []
    for k, obstacle in enumerate(obstacles):
        for j, line in enumerate(outline_3d(obstacle, centre, half)):
            label = "obstacles" if k == 0 and j == 0 else None
            (drawn,) = ax.plot(*line.T, color="0.45", lw=0.8, alpha=0.8, label=label)
            if obstacle.motion is not None:
                moving.append((drawn, line, obstacle))
    return tuple(moving)


def obstacle_snapshot(
    t: ArrayLike,
    x: ArrayLike,
    arm: RobotArm,
    obstacles: Obstacles,
    *,
    at: float,
    nearest: tuple[ArrayLike, ArrayLike] | None = None,
    margin: float | None = None,
    title: str = "",
) -> Figure:
    """The 3D scene (``arm_scene``, obstacles drawn) at the time ``at`` (s; e.g. the closest
    approach), the tip's whole trace, and with ``nearest`` = (times (m,), s; distances (m,),
    m) a small panel of the smallest link-obstacle distance over time (mm, linear near contact,
    logarithmic beyond: ``robotmpc.reports.clearance_figures.distance_axis``), ``margin`` (m)
    as a dashed line."""
    times, states = _check_motion(t, x, arm.nx)
    frames = max(2, min(1000, 4 * times.shape[0]))
    scene = arm_scene(times, states, arm, frames=frames, title=title, obstacles=obstacles)
    scene.show(int(np.argmin(np.abs(scene.frame_times - at))))
    scene.trace.set_data_3d(*scene.points[:, -1].T)
    if nearest is not None:
        ax = scene.figure.add_axes((0.76, 0.1, 0.21, 0.2))
        when, distance = np.asarray(nearest[0], dtype=float), np.asarray(nearest[1], dtype=float)
        ax.plot(when, 1e3 * distance, color="C0", lw=1)
        ax.axhline(0.0, color="k", lw=0.6)
        if margin is not None:
            ax.axhline(1e3 * margin, color="C3", lw=0.8, ls="--")
        linear = distance_axis(ax, 1e3 * distance, [] if margin is None else [margin], headroom=1.3)
        ax.set_xlabel("t (s)", fontsize="x-small")
        ax.set_title(f"closest (mm; log beyond {linear:g})", fontsize="x-small")
        ax.tick_params(labelsize="xx-small")
    return scene.figure


def animate_arm_3d(
    t: ArrayLike,
    x: ArrayLike,
    path: str | Path,
    *,
    arm: RobotArm,
    title: str = "",
    target: ArrayLike | None = None,
    frames: int = ARM_FRAMES,
    duration_s: float | None = None,
    obstacles: Obstacles | None = None,
) -> Path:
    """Write a GIF of ``arm`` moving along x (n, nx) at the times t (n,), s, in ``frames``
    frames (``arm_scene``, ``obstacles`` drawn); it plays over the motion's duration (or
    ``duration_s``), at least 40 ms a frame. Returns the path."""
    target_path = _gif_path(path)
    scene = arm_scene(t, x, arm, frames=frames, title=title, target=target, obstacles=obstacles)
    fig, canvas = scene.figure, scene.figure.canvas
    assert isinstance(canvas, FigureCanvasAgg)
    # The static parts are drawn once; each frame restores them and draws the moving artists.
    for artist in scene.moving:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for i in range(scene.frames):
        scene.show(i)
        canvas.restore_region(background)
        for artist in scene.moving:
            fig.draw_artist(artist)
        images.append(_gif_frame(canvas, octree=True))
    span = duration_s if duration_s is not None else float(scene.frame_times[-1] - scene.frame_times[0])
    frame_ms = max(_MIN_FRAME_MS, round(1000 * span / (scene.frames - 1)))
    _write_gif(images, target_path, frame_ms)
    return target_path
