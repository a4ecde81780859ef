"""Animations of an arm as GIF files (frames drawn by matplotlib's Agg, written by Pillow).

The drawing kinematics come from the model: ``model.link_points(q)`` gives the base, the
joints and the tip in the arm's plane (``TwoLinkArm`` has it; a model without it cannot be
drawn). The eight-parameter benchmark arm has no link lengths; its drawing uses nominal
lengths (1 m each), which changes the picture's scale, not the motion's angles, and the axis
labels say so.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray
from PIL import Image

from robotmpc.errors import ConfigError
from robotmpc.models.base import Model
from robotmpc.models.two_link import ArmParameters, arm_model, as_model

__all__ = ["animate_arm", "arm_points", "has_nominal_lengths"]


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
) -> Path:
    """Write a GIF of the arm moving along the states x (n, nx) at the times t (n,) in s.

    Links, joints and the tip payload are drawn, with the tip's trace so far and the
    target pose (a state, or its nq joint angles) as a faint outline. The kinematics are
    ``model.link_points`` (default the benchmark two-link arm; ``ArmParameters`` are taken
    as the two-link arm of that set); a model without it is a ``ConfigError``. Frames are
    resampled to ``fps`` over the motion's own duration (or ``duration_s`` of real time);
    returns the path.
    """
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
    ax.legend(loc="lower right", fontsize="x-small")

    # The static parts are drawn once; each frame restores them and draws the moving artists.
    moving = (links, joints, payload, trace, clock)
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
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3]).convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
    try:
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    except OSError as exc:
        raise ConfigError(f"cannot write the animation `{path}`: {exc.strerror or exc}") from None
    return path
