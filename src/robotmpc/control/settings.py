"""Settings of the shrinking-horizon controller: horizon, sampling, cost, terminal weight schedule."""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_vector as _vector
from robotmpc._validation import nonnegative_number, time_span, within_limit
from robotmpc.control.backends import BACKEND_TYPES, ControllerBackend, default_backend
from robotmpc.errors import ConfigError
from robotmpc.models.base import Model
from robotmpc.models.bounds import Bounds
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.two_link import ArmParameters, GuidingConstraints, arm_model, as_model
from robotmpc.ocp.problems import GRID_TOL as _GRID_TOL
from robotmpc.ocp.problems import (
    ExactTerminal,
    FixedTimeProblem,
    SoftTerminal,
    StateConstraint,
    TerminalCondition,
    grid_count,
    whole_multiple,
)
from robotmpc.ocp.solver import IpoptOptions

__all__ = [
    "ShrinkingHorizonSettings",
    "TerminalWeightSchedule",
]

logger = logging.getLogger(__name__)


class TerminalWeightSchedule(enum.Enum):
    """How the soft terminal weight changes with the sampling time t_k."""

    FIXED = "fixed"
    """w(t_k) = w."""
    SHRINKING = "shrinking"
    """w(t_k) = (tf - t_k) / tf * w (the report's section 3d)."""


def _ratio(value: float, unit: float) -> int | float:
    """value / unit, the nearest whole number when finite (for the limits of counts)."""
    ratio = value / unit
    return round(ratio) if math.isfinite(ratio) else ratio


def _benchmark_model() -> Model:
    return arm_model(ArmParameters.benchmark())


@dataclass(frozen=True)
class ShrinkingHorizonSettings:
    """The shrinking-horizon controller: its model, horizon, cost and sampling.

    Parameters
    ----------
    model: the controller's model (may differ from the plant's); ``ArmParameters`` are
        accepted for the two-link arm of that set.
    x_target: the target state (nx,); default the model's.
    tf: the fixed end time, s.
    h: the OCP interval, s; tf must be a multiple of h.
    delta: the control (and measurement) interval, s; a multiple of h, at most tf.
    R: diagonal of the input weight, one value per input or one for all.
    bounds: box bounds (default the model's).
    terminal: ``SoftTerminal(w)`` (the report's closed loop uses w = 1e7) or ``ExactTerminal()``.
    schedule: fixed or shrinking terminal weight (soft terminal only).
    fallback_weight: with an exact terminal, the soft weight of a second solve when the
        exact one fails (None: no fallback; the step then counts as failed).
    ipopt: IPOPT's options for the per-horizon backend and for cold starts.
    backend: how the tail problems are solved (``robotmpc.control.backends``); None picks
        ``default_backend``: the compiled SQP on one pinned NLP where it applies.
    constraints: path constraints on the states (``StateConstraint``, times absolute from
        the start of the run), in every tail problem.
    """

    model: Model = field(default_factory=_benchmark_model)
    x_target: tuple[float, ...] = None  # type: ignore[assignment]
    tf: float = 3.0
    h: float = 0.1
    delta: float = 0.2
    R: float | tuple[float, ...] = 10.0
    terminal: TerminalCondition = field(default_factory=lambda: SoftTerminal(1e7))
    schedule: TerminalWeightSchedule = TerminalWeightSchedule.FIXED
    fallback_weight: float | None = None
    bounds: Bounds = None  # type: ignore[assignment]
    guide: GuidingConstraints | None = None
    integrator: Integrator = field(default_factory=RK4)
    ipopt: IpoptOptions = field(default_factory=IpoptOptions)
    backend: ControllerBackend | None = None
    constraints: tuple[StateConstraint, ...] = ()

    def __post_init__(self) -> None:
        for name in ("tf", "h", "delta"):
            object.__setattr__(self, name, time_span(getattr(self, name), name))
        # Refused before any work: the horizon's intervals and the loop's steps.
        within_limit(_ratio(self.tf, self.h), "intervals", "tf / h")
        within_limit(_ratio(self.tf, self.delta), "steps", "tf / delta")
        if self.h > self.tf:
            raise ConfigError(f"`h` must be at most tf = {self.tf:g} s, got {self.h:g}")
        if whole_multiple(self.tf, self.h) is None:
            raise ConfigError(f"`tf` = {self.tf:g} s must be a multiple of `h` = {self.h:g} s")
        if self.delta > self.tf * (1 + _GRID_TOL):
            raise ConfigError(f"`delta` must be at most tf = {self.tf:g} s, got {self.delta:g}")
        if whole_multiple(self.delta, self.h) is None:
            raise ConfigError(f"`delta` = {self.delta:g} s must be a multiple of `h` = {self.h:g} s")
        if not isinstance(self.terminal, (ExactTerminal, SoftTerminal)):
            raise ConfigError("`terminal` must be ExactTerminal() or SoftTerminal(weight)")
        if not isinstance(self.schedule, TerminalWeightSchedule):
            raise ConfigError(f"`schedule` must be a TerminalWeightSchedule, got {self.schedule!r}")
        if self.fallback_weight is not None:
            object.__setattr__(
                self, "fallback_weight", nonnegative_number(self.fallback_weight, "fallback_weight")
            )
        if self.backend is not None and not isinstance(self.backend, BACKEND_TYPES):
            raise ConfigError(
                "`backend` must be one of " + ", ".join(t.__name__ for t in BACKEND_TYPES) + " or None"
            )
        object.__setattr__(self, "model", as_model(self.model))
        # Validate the rest through the problem record once, and keep its resolved values.
        full = self.problem(self.intervals_total, t0=0.0)
        for name in ("x_target", "R", "bounds", "constraints"):
            object.__setattr__(self, name, getattr(full, name))

    def resolved_backend(self) -> ControllerBackend:
        """``backend``, or the default one for these settings."""
        return (
            self.backend
            if self.backend is not None
            else default_backend(self.integrator, self.terminal, self.guide is not None, self.ipopt)
        )

    @property
    def intervals_total(self) -> int:
        """tf / h."""
        return grid_count(self.tf, self.h)

    @property
    def intervals_per_step(self) -> int:
        """delta / h: how many planned inputs the plant receives per step."""
        return grid_count(self.delta, self.h)

    @property
    def steps(self) -> int:
        """Number of sampling times: ceil(tf / delta)."""
        return math.ceil(self.intervals_total / self.intervals_per_step)

    def terminal_weight_at(self, tk: float) -> float | None:
        """The soft terminal weight at sampling time tk (None for an exact terminal)."""
        if not isinstance(self.terminal, SoftTerminal):
            return None
        if self.schedule is TerminalWeightSchedule.SHRINKING:
            return (self.tf - tk) / self.tf * self.terminal.weight
        return self.terminal.weight

    def nominal_start(self, x0: ArrayLike | None = None) -> NDArray[np.float64]:
        """``x0`` (nx,), or the model's default start; ConfigError when neither is there."""
        start = self.model.default_start if x0 is None else x0
        if start is None:
            raise ConfigError(f"`x0` is required: model `{self.model.name}` has no default start")
        return np.asarray(_vector(start, self.model.nx, "x0"))

    def problem(
        self, intervals: int, *, t0: float, terminal: TerminalCondition | None = None
    ) -> FixedTimeProblem:
        """The tail problem over [t0, tf] with the given number of intervals."""
        model = self.model
        target = self.x_target
        placeholder = model.default_start if model.default_start is not None else target
        return FixedTimeProblem(
            model=model,
            x0=placeholder,  # each solve passes its own start
            x_target=target,
            tf=self.tf,
            N=intervals,
            R=self.R,
            terminal=terminal or self.terminal,
            bounds=self.bounds,
            guide=self.guide,
            t0=t0,
            constraints=self.constraints,
        )
