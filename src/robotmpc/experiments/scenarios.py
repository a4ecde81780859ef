"""Closed-loop scenarios: controller settings, the true arm, noise and seed in one record."""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from robotmpc._validation import nonnegative_number, std_vector
from robotmpc.control.adaptation import AugmentedKalmanFilter
from robotmpc.control.estimators import Estimator, ExtendedKalmanFilter, MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, Controller, MpcStep, simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, Plant, TorqueDisturbance
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.parametric import ParametricModel, TipPayload, TwoLinkCoefficients
from robotmpc.models.two_link import TwoLinkArm, as_model
from robotmpc.ocp.problems import (
    _vector,
)

__all__ = [
    "ESTIMATED_KINDS",
    "ESTIMATORS",
    "FILTER_FLOOR_STD",
    "PLANT_METHODS",
    "ClosedLoopScenario",
    "EstimatorKind",
    "PlantIntegrator",
    "adapted_parameters",
    "estimated_model",
    "run_scenario",
    "with_payload",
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
    OFFSET_FREE = "offset-free"
    """The extended Kalman filter with an input offset d per joint (offset-free NMPC: the
    controller's model is a ``ParametricModel`` with ``input_offset``)."""
    ADAPTIVE = "adaptive"
    """The extended Kalman filter with model parameters (adaptive NMPC: the controller's
    model is a ``ParametricModel`` with ``adapted`` parameters, and an offset if it has one)."""


ESTIMATED_KINDS = (EstimatorKind.OFFSET_FREE, EstimatorKind.ADAPTIVE)
FILTER_FLOOR_STD = 1e-3
"""The measurement noise the augmented filters assume for a noise-free sensor, states' units."""


def _adapt_tokens(spec: str | Sequence[str]) -> tuple[str, ...]:
    tokens = tuple(t.strip() for t in (spec.split(",") if isinstance(spec, str) else spec))
    if not tokens or not all(isinstance(t, str) and t for t in tokens):
        raise ConfigError(
            f"`adapt` must name parameters like `b1,b2`, `payload` or `payload,offset`, got {spec!r}"
        )
    return tokens


def adapted_parameters(model: Model, spec: str | Sequence[str]) -> TwoLinkCoefficients | TipPayload | None:
    """The adapted parameters named by ``spec`` (comma-separated, ``offset`` aside):
    ``payload`` (a URDF arm's tip payload, mass and centre), ``payload-mass`` (its mass
    alone), or names of the two-link arm's coefficients (``b1,b2``); None for ``offset`` alone."""
    tokens = [t for t in _adapt_tokens(spec) if t != "offset"]
    if not tokens:
        return None
    if tokens in (["payload"], ["payload-mass"]):
        return TipPayload(estimate_com=tokens == ["payload"])
    if isinstance(model, RobotArm):
        raise ConfigError(
            f"`adapt` for the arm `{model.name}` must be `payload` or `payload-mass` (and `offset`), got {spec!r}"
        )
    return TwoLinkCoefficients(tuple(tokens))


def estimated_model(model: Model, kind: EstimatorKind, adapt: str | Sequence[str] | None = None) -> Model:
    """The controller's model for an estimator kind: for ``offset-free`` the model with an
    input offset; for ``adaptive`` with the parameters ``adapt`` names (and an input offset
    when it also says ``offset``, e.g. ``payload,offset``); for the other kinds ``model``
    itself (``adapt`` then does not apply: a study may set it in ``[base]`` and vary the
    estimator)."""
    if kind is EstimatorKind.OFFSET_FREE:
        return ParametricModel(model, input_offset=True)
    if kind is not EstimatorKind.ADAPTIVE:
        return model
    if adapt is None:
        raise ConfigError(
            "the `adaptive` estimator needs `adapt` (e.g. `b1,b2`, `payload` or `payload,offset`)"
        )
    offset = "offset" in _adapt_tokens(adapt)
    return ParametricModel(model, adapted_parameters(model, adapt), input_offset=offset)


def with_payload(model: Model, mass: float, com: tuple[float, ...] = (0.0, 0.0, 0.0)) -> Model:
    """``model`` carrying a point mass of ``mass`` kg at ``com`` (3,, m, in its tip frame):
    ``RobotArm.with_payload``; the model itself for mass 0. ConfigError for a model that is
    no ``RobotArm`` (it has no tip to carry a load)."""
    mass = nonnegative_number(mass, "payload", unit="kg")
    centre = _vector(com, 3, "payload_com")
    if mass == 0.0 and not any(centre):
        return model
    if not isinstance(model, RobotArm):
        raise ConfigError(
            f"`payload`: model `{model.name}` is no robot arm with a tip frame (a URDF, MJCF or "
            "catalogue arm); a payload needs one"
        )
    return model.with_payload(mass, centre)


@dataclass(frozen=True)
class ClosedLoopScenario:
    """Everything one closed-loop run needs: controller settings, the true model, noise, seed.

    ``plant_model`` is the true model (default: the controller's own; ``ArmParameters`` are
    accepted for the two-link arm); ``x0`` the true start (default the model's).
    ``noise_std`` (a scalar or nx values, in the states' units) is the sensor's standard
    deviation; it must be zero for the exact estimator. ``disturbance_std`` (a scalar or nu
    values, in the inputs' units) is additive input noise on the plant. ``seed`` drives both.
    ``payload`` (kg) at ``payload_com`` (3,, m, in the tip frame) loads the plant only
    (``true_plant_model``; a ``RobotArm`` plant is needed when it is > 0); the controller
    keeps its model.

    The ``offset-free`` and ``adaptive`` estimators need a ``ParametricModel`` as the
    controller's model (``estimated_model``); ``parameter_std`` and
    ``initial_parameter_std`` tune their random walk (``AugmentedKalmanFilter``; None: its
    defaults), and without sensor noise they assume a noise of ``FILTER_FLOOR_STD``.
    """

    settings: ShrinkingHorizonSettings = field(default_factory=ShrinkingHorizonSettings)
    plant_model: Model = None  # type: ignore[assignment]
    x0: tuple[float, ...] = None  # type: ignore[assignment]
    estimator: EstimatorKind = EstimatorKind.EXACT
    noise_std: float | tuple[float, ...] = 0.0
    ekf_process_std: float = 0.05
    disturbance_std: float | tuple[float, ...] = 0.0
    seed: int | None = 0
    plant_integrator: PlantIntegrator = PlantIntegrator.RK45
    payload: float = 0.0
    payload_com: tuple[float, ...] = (0.0, 0.0, 0.0)
    parameter_std: float | tuple[float, ...] | None = None
    initial_parameter_std: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.settings, ShrinkingHorizonSettings):
            raise ConfigError(
                f"`settings` must be ShrinkingHorizonSettings, got {type(self.settings).__name__}"
            )
        model = self.settings.model
        plant_model = model if self.plant_model is None else as_model(self.plant_model, "plant_model")
        if (plant_model.nx, plant_model.nu) != (model.nx, model.nu):
            raise ConfigError(
                f"`plant_model` has {plant_model.nx} states and {plant_model.nu} inputs; "
                f"the controller's model {model.nx} and {model.nu}"
            )
        object.__setattr__(self, "plant_model", plant_model)
        object.__setattr__(self, "payload", nonnegative_number(self.payload, "payload", unit="kg"))
        object.__setattr__(self, "payload_com", _vector(self.payload_com, 3, "payload_com"))
        with_payload(plant_model, self.payload, self.payload_com)  # refused before any run
        start = model.default_start if self.x0 is None else self.x0
        if start is None:
            raise ConfigError(f"`x0` is required: model `{model.name}` has no default start")
        object.__setattr__(self, "x0", _vector(start, model.nx, "x0"))
        if not isinstance(self.plant_integrator, PlantIntegrator):
            raise ConfigError(
                f"`plant_integrator` must be one of {', '.join(k.value for k in PlantIntegrator)}, "
                f"got {self.plant_integrator!r}"
            )
        noise = std_vector(self.noise_std, model.nx, "noise_std")
        disturbance = std_vector(self.disturbance_std, model.nu, "disturbance_std")
        object.__setattr__(self, "noise_std", noise)
        object.__setattr__(self, "disturbance_std", disturbance)
        if not isinstance(self.estimator, EstimatorKind):
            raise ConfigError(f"`estimator` must be one of {', '.join(k.value for k in EstimatorKind)}")
        if self.estimator is EstimatorKind.EXACT and max(noise) > 0:
            raise ConfigError("`noise_std` > 0 needs the `noisy` or `ekf` estimator, not `exact`")
        if self.estimator is EstimatorKind.EKF and min(noise) <= 0:
            raise ConfigError("the `ekf` estimator needs `noise_std` > 0 on every state")
        if (self.estimator in ESTIMATED_KINDS) != isinstance(model, ParametricModel):
            raise ConfigError(
                f"the `{self.estimator.value}` estimator "
                + ("needs" if self.estimator in ESTIMATED_KINDS else "cannot take")
                + " a controller model with estimated parameters (estimated_model)"
            )
        if self.estimator in ESTIMATED_KINDS:
            self._augmented_filter()  # its arguments refused before any run
        object.__setattr__(
            self, "ekf_process_std", nonnegative_number(self.ekf_process_std, "ekf_process_std")
        )
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0
        ):
            raise ConfigError(f"`seed` must be an integer >= 0 or None, got {self.seed!r}")

    @property
    def true_plant_model(self) -> Model:
        """The model the plant integrates: ``plant_model`` carrying the payload (a new arm on
        every call when there is one; ``plant()`` calls it once per run)."""
        return with_payload(self.plant_model, self.payload, self.payload_com)

    def plant(self) -> Plant:
        disturbance = TorqueDisturbance(self.disturbance_std) if np.max(self.disturbance_std) > 0 else None
        method = PLANT_METHODS[self.plant_integrator]()
        return Plant(self.true_plant_model, disturbance=disturbance, method=method)

    def sensor(self) -> Sensor:
        return Sensor(self.noise_std)

    def estimator_object(self) -> Estimator:
        return ESTIMATORS[self.estimator](self)

    def true_payload(self) -> tuple[float, tuple[float, ...]]:
        """The payload the plant carries and the controller does not know: kg, and its centre
        in the tip frame, m."""
        return float(self.payload), tuple(self.payload_com)

    def true_parameters(self) -> tuple[float, ...]:
        """The true values of the controller model's parameters where the scenario knows them
        (the plant's two-link coefficients, the plant's payload), NaN elsewhere (an input
        offset); () for a model without parameters."""
        model = self.settings.model
        if not isinstance(model, ParametricModel):
            return ()
        values = [math.nan] * model.n_theta
        adapted, plant = model.adapted, self.plant_model
        if isinstance(adapted, TwoLinkCoefficients) and isinstance(plant, TwoLinkArm):
            truth = plant.params.as_dict()
            values[: len(adapted.names)] = [truth[name] for name in adapted.names]
        elif isinstance(adapted, TipPayload):
            mass, com = self.true_payload()
            values[: model.n_adapted] = [mass, *com] if adapted.estimate_com else [mass]
        return tuple(values)

    def filter_noise_std(self) -> tuple[float, ...]:
        """The measurement noise the filters are told, per state (states' units): the sensor's."""
        return std_vector(self.noise_std, self.settings.model.nx, "noise_std")

    def _augmented_filter(self) -> Estimator:
        model = self.settings.model
        assert isinstance(model, ParametricModel)
        noise = np.asarray(self.filter_noise_std(), dtype=float)
        return AugmentedKalmanFilter(
            model,
            process_noise_std=self.ekf_process_std,
            measurement_noise_std=tuple(np.where(noise > 0, noise, FILTER_FLOOR_STD)),
            parameter_std=self.parameter_std,
            initial_parameter_std=self.initial_parameter_std,
        )


def _measured_state(scenario: ClosedLoopScenario) -> Estimator:
    return MeasuredState()


def _extended_kalman_filter(scenario: ClosedLoopScenario) -> Estimator:
    return ExtendedKalmanFilter(
        scenario.settings.model,
        process_noise_std=scenario.ekf_process_std,
        measurement_noise_std=scenario.filter_noise_std(),
    )


PLANT_METHODS: Mapping[PlantIntegrator, Callable[[], str | CompiledRK4]] = MappingProxyType(
    {PlantIntegrator.RK45: lambda: "RK45", PlantIntegrator.COMPILED_RK4: CompiledRK4}
)
"""The plant's integration strategy for each ``PlantIntegrator`` (parsed once from its name)."""

ESTIMATORS: Mapping[EstimatorKind, Callable[[ClosedLoopScenario], Estimator]] = MappingProxyType(
    {
        EstimatorKind.EXACT: _measured_state,  # with a noise-free sensor: the true state
        EstimatorKind.NOISY: _measured_state,
        EstimatorKind.EKF: _extended_kalman_filter,
        EstimatorKind.OFFSET_FREE: ClosedLoopScenario._augmented_filter,
        EstimatorKind.ADAPTIVE: ClosedLoopScenario._augmented_filter,
    }
)
"""The estimator each ``EstimatorKind`` builds for a scenario."""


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
