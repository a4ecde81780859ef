"""Optimal-control problems of the rest-to-rest task, as frozen records.

A problem says *what* is to be solved: the arm, start and target, horizon, cost, bounds
and guiding constraints. How it is discretised is a ``MultipleShooting`` transcription;
the ``OcpSolver`` built from both solves it any number of times.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robotmpc._validation import finite_vector as _vector
from robotmpc._validation import positive_number as _positive
from robotmpc.errors import ConfigError
from robotmpc.models.two_link import ArmParameters

__all__ = [
    "GRID_TOL",
    "REPORT_START",
    "REPORT_TARGET",
    "Bounds",
    "EllipsoidalTerminalSet",
    "ExactTerminal",
    "FixedTimeProblem",
    "GuidingConstraints",
    "JointOrder",
    "MinimumTimeProblem",
    "SoftTerminal",
    "TerminalCondition",
    "grid_count",
    "whole_multiple",
]

REPORT_START = (-5.0, -4.0, 0.0, 0.0)
REPORT_TARGET = (math.pi / 2, 0.0, 0.0, 0.0)


GRID_TOL = 1e-9
"""Relative tolerance within which a time is a whole multiple of a grid step."""


def whole_multiple(value: float, unit: float) -> int | None:
    """value / unit if it is a whole number >= 1 (to a relative GRID_TOL), else None."""
    ratio = value / unit
    nearest = round(ratio)
    return int(nearest) if nearest >= 1 and abs(ratio - nearest) <= GRID_TOL * max(1.0, ratio) else None


def grid_count(value: float, unit: float) -> int:
    """value / unit for a time already validated as a whole multiple of the grid step."""
    count = whole_multiple(value, unit)
    if count is None:
        raise ValueError(f"{value} is not a whole multiple of {unit}")
    return count


def _interval_count(value: Any, name: str = "N") -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"`{name}` must be an integer >= 1, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class Bounds:
    """Box bounds: |u_i| <= u_max[i] (N m), |dq_i| <= dq_max[i] (rad/s)."""

    u_max: tuple[float, float] = (1000.0, 1000.0)
    dq_max: tuple[float, float] = (1.5 * math.pi, 1.5 * math.pi)

    def __post_init__(self) -> None:
        for name in ("u_max", "dq_max"):
            values = _vector(getattr(self, name), 2, name)
            if min(values) <= 0:
                raise ConfigError(f"`{name}` must be > 0, got {list(values)}")
            object.__setattr__(self, name, values)


@dataclass(frozen=True)
class ExactTerminal:
    """The terminal state is a constraint: x(tf) = x_target."""


@dataclass(frozen=True)
class SoftTerminal:
    """The terminal error is penalised: weight * (x(tf) - x_target)' P (x(tf) - x_target).

    ``P`` is 4x4 symmetric positive semidefinite (identity when omitted).
    """

    weight: float = 1e7
    P: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.weight, bool) or not isinstance(self.weight, (int, float)):
            raise ConfigError(f"terminal `weight` must be a number >= 0, got {self.weight!r}")
        if not (math.isfinite(self.weight) and self.weight >= 0):
            raise ConfigError(f"terminal `weight` must be a finite number >= 0, got {self.weight}")
        object.__setattr__(self, "weight", float(self.weight))
        if self.P is not None:
            p = np.asarray(self.P, dtype=float)
            if p.shape != (4, 4) or not np.all(np.isfinite(p)):
                raise ConfigError(f"terminal `P` must be a finite 4x4 matrix, got shape {p.shape}")
            if not np.allclose(p, p.T, rtol=1e-10, atol=1e-12):
                raise ConfigError("terminal `P` must be symmetric")
            if np.linalg.eigvalsh(p).min() < -1e-10 * max(1.0, float(np.abs(p).max())):
                raise ConfigError("terminal `P` must be positive semidefinite")
            object.__setattr__(self, "P", tuple(tuple(float(v) for v in row) for row in p))

    @property
    def P_matrix(self) -> np.ndarray:
        """P as a (4, 4) array."""
        return np.eye(4) if self.P is None else np.asarray(self.P, dtype=float)


TerminalCondition = ExactTerminal | SoftTerminal


@dataclass(frozen=True)
class EllipsoidalTerminalSet:
    """The terminal constraint (x(tf) - x_target)' P (x(tf) - x_target) <= alpha.

    ``P`` is 4x4 symmetric positive definite, ``alpha`` > 0 (Chen and Allgower's Omega_alpha).
    """

    P: tuple[tuple[float, ...], ...]
    alpha: float

    def __post_init__(self) -> None:
        p = _square_matrix(self.P, "terminal set `P`")
        if np.linalg.eigvalsh(p).min() <= 0:
            raise ConfigError("terminal set `P` must be positive definite")
        object.__setattr__(self, "P", tuple(tuple(float(v) for v in row) for row in p))
        object.__setattr__(self, "alpha", _positive(self.alpha, "alpha"))

    @property
    def P_matrix(self) -> np.ndarray:
        return np.asarray(self.P, dtype=float)


def _square_matrix(value: Any, name: str) -> np.ndarray:
    p = np.asarray(value, dtype=float)
    if p.shape != (4, 4) or not np.all(np.isfinite(p)):
        raise ConfigError(f"{name} must be a finite 4x4 matrix, got shape {p.shape}")
    if not np.allclose(p, p.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(f"{name} must be symmetric")
    return p


class JointOrder(enum.Enum):
    """Which joint's velocity peaks first, as the report's guiding constraints force it."""

    JOINT2_LATER = "joint2-later"
    JOINT2_EARLIER = "joint2-earlier"


@dataclass(frozen=True)
class GuidingConstraints:
    """The report's guiding constraints that pick one local optimum (section 2b).

    ``JOINT2_LATER``: dq1 >= dq2 early and dq1 <= dq2 late; ``JOINT2_EARLIER`` the reverse.
    Early is t < tf/6 and late t > 5 tf/6; ``windowed=True`` narrows them to
    tf/12 < t < tf/6 and 5 tf/6 < t < 11 tf/12 so that they are inactive at the end points.
    Times are fractions of the problem's end time, counted from 0.
    """

    order: JointOrder = JointOrder.JOINT2_LATER
    windowed: bool = False

    def windows(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(early, late) open windows as fractions of tf."""
        if self.windowed:
            return (1 / 12, 1 / 6), (5 / 6, 11 / 12)
        return (-math.inf, 1 / 6), (5 / 6, math.inf)

    def sign_at(self, fraction: float) -> int:
        """+1 where dq1 - dq2 >= 0 is imposed, -1 where <= 0, 0 where free."""
        (early_lo, early_hi), (late_lo, late_hi) = self.windows()
        eps = 1e-9
        later = 1 if self.order is JointOrder.JOINT2_LATER else -1
        if early_lo + eps < fraction < early_hi - eps:
            return later
        if late_lo + eps < fraction < late_hi - eps:
            return -later
        return 0


@dataclass(frozen=True)
class FixedTimeProblem:
    """Rest-to-rest with fixed end time: min integral u'Ru dt (+ terminal penalty).

    With ``Q`` the stage cost also weights the state error, integral (x - x_target)' Q
    (x - x_target) dt by the trapezoidal rule on the grid (for regulation, Chen-Allgower);
    ``terminal_set`` adds the constraint x(tf) in an ellipsoid around the target.

    The horizon is [t0, tf] in s, split into N equal intervals of piecewise-constant input.
    ``t0 > 0`` describes the tail of a shrinking-horizon MPC problem; guiding-constraint
    windows stay fractions of tf counted from 0.
    """

    params: ArmParameters = field(default_factory=ArmParameters.benchmark)
    x0: tuple[float, ...] = REPORT_START
    x_target: tuple[float, ...] = REPORT_TARGET
    tf: float = 3.0
    N: int = 30
    R: tuple[float, float] = (10.0, 10.0)
    terminal: TerminalCondition = field(default_factory=ExactTerminal)
    bounds: Bounds = field(default_factory=Bounds)
    guide: GuidingConstraints | None = None
    t0: float = 0.0
    Q: tuple[tuple[float, ...], ...] | None = None
    terminal_set: EllipsoidalTerminalSet | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.params, ArmParameters):
            raise ConfigError(f"`params` must be ArmParameters, got {type(self.params).__name__}")
        object.__setattr__(self, "x0", _vector(self.x0, 4, "x0"))
        object.__setattr__(self, "x_target", _vector(self.x_target, 4, "x_target"))
        object.__setattr__(self, "tf", _positive(self.tf, "tf"))
        object.__setattr__(self, "N", _interval_count(self.N))
        r = _vector(self.R, 2, "R")
        if min(r) < 0:
            raise ConfigError(f"`R` must be >= 0 (the diagonal of the input weight), got {list(r)}")
        object.__setattr__(self, "R", r)
        if not isinstance(self.terminal, (ExactTerminal, SoftTerminal)):
            raise ConfigError("`terminal` must be ExactTerminal() or SoftTerminal(weight, P)")
        if not (isinstance(self.t0, (int, float)) and math.isfinite(self.t0) and 0 <= self.t0 < self.tf):
            raise ConfigError(f"`t0` must satisfy 0 <= t0 < tf = {self.tf}, got {self.t0}")
        object.__setattr__(self, "t0", float(self.t0))
        if self.Q is not None:
            q = _square_matrix(self.Q, "`Q`")
            if np.linalg.eigvalsh(q).min() < -1e-12 * max(1.0, float(np.abs(q).max())):
                raise ConfigError("`Q` must be positive semidefinite")
            object.__setattr__(self, "Q", tuple(tuple(float(v) for v in row) for row in q))
        if self.terminal_set is not None and not isinstance(self.terminal_set, EllipsoidalTerminalSet):
            raise ConfigError("`terminal_set` must be an EllipsoidalTerminalSet or None")

    @property
    def Q_matrix(self) -> np.ndarray | None:
        """The state weight of the stage cost, (4, 4), or None."""
        return None if self.Q is None else np.asarray(self.Q, dtype=float)

    @property
    def h(self) -> float:
        """Interval length in s."""
        return (self.tf - self.t0) / self.N


@dataclass(frozen=True)
class MinimumTimeProblem:
    """Rest-to-rest in minimum time through t = tau tf: min tf + integral_0^1 u'Ru dtau.

    The end time is a decision variable within [tf_min, tf_max] s; ``tf_guess`` starts
    the solver. R = 0 is the pure minimum-time problem.
    """

    params: ArmParameters = field(default_factory=ArmParameters.benchmark)
    x0: tuple[float, ...] = REPORT_START
    x_target: tuple[float, ...] = REPORT_TARGET
    N: int = 30
    R: tuple[float, float] = (0.0, 0.0)
    terminal: TerminalCondition = field(default_factory=ExactTerminal)
    bounds: Bounds = field(default_factory=Bounds)
    guide: GuidingConstraints | None = None
    tf_guess: float = 3.0
    tf_min: float = 0.1
    tf_max: float = 20.0

    def __post_init__(self) -> None:
        if not isinstance(self.params, ArmParameters):
            raise ConfigError(f"`params` must be ArmParameters, got {type(self.params).__name__}")
        object.__setattr__(self, "x0", _vector(self.x0, 4, "x0"))
        object.__setattr__(self, "x_target", _vector(self.x_target, 4, "x_target"))
        object.__setattr__(self, "N", _interval_count(self.N))
        r = _vector(self.R, 2, "R")
        if min(r) < 0:
            raise ConfigError(f"`R` must be >= 0 (the diagonal of the input weight), got {list(r)}")
        object.__setattr__(self, "R", r)
        if not isinstance(self.terminal, (ExactTerminal, SoftTerminal)):
            raise ConfigError("`terminal` must be ExactTerminal() or SoftTerminal(weight, P)")
        for name in ("tf_guess", "tf_min", "tf_max"):
            object.__setattr__(self, name, _positive(getattr(self, name), name))
        if not self.tf_min <= self.tf_guess <= self.tf_max:
            raise ConfigError(
                f"`tf_guess` must lie in [tf_min, tf_max] = [{self.tf_min}, {self.tf_max}], "
                f"got {self.tf_guess}"
            )

    @property
    def t0(self) -> float:
        return 0.0


OcpProblem = FixedTimeProblem | MinimumTimeProblem
