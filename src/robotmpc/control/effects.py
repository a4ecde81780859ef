"""What a real arm does that its model does not (the report's Table 1), as plant options.

Each effect is a frozen, validated record and a TOML table of the same name under
``[effects]``; any combination may be switched on, and none is by default
(``PlantEffects()``). ``robotmpc.control.mujoco_plant.MujocoPlant`` applies them:

========================  ===================  ==============================================
table                     record               what the plant does
========================  ===================  ==============================================
``[effects.payload]``     ``Payload``          a rigid load (mass, centre-of-mass offset,
                                               inertia) fixed to the tip frame
``[effects.friction]``    ``JointFriction``    viscous (MuJoCo ``damping``) and Coulomb
                                               (MuJoCo ``frictionloss``) friction per joint
``[effects.load]``        ``TipLoad``          a constant or random extra force at the tip
``[effects.elasticity]``  ``Elasticity``       a series spring and damper between a motor
                                               rotor and each link
``[effects.delay]``       ``TorqueDelay``      the torque arrives ``steps`` plant steps late
``[effects.lag]``         ``ActuatorLag``      first-order lag of the torque (time constant)
``[effects.torque]``      ``TorqueError``      torque gain error and white torque noise
``[effects.wind]``        ``Wind``             a random (coloured, seeded) joint torque
``[effects.impact]``      ``Impact``           a short force pulse at the tip at a time
``[effects.sensor]``      ``SensorEffects``    measurement noise and encoder quantisation
                                               (the loop's sensor: ``EncoderSensor``)
========================  ===================  ==============================================

A value given "per joint" is one number (every joint) or one per joint, in the arm's joint
order; the plant checks the count against its arm. Units: kg, m, s, N, N m, rad (N and m
for prismatic joints). Every field error is a ``ConfigError`` naming the field by its TOML
path (``effects.payload.mass``) and the allowed range; unknown keys are refused with the
nearest valid one.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._random import RngLike
from robotmpc._validation import is_number, real_array
from robotmpc.control.estimators import Sensor
from robotmpc.errors import ConfigError

__all__ = [
    "EFFECT_TABLES",
    "ActuatorLag",
    "Elasticity",
    "EncoderSensor",
    "Impact",
    "JointFriction",
    "Payload",
    "PlantEffects",
    "SensorEffects",
    "TipLoad",
    "TorqueDelay",
    "TorqueError",
    "Wind",
    "per_joint",
]

MAX_DELAY_STEPS = 100_000
"""The longest torque delay accepted, plant steps (100 s at 1 ms)."""
MAX_GAIN_ERROR = 10.0
"""The largest relative torque gain error accepted (the gain is 1 + error)."""

Scalars = float | tuple[float, ...]
Vec3 = tuple[float, float, float]


# -- field validators (messages name the TOML path) --------------------------------------------------


def _name(table: str, key: str) -> str:
    return f"effects.{table}.{key}"


def _number(
    value: Any, name: str, *, low: float, high: float = math.inf, strict: bool = False, unit: str = ""
) -> float:
    """A finite number in [low, high] (or (low, high] with ``strict``)."""
    suffix = f" {unit}" if unit else ""
    sign = ">" if strict else ">="
    upper = f" and <= {high:g}" if math.isfinite(high) else ""
    expected = f"a finite number {sign} {low:g}{upper}{suffix}"
    if not is_number(value):
        raise ConfigError(f"`{name}` must be {expected}, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ConfigError(f"`{name}` must be {expected}, got an integer beyond the range of floats") from None
    ok = math.isfinite(number) and (number > low if strict else number >= low) and number <= high
    if not ok:
        raise ConfigError(f"`{name}` must be {expected}, got {number:g}")
    return number


def _scalars(
    value: Any, name: str, *, low: float, high: float = math.inf, strict: bool = False, unit: str = ""
) -> Scalars:
    """One number, or a non-empty sequence of numbers (one per joint or state), each in range."""
    if isinstance(value, (list, tuple, np.ndarray)):
        items = (
            list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
        )
        if not items:
            raise ConfigError(f"`{name}` must be a number or a non-empty list of numbers, got {value!r}")
        return tuple(_number(v, name, low=low, high=high, strict=strict, unit=unit) for v in items)
    return _number(value, name, low=low, high=high, strict=strict, unit=unit)


def _vec3(value: Any, name: str, unit: str) -> Vec3:
    array = real_array(value, name, expected=f"three numbers ({unit})")
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ConfigError(f"`{name}` must be three finite numbers ({unit}), got {value!r}")
    return (float(array[0]), float(array[1]), float(array[2]))


def per_joint(value: Scalars, count: int, name: str) -> NDArray[np.float64]:
    """A per-joint (or per-state) value as an array of ``count`` entries; a ``ConfigError``
    naming ``name`` when a sequence has another length."""
    if isinstance(value, tuple):
        if len(value) != count:
            raise ConfigError(
                f"`{name}` has {len(value)} values but the arm has {count} joints; give one or {count}"
            )
        return np.asarray(value, dtype=float)
    return np.full(count, float(value))


# -- the records -----------------------------------------------------------------------------------

R = TypeVar("R", bound="_Effect")


class _Effect:
    """A record that is also a TOML table ``[effects.TABLE]`` with the record's fields as keys."""

    TABLE: ClassVar[str] = ""

    @classmethod
    def from_mapping(cls: type[R], table: Any) -> R:
        """The record from a TOML table; unknown keys are refused, naming the nearest valid one."""
        where = f"effects.{cls.TABLE}"
        if not isinstance(table, Mapping):
            raise ConfigError(f"`{where}` must be a table, got {type(table).__name__}")
        keys = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        for key in table:
            if key not in keys:
                close = difflib.get_close_matches(str(key), keys, n=1)
                hint = f"; did you mean `{close[0]}`?" if close else ""
                raise ConfigError(f"unknown key `{where}.{key}`{hint} (allowed: {', '.join(keys)})")
        return cls(**dict(table))

    def to_mapping(self) -> dict[str, Any]:
        """The record as its TOML table (tuples as lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = _plain(value)
        return out


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


@dataclass(frozen=True)
class Payload(_Effect):
    """A rigid payload fixed to the tip frame (or ``frame``).

    ``mass`` kg (> 0); ``com`` (3,) its centre of mass in that frame, m; ``inertia`` its
    rotational inertia about its centre, kg m^2: three principal moments (in the frame's
    axes) or a symmetric 3x3, positive semidefinite and a physical body (each principal
    moment at most the sum of the other two); default a point mass.
    """

    TABLE: ClassVar[str] = "payload"
    mass: float
    com: Vec3 = (0.0, 0.0, 0.0)
    inertia: tuple[Vec3, Vec3, Vec3] | Vec3 = (0.0, 0.0, 0.0)
    frame: str | None = None

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(
            self, "mass", _number(self.mass, _name(t, "mass"), low=0.0, strict=True, unit="kg")
        )
        object.__setattr__(self, "com", _vec3(self.com, _name(t, "com"), "m"))
        matrix = self._inertia_matrix(self.inertia)
        rows = tuple((float(r[0]), float(r[1]), float(r[2])) for r in matrix)
        object.__setattr__(self, "inertia", rows)
        if self.frame is not None and not (isinstance(self.frame, str) and self.frame):
            raise ConfigError(f"`{_name(t, 'frame')}` must be a frame name, got {self.frame!r}")

    @staticmethod
    def _inertia_matrix(value: Any) -> NDArray[np.float64]:
        name = _name(Payload.TABLE, "inertia")
        array = real_array(value, name, expected="three principal moments or a 3x3 matrix (kg m^2)")
        if array.shape == (3,):
            array = np.diag(array)
        if array.shape != (3, 3) or not np.all(np.isfinite(array)):
            raise ConfigError(
                f"`{name}` must be three finite moments or a finite 3x3 matrix (kg m^2), got {value!r}"
            )
        scale = max(float(np.abs(array).max()), 1e-300)
        if not np.allclose(array, array.T, rtol=0, atol=1e-12 * scale):
            raise ConfigError(f"`{name}` must be symmetric, got {array.tolist()}")
        moments = np.linalg.eigvalsh((array + array.T) / 2)
        tolerance = 1e-9 * scale
        if moments.min() < -tolerance:
            raise ConfigError(
                f"`{name}` must be positive semidefinite (kg m^2), its principal moments are {moments.tolist()}"
            )
        if moments.max() > moments.sum() - moments.max() + tolerance:
            raise ConfigError(
                f"`{name}` is not a rigid body: a principal moment ({moments.max():g}) exceeds the sum of the other two"
            )
        return (array + array.T) / 2

    @property
    def inertia_matrix(self) -> NDArray[np.float64]:
        """The inertia about the centre of mass, (3, 3), kg m^2."""
        return np.array(self.inertia, dtype=float)


@dataclass(frozen=True)
class JointFriction(_Effect):
    """Joint friction beyond the model's: ``viscous`` (N m s/rad, MuJoCo ``damping``, added to
    the arm's own) and Coulomb ``coulomb`` (N m, MuJoCo ``frictionloss``: a joint does not
    move while the other torques on it stay below it), each >= 0, per joint.

    MuJoCo's dry friction is a soft constraint; the plant makes it as stiff as its time step
    allows (``solreffriction`` = 2 timestep, ``solimpfriction`` 0.9999): under half its level
    a joint creeps by less than 1e-6 rad in 1 s, above it the friction torque is exact.
    """

    TABLE: ClassVar[str] = "friction"
    viscous: Scalars = 0.0
    coulomb: Scalars = 0.0

    def __post_init__(self) -> None:
        for key, unit in (("viscous", "N m s/rad"), ("coulomb", "N m")):
            object.__setattr__(
                self, key, _scalars(getattr(self, key), _name(self.TABLE, key), low=0.0, unit=unit)
            )


@dataclass(frozen=True)
class TipLoad(_Effect):
    """An extra force at the tip point, in the base frame, N: ``force`` (3,) plus, with
    ``std`` (one value or three, N, >= 0), a Gaussian part drawn at the start of a run and
    again every ``interval`` s when given (> 0)."""

    TABLE: ClassVar[str] = "load"
    force: Vec3 = (0.0, 0.0, 0.0)
    std: Scalars = 0.0
    interval: float | None = None

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(self, "force", _vec3(self.force, _name(t, "force"), "N"))
        std = _scalars(self.std, _name(t, "std"), low=0.0, unit="N")
        if isinstance(std, tuple) and len(std) != 3:
            raise ConfigError(f"`{_name(t, 'std')}` must be one value or three (x, y, z), got {len(std)}")
        object.__setattr__(self, "std", std)
        if self.interval is not None:
            object.__setattr__(
                self,
                "interval",
                _number(self.interval, _name(t, "interval"), low=0.0, strict=True, high=1e9, unit="s"),
            )

    @property
    def std_vector(self) -> NDArray[np.float64]:
        """The standard deviations of the force's x, y, z, (3,), N."""
        return per_joint(self.std, 3, _name(self.TABLE, "std"))


@dataclass(frozen=True)
class Elasticity(_Effect):
    """A series spring (``stiffness``, N m/rad, > 0) and damper (``damping``, N m s/rad, >= 0)
    between a motor rotor (``rotor_inertia``, kg m^2, > 0, the reflected inertia) and each
    link, per joint. The controller's torque drives the rotor."""

    TABLE: ClassVar[str] = "elasticity"
    stiffness: Scalars
    rotor_inertia: Scalars
    damping: Scalars = 0.0

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(
            self,
            "stiffness",
            _scalars(self.stiffness, _name(t, "stiffness"), low=0.0, strict=True, unit="N m/rad"),
        )
        object.__setattr__(
            self,
            "rotor_inertia",
            _scalars(self.rotor_inertia, _name(t, "rotor_inertia"), low=0.0, strict=True, unit="kg m^2"),
        )
        object.__setattr__(
            self, "damping", _scalars(self.damping, _name(t, "damping"), low=0.0, unit="N m s/rad")
        )


@dataclass(frozen=True)
class TorqueDelay(_Effect):
    """The torque reaches the joints ``steps`` plant steps after it was commanded (an integer
    >= 1; at the default 1 ms step, ``steps`` ms). Before the first command of a run has
    passed through, the joints receive that first command."""

    TABLE: ClassVar[str] = "delay"
    steps: int

    def __post_init__(self) -> None:
        name = _name(self.TABLE, "steps")
        value = self.steps
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, np.integer))
            or not 1 <= value <= MAX_DELAY_STEPS
        ):
            raise ConfigError(f"`{name}` must be an integer >= 1 and <= {MAX_DELAY_STEPS}, got {value!r}")
        object.__setattr__(self, "steps", int(value))


@dataclass(frozen=True)
class ActuatorLag(_Effect):
    """First-order lag of the joint torque: tau' = (tau_commanded - tau) / ``time_constant``
    (s, > 0). A run starts in its steady state (tau = the first command)."""

    TABLE: ClassVar[str] = "lag"
    time_constant: float

    def __post_init__(self) -> None:
        name = _name(self.TABLE, "time_constant")
        object.__setattr__(
            self, "time_constant", _number(self.time_constant, name, low=0.0, strict=True, high=1e3, unit="s")
        )


@dataclass(frozen=True)
class TorqueError(_Effect):
    """The torque loop's inaccuracy: the joints receive (1 + ``gain_error``) times the torque
    (per joint, each > -1 and <= 10) plus white Gaussian noise of ``noise_std`` (N m, per
    joint, >= 0), drawn once per plant step."""

    TABLE: ClassVar[str] = "torque"
    gain_error: Scalars = 0.0
    noise_std: Scalars = 0.0

    def __post_init__(self) -> None:
        t = self.TABLE
        gain = _scalars(self.gain_error, _name(t, "gain_error"), low=-1.0, strict=True, high=MAX_GAIN_ERROR)
        object.__setattr__(self, "gain_error", gain)
        object.__setattr__(
            self,
            "noise_std",
            _scalars(self.noise_std, _name(t, "noise_std"), low=0.0, high=1e150, unit="N m"),
        )


@dataclass(frozen=True)
class Wind(_Effect):
    """A random joint torque ("wind"): per joint an Ornstein-Uhlenbeck process of stationary
    standard deviation ``std`` (N m, >= 0) and correlation time ``correlation_time`` (s, > 0),
    held over each plant step; a run starts in its stationary distribution."""

    TABLE: ClassVar[str] = "wind"
    std: Scalars
    correlation_time: float = 0.1

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(self, "std", _scalars(self.std, _name(t, "std"), low=0.0, high=1e150, unit="N m"))
        name = _name(t, "correlation_time")
        object.__setattr__(
            self,
            "correlation_time",
            _number(self.correlation_time, name, low=0.0, strict=True, high=1e9, unit="s"),
        )


@dataclass(frozen=True)
class Impact(_Effect):
    """An unknown collision: the force ``force`` (3,, N, base frame) at the tip point from
    ``time`` (s, >= 0, the loop's clock) for ``duration`` (s, > 0); its impulse is force times
    duration, whatever the plant step."""

    TABLE: ClassVar[str] = "impact"
    time: float
    duration: float
    force: Vec3

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(self, "time", _number(self.time, _name(t, "time"), low=0.0, high=1e9, unit="s"))
        object.__setattr__(
            self,
            "duration",
            _number(self.duration, _name(t, "duration"), low=0.0, strict=True, high=1e9, unit="s"),
        )
        object.__setattr__(self, "force", _vec3(self.force, _name(t, "force"), "N"))

    @property
    def impulse(self) -> NDArray[np.float64]:
        """force * duration, (3,), N s."""
        return np.asarray(self.force) * self.duration


@dataclass(frozen=True)
class SensorEffects(_Effect):
    """What the measurement adds: Gaussian ``noise_std`` (one value or one per state, in the
    states' units, >= 0) and encoder quantisation of the positions to multiples of
    ``position_step`` (rad or m, >= 0; 0: none) and of the velocities to ``velocity_step``."""

    TABLE: ClassVar[str] = "sensor"
    noise_std: Scalars = 0.0
    position_step: float = 0.0
    velocity_step: float = 0.0

    def __post_init__(self) -> None:
        t = self.TABLE
        object.__setattr__(
            self, "noise_std", _scalars(self.noise_std, _name(t, "noise_std"), low=0.0, high=1e150)
        )
        for key, unit in (("position_step", "rad"), ("velocity_step", "rad/s")):
            object.__setattr__(
                self, key, _number(getattr(self, key), _name(t, key), low=0.0, high=1e6, unit=unit)
            )

    def sensor(self, nq: int) -> EncoderSensor:
        """The loop's sensor for a model whose first ``nq`` states are positions."""
        return EncoderSensor(
            self.noise_std, position_step=self.position_step, velocity_step=self.velocity_step, nq=nq
        )


# -- the sensor ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EncoderSensor(Sensor):
    """``Sensor`` with encoders: y = x + v as there, then the positions (the first ``nq``
    states; default half of them) rounded to the nearest multiple of ``position_step`` and
    the velocities to ``velocity_step`` (0: not rounded)."""

    position_step: float = 0.0
    velocity_step: float = 0.0
    nq: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        for key in ("position_step", "velocity_step"):
            object.__setattr__(self, key, _number(getattr(self, key), f"sensor.{key}", low=0.0, high=1e6))
        if self.nq is not None and (isinstance(self.nq, bool) or not isinstance(self.nq, int) or self.nq < 0):
            raise ConfigError(f"`sensor.nq` must be an integer >= 0 or None, got {self.nq!r}")

    def _steps(self, nx: int) -> NDArray[np.float64]:
        nq = nx // 2 if self.nq is None else self.nq
        if nq > nx:
            raise ConfigError(f"`sensor.nq` = {nq} exceeds the state count {nx}")
        steps = np.full(nx, self.velocity_step)
        steps[:nq] = self.position_step
        return steps

    def measure(self, x: ArrayLike, rng: RngLike = None) -> NDArray[np.float64]:
        """``Sensor.measure``, then quantised; shape of x."""
        y = super().measure(x, rng)
        steps = self._steps(y.shape[-1])
        safe = np.where(steps > 0, steps, 1.0)
        return np.where(steps > 0, np.round(y / safe) * safe, y)

    def covariance_for(self, nx: int) -> NDArray[np.float64]:
        """diag(noise_std^2 + step^2 / 12): the noise and the uniform rounding error."""
        return np.diag(self.std_for(nx) ** 2 + self._steps(nx) ** 2 / 12)


# -- all of them ------------------------------------------------------------------------------------

_RECORDS: tuple[type[_Effect], ...] = (
    Payload,
    JointFriction,
    TipLoad,
    Elasticity,
    TorqueDelay,
    ActuatorLag,
    TorqueError,
    Wind,
    Impact,
    SensorEffects,
)
EFFECT_TABLES: dict[str, type[_Effect]] = {record.TABLE: record for record in _RECORDS}
"""The table name of every effect, e.g. ``"payload"`` -> ``Payload``."""


@dataclass(frozen=True)
class PlantEffects:
    """Which effects the plant has (None: off, the default for every one).

    The field names are the TOML table names (``[effects.payload]`` -> ``payload``).
    """

    payload: Payload | None = None
    friction: JointFriction | None = None
    load: TipLoad | None = None
    elasticity: Elasticity | None = None
    delay: TorqueDelay | None = None
    lag: ActuatorLag | None = None
    torque: TorqueError | None = None
    wind: Wind | None = None
    impact: Impact | None = None
    sensor: SensorEffects | None = None

    def __post_init__(self) -> None:
        for name, record in EFFECT_TABLES.items():
            value = getattr(self, name)
            if value is not None and not isinstance(value, record):
                raise ConfigError(
                    f"`effects.{name}` must be a {record.__name__} or None, got {type(value).__name__}"
                )

    @property
    def active(self) -> tuple[str, ...]:
        """The table names of the effects switched on, in the table order."""
        return tuple(name for name in EFFECT_TABLES if getattr(self, name) is not None)

    @classmethod
    def from_mapping(cls, data: Any) -> PlantEffects:
        """The effects from the content of an ``[effects]`` table (a mapping of table name ->
        table); unknown tables are refused, naming the nearest valid one."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"`effects` must be a table of effect tables, got {type(data).__name__}")
        records: dict[str, Any] = {}
        for key, table in data.items():
            if key not in EFFECT_TABLES:
                close = difflib.get_close_matches(str(key), list(EFFECT_TABLES), n=1)
                hint = f"; did you mean `{close[0]}`?" if close else ""
                raise ConfigError(
                    f"unknown effect `effects.{key}`{hint} (the effects: {', '.join(EFFECT_TABLES)})"
                )
            records[key] = EFFECT_TABLES[key].from_mapping(table)
        return cls(**records)

    @classmethod
    def from_toml(cls, path: str | Path) -> PlantEffects:
        """The effects of a TOML file's ``[effects]`` table (nothing else may be at top level)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"effects file `{path}` does not exist") from None
        except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
            raise ConfigError(f"effects file `{path}` cannot be read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"effects file `{path}` is not valid TOML: {exc}") from None
        extra = sorted(set(data) - {"effects"})
        if extra:
            raise ConfigError(f"unknown key `{extra[0]}` in `{path}`: it must hold one `[effects]` table")
        return cls.from_mapping(data.get("effects", {}))

    def to_mapping(self) -> dict[str, dict[str, Any]]:
        """The content of the ``[effects]`` table (``from_mapping`` reads it back)."""
        return {name: getattr(self, name).to_mapping() for name in self.active}

    def sensor_for(self, nq: int) -> Sensor:
        """The loop's sensor: an ``EncoderSensor`` with the sensor effects, or a noise-free
        ``Sensor`` without them; ``nq`` positions come first in the state."""
        return Sensor(0.0) if self.sensor is None else self.sensor.sensor(nq)
