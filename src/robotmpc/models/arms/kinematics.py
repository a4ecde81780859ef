"""Inverse kinematics of a ``RobotArm``: the joint pose that puts a frame at a given place.

``solve_ik`` reaches the target by damped least squares (Levenberg-Marquardt) on the frame's
pose error with the joint position limits enforced, then slides along the poses at the target
(null-space steps) towards the start pose; from the start pose and, when that does not reach
the target, from seeded poses within the limits. Lengths in m, angles in rad. On the catalogue
arms a target takes 2 to 100 ms (full pose of a 7-joint arm, restarts included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._random import as_generator
from robotmpc._validation import finite_vector
from robotmpc.errors import ConfigError
from robotmpc.models.arms.model import RobotArm

__all__ = ["IkResult", "solve_ik"]

POSITION_TOL = 1e-10
"""Position error (m) within which the target counts as reached."""
ROTATION_TOL = 1e-10
"""Rotation error (rad) within which the target orientation counts as reached."""
_MAX_ITER = 200
_SINGULAR_RTOL = 1e-10  # singular values of J below this (relative) span no task direction


@dataclass(frozen=True)
class IkResult:
    """The outcome of ``solve_ik``.

    ``q``: the joint pose (dof,), rad or m, within the joint limits; ``position_error``: the
    distance of the frame from the target position, m; ``rotation_error``: the angle between
    the frame's orientation and the target's, rad (0 when no orientation was asked);
    ``converged``: both errors within ``POSITION_TOL`` and ``ROTATION_TOL``; ``frame``: which
    frame was placed; ``starts``: how many starts the search used.
    """

    q: tuple[float, ...]
    position_error: float
    rotation_error: float
    converged: bool
    frame: str
    starts: int = 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready record."""
        return {
            "q": list(self.q),
            "position_error_m": self.position_error,
            "rotation_error_rad": self.rotation_error,
            "converged": self.converged,
            "frame": self.frame,
            "starts": self.starts,
        }


def _rotation_matrix(value: ArrayLike, name: str = "rotation") -> NDArray[np.float64]:
    """A 3x3 rotation matrix (orthonormal to 1e-9, determinant +1)."""
    try:
        matrix = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`{name}` must be a 3x3 rotation matrix, got {value!r}") from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ConfigError(f"`{name}` must be a finite 3x3 rotation matrix, got shape {matrix.shape}")
    if not np.allclose(matrix.T @ matrix, np.eye(3), atol=1e-9) or np.linalg.det(matrix) <= 0:
        raise ConfigError(f"`{name}` must be a rotation matrix (orthonormal, determinant +1)")
    return matrix


def _error_function(arm: RobotArm, frame: str, with_rotation: bool) -> ca.Function:
    """(q, p_target, R_target) -> (error (3,) or (12,), its Jacobian d error / dq).

    The error is p(q) - p* and, with a rotation, the entries of R(q) - R* (zero only at
    R = R*; about sqrt(2) times the angle between them for small angles).
    """
    q = ca.SX.sym("q", arm.nq)
    p_target = ca.SX.sym("p_target", 3)
    r_target = ca.SX.sym("R_target", 3, 3)
    position, rotation = arm.frame_function(frame)(q)
    error = position - p_target
    if with_rotation:
        error = ca.vertcat(error, ca.vec(rotation - r_target))
    return ca.Function("ik_error", [q, p_target, r_target], [error, ca.jacobian(error, q)])


def _errors(
    arm: RobotArm, frame: str, q: NDArray, position: NDArray, rotation: NDArray | None
) -> tuple[float, float]:
    """(|p(q) - p*| in m, angle between R(q) and R* in rad)."""
    p, r = (np.asarray(v, dtype=float) for v in arm.frame_function(frame)(q))
    distance = float(np.linalg.norm(p.ravel() - position))
    if rotation is None:
        return distance, 0.0
    relative = rotation.T @ r
    sine = 0.5 * np.linalg.norm(
        [relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0], relative[1, 0] - relative[0, 1]]
    )
    return distance, float(math.atan2(sine, 0.5 * (np.trace(relative) - 1.0)))


def _values(function: ca.Function, q: NDArray, targets: tuple[NDArray, NDArray]) -> tuple[NDArray, NDArray]:
    error, jac = (np.asarray(v, dtype=float) for v in function(q, *targets))
    return error.ravel(), jac


def _free(q: NDArray, direction: NDArray, lower: NDArray, upper: NDArray) -> NDArray:
    """Joints that may move along ``direction`` (those at a limit it pushes outwards may not)."""
    return ~(((q <= lower) & (direction < 0)) | ((q >= upper) & (direction > 0)))


def _lm_step(error: NDArray, jac: NDArray, damping: float, free: NDArray) -> NDArray:
    """The damped least-squares step -J' (J J' + d I)^-1 e on the free joints (by the SVD:
    directions that J does not reach are left alone)."""
    u, s, vt = np.linalg.svd(jac * free, full_matrices=False)
    return -vt.T @ ((s / (s * s + damping)) * (u.T @ error))


def _reach(
    function: ca.Function, q: NDArray, targets: tuple[NDArray, NDArray], lower: NDArray, upper: NDArray
) -> NDArray:
    """Levenberg-Marquardt from q to a pose whose error is below tolerance (or as low as the
    iteration gets), every iterate clipped to the limits."""
    damping = 1e-3
    error, jac = _values(function, q, targets)
    for _ in range(_MAX_ITER):
        if np.linalg.norm(error) <= 0.1 * POSITION_TOL:
            break
        free = np.ones(q.size, dtype=bool)
        for _ in range(q.size):  # joints the step would push through a limit are held
            step = _lm_step(error, jac, damping, free)
            stuck = free & ~_free(q, step, lower, upper)
            if not stuck.any():
                break
            free &= ~stuck
        trial = np.clip(q + step, lower, upper)
        trial_error, trial_jac = _values(function, trial, targets)
        if np.linalg.norm(trial_error) < np.linalg.norm(error):
            q, error, jac = trial, trial_error, trial_jac
            damping = max(0.1 * damping, 1e-14)
        else:
            damping *= 10.0
            if damping > 1e6:
                break
    return q


def _reached(function: ca.Function, q: NDArray, targets: tuple[NDArray, NDArray]) -> bool:
    return bool(np.linalg.norm(_values(function, q, targets)[0]) <= 0.1 * POSITION_TOL)


def _slide(
    function: ca.Function,
    q: NDArray,
    q_start: NDArray,
    targets: tuple[NDArray, NDArray],
    lower: NDArray,
    upper: NDArray,
) -> NDArray:
    """From a pose q at the target, towards q_start along the poses at the target: a step
    along the Jacobian's null space, then back onto the target by ``_reach``; kept when it
    ends nearer q_start. Stops where q - q_start is normal to the null space."""
    gain = 1.0
    for _ in range(_MAX_ITER):
        _, jac = _values(function, q, targets)
        pull = q_start - q
        free = _free(q, pull, lower, upper)
        _, s, vt = np.linalg.svd(jac * free, full_matrices=True)
        rank = int(np.sum(s > _SINGULAR_RTOL * max(float(s[0]), 1e-300)))
        null = vt[rank:].T * free[:, None]
        move = null @ (null.T @ (pull * free))
        if np.linalg.norm(move) <= 1e-12 or gain < 1e-6:
            break
        trial = _reach(function, np.clip(q + gain * move, lower, upper), targets, lower, upper)
        if _reached(function, trial, targets) and np.linalg.norm(trial - q_start) < np.linalg.norm(pull):
            q, gain = trial, min(1.0, 2.0 * gain)
        else:
            gain *= 0.5
    return q


def _seeded_starts(lower: NDArray, upper: NDArray, q_start: NDArray, count: int, seed: int) -> list[NDArray]:
    """``count`` poses uniform within the limits (q_start +- pi where a joint has none)."""
    rng = as_generator(seed)
    low = np.where(np.isfinite(lower), lower, q_start - math.pi)
    high = np.where(np.isfinite(upper), upper, q_start + math.pi)
    return [rng.uniform(low, high) for _ in range(count)]


def _search(
    function: ca.Function,
    candidates: list[NDArray],
    home: NDArray,
    targets: tuple[NDArray, NDArray],
    limits: tuple[NDArray, NDArray],
) -> tuple[NDArray, bool, int]:
    """(pose, reached, starts used): the first start's solution if it reaches the target,
    else the reached solution nearest ``home`` over all starts, else the closest miss."""
    found: list[NDArray] = []
    misses: list[tuple[float, NDArray]] = []
    for used, start in enumerate(candidates, start=1):
        q = _reach(function, start, targets, *limits)
        if _reached(function, q, targets):
            found.append(_slide(function, q, home, targets, *limits))
            if used == 1:
                return found[0], True, used
        else:
            misses.append((float(np.linalg.norm(_values(function, q, targets)[0])), q))
    if found:
        return min(found, key=lambda pose: float(np.linalg.norm(pose - home))), True, len(candidates)
    return min(misses, key=lambda miss: miss[0])[1], False, len(candidates)


def solve_ik(
    arm: RobotArm,
    position: ArrayLike,
    rotation: ArrayLike | None = None,
    frame: str | None = None,
    q_start: ArrayLike | None = None,
    *,
    starts: int = 8,
    seed: int = 0,
    strict: bool = True,
) -> IkResult:
    """The joint pose within the position limits that puts ``frame`` at ``position``.

    Parameters
    ----------
    arm: the arm.
    position: the target position of the frame's origin (3,), m, in the base frame.
    rotation: the target orientation (3, 3) (the frame's axes in base coordinates), or None
        for position only.
    frame: one of ``arm.frame_names``; default the arm's tip.
    q_start: the pose to stay near (dof,), rad or m; default ``arm.home``.
    starts: seeded poses within the limits tried when the search from q_start does not
        reach the target; seed: their seed.
    strict: raise when the target is not reached (else return the closest miss, with
        ``converged`` False).

    Which solution: from q_start (moved inside the limits) Levenberg-Marquardt steps on the
    pose error e(q) (each the damped least-squares step: the smallest joint change for the
    error it removes; joints at a limit held) reach the target; then steps along the null
    space of de/dq towards q_start, each followed by a return to the target, are kept while
    they bring the pose nearer q_start. The result puts the frame at the target with
    q - q_start normal to the set of solutions there: locally the reachable pose nearest
    q_start (Euclidean norm in joint space). If the search from q_start fails, every seeded
    start is tried and the reached pose nearest q_start is kept.

    Raises ``ConfigError`` (with ``strict``) naming the frame and the smallest residual
    found when no start reaches the target: it is out of reach within the limits.
    """
    if not isinstance(arm, RobotArm):
        raise ConfigError(f"inverse kinematics needs a RobotArm, got {type(arm).__name__}")
    name = frame or arm.tip
    arm.chain.frame(name)  # a ConfigError naming the frames there are
    target = np.asarray(finite_vector(position, 3, "position"))
    goal = None if rotation is None else _rotation_matrix(rotation)
    lower = np.asarray(arm.bounds.x_min[: arm.nq])
    upper = np.asarray(arm.bounds.x_max[: arm.nq])
    home = np.asarray(finite_vector(arm.home if q_start is None else q_start, arm.nq, "q_start"))
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 0:
        raise ConfigError(f"`starts` must be an integer >= 0, got {starts!r}")
    function = _error_function(arm, name, goal is not None)
    targets = (target, np.eye(3) if goal is None else goal)
    candidates = [np.clip(home, lower, upper), *_seeded_starts(lower, upper, home, starts, seed)]
    q, reached, used = _search(function, candidates, home, targets, (lower, upper))
    position_error, rotation_error = _errors(arm, name, q, target, goal)
    if not reached and strict:
        orientation = "" if goal is None else f" and {rotation_error:.3g} rad"
        raise ConfigError(
            f"the target {np.round(target, 6).tolist()} m of frame `{name}` is out of reach within the "
            f"joint limits: the closest pose found ({used} starts) leaves {position_error:.3g} m{orientation}"
        )
    converged = position_error <= POSITION_TOL and rotation_error <= ROTATION_TOL
    return IkResult(tuple(float(v) for v in q), position_error, rotation_error, converged, name, used)
