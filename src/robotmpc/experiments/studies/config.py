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
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, create_model

from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, PlantIntegrator
from robotmpc.models.integrators import integrator_from_name
from robotmpc.models.two_link import PARAMETER_NAMES, ArmParameters
from robotmpc.ocp.problems import (
    REPORT_START,
    Bounds,
    ExactTerminal,
    GuidingConstraints,
    JointOrder,
    SoftTerminal,
)

__all__ = [
    "AXIS_NAMES",
    "BaseScenario",
    "Configuration",
    "RunSpec",
    "Study",
    "StudyFile",
    "StudySection",
    "load_study",
    "parse_study",
]

_MODEL_CONFIG = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def _broadcast(count: int) -> BeforeValidator:
    """Accept one number for ``count`` equal ones."""

    def expand(value: Any) -> Any:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return (value,) * count
        return value

    return BeforeValidator(expand)


def _as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


Seconds = Annotated[float, Field(gt=0, le=3600)]
NonNegative = Annotated[float, Field(ge=0, le=1e15)]
Std = Annotated[float, Field(ge=0, le=100)]
Scale = Annotated[float, Field(gt=0, le=10)]
Finite = Annotated[float, Field(ge=-1e6, le=1e6)]
NoiseStd = Annotated[tuple[Std, Std, Std, Std], _broadcast(4), BeforeValidator(_as_tuple)]
DisturbanceStd = Annotated[tuple[NonNegative, NonNegative], _broadcast(2), BeforeValidator(_as_tuple)]
State = Annotated[tuple[Finite, Finite, Finite, Finite], BeforeValidator(_as_tuple)]
Diagonal = Annotated[tuple[NonNegative, NonNegative], BeforeValidator(_as_tuple)]
Substeps = Annotated[int, Field(ge=1, le=100)]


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

    Times in s, weights dimensionless, noise in rad and rad/s, torques in N m. The
    controller's model is ``controller_params`` with its parameters multiplied by the
    ``*_scale`` factors (the report's b1 = 180, b2 = 45 is ``b1_scale = b2_scale = 0.9``);
    the plant is ``plant_params``. ``open_loop = true`` applies the whole first plan
    (delta = tf; any delta axis then does not apply). ``estimator`` defaults to ``exact``
    without noise and ``noisy`` with it.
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
    R: Diagonal = (10.0, 10.0)
    integrator: Literal["euler", "heun", "rk4", "collocation"] = "rk4"
    substeps: Substeps = 1
    guide: Literal["none", "joint2-later", "joint2-earlier"] = "none"
    u_max: Annotated[float, Field(gt=0, le=1e6)] = 1000.0
    dq_max: Annotated[float, Field(gt=0, le=1e3)] = 1.5 * math.pi
    controller_params: Annotated[str, Field(min_length=1)] = "benchmark"
    plant_params: Annotated[str, Field(min_length=1)] = "benchmark"
    b1_scale: Scale = 1.0
    b2_scale: Scale = 1.0
    b3_scale: Scale = 1.0
    b4_scale: Scale = 1.0
    b5_scale: Scale = 1.0
    c1_scale: Scale = 1.0
    g1_scale: Scale = 1.0
    g2_scale: Scale = 1.0
    x0: State = REPORT_START
    estimator: Literal["exact", "noisy", "ekf"] | None = None
    noise_std: NoiseStd = (0.0, 0.0, 0.0, 0.0)
    ekf_process_std: Std = 0.05
    disturbance_std: DisturbanceStd = (0.0, 0.0)
    plant_integrator: Literal["rk45", "compiled-rk4"] = "rk45"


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


@dataclass(frozen=True)
class Study:
    """A validated, resolved study: the file, its configurations and the replicate seeds."""

    spec: StudyFile
    source: str
    configurations: tuple[Configuration, ...]
    replicate_seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        return self.spec.study.name

    @property
    def axes(self) -> tuple[str, ...]:
        """Names of the varied settings, in file order."""
        return tuple(self.configurations[0].settings) if self.configurations else ()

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
        """SHA-256 of the resolved definition: a study directory belongs to one fingerprint."""
        text = json.dumps(self.resolved(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()


def replicate_seeds(study_seed: int, count: int) -> tuple[int, ...]:
    """Integer seeds of ``SeedSequence(study_seed).spawn(count)``, 63 bits each."""
    children = np.random.SeedSequence(study_seed).spawn(count)
    return tuple(int(child.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for child in children)


# -- reading ---------------------------------------------------------------------------------


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; ``ConfigError`` (one line, naming the key) on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such study file") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot be read: {exc.strerror}") from None
    return parse_study(text, source=str(path), base_dir=path.parent)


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
    configurations = _configurations(spec, axis_order, source=source, base_dir=Path(base_dir))
    return Study(
        spec=spec,
        source=source,
        configurations=configurations,
        replicate_seeds=replicate_seeds(spec.study.seed, spec.study.seeds),
    )


def _configurations(
    spec: StudyFile, axis_order: Sequence[str], *, source: str, base_dir: Path
) -> tuple[Configuration, ...]:
    values = [getattr(spec.axes, name) for name in axis_order]
    seen: dict[str, int] = {}
    configurations: list[Configuration] = []
    for point in itertools.product(*values):
        base = spec.base.model_copy(update=dict(zip(axis_order, point, strict=True)))
        settings = {name: _plain(name, getattr(base, name)) for name in axis_order}
        if base.open_loop and "delta" in settings:
            settings["delta"] = base.tf  # open loop: one plan, delta = tf
        key = json.dumps(settings, sort_keys=True)
        if key in seen:  # e.g. open loop under a delta axis: the same configuration twice
            continue
        seen[key] = len(configurations)
        try:
            scenario = scenario_from_base(base, base_dir=base_dir)
        except ConfigError as exc:
            where = " ".join(f"{k}={_format_value(v)}" for k, v in settings.items()) or "base"
            raise ConfigError(f"{source}: configuration {where}: {exc}") from None
        configurations.append(Configuration(len(configurations), settings, scenario))
    return tuple(configurations)


def scenario_from_base(base: BaseScenario, *, base_dir: Path = Path(".")) -> ClosedLoopScenario:
    """The closed-loop scenario a ``[base]`` table (with axis values applied) describes."""
    controller = _parameters(base.controller_params, base_dir)
    factors = {name: getattr(base, f"{name}_scale") for name in PARAMETER_NAMES}
    if any(value != 1.0 for value in factors.values()):
        controller = controller.scaled(**{k: v for k, v in factors.items() if v != 1.0})
    terminal = ExactTerminal() if base.terminal == "hard" else SoftTerminal(base.weight)
    settings = ShrinkingHorizonSettings(
        params=controller,
        tf=base.tf,
        h=base.h,
        delta=base.tf if base.open_loop else base.delta,
        R=base.R,
        terminal=terminal,
        schedule=TerminalWeightSchedule(base.schedule),
        fallback_weight=base.fallback_weight if base.terminal == "hard" else None,
        bounds=Bounds(u_max=(base.u_max, base.u_max), dq_max=(base.dq_max, base.dq_max)),
        guide=None if base.guide == "none" else GuidingConstraints(JointOrder(base.guide)),
        integrator=integrator_from_name(base.integrator, substeps=base.substeps),
    )
    noisy = max(base.noise_std) > 0
    estimator = base.estimator or ("noisy" if noisy else "exact")
    return ClosedLoopScenario(
        settings=settings,
        plant_params=_parameters(base.plant_params, base_dir),
        x0=base.x0,
        estimator=EstimatorKind(estimator),
        noise_std=base.noise_std,
        ekf_process_std=base.ekf_process_std,
        disturbance_std=base.disturbance_std,
        seed=None,
        plant_integrator=PlantIntegrator(base.plant_integrator),
    )


def _parameters(spec: str, base_dir: Path) -> ArmParameters:
    if spec.endswith(".toml") and not Path(spec).is_absolute():
        spec = str(base_dir / spec)
    return ArmParameters.named(spec)


def _plain(name: str, value: Any) -> Any:
    """A varied setting as a table cell: a number, bool or string (vectors as JSON)."""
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
