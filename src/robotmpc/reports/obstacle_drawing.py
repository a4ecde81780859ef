"""Obstacles as wireframes for the arm drawings: polylines in the base frame, m.

``outline_3d(obstacle, centre, half)``: a sphere's meridians and parallels, a capsule's
generators, rings and end caps, a box's twelve edges, a half-space's boundary as a square
grid patch of half-width ``half`` about the scene's ``centre`` (projected onto the plane);
``outline_plane(obstacle)``: the obstacle projected onto the x-z plane of a planar arm
(exact for a sphere, and for a capsule or box whose axes lie in that plane; a half-space's
boundary line). ``shift(obstacle, t)`` is the translation (3,) of a moving obstacle at time
t (s) relative to t = 0 (a half-space: its motion along its normal only).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from robotmpc.models.geometry import Box, Capsule, HalfSpace, Obstacle, Sphere

__all__ = ["outline_3d", "outline_plane", "shift"]

_RING = 24  # points around a circle


def shift(obstacle: Obstacle, t: float) -> NDArray[np.float64]:
    """The obstacle's translation (3,) at time t (s) against t = 0, m."""
    if obstacle.motion is None:
        return np.zeros(3)
    d = np.asarray(obstacle.motion.displacement(t), dtype=float) - np.asarray(
        obstacle.motion.displacement(0.0), dtype=float
    )
    if isinstance(obstacle, HalfSpace):
        n = np.array(obstacle.normal)
        return n * float(n @ d)
    return d


def _basis(axis: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors perpendicular to ``axis`` (unit) and to each other."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def _circle(
    centre: NDArray[np.float64],
    e1: NDArray[np.float64],
    e2: NDArray[np.float64],
    r: float,
    arc: float = 2 * np.pi,
) -> NDArray[np.float64]:
    angles = np.linspace(0.0, arc, _RING + 1)
    return centre + r * (np.outer(np.cos(angles), e1) + np.outer(np.sin(angles), e2))


def _capsule(a: NDArray[np.float64], b: NDArray[np.float64], r: float) -> list[NDArray[np.float64]]:
    length = float(np.linalg.norm(b - a))
    axis = (b - a) / length if length > 0 else np.array([0.0, 0.0, 1.0])
    e1, e2 = _basis(axis)
    lines = [_circle(a, e1, e2, r), _circle(b, e1, e2, r)]
    for angle in np.linspace(0.0, np.pi, 4, endpoint=False):
        side = np.cos(angle) * e1 + np.sin(angle) * e2
        # One generator on each side, joined over both caps: a closed stadium outline.
        cap_b = _circle(b, side, axis, r, np.pi)
        cap_a = _circle(a, -side, -axis, r, np.pi)
        lines.append(np.vstack([cap_b, cap_a, cap_b[:1]]))
    return lines


def outline_3d(obstacle: Obstacle, centre: NDArray[np.float64], half: float) -> list[NDArray[np.float64]]:
    """Polylines (each (k, 3), m) that draw ``obstacle`` at t = 0."""
    if isinstance(obstacle, Sphere):
        c, r = np.array(obstacle.centre), obstacle.radius
        z = np.array([0.0, 0.0, 1.0])
        lines = [
            _circle(c + r * np.sin(a) * z, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), r * np.cos(a))
            for a in np.linspace(-1.2, 1.2, 5)
        ]
        for angle in np.linspace(0.0, np.pi, 4, endpoint=False):
            lines.append(_circle(c, np.array([np.cos(angle), np.sin(angle), 0.0]), z, r))
        return lines
    if isinstance(obstacle, Capsule):
        return _capsule(np.array(obstacle.a), np.array(obstacle.b), obstacle.radius)
    if isinstance(obstacle, Box):
        rotation, middle = np.array(obstacle.pose.rotation), np.array(obstacle.pose.translation)
        h = np.array(obstacle.half_extents)
        corners = [np.array(signs) for signs in itertools.product((-1.0, 1.0), repeat=3)]
        # An edge joins two corners that differ in one sign.
        edges = [(a, b) for a, b in itertools.combinations(corners, 2) if np.sum(a != b) == 1]
        return [middle + np.vstack([a * h, b * h]) @ rotation.T for a, b in edges]
    assert isinstance(obstacle, HalfSpace)
    n = np.array(obstacle.normal)
    foot = centre - n * (float(n @ centre) - obstacle.offset)
    e1, e2 = _basis(n)
    grid = np.linspace(-half, half, 5)
    lines = [np.array([foot + g * e1 - half * e2, foot + g * e1 + half * e2]) for g in grid]
    lines += [np.array([foot - half * e1 + g * e2, foot + half * e1 + g * e2]) for g in grid]
    return lines


def outline_plane(obstacle: Obstacle, reach: float) -> NDArray[np.float64]:
    """The outline (k, 2) of ``obstacle`` at t = 0 projected onto the x-z plane (x, z), m; a
    half-space's boundary line across ``reach`` (m) of the origin."""
    if isinstance(obstacle, Sphere):
        c = np.array(obstacle.centre)
        r = float(np.sqrt(max(obstacle.radius**2 - c[1] ** 2, 0.0)))
        return _circle(c, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), r)[:, [0, 2]]
    if isinstance(obstacle, Capsule):
        a, b = np.array(obstacle.a)[[0, 2]], np.array(obstacle.b)[[0, 2]]
        length = float(np.linalg.norm(b - a))
        axis = (b - a) / length if length > 0 else np.array([1.0, 0.0])
        normal = np.array([-axis[1], axis[0]])
        angles = np.linspace(-np.pi / 2, np.pi / 2, _RING // 2 + 1)
        cap_b = b + obstacle.radius * (np.outer(np.cos(angles), axis) + np.outer(np.sin(angles), normal))
        cap_a = a - obstacle.radius * (np.outer(np.cos(angles), axis) + np.outer(np.sin(angles), normal))
        return np.vstack([cap_b, cap_a, cap_b[:1]])
    if isinstance(obstacle, Box):
        corners = np.vstack([line for line in outline_3d(obstacle, np.zeros(3), 1.0)])[:, [0, 2]]
        return _hull(corners)
    n = np.array(obstacle.normal)[[0, 2]]
    if float(np.linalg.norm(n)) < 1e-12:
        return np.zeros((0, 2))
    n = n / np.linalg.norm(n)
    foot = n * obstacle.offset / float(np.linalg.norm(np.array(obstacle.normal)[[0, 2]]))
    along = np.array([-n[1], n[0]])
    return np.array([foot - reach * along, foot + reach * along])


def _hull(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """The convex hull of 2D points, closed (monotone chain)."""
    pts = sorted({(round(float(x), 12), round(float(y), 12)) for x, y in points})
    if len(pts) < 3:
        return np.array(pts)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    ring = lower[:-1] + upper[:-1]
    return np.array([*ring, ring[0]])
