"""Study definitions: a base closed-loop scenario, axes to vary, seeds; read from TOML.

A study file has three tables::

    [study]                  # what the study is
    name = "figure12"
    seed = 20181101          # the study seed: every run's seed is spawned from it
    seeds = 200              # runs per configuration (replicates)
    chunk = 10               # runs of one configuration per task (default 8)
    trajectories = true      # also store every run's trajectory (default true)

    [base]                   # one closed-loop scenario; every key is optional
    delta = 0.2
    noise_std = 0.1

    [axes]                   # lists; their Cartesian product gives the configurations
    delta = [0.2, 0.1]
    schedule = ["fixed", "shrinking"]

Every key of ``[base]`` can be an axis (see ``BaseScenario``). The file is validated by
pydantic models with unknown keys forbidden and value ranges checked; any problem is a
``ConfigError`` of one line naming the key, e.g. ``study.toml: base.delta: must be > 0``.

The controller's model is the two-link arm of ``controller_params`` (scaled by the
``*_scale`` factors), or any model that ``model`` names (the specs of
``robotmpc.models.load``: ``benchmark``, ``mismatched``, ``FILE.toml``, ``module:callable`` or
``path/to/file.py:callable``; files relative to the study file). Vectors (``x0``,
``noise_std``, ``R``, ...) have one value per state or input of that model, or one value for
all; the resolved study (``Study.resolved``, which the fingerprint hashes) spells out every
value that the model implies, so that a study reads the same before and after models had a
dimension of their own.

Files: every file a study reads (``controller_params``/``plant_params`` files and ``model``/
``plant_model`` specs ``FILE.toml`` or ``file.py:callable``) may lie anywhere, also outside the
study file's folder (a relative path is relative to the study file). Their content is part of
the study: the resolved parameter values of a TOML file and the SHA-256 of a Python file's
bytes (``Study.files``) enter the fingerprint and the manifest (``files``, with each file's
absolute path), so that ``--resume`` refuses, naming the file, when one has changed.
A ``module:callable`` spec is installed code, which the manifest's versions and git revision
record, not hashed. ``description`` and ``chunk`` do not change results: a resume may change
them (``RESULT_NEUTRAL_KEYS``).

Limits (``robotmpc.limits``): configurations x seeds at most ``limit("runs")``, each
configuration's ``tf / h`` at most ``limit("intervals")`` and ``tf / delta`` at most
``limit("steps")``; a study beyond one is refused when it is loaded.

Seeds: ``numpy.random.SeedSequence(seed).spawn(seeds)`` gives one integer seed per replicate
index; replicate j of every configuration uses the same seed (common random numbers, so
configurations are compared on the same noise draws as far as they consume it alike).
Run ids are ``replicate * n_configurations + configuration``, so the first K runs cover
every configuration.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import logging
import math
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal, cast

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, create_model

from robotmpc._validation import std_vector
from robotmpc.control.arm_options import with_arm_sqp
from robotmpc.control.effects import Payload as EffectPayload
from robotmpc.control.effects import PlantEffects
from robotmpc.control.estimators import Sensor
from robotmpc.control.mujoco_plant import MujocoPlant
from robotmpc.control.plant import TorqueDisturbance
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, PlantIntegrator, estimated_model
from robotmpc.experiments.studies.shipped import shipped_name, shipped_study
from robotmpc.limits import check_limit
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model, Variables
from robotmpc.models.bounds import Bounds
from robotmpc.models.geometry import Obstacles, read_obstacles
from robotmpc.models.integrators import integrator_from_name
from robotmpc.models.loading import load
from robotmpc.models.two_link import PARAMETER_NAMES, ArmParameters, TwoLinkArm, arm_model
from robotmpc.ocp.obstacles import obstacle_constraint
from robotmpc.ocp.problems import (
    ExactTerminal,
    GuidingConstraints,
    JointOrder,
    StateConstraint,
    terminal_from_name,
)

__all__ = [
    "AXIS_NAMES",
    "PLANT_KINDS",
    "RESERVED_COLUMNS",
    "RESULT_NEUTRAL_KEYS",
    "BaseScenario",
    "Configuration",
    "MujocoScenario",
    "RunSpec",
    "Study",
    "StudyFile",
    "StudySection",
    "load_study",
    "mujoco_plant_of",
    "parse_study",
    "results_definition",
]

logger = logging.getLogger(__name__)

_MODEL_CONFIG = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def _one_or_list(value: Any) -> Any:
    """One number as a one-value tuple (for every component), a list as a tuple."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (value,)
    return _as_tuple(value)


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


Seconds = Annotated[float, Field(gt=0, le=3600)]
NonNegative = Annotated[float, Field(ge=0, le=1e15)]
Std = Annotated[float, Field(ge=0, le=100)]
Scale = Annotated[float, Field(gt=0, le=10)]
Finite = Annotated[float, Field(ge=-1e6, le=1e6)]
# Vectors of the model's dimension: checked against the model when the study is resolved.
# A number (or a one-value list) stands for every component.
NoiseStd = Annotated[tuple[Std, ...], Field(min_length=1), BeforeValidator(_one_or_list)]
ParameterStd = Annotated[
    tuple[Annotated[float, Field(ge=0, le=1e6)], ...], Field(min_length=1), BeforeValidator(_one_or_list)
]
DisturbanceStd = Annotated[tuple[NonNegative, ...], Field(min_length=1), BeforeValidator(_one_or_list)]
State = Annotated[tuple[Finite, ...], Field(min_length=1), BeforeValidator(_as_tuple)]
Diagonal = Annotated[tuple[NonNegative, ...], Field(min_length=1), BeforeValidator(_one_or_list)]
Substeps = Annotated[int, Field(ge=1, le=100)]
ModelSpec = Annotated[str, Field(min_length=1)]
Payload = Annotated[float, Field(ge=0, le=1e6)]
Point = Annotated[tuple[Finite, ...], Field(min_length=3, max_length=3), BeforeValidator(_as_tuple)]
# The plant's effects: an effects file (FILE.toml with an [effects] table), or inline the
# content of such an [effects] table (effect name -> its table).
EffectsSpec = Annotated[str, Field(min_length=1)] | dict[str, dict[str, Any]]


class StudySection(BaseModel):
    """The ``[study]`` table."""

    model_config = _MODEL_CONFIG

    name: Annotated[str, Field(min_length=1, max_length=100)]
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    seeds: Annotated[int, Field(ge=1, le=1_000_000)] = 1
    chunk: Annotated[int, Field(ge=1, le=10_000)] = 8
    trajectories: bool = True
    description: str = ""


class BaseScenario(BaseModel):
    """The ``[base]`` table: one closed-loop scenario (the ``robotmpc mpc`` options).

    Times in s, weights dimensionless, noise and start in the states' units, disturbance in
    the inputs' units (rad, rad/s and N m for the arms).

    Models: the controller's is ``model`` (any spec of ``robotmpc.models.load``), or else
    the two-link arm of ``controller_params`` (default ``benchmark``); a two-link
    controller's parameters are multiplied by the ``*_scale`` factors (the report's
    b1 = 180, b2 = 45 is ``b1_scale = b2_scale = 0.9``). The plant is ``plant_model`` or the
    two-link arm of ``plant_params``; by default the controller's unscaled ``model``, or the
    benchmark arm when the controller comes from ``controller_params``.

    ``estimator`` ``offset-free`` estimates an input offset per joint, ``adaptive`` the
    parameters ``adapt`` names (``"b1,b2"``: two-link coefficients; ``"payload"`` or
    ``"payload-mass"``: a URDF arm's tip payload); ``parameter_std`` and
    ``initial_parameter_std`` (one value or one per parameter, the parameters' units) tune
    their random walk (``robotmpc.control.adaptation.AugmentedKalmanFilter``). Unset, these
    leave the fingerprint as it was.

    ``x0`` defaults to the model's start; ``R``, ``noise_std``, ``disturbance_std`` take one
    value per input (state, input) or one for all. ``u_max``, ``dq_max`` (arms only) replace
    the model's bounds by |u_i| <= u_max and |dq_i| <= dq_max. ``open_loop = true`` applies
    the whole first plan (delta = tf; any delta axis then does not apply). ``estimator``
    defaults to ``exact`` without noise and ``noisy`` with it.

    ``payload`` (kg, >= 0) is a point mass that the plant's arm carries at its tip frame and
    the controller's model does not know (the plant must be a URDF, MJCF or catalogue arm);
    ``payload_com`` (3 numbers, m, in the tip frame; default 0, 0, 0) is where it sits
    (``ClosedLoopScenario.payload``, ``payload_com``). Unset, they leave the study's
    fingerprint as it was before they existed.

    ``plant`` is the closed loop's plant: ``"ode"`` (the default: the model's ODE,
    integrated by ``plant_integrator``) or ``"mujoco"`` (MuJoCo at 1 ms steps, RK4; for a
    URDF, MJCF or catalogue arm, or a rigid two-link arm from a ``[physical]`` parameter file;
    the benchmark's eight-parameter arm is no rigid body and is refused). ``plant_effects``
    (``plant = "mujoco"`` only) are the report's Table 1 effects: an effects file
    (``FILE.toml`` holding one ``[effects]`` table, relative to the study file; its content
    enters the fingerprint) or the same tables inline (``[base.plant_effects.payload]``
    ...); see ``robotmpc.control.effects`` and docs/plant.md. With ``mujoco``, ``payload``
    becomes the plant's ``effects.payload`` (refused beside one), and the sensor noise is
    ``noise_std`` or ``effects.sensor.noise_std`` (one of the two); the sensor's
    quantisation applies on top (``MujocoScenario``). Unset, they leave the fingerprint as it was.

    ``obstacles`` (an ``[[obstacles]]`` file, relative to the study; its bytes enter the
    fingerprint) keeps the arm's links ``obstacle_margin`` m away at every node and at
    ``obstacle_points`` points inside each interval, the links' capsules of ``link_radius`` m
    where the URDF has no primitive (defaults: ``robotmpc.ocp.obstacles``'s 0.01 m, 1, 0.05 m);
    ``self_collision = true`` keeps the shapes of non-adjacent bodies that far apart too (with or
    without ``obstacles``).
    """

    model_config = _MODEL_CONFIG

    tf: Seconds = 3.0
    h: Seconds = 0.1
    delta: Seconds = 0.2
    open_loop: bool = False
    terminal: Literal["soft", "hard"] = "soft"
    weight: NonNegative = 1e7
    schedule: Literal["fixed", "shrinking"] = "fixed"
    fallback_weight: NonNegative = 1e10
    R: Diagonal = (10.0,)
    integrator: Literal["euler", "heun", "rk4", "collocation"] = "rk4"
    substeps: Substeps = 1
    guide: Literal["none", "joint2-later", "joint2-earlier"] = "none"
    u_max: Annotated[float, Field(gt=0, le=1e6)] | None = None
    dq_max: Annotated[float, Field(gt=0, le=1e3)] | None = None
    model: ModelSpec | None = None
    plant_model: ModelSpec | None = None
    controller_params: ModelSpec | None = None
    plant_params: ModelSpec | None = None
    b1_scale: Scale = 1.0
    b2_scale: Scale = 1.0
    b3_scale: Scale = 1.0
    b4_scale: Scale = 1.0
    b5_scale: Scale = 1.0
    c1_scale: Scale = 1.0
    g1_scale: Scale = 1.0
    g2_scale: Scale = 1.0
    x0: State | None = None
    estimator: Literal["exact", "noisy", "ekf", "offset-free", "adaptive"] | None = None
    adapt: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    parameter_std: ParameterStd | None = None
    initial_parameter_std: ParameterStd | None = None
    noise_std: NoiseStd = (0.0,)
    ekf_process_std: Std = 0.05
    disturbance_std: DisturbanceStd = (0.0,)
    plant_integrator: Literal["rk45", "compiled-rk4"] = "rk45"
    payload: Payload | None = None
    payload_com: Point | None = None
    plant: Literal["ode", "mujoco"] | None = None
    plant_effects: EffectsSpec | None = None
    obstacles: Annotated[str, Field(min_length=1, max_length=4096)] | None = None
    obstacle_margin: Annotated[float, Field(ge=0, le=10)] | None = None
    obstacle_points: Annotated[int, Field(ge=0, le=20)] | None = None
    link_radius: Annotated[float, Field(gt=0, le=10)] | None = None
    self_collision: bool | None = None


AXIS_NAMES: tuple[str, ...] = tuple(BaseScenario.model_fields)
_HINTS = typing.get_type_hints(BaseScenario, include_extras=True)


# Every key of [base] can be an axis: a non-empty list of values of the same type.
def _axis_type(hint: Any) -> Any:
    return typing.Optional[types.GenericAlias(list, (hint,))]  # noqa: UP045 - built at run time


_AXIS_FIELDS: dict[str, Any] = {
    name: (_axis_type(_HINTS[name]), Field(default=None, min_length=1, max_length=10_000))
    for name in AXIS_NAMES
}
Axes: type[BaseModel] = create_model("Axes", __config__=_MODEL_CONFIG, **_AXIS_FIELDS)
Axes.__doc__ = "The ``[axes]`` table: lists of values for keys of ``[base]``."


class StudyFile(BaseModel):
    """A whole study file."""

    model_config = _MODEL_CONFIG

    study: StudySection
    base: BaseScenario = BaseScenario()
    axes: Axes = Field(default_factory=Axes)  # type: ignore[valid-type]


@dataclass(frozen=True)
class RunSpec:
    """One run: which configuration, which replicate, which seed."""

    run_id: int
    config_id: int
    replicate: int
    seed: int


@dataclass(frozen=True)
class Configuration:
    """One point of the axes' product.

    ``settings`` holds the varied settings (axis name -> a plain value: number, bool,
    string, or a JSON string for vectors); ``scenario`` is the resolved closed-loop
    scenario with ``seed=None`` (each run sets its own).
    """

    config_id: int
    settings: Mapping[str, Any]
    scenario: ClosedLoopScenario

    def label(self) -> str:
        """``delta=0.2 noise_std=0.1 schedule=fixed``."""
        return " ".join(f"{key}={_format_value(value)}" for key, value in self.settings.items()) or "base"


RESULT_NEUTRAL_KEYS: tuple[tuple[str, str], ...] = (("study", "description"), ("study", "chunk"))
"""Keys of the resolved study that do not change any run's result: a resume may change them."""

FILE_RECORD_INFO = ("path", "keys")
"""Entries of a ``Study.files`` record that say where a file is, not what it holds (not fingerprinted)."""


def results_definition(resolved: Mapping[str, Any]) -> dict[str, Any]:
    """A resolved study (``Study.resolved``, or a manifest's ``config``) without the keys that
    do not change results (``RESULT_NEUTRAL_KEYS``), as plain JSON data."""
    data = json.loads(json.dumps(resolved))
    for table, key in RESULT_NEUTRAL_KEYS:
        if isinstance(data.get(table), dict):
            data[table].pop(key, None)
    return data


def file_contents(files: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """What the files hold (the fingerprinted part of ``Study.files`` records)."""
    return {
        spec: {key: value for key, value in record.items() if key not in FILE_RECORD_INFO}
        for spec, record in files.items()
    }


@dataclass(frozen=True)
class Study:
    """A validated, resolved study: the file, its configurations and the replicate seeds.

    ``files`` holds one record per file the study reads, by its spec as written (e.g.
    ``"plant.toml"``): ``kind`` (``two-link parameters`` or ``python``), ``values`` (the
    eight parameters) or ``sha256`` (of a Python file's bytes), ``path`` (absolute) and
    ``keys`` (the study keys that name it).
    """

    spec: StudyFile
    source: str
    configurations: tuple[Configuration, ...]
    replicate_seeds: tuple[int, ...]
    files: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.study.name

    @property
    def axes(self) -> tuple[str, ...]:
        """Names of the varied settings, in file order."""
        return tuple(self.configurations[0].settings) if self.configurations else ()

    @property
    def variables(self) -> Variables:
        """Names and units of the states and inputs (the same in every configuration)."""
        return Variables.of(self.configurations[0].scenario.settings.model)

    @property
    def n_runs(self) -> int:
        return len(self.configurations) * len(self.replicate_seeds)

    def runs(self) -> tuple[RunSpec, ...]:
        """Every run, sorted by run id (replicate-major: the first K runs cover every configuration)."""
        n = len(self.configurations)
        return tuple(
            RunSpec(run_id=j * n + c, config_id=c, replicate=j, seed=seed)
            for j, seed in enumerate(self.replicate_seeds)
            for c in range(n)
        )

    def resolved(self) -> dict[str, Any]:
        """The resolved study file as plain JSON-ready data."""
        return self.spec.model_dump(mode="json", exclude_none=True)

    def fingerprint(self) -> str:
        """SHA-256 of the resolved definition and of what its files hold (``files``): a study
        directory belongs to one fingerprint. A study that reads no file (only ``benchmark``
        and ``mismatched`` arms, ``module:callable`` models) has the fingerprint of its
        resolved definition alone, as before files were fingerprinted."""
        data = self.resolved()
        if self.files:
            data["files"] = file_contents(self.files)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


def replicate_seeds(study_seed: int, count: int) -> tuple[int, ...]:
    """Integer seeds of ``SeedSequence(study_seed).spawn(count)``, 63 bits each."""
    children = np.random.SeedSequence(study_seed).spawn(count)
    return tuple(int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for child in children)


# -- the MuJoCo plant ------------------------------------------------------------------------

PLANT_KINDS = ("ode", "mujoco")
"""The closed loop's plants: ``ode`` (``robotmpc.control.plant.Plant``, the model's ODE) and
``mujoco`` (``robotmpc.control.mujoco_plant.MujocoPlant``, with the Table 1 effects)."""


def mujoco_plant_of(
    model: Model,
    effects: PlantEffects | None = None,
    *,
    disturbance: TorqueDisturbance | None = None,
    timestep: float = 1e-3,
) -> MujocoPlant:
    """The MuJoCo plant of ``model`` with ``effects``; a ``ConfigError`` that says why not and
    what to do for a model MuJoCo cannot simulate (the benchmark's eight-parameter two-link
    arm is no rigid body: it stays on the ODE plant)."""
    if isinstance(model, TwoLinkArm) and not model.params.is_rigid_body:
        raise ConfigError(
            f"the plant's model `{model.name}` is a two-link arm of eight parameters that no rigid body "
            "has (the benchmark's c1 = -b4 and b5 != b3): MuJoCo cannot simulate it, so it stays on "
            "the ODE plant (plant `ode`); for the MuJoCo plant give a rigid two-link arm (a parameter "
            "file with a [physical] table) or a URDF, MJCF or catalogue arm"
        )
    if isinstance(model, TwoLinkArm) and model.params.lengths is None:
        raise ConfigError(
            f"the plant's model `{model.name}` has no link lengths, which a MuJoCo model needs: give it "
            "as a parameter file with a [physical] table (masses, inertias and lengths)"
        )
    if not isinstance(model, (TwoLinkArm, RobotArm)):
        raise ConfigError(
            f"the plant's model `{model.name}` is no arm MuJoCo can simulate (a URDF, MJCF or catalogue "
            "arm, or a rigid two-link arm from a [physical] parameter file); it stays on the ODE plant"
        )
    return MujocoPlant(model, effects=effects or PlantEffects(), disturbance=disturbance, timestep=timestep)


def sensor_steps(effects: PlantEffects | None) -> tuple[float, float]:
    """The encoder steps (position rad or m, velocity rad/s or m/s) of ``effects.sensor``; zeros without."""
    sensor = None if effects is None else effects.sensor
    return (0.0, 0.0) if sensor is None else (sensor.position_step, sensor.velocity_step)


@dataclass(frozen=True)
class MujocoScenario(ClosedLoopScenario):
    """A ``ClosedLoopScenario`` whose plant is MuJoCo (``MujocoPlant``, plant steps of
    ``timestep`` s, RK4) with the report's Table 1 ``effects``.

    The sensor: Gaussian noise of ``noise_std`` (states' units), given here or as
    ``effects.sensor.noise_std`` (once: both non-zero and different is refused; the
    effect's value becomes ``noise_std``), then the encoder quantisation of
    ``effects.sensor`` (``EncoderSensor``). The EKF's measurement noise per state is
    sqrt(noise_std^2 + step^2 / 12), the quantisation's variance included; ``exact`` is
    refused with a quantising sensor. ``payload`` must stay 0 (a payload is
    ``effects.payload``) and ``plant_integrator`` RK45 (it is the ODE plant's).
    ``disturbance_std`` is the MuJoCo plant's ``disturbance``.
    """

    effects: PlantEffects = field(default_factory=PlantEffects)
    timestep: float = 1e-3
    mujoco_plant: MujocoPlant = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.effects, PlantEffects):
            raise ConfigError(f"`effects` must be PlantEffects, got {type(self.effects).__name__}")
        if isinstance(self.settings, ShrinkingHorizonSettings):
            self._take_sensor_noise(self.settings.model.nx)
        super().__post_init__()
        if any(sensor_steps(self.effects)) and self.estimator is EstimatorKind.EXACT:
            raise ConfigError(
                "`estimator` exact: the sensor quantises the measurement (`effects.sensor`), it is not the "
                "true state; use `noisy` or `ekf`"
            )
        if self.payload or any(self.payload_com):
            raise ConfigError(
                "`payload`: the MuJoCo plant carries a payload as `effects.payload`; leave it 0"
            )
        if self.plant_integrator is not PlantIntegrator.RK45:
            raise ConfigError(
                "`plant_integrator` is the ODE plant's; the MuJoCo plant steps RK4 at `timestep`"
            )
        std = np.asarray(self.disturbance_std, dtype=float)
        disturbance = TorqueDisturbance(tuple(std)) if std.max() > 0 else None
        plant = mujoco_plant_of(
            self.plant_model, self.effects, disturbance=disturbance, timestep=self.timestep
        )
        object.__setattr__(self, "timestep", plant.timestep)
        object.__setattr__(self, "mujoco_plant", plant)

    def _take_sensor_noise(self, nx: int) -> None:
        """``effects.sensor.noise_std`` as ``noise_std`` (refused beside another non-zero one)."""
        sensor = self.effects.sensor
        if sensor is None:
            return
        own = std_vector(sensor.noise_std, nx, "effects.sensor.noise_std")
        if max(own) == 0:
            return
        given = std_vector(self.noise_std, nx, "noise_std")
        if max(given) > 0 and given != own:
            raise ConfigError(
                "`noise_std` and `effects.sensor.noise_std` both set the sensor noise; give it in one place"
            )
        object.__setattr__(self, "noise_std", own)

    def plant(self) -> MujocoPlant:  # type: ignore[override]
        """The MuJoCo plant (built and checked with the scenario; it holds no run's state)."""
        return self.mujoco_plant

    def sensor(self) -> Sensor:
        """``noise_std``, then the encoder quantisation of ``effects.sensor``."""
        if self.effects.sensor is None:
            return Sensor(self.noise_std)
        model = self.settings.model
        return replace(self.effects.sensor, noise_std=self.noise_std).sensor(
            model.nq if model.nq is not None else model.nx // 2
        )

    def true_payload(self) -> tuple[float, tuple[float, ...]]:
        """The MuJoCo plant's payload effect: kg, and its centre in the tip frame, m."""
        payload = self.effects.payload
        return (0.0, (0.0, 0.0, 0.0)) if payload is None else (float(payload.mass), tuple(payload.com))

    def filter_noise_std(self) -> tuple[float, ...]:
        """The sensor's whole standard deviation per state, the quantisation's included."""
        model = self.settings.model
        return tuple(float(v) for v in np.sqrt(np.diag(self.sensor().covariance_for(model.nx))))

    def plant_record(self) -> dict[str, Any]:
        """The plant as a JSON-ready record: kind, model, time step, integrator, effects."""
        return {
            "kind": "mujoco",
            "model": self.plant_model.name,
            "timestep_s": self.timestep,
            "integrator": self.mujoco_plant.integrator.value,
            "effects": self.effects.to_mapping(),
        }


# -- reading ---------------------------------------------------------------------------------


MAX_STUDY_FILE_BYTES = 1_000_000
"""A study file is a small TOML file; anything larger is refused unread."""


def load_study(path: str | Path) -> Study:
    """Read and validate a study file, or a study shipped with robotmpc by its name
    (``"figure12"``, ``"mismatch"``: ``robotmpc.experiments.studies.shipped_studies()``; a bare
    name that is no file here); ``ConfigError`` (one line, naming the key) on any problem
    (also a folder, a device, a symlink loop, a binary or huge file, an unknown name).

    A shipped study's ``source`` is its name (messages and manifests say ``figure12``)."""
    name = shipped_name(path)
    if name is not None:
        return _read_study(shipped_study(name), source=name)
    return _read_study(Path(path), source=str(path))


def _read_study(path: Path, *, source: str) -> Study:
    try:
        status = path.stat()
        if path.is_dir():
            raise ConfigError(f"{path}: is a folder, not a study file")
        if not path.is_file():
            raise ConfigError(f"{path}: not a regular file")
        if status.st_size > MAX_STUDY_FILE_BYTES:
            raise ConfigError(
                f"{path}: {status.st_size:,} bytes is too large for a study file "
                f"(at most {MAX_STUDY_FILE_BYTES:,})"
            )
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such study file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file (not UTF-8); a study file is TOML") from None
    if "\x00" in text:
        raise ConfigError(f"{path}: not a text file (it holds NUL bytes); a study file is TOML")
    return parse_study(text, source=source, base_dir=path.parent)


def parse_study(text: str, *, source: str = "<study>", base_dir: str | Path = ".") -> Study:
    """Validate a study given as TOML text. Parameter files are relative to ``base_dir``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {_one_line(str(exc))}") from None
    return study_from_mapping(data, source=source, base_dir=base_dir)


def study_from_mapping(
    data: Mapping[str, Any], *, source: str = "<study>", base_dir: str | Path = "."
) -> Study:
    """Validate a study given as a mapping (the parsed TOML)."""
    try:
        spec = StudyFile.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_first_error(exc, data)}") from None
    axis_order = [key for key in dict(data.get("axes", {})) if getattr(spec.axes, key, None) is not None]
    # refused before anything is built: the axes' product (an upper bound of the configurations)
    product = math.prod(len(getattr(spec.axes, name)) for name in axis_order)
    _check_runs(product, spec.study.seeds, source)
    models = _Models(Path(base_dir))
    configurations, resolved = _configurations(spec, axis_order, source=source, models=models)
    _check_runs(len(configurations), spec.study.seeds, source)
    return Study(
        spec=resolved,
        source=source,
        configurations=configurations,
        replicate_seeds=replicate_seeds(spec.study.seed, spec.study.seeds),
        files=models.files(),
    )


def _check_runs(configurations: int, seeds: int, source: str) -> None:
    try:
        check_limit(configurations * seeds, "runs", "configurations x seeds")
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


# -- resolving: the models, and every value that they imply ------------------------------------

RESERVED_COLUMNS = ("run_id", "k", "t")
"""Columns of a study's trajectory table beside the states and inputs: no state or input
may be named so."""
_IMPLIED = ("R", "u_max", "dq_max", "controller_params", "plant_params", "x0", "noise_std", "disturbance_std")
"""Keys whose resolved value depends on the configuration's model."""


class _Models:
    """The models a study's specs name, each loaded once (files relative to the study file),
    and a record of every file they read (``Study.files``)."""

    def __init__(self, base_dir: Path) -> None:
        self.base_dir = base_dir
        self._models: dict[str, Model] = {}
        self._arms: dict[str, TwoLinkArm] = {}
        self._files: dict[str, dict[str, Any]] = {}
        self._effects: dict[str, PlantEffects] = {}
        self._obstacles: dict[str, Obstacles] = {}

    def files(self) -> dict[str, dict[str, Any]]:
        """Each file read, by spec: what it holds, its absolute path and the keys that name it."""
        return {
            spec: {**record, "keys": sorted(record["keys"])} for spec, record in sorted(self._files.items())
        }

    def note(self, spec: str, key: str, model: Model) -> None:
        """Record the file behind ``spec`` (if any), named by the study key ``key``."""
        record = self._files.get(spec)
        if record is None:
            record = self._file_record(spec, model)
            if record is None:
                return
            self._files[spec] = record
        record["keys"].add(key)

    def _file_record(self, spec: str, model: Model) -> dict[str, Any] | None:
        record = self._content(spec, model)
        if record is not None and not Path(record["path"]).is_relative_to(self.base_dir.resolve()):
            logger.info(
                "the study reads `%s` from outside its folder (%s); its content is recorded in the "
                "manifest and checked on --resume",
                spec,
                record["path"],
            )
        return record

    def _content(self, spec: str, model: Model) -> dict[str, Any] | None:
        if spec.endswith(".toml") and isinstance(model, RobotArm):
            path = Path(self.path(spec))
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            return {"kind": "arm", "sha256": digest, "path": str(path.resolve()), "keys": set()}
        if spec.endswith(".toml"):
            assert isinstance(model, TwoLinkArm)
            path = Path(self.path(spec))
            return {
                "kind": "two-link parameters",
                "values": model.params.as_dict(),
                "path": str(path.resolve()),
                "keys": set(),
            }
        where, colon, _ = spec.rpartition(":")
        if colon and where.endswith(".py"):
            path = Path(self.path(spec).rpartition(":")[0])
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            except OSError as exc:
                raise ConfigError(f"model file `{path}` cannot be read: {exc.strerror or exc}") from None
            return {"kind": "python", "sha256": digest, "path": str(path.resolve()), "keys": set()}
        return None  # benchmark, mismatched, module:callable: no file of the study

    def path(self, spec: str) -> str:
        """``spec`` with a relative file (``FILE.toml``, ``file.py:callable``) made relative to the study."""
        if spec.endswith(".toml"):
            return spec if Path(spec).is_absolute() else str(self.base_dir / spec)
        where, colon, attribute = spec.rpartition(":")
        if colon and where.endswith(".py") and not Path(where).is_absolute():
            return f"{self.base_dir / where}:{attribute}"
        return spec

    def model(self, spec: str) -> Model:
        """The model of a ``model`` or ``plant_model`` spec (``robotmpc.models.load``)."""
        if spec not in self._models:
            self._models[spec] = load(self.path(spec))
        return self._models[spec]

    def effects(self, spec: str, key: str) -> PlantEffects:
        """The effects of a ``plant_effects`` file (relative to the study), recorded as a file of
        the study (kind ``plant effects``, its tables as ``values``) named by ``key``."""
        if not spec.endswith(".toml"):
            raise ConfigError(f"must be an effects file FILE.toml or an inline table, got {spec!r}")
        if spec not in self._effects:
            path = Path(self.path(spec))
            self._effects[spec] = PlantEffects.from_toml(path)
            record = {
                "kind": "plant effects",
                "values": self._effects[spec].to_mapping(),
                "path": str(path.resolve()),
                "keys": set(),
            }
            self._files[spec] = self._files.get(spec) or record
        self._files[spec]["keys"].add(key)
        return self._effects[spec]

    def obstacles(self, spec: str, key: str) -> Obstacles:
        """The obstacles of an ``obstacles`` file (relative to the study), recorded as a file of
        the study (kind ``obstacles``, its bytes' sha256) named by ``key``."""
        if spec not in self._obstacles:
            path = Path(self.path(spec) if spec.endswith(".toml") else str(self.base_dir / spec))
            self._obstacles[spec] = read_obstacles(path)
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
            record = {"kind": "obstacles", "sha256": digest, "path": str(path.resolve()), "keys": set()}
            self._files[spec] = self._files.get(spec) or record
        self._files[spec]["keys"].add(key)
        return self._obstacles[spec]

    def arm(self, spec: str) -> TwoLinkArm:
        """The two-link arm of a ``controller_params`` or ``plant_params`` spec."""
        if spec not in self._arms:
            self._arms[spec] = arm_model(ArmParameters.named(self.path(spec)))
        return self._arms[spec]


@dataclass(frozen=True)
class _Resolved:
    """One configuration's ``[base]`` with every implied value spelled out, and its models."""

    base: BaseScenario
    controller: Model
    plant: Model
    effects: PlantEffects | None = None
    obstacles: Obstacles | None = None


def _key(name: str, axis_order: Sequence[str]) -> str:
    return f"axes.{name}" if name in axis_order else f"base.{name}"


def _length(
    values: tuple[float, ...], count: int, key: str, what: str, model: Model, *, broadcast: bool
) -> tuple[float, ...]:
    """``values`` as ``count`` values (one value for all when ``broadcast``)."""
    if broadcast and len(values) == 1:
        return values * count
    if len(values) != count:
        allowed = f"1 or {count}" if broadcast and count != 1 else str(count)
        raise ConfigError(
            f"{key}: must have {allowed} value(s), one per {what} of model `{model.name}`, got {len(values)}"
        )
    return values


def _uniform_arm_limits(model: Model) -> tuple[float, float] | None:
    """(u_max, dq_max) when the model's bounds are |u_i| <= u_max, |dq_i| <= dq_max for all i
    (angles free), as the ``u_max``, ``dq_max`` keys would set them; else None."""
    nq, bounds = model.nq, model.bounds
    if nq is None or not bounds.u_max or not bounds.x_max[nq:]:
        return None
    u, dq = bounds.u_max[0], bounds.x_max[nq]
    if not (math.isfinite(u) and math.isfinite(dq)):
        return None
    try:
        implied = _arm_bounds(model, u, dq)
    except ConfigError:
        return None
    return (u, dq) if implied == bounds else None


def _arm_bounds(model: Model, u_max: float | None, dq_max: float | None) -> Bounds:
    """|u_i| <= u_max and |dq_i| <= dq_max (the model's own limits where None)."""
    return model.bounds.with_limits(u_max=u_max, dq_max=dq_max, nq=model.nq)


def _resolve(base: BaseScenario, models: _Models, axis_order: Sequence[str]) -> _Resolved:
    """The models of one configuration and its ``[base]`` with the values they imply."""

    def key(name: str) -> str:
        return _key(name, axis_order)

    def conflict(first: str, second: str, what: str) -> ConfigError:
        return ConfigError(f"{key(second)}: {what} is given by `{first}` already; give one of the two")

    def loaded(name: str, spec: str, make: Callable[[str], Model]) -> Model:
        try:
            model = make(spec)
            models.note(spec, key(name), model)
        except ConfigError as exc:
            raise ConfigError(f"{key(name)}: {exc}") from None
        return model

    intervals = base.tf / base.h
    check_limit(intervals, "intervals", f"{key('tf')} / {key('h')}")
    if not base.open_loop:
        check_limit(base.tf / base.delta, "steps", f"{key('tf')} / {key('delta')}")

    update: dict[str, Any] = {}
    if base.model is not None:
        if base.controller_params is not None:
            raise conflict("model", "controller_params", "the controller's model")
        named: Model = loaded("model", base.model, models.model)
    else:
        update["controller_params"] = base.controller_params or "benchmark"
        named = loaded("controller_params", update["controller_params"], models.arm)
    factors = {name: getattr(base, f"{name}_scale") for name in PARAMETER_NAMES}
    changed = {k: v for k, v in factors.items() if v != 1.0}
    controller = named
    if changed:
        if not isinstance(named, TwoLinkArm):
            first = next(iter(changed))
            raise ConfigError(
                f"{key(f'{first}_scale')}: scales a parameter of the two-link arm; "
                f"model `{named.name}` is no two-link arm"
            )
        controller = arm_model(named.params.scaled(**changed))
    if base.plant_model is not None:
        if base.plant_params is not None:
            raise conflict("plant_model", "plant_params", "the plant's model")
        plant = loaded("plant_model", base.plant_model, models.model)
    elif base.plant_params is not None or base.model is None:
        update["plant_params"] = base.plant_params or "benchmark"
        plant = loaded("plant_params", update["plant_params"], models.arm)
    else:
        plant = named  # the controller's model as loaded, unscaled
    _check_payload(base, plant, key)
    effects = _plant_effects(base, plant, models, key)
    if (plant.nx, plant.nu) != (controller.nx, controller.nu):
        name = "plant_model" if base.plant_model is not None else "plant_params"
        raise ConfigError(
            f"{key(name)}: the plant has {plant.nx} states and {plant.nu} inputs, "
            f"the controller's model `{controller.name}` {controller.nx} and {controller.nu}"
        )
    nx, nu = controller.nx, controller.nu
    update["R"] = _length(base.R, nu, key("R"), "input", controller, broadcast=True)
    update["noise_std"] = _length(base.noise_std, nx, key("noise_std"), "state", controller, broadcast=True)
    update["disturbance_std"] = _length(
        base.disturbance_std, nu, key("disturbance_std"), "input", controller, broadcast=True
    )
    if base.x0 is not None:
        update["x0"] = _length(base.x0, nx, key("x0"), "state", controller, broadcast=False)
    elif controller.default_start is not None:
        update["x0"] = tuple(controller.default_start)
    else:
        raise ConfigError(f"{key('x0')}: missing: model `{controller.name}` has no default start")
    if base.u_max is None and base.dq_max is None:
        implied = _uniform_arm_limits(controller)
        if implied is not None:
            update["u_max"], update["dq_max"] = implied
    elif controller.nq is None:
        name = "u_max" if base.u_max is not None else "dq_max"
        raise ConfigError(
            f"{key(name)}: bounds the joint torques and speeds of an arm; model `{controller.name}` "
            "has no joints (give its bounds in the model)"
        )
    obstacles = None
    if base.obstacles is not None:
        try:
            obstacles = models.obstacles(base.obstacles, key("obstacles"))
        except ConfigError as exc:
            raise ConfigError(f"{key('obstacles')}: {exc}") from None
    return _Resolved(base.model_copy(update=update), controller, plant, effects, obstacles)


def _check_payload(base: BaseScenario, plant: Model, key: Callable[[str], str]) -> None:
    """``payload`` needs a plant arm with a tip frame; ``payload_com`` goes with ``payload``."""
    if base.payload_com is not None and base.payload is None:
        raise ConfigError(f"{key('payload_com')}: goes with `payload` (the mass in kg); give both")
    if base.payload and base.plant != "mujoco" and not isinstance(plant, RobotArm):
        raise ConfigError(
            f"{key('payload')}: the plant's model `{plant.name}` is no robot arm with a tip frame "
            "(a URDF, MJCF or catalogue arm as `plant_model` or `model`); a payload needs one"
        )


def _plant_effects(
    base: BaseScenario, plant: Model, models: _Models, key: Callable[[str], str]
) -> PlantEffects | None:
    """The MuJoCo plant's effects (None for the ODE plant), the payload among them, checked
    against the plant's model by building the plant once."""
    if base.plant != "mujoco":
        if base.plant_effects is not None:
            raise ConfigError(
                f'{key("plant_effects")}: needs plant = "mujoco" (the ODE plant has no such effects; '
                "its payload is `payload`, its sensor noise `noise_std`)"
            )
        return None
    if base.plant_integrator != "rk45":
        raise ConfigError(
            f"{key('plant_integrator')}: integrates the ODE plant; the MuJoCo plant steps RK4 at 1 ms "
            '(leave it out with plant = "mujoco")'
        )
    spec = base.plant_effects
    try:
        if spec is None:
            effects = PlantEffects()
        elif isinstance(spec, str):
            effects = models.effects(spec, key("plant_effects"))
        else:
            effects = PlantEffects.from_mapping(spec)
    except ConfigError as exc:
        raise ConfigError(f"{key('plant_effects')}: {exc}") from None
    if base.payload:
        if effects.payload is not None:
            raise ConfigError(
                f"{key('payload')}: the payload is given by `plant_effects` (effects.payload) already; "
                "give one of the two"
            )
        com = base.payload_com or (0.0, 0.0, 0.0)
        effects = replace(effects, payload=EffectPayload(base.payload, (com[0], com[1], com[2])))
    sensor = effects.sensor
    if sensor is not None and np.max(sensor.noise_std) > 0 and max(base.noise_std) > 0:
        raise ConfigError(
            f"{key('noise_std')}: the sensor noise is given by `plant_effects` (effects.sensor.noise_std) "
            "already; give one of the two"
        )
    try:
        mujoco_plant_of(plant, effects)
    except ConfigError as exc:
        name = "plant_effects" if base.plant_effects is not None else "plant"
        raise ConfigError(f"{key(name)}: {exc}") from None
    return effects


def _configurations(
    spec: StudyFile, axis_order: Sequence[str], *, source: str, models: _Models
) -> tuple[tuple[Configuration, ...], StudyFile]:
    """The configurations of the axes' product, and the study file with the implied values
    that every configuration shares spelled out (what ``Study.resolved`` shows)."""
    values = [getattr(spec.axes, name) for name in axis_order]
    seen: dict[str, int] = {}
    configurations: list[Configuration] = []
    points: list[tuple[tuple[int, ...], BaseScenario]] = []
    for indices in itertools.product(*(range(len(v)) for v in values)):
        point = tuple(v[i] for v, i in zip(values, indices, strict=True))
        base = spec.base.model_copy(update=dict(zip(axis_order, point, strict=True)))
        try:
            resolved = _resolve(base, models, axis_order)
        except ConfigError as exc:
            where = " ".join(
                f"{k}={_format_value(_plain(k, v))}" for k, v in zip(axis_order, point, strict=True)
            )
            prefix = f"{source}: configuration {where}: " if where else f"{source}: "
            raise ConfigError(prefix + str(exc)) from None
        base = resolved.base
        points.append((indices, base))
        settings = {name: _plain(name, getattr(base, name)) for name in axis_order}
        if base.open_loop and "delta" in settings:
            settings["delta"] = base.tf  # open loop: one plan, delta = tf
        key = json.dumps(settings, sort_keys=True)
        if key in seen:  # e.g. open loop under a delta axis: the same configuration twice
            continue
        seen[key] = len(configurations)
        try:
            scenario = _scenario_of(resolved)
        except ConfigError as exc:
            where = " ".join(f"{k}={_format_value(v)}" for k, v in settings.items()) or "base"
            raise ConfigError(f"{source}: configuration {where}: {exc}") from None
        configurations.append(Configuration(len(configurations), settings, scenario))
    variables = {Variables.of(c.scenario.settings.model) for c in configurations}
    which = "model" if "model" in axis_order or spec.base.model is not None else "controller_params"
    if len({(v.x_names, v.u_names) for v in variables}) > 1:
        raise ConfigError(
            f"{source}: axes.{which}: every configuration's model must have the same states and inputs"
        )
    first = next(iter(variables))
    clash = sorted(set(first.x_names + first.u_names) & set(RESERVED_COLUMNS))
    if clash:
        raise ConfigError(
            f"{source}: {_key(which, axis_order)}: a state or input named `{clash[0]}` clashes with "
            f"a column of the study tables ({', '.join(RESERVED_COLUMNS)})"
        )
    return tuple(configurations), _spelled_out(spec, axis_order, points, models)


def _spelled_out(
    spec: StudyFile,
    axis_order: Sequence[str],
    points: Sequence[tuple[tuple[int, ...], BaseScenario]],
    models: _Models,
) -> StudyFile:
    """``spec`` with each implied value written in where every configuration resolved it
    alike (a ``[base]`` key under an axis: as ``[base]`` alone resolves it, if it does)."""

    def common(items: Sequence[Any]) -> tuple[bool, Any]:
        first = items[0]
        return all(item == first for item in items), first

    try:
        alone: BaseScenario | None = _resolve(spec.base, models, ()).base
    except ConfigError:
        alone = None
    base_update: dict[str, Any] = {}
    for name in _IMPLIED:
        if name in axis_order:
            same, value = alone is not None, getattr(alone, name, None)
        else:
            same, value = common([getattr(b, name) for _, b in points])
        if same and value is not None:
            base_update[name] = value
    axes_update: dict[str, Any] = {}
    for position, name in enumerate(axis_order):
        if name not in _IMPLIED:
            continue
        items = list(getattr(spec.axes, name))
        for index in range(len(items)):
            same, value = common([getattr(b, name) for i, b in points if i[position] == index])
            if same and value is not None:
                items[index] = value
        axes_update[name] = items
    return spec.model_copy(
        update={
            "base": spec.base.model_copy(update=base_update),
            "axes": cast(BaseModel, spec.axes).model_copy(update=axes_update),
        }
    )


def scenario_from_base(base: BaseScenario, *, base_dir: Path = Path(".")) -> ClosedLoopScenario:
    """The closed-loop scenario a ``[base]`` table (with axis values applied) describes."""
    return _scenario_of(_resolve(base, _Models(base_dir), ()))


def _scenario_of(resolved: _Resolved) -> ClosedLoopScenario:
    """The closed-loop scenario of one resolved configuration."""
    base = resolved.base
    controller = resolved.controller
    terminal = terminal_from_name(base.terminal, base.weight)
    bounds = None
    if base.u_max is not None or base.dq_max is not None:
        bounds = _arm_bounds(controller, base.u_max, base.dq_max)
    effects = resolved.effects
    noisy = max(base.noise_std) > 0 or _sensor_is_noisy(effects)
    kind = EstimatorKind(base.estimator or ("noisy" if noisy else "exact"))
    model = estimated_model(controller, kind, base.adapt)
    settings = ShrinkingHorizonSettings(
        model=model,
        constraints=_obstacle_constraints(resolved, model),
        tf=base.tf,
        h=base.h,
        delta=base.tf if base.open_loop else base.delta,
        R=base.R,
        terminal=terminal,
        schedule=TerminalWeightSchedule(base.schedule),
        fallback_weight=base.fallback_weight if isinstance(terminal, ExactTerminal) else None,
        bounds=bounds,  # type: ignore[arg-type]
        guide=None if base.guide == "none" else GuidingConstraints(JointOrder(base.guide)),
        integrator=integrator_from_name(base.integrator, substeps=base.substeps),
    )
    common: dict[str, Any] = dict(
        settings=with_arm_sqp(settings),
        plant_model=resolved.plant,
        x0=base.x0,
        estimator=kind,
        noise_std=base.noise_std,
        ekf_process_std=base.ekf_process_std,
        parameter_std=_one_or_all(base.parameter_std),
        initial_parameter_std=_one_or_all(base.initial_parameter_std),
        disturbance_std=base.disturbance_std,
        seed=None,
        plant_integrator=PlantIntegrator(base.plant_integrator),
    )
    if effects is not None:
        return MujocoScenario(**common, effects=effects)
    return ClosedLoopScenario(
        **common, payload=base.payload or 0.0, payload_com=base.payload_com or (0.0, 0.0, 0.0)
    )


def _obstacle_constraints(resolved: _Resolved, model: Model) -> tuple[StateConstraint, ...]:
    """The ``obstacles`` as the path constraint of every solve (none without)."""
    base = resolved.base
    if resolved.obstacles is None and not base.self_collision:
        if any(getattr(base, k) is not None for k in ("obstacle_margin", "obstacle_points", "link_radius")):
            raise ConfigError(
                "obstacle_margin, obstacle_points and link_radius go with `obstacles` or `self_collision`"
            )
        return ()
    given = {"margin": base.obstacle_margin, "intermediate": base.obstacle_points, "radius": base.link_radius}
    options = {
        name: value for name, value in given.items() if value is not None
    }  # else obstacle_constraint's
    obstacles = Obstacles(()) if resolved.obstacles is None else resolved.obstacles
    constraint = obstacle_constraint(
        model,
        obstacles,
        self_collision=bool(base.self_collision),
        **options,  # type: ignore[arg-type]
    )
    return (constraint,)


def _one_or_all(values: tuple[float, ...] | None) -> float | tuple[float, ...] | None:
    """A one-entry vector as its number (the filter broadcasts it), others as they are."""
    return values[0] if values is not None and len(values) == 1 else values


def _sensor_is_noisy(effects: PlantEffects | None) -> bool:
    """True when ``effects.sensor`` adds noise or quantises."""
    sensor = None if effects is None else effects.sensor
    return sensor is not None and (float(np.max(sensor.noise_std)) > 0 or any(sensor_steps(effects)))


def _plain(name: str, value: Any) -> Any:
    """A varied setting as a table cell: a number, bool or string (vectors and inline tables as JSON)."""
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True)
    if isinstance(value, tuple):
        if name in ("noise_std", "disturbance_std") and len(set(value)) == 1:
            return float(value[0])
        return json.dumps([float(v) for v in value])
    return value


def _format_value(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


# -- one-line validation errors -------------------------------------------------------------

_SECTIONS: dict[str, type[BaseModel]] = {"study": StudySection, "base": BaseScenario, "axes": Axes}


def _path(loc: Sequence[str | int]) -> str:
    text = ""
    for part in loc:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text


def _first_error(exc: ValidationError, data: Mapping[str, Any]) -> str:
    errors = exc.errors(include_url=False)
    error = errors[0]
    loc = tuple(error["loc"])
    path = _path(loc) or "file"
    kind = error["type"]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    if kind == "extra_forbidden":
        allowed: Sequence[str] = list(_SECTIONS)
        if len(loc) == 2 and loc[0] in _SECTIONS:
            allowed = list(_SECTIONS[str(loc[0])].model_fields)
        hint = difflib.get_close_matches(str(loc[-1]), allowed, n=1)
        suggestion = f"; did you mean `{hint[0]}`?" if hint else f"; allowed: {', '.join(allowed)}"
        return f"{path}: unknown key{suggestion}{more}"
    if kind == "missing":
        if loc and isinstance(loc[-1], int):
            return f"{_path(loc[:-1])}: too few values (item {loc[-1]} is missing){more}"
        return f"{path}: missing{more}"
    message = _MESSAGES.get(kind, error["msg"])
    context = error.get("ctx") or {}
    message = message.format(**{key: _format_value(value) for key, value in context.items()})
    return f"{path}: {message}, got {_short(error.get('input'))}{more}"


_MESSAGES = {
    "greater_than": "must be > {gt}",
    "greater_than_equal": "must be >= {ge}",
    "less_than": "must be < {lt}",
    "less_than_equal": "must be <= {le}",
    "finite_number": "must be a finite number",
    "too_short": "must have at least {min_length} item(s)",
    "too_long": "must have at most {max_length} item(s)",
    "string_too_short": "must not be empty",
    "literal_error": "must be one of {expected}",
    "float_type": "must be a number",
    "int_type": "must be an integer",
    "bool_type": "must be true or false",
    "string_type": "must be a string",
    "list_type": "must be a list",
    "tuple_type": "must be a list",
    "model_type": "must be a table",
    "model_attributes_type": "must be a table",
}


def _short(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (str, list, bool)) or value is None else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _one_line(text: str) -> str:
    return " ".join(text.split())
