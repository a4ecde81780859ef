"""Animations of the arm as GIF files (frames drawn by matplotlib's Agg, written by Pillow).

The eight-parameter benchmark model has no link lengths; the drawing uses nominal lengths
(1 m each unless given), which changes the picture's scale, not the motion's angles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike
from PIL import Image

from robotmpc.errors import ConfigError

__all__ = ["animate_arm", "arm_points"]


def arm_points(q: ArrayLike, l1: float = 1.0, l2: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and tip positions (m) for joint angles q of shape (n, 2): q1 from the horizontal, q2 relative.

    Returns two arrays of shape (n, 2): elbow (x, y) and tip (x, y).
    """
    angles = np.asarray(q, dtype=float)
    if angles.ndim != 2 or angles.shape[1] != 2:
        raise ConfigError(f"`q` must have shape (n, 2), got {angles.shape}")
    elbow = l1 * np.column_stack([np.cos(angles[:, 0]), np.sin(angles[:, 0])])
    absolute = angles[:, 0] + angles[:, 1]
    tip = elbow + l2 * np.column_stack([np.cos(absolute), np.sin(absolute)])
    return elbow, tip


def animate_arm(
    t: ArrayLike,
    x: ArrayLike,
    path: str | Path,
    *,
    title: str = "",
    target: ArrayLike | None = None,
    l1: float = 1.0,
    l2: float = 1.0,
    fps: int = 12,
    duration_s: float | None = None,
) -> Path:
    """Write a GIF of the arm moving along the states x (n, 4) at the times t (n,) in s.

    Links, joints and the tip payload are drawn, with the tip's trace so far and the
    target pose as a faint outline. Frames are resampled to ``fps`` over the motion's own
    duration (or ``duration_s`` of real time); returns the path.
    """
    times = np.asarray(t, dtype=float)
    states = np.asarray(x, dtype=float)
    if times.ndim != 1 or states.shape != (times.shape[0], 4) or times.shape[0] < 2:
        raise ConfigError(
            f"`t` (n,) and `x` (n, 4) with n >= 2 are needed, got {times.shape} and {states.shape}"
        )
    if not np.all(np.diff(times) >= 0):
        raise ConfigError("`t` must be non-decreasing")
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ConfigError(f"`path` must end in .gif, got `{path.name}`")
    path.parent.mkdir(parents=True, exist_ok=True)

    span = float(times[-1] - times[0])
    frames = max(2, round((duration_s or span) * fps) + 1)
    frame_times = np.linspace(times[0], times[-1], frames)
    q = np.column_stack([np.interp(frame_times, times, states[:, j]) for j in range(2)])
    elbow, tip = arm_points(q, l1, l2)
    reach = 1.1 * (l1 + l2)

    fig = Figure(figsize=(4.2, 4.2), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    fig.subplots_adjust(left=0.15, right=0.97, bottom=0.12, top=0.92)
    ax.set_xlim(-reach, reach)
    ax.set_ylim(-reach, reach)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize="small")
    if target is not None:
        target_elbow, target_tip = arm_points(np.asarray(target, dtype=float)[None, :2], l1, l2)
        ax.plot(
            [0, target_elbow[0, 0], target_tip[0, 0]],
            [0, target_elbow[0, 1], target_tip[0, 1]],
            color="0.75",
            lw=3,
            ls="--",
            label="target",
        )
    ax.plot([0], [0], "ks", ms=8)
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
    images = []
    for i in range(frames):
        links.set_data([0, elbow[i, 0], tip[i, 0]], [0, elbow[i, 1], tip[i, 1]])
        joints.set_data([0, elbow[i, 0]], [0, elbow[i, 1]])
        payload.set_data([tip[i, 0]], [tip[i, 1]])
        trace.set_data(tip[: i + 1, 0], tip[: i + 1, 1])
        clock.set_text(f"t = {frame_times[i]:.2f} s")
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3]).convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return path
