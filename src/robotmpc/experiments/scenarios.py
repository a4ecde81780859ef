"""Closed-loop scenarios: controller settings, the true arm, noise and seed in one record."""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robotmpc.control.estimators import Estimator, MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, Controller, MpcStep, simulate_closed_loop
from robotmpc.control.plant import Plant
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.models.two_link import N_INPUTS, N_STATES, ArmParameters
from robotmpc.ocp.problems import (
    REPORT_START,
    _vector,
)

__all__ = [
    "ClosedLoopScenario",
    "EstimatorKind",
    "PlantIntegrator",
    "run_scenario",
]

logger = logging.getLogger(__name__)


class PlantIntegrator(enum.Enum):
    """How a scenario's plant is integrated."""

    RK45 = "rk45"
    """SciPy's solve_ivp RK45 at rtol = atol = 1e-10 (the reference)."""
    COMPILED_RK4 = "compiled-rk4"
    """Compiled fixed-step RK4 with 1 ms steps (agrees with the reference to ~1e-9, much faster)."""


class EstimatorKind(enum.Enum):
    """Which estimator a scenario uses."""

    EXACT = "exact"
    """The true state (a noise-free sensor)."""
    NOISY = "noisy"
    """The noisy measurement itself (the report's scheme)."""
    EKF = "ekf"
    """An extended Kalman filter on the controller's model."""


@dataclass(frozen=True)
class ClosedLoopScenario:
    """Everything one closed-loop run needs: controller settings, the true arm, noise, seed.

    ``noise_std`` (4 values, rad and rad/s) is the sensor's standard deviation; it must be
    zero for the exact estimator. ``disturbance_std`` (2 values, N m) is additive torque noise
    on the plant. ``seed`` drives both.
    """

    settings: ShrinkingHorizonSettings = field(default_factory=ShrinkingHorizonSettings)
    plant_params: ArmParameters = field(default_factory=ArmParameters.benchmark)
    x0: tuple[float, ...] = REPORT_START
    estimator: EstimatorKind = EstimatorKind.EXACT
    noise_std: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    ekf_process_std: float = 0.05
    disturbance_std: tuple[float, ...] = (0.0, 0.0)
    seed: int | None = 0
    plant_integrator: PlantIntegrator = PlantIntegrator.RK45

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0", _vector(self.x0, N_STATES, "x0"))
        if not isinstance(self.plant_integrator, PlantIntegrator):
            raise ConfigError(
                f"`plant_integrator` must be one of {', '.join(k.value for k in PlantIntegrator)}, "
                f"got {self.plant_integrator!r}"
            )
        noise = _vector(
            np.broadcast_to(np.asarray(self.noise_std, dtype=float), (N_STATES,)), N_STATES, "noise_std"
        )
        disturbance = _vector(
            np.broadcast_to(np.asarray(self.disturbance_std, dtype=float), (N_INPUTS,)),
            N_INPUTS,
            "disturbance_std",
        )
        if min(noise) < 0:
            raise ConfigError(f"`noise_std` must be >= 0, got {list(noise)}")
        if min(disturbance) < 0:
            raise ConfigError(f"`disturbance_std` must be >= 0, got {list(disturbance)}")
        object.__setattr__(self, "noise_std", noise)
        object.__setattr__(self, "disturbance_std", disturbance)
        if not isinstance(self.estimator, EstimatorKind):
            raise ConfigError(f"`estimator` must be one of {', '.join(k.value for k in EstimatorKind)}")
        if self.estimator is EstimatorKind.EXACT and max(noise) > 0:
            raise ConfigError("`noise_std` > 0 needs the `noisy` or `ekf` estimator, not `exact`")
        if self.estimator is EstimatorKind.EKF and min(noise) <= 0:
            raise ConfigError("the `ekf` estimator needs `noise_std` > 0 on every state")
        if not (math.isfinite(self.ekf_process_std) and self.ekf_process_std >= 0):
            raise ConfigError(f"`ekf_process_std` must be a finite number >= 0, got {self.ekf_process_std}")
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0
        ):
            raise ConfigError(f"`seed` must be an integer >= 0 or None, got {self.seed!r}")

    def plant(self) -> Plant:
        from robotmpc.control.plant import CompiledRK4, TorqueDisturbance

        disturbance = TorqueDisturbance(self.disturbance_std) if max(self.disturbance_std) > 0 else None
        if self.plant_integrator is PlantIntegrator.COMPILED_RK4:
            return Plant(self.plant_params, disturbance=disturbance, method=CompiledRK4())
        return Plant(self.plant_params, disturbance=disturbance)

    def sensor(self) -> Sensor:
        return Sensor(self.noise_std)

    def estimator_object(self) -> Estimator:
        if self.estimator is EstimatorKind.EKF:
            from robotmpc.control.estimators import ExtendedKalmanFilter

            return ExtendedKalmanFilter(
                self.settings.params,
                process_noise_std=self.ekf_process_std,
                measurement_noise_std=self.noise_std,
            )
        return MeasuredState()


def run_scenario(
    scenario: ClosedLoopScenario,
    controller: Controller | None = None,
    *,
    on_step: Callable[[MpcStep], None] | None = None,
    prepare: bool = False,
) -> ClosedLoopResult:
    """Run one scenario; pass a controller built from the same settings to reuse its solvers.

    ``prepare``: prepare the controller for the scenario's (noise-free) start first, unless
    it already is (``ShrinkingHorizonMpc.prepare``): the first step is then warm-started
    from the solution at that start, which depends on the scenario only, so repeated runs
    (other seeds) reuse it and give the same results in any order.
    """
    if controller is None:
        controller = ShrinkingHorizonMpc(scenario.settings)
    elif controller.settings != scenario.settings:
        raise ConfigError("`controller` was built from other settings than the scenario's")
    if prepare:
        prepare_for = getattr(controller, "prepare", None)
        if prepare_for is None:
            raise ConfigError(f"`prepare`: a {type(controller).__name__} cannot be prepared")
        if getattr(controller, "prepared_start", None) != tuple(scenario.x0):
            prepare_for(scenario.x0)
    return simulate_closed_loop(
        controller,
        scenario.plant(),
        scenario.x0,
        estimator=scenario.estimator_object(),
        sensor=scenario.sensor(),
        rng=scenario.seed,
        on_step=on_step,
    )
