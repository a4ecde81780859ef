"""Signed distances between convex primitives as CasADi expressions (SX, MX or DM).

The primitives are placed shapes whose entries may be expressions of the joint positions
and of time: ``Ball`` (a sphere), ``Segment`` (a capsule: the points within ``radius`` of a
segment), ``Block`` (a box) and ``Plane`` (a half-space). Every distance is in m, positive
when the shapes are apart, zero when they touch and negative when they overlap.

Exactness and smoothness (see ``docs/obstacles.md``):

- ball-ball, ball-segment, segment-segment, ball-block, segment-block and every pair with a
  plane are the exact Euclidean distance between the two solids when they are apart;
- overlapping, ball-ball, ball-block, ball-plane and segment-plane are minus the exact
  penetration depth; ball-segment and segment-segment are the distance between the centre
  lines minus the radii (the penetration depth unless the segments cross; MuJoCo reports
  the same); segment-block is the segment's distance to the box minus the radius (as
  MuJoCo's) until the segment itself enters the box, then the box's signed distance at the
  segment's deepest point minus the radius (continuous, not the penetration depth);
- the separation distance between two convex solids is differentiable wherever their
  closest points are unique: the gradient has kinks only where they are not (two parallel
  segments side by side, a segment parallel to a box face over it); a norm at zero (two
  coincident centres, a segment through a point) is given the gradient 0 instead of NaN;
- a capsule against a plane is min over its two end points: a kink when the segment is
  parallel to the plane, removed by ``split=True`` (one row per end point: both rows smooth).
"""

from __future__ import annotations

import itertools
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

__all__ = [
    "Ball",
    "Block",
    "Plane",
    "Segment",
    "ball_ball",
    "ball_block",
    "ball_plane",
    "ball_segment",
    "point_block",
    "point_segment",
    "segment_block",
    "segment_plane",
    "segment_segment",
    "signed_distances",
]

Expr = Any  # a CasADi SX, MX or DM expression (3x1 for a point)

_PARALLEL = 1e-12  # sin^2 of the angle below which two segments count as parallel


class Ball(NamedTuple):
    """A sphere: ``centre`` (3x1 expression, m) and ``radius`` (m)."""

    centre: Expr
    radius: float


class Segment(NamedTuple):
    """A capsule: the points within ``radius`` (m) of the segment from ``a`` to ``b`` (3x1,
    m; ``a`` and ``b`` apart: a capsule of length zero is a ``Ball``)."""

    a: Expr
    b: Expr
    radius: float


class Block(NamedTuple):
    """A box: ``centre`` (3x1, m), ``rotation`` (3x3, its axes in base coordinates) and
    ``half`` (3 half edge lengths, m: numbers, or a 3x1 expression)."""

    centre: Expr
    rotation: Expr
    half: Any


class Plane(NamedTuple):
    """A half-space: the points x with ``normal . x < offset`` are inside (occupied), the
    points with ``normal . x >= offset`` free; ``normal`` (3,, unit), ``offset`` (m)."""

    normal: Expr
    offset: Expr


def _norm(v: Expr) -> Expr:
    """|v|, with the gradient 0 (not NaN) at v = 0."""
    square = ca.dot(v, v)
    return ca.if_else(square > 0, ca.sqrt(square), 0)


def _clamp(value: Expr, low: float = 0.0, high: float = 1.0) -> Expr:
    return ca.fmin(ca.fmax(value, low), high)


def _safe_ratio(num: Expr, den: Expr, tiny: float = 1e-300) -> Expr:
    """num / den, and 0 where |den| <= tiny."""
    big = ca.fabs(den) > tiny
    return ca.if_else(big, num / ca.if_else(big, den, 1), 0)


def point_segment(p: Expr, a: Expr, b: Expr) -> Expr:
    """Distance (m) from the point p to the segment [a, b] (3x1 each, a != b)."""
    u = b - a
    t = _clamp(ca.dot(p - a, u) / ca.dot(u, u))
    return _norm(p - a - t * u)


def ball_ball(first: Ball, second: Ball) -> Expr:
    return _norm(first.centre - second.centre) - first.radius - second.radius


def ball_segment(ball: Ball, segment: Segment) -> Expr:
    return point_segment(ball.centre, segment.a, segment.b) - ball.radius - segment.radius


def _segment_parameters(a1: Expr, b1: Expr, a2: Expr, b2: Expr) -> tuple[Expr, Expr]:
    """The parameters (s, t) in [0, 1]^2 of the closest points a1 + s (b1 - a1) and
    a2 + t (b2 - a2) of two segments (clamped closed form; parallel: s = 0 then t)."""
    d1, d2, r = b1 - a1, b2 - a2, a1 - a2
    aa, ee, ff = ca.dot(d1, d1), ca.dot(d2, d2), ca.dot(d2, r)
    cc, bb = ca.dot(d1, r), ca.dot(d1, d2)
    denom = aa * ee - bb * bb
    general = denom > _PARALLEL * aa * ee
    s = ca.if_else(general, _clamp((bb * ff - cc * ee) / ca.if_else(general, denom, 1)), 0)
    t = (bb * s + ff) / ee
    s = ca.if_else(t < 0, _clamp(-cc / aa), ca.if_else(t > 1, _clamp((bb - cc) / aa), s))
    return s, _clamp(t)


def segment_segment(first: Segment, second: Segment) -> Expr:
    s, t = _segment_parameters(first.a, first.b, second.a, second.b)
    gap = first.a + s * (first.b - first.a) - second.a - t * (second.b - second.a)
    return _norm(gap) - first.radius - second.radius


def _box_local(local: Expr, half: Expr) -> Expr:
    """The exact signed distance (m) of a point given in the box's frame to the box."""
    q = ca.fabs(local) - half
    return _norm(ca.fmax(q, 0)) + ca.fmin(ca.mmax(q), 0)


def _half(block: Block) -> Expr:
    """The half extents as a 3x1 column (numbers, or symbols when the box's size is one)."""
    return block.half if isinstance(block.half, (ca.SX, ca.MX)) else ca.DM(block.half)


def point_block(p: Expr, block: Block) -> Expr:
    """The exact signed distance (m) from the point p (3x1) to the box."""
    return _box_local(block.rotation.T @ (p - block.centre), _half(block))


def ball_block(ball: Ball, block: Block) -> Expr:
    return point_block(ball.centre, block) - ball.radius


def _outside_slope(p0: Expr, u: Expr, half: Expr, t: Expr) -> Expr:
    """Half the t-derivative of the squared distance from p0 + t u to the box (box frame):
    sum_i u_i (p_i - clamp(p_i, -h_i, h_i)), nondecreasing in t."""
    p = p0 + t * u
    return ca.dot(u, p - ca.fmin(ca.fmax(p, -half), half))


def _outside_minimiser(p0: Expr, u: Expr, half: Expr) -> Expr:
    """The t in [0, 1] nearest the box along p0 + t u (box frame), exactly.

    The squared distance outside the box, sum_i max(|p_i(t)| - h_i, 0)^2, is convex and C1
    in t, and its slope is piecewise linear and nondecreasing, with kinks only where the
    segment crosses a face plane (6 values of t). The slope's zero lies between the largest
    kink (or 0) where the slope is negative and the smallest (or 1) where it is not, and
    the slope is linear in between: no sorting is needed.
    """
    ts = [ca.DM(0.0), ca.DM(1.0)]
    ts += [_clamp(_safe_ratio(s * half[i] - p0[i], u[i])) for i in range(3) for s in (-1, 1)]
    slopes = [_outside_slope(p0, u, half, t) for t in ts]
    below = [slope < 0 for slope in slopes]
    t_low = ca.mmax(ca.vertcat(*[ca.if_else(b, t, 0) for b, t in zip(below, ts, strict=True)]))
    t_high = ca.mmin(ca.vertcat(*[ca.if_else(b, 1, t) for b, t in zip(below, ts, strict=True)]))
    s_low = ca.mmax(ca.vertcat(*[ca.if_else(b, v, -ca.inf) for b, v in zip(below, slopes, strict=True)]))
    s_high = ca.mmin(ca.vertcat(*[ca.if_else(b, ca.inf, v) for b, v in zip(below, slopes, strict=True)]))
    root = t_low + (t_high - t_low) * _safe_ratio(-s_low, s_high - s_low)
    return ca.if_else(s_low == -ca.inf, 0, ca.if_else(s_high == ca.inf, 1, root))


def _deepest_candidates(p0: Expr, u: Expr, half: Expr) -> list[Expr]:
    """Where along p0 + t u (box frame) the inside depth max_i (|p_i| - h_i), convex and
    piecewise linear in t, can be smallest: the ends, where two axes' depths are equal
    (12) and where a coordinate crosses zero (3)."""
    out: list[Expr] = [ca.DM(0.0), ca.DM(1.0)]
    for i, j in itertools.combinations(range(3), 2):
        for si, sj in itertools.product((-1, 1), repeat=2):
            den = si * u[i] - sj * u[j]
            out.append(_clamp(_safe_ratio(half[i] - half[j] - si * p0[i] + sj * p0[j], den)))
    out.extend(_clamp(_safe_ratio(-p0[i], u[i])) for i in range(3))
    return out


def segment_block(segment: Segment, block: Block) -> Expr:
    """Capsule-box: exact while the segment is outside the box; once it enters, the box's
    signed distance at the segment's deepest point, minus the radius."""
    p0 = block.rotation.T @ (segment.a - block.centre)
    u = block.rotation.T @ (segment.b - segment.a)
    half = _half(block)
    nearest = p0 + _outside_minimiser(p0, u, half) * u
    outside = _norm(ca.fmax(ca.fabs(nearest) - half, 0))
    depths = [ca.mmax(ca.fabs(p0 + t * u) - half) for t in _deepest_candidates(p0, u, half)]
    deepest = ca.mmin(ca.vertcat(*depths))
    return ca.if_else(deepest < 0, deepest, outside) - segment.radius


def ball_plane(ball: Ball, plane: Plane) -> Expr:
    return ca.dot(as_column(plane.normal), ball.centre) - plane.offset - ball.radius


def segment_plane(segment: Segment, plane: Plane, *, split: bool = False) -> list[Expr]:
    """The capsule's distance to the half-space: [min over both ends], or with ``split`` one
    row per end point (each smooth; both >= m iff the capsule is >= m from it)."""
    n = as_column(plane.normal)
    ends = [ca.dot(n, end) - plane.offset - segment.radius for end in (segment.a, segment.b)]
    return ends if split else [ca.fmin(ends[0], ends[1])]


def signed_distances(first: Ball | Segment, second: Any, *, split: bool = False) -> list[Expr]:
    """The rows of the signed distance between a link shape ``first`` (a ball or a segment)
    and ``second`` (any primitive): one row, or two for a segment against a plane with
    ``split``."""
    if isinstance(second, Plane):
        return (
            [ball_plane(first, second)]
            if isinstance(first, Ball)
            else segment_plane(first, second, split=split)
        )
    if isinstance(second, Block):
        return [ball_block(first, second) if isinstance(first, Ball) else segment_block(first, second)]
    if isinstance(first, Ball):
        return [ball_ball(first, second) if isinstance(second, Ball) else ball_segment(first, second)]
    return [ball_segment(second, first) if isinstance(second, Ball) else segment_segment(first, second)]


def as_column(value: Any) -> Expr:
    """A 3-vector (numbers or an expression) as a 3x1 CasADi column."""
    if isinstance(value, (ca.SX, ca.MX, ca.DM)):
        return value
    return ca.DM(np.asarray(value, dtype=float).reshape(3, 1))
