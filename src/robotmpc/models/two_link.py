"""The two-link arm: parameters, dynamics and energy.

State ``x = [q1, q2, dq1, dq2]`` (rad, rad/s; q1 from the horizontal, q2 relative to
link 1), input ``u = [u1, u2]`` (joint torques, N m). The equations of motion are

    B(q) ddq + C(q, dq) dq + g(q) = u

with the eight-parameter form of the benchmark (see docs/benchmark.md)::

    B(q)    = [[b1 + b2 cos q2, b3 + b4 cos q2],
               [b3 + b4 cos q2, b5           ]]
    C(q,dq) = -c1 sin q2 [[dq2, dq1 + dq2], [-dq1, 0]]
    g(q)    = [g1 cos q1 + g2 cos(q1 + q2), g2 cos(q1 + q2)]

The expression builders (``mass_matrix``, ``coriolis_matrix``, ``gravity_vector``,
``state_derivative``) are pure and accept CasADi symbols (SX/MX) as well as numbers, so
the same model feeds the optimal-control transcription and the numeric plant.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_vector, is_number, real_array
from robotmpc.errors import ConfigError
from robotmpc.models.base import Model, batched_call
from robotmpc.models.bounds import Bounds

__all__ = [
    "N_INPUTS",
    "N_STATES",
    "REPORT_BOUNDS",
    "REPORT_START",
    "REPORT_TARGET",
    "ArmModel",
    "ArmParameters",
    "GuidingConstraints",
    "JointOrder",
    "TwoLinkArm",
    "arm_model",
    "as_model",
    "coriolis_matrix",
    "forward_dynamics",
    "gravity_vector",
    "joint_order",
    "mass_matrix",
    "mechanical_energy",
    "offers_joint_order",
    "potential_energy",
    "state_derivative",
]

N_STATES = 4
N_INPUTS = 2
PARAMETER_NAMES = ("b1", "b2", "b3", "b4", "b5", "c1", "g1", "g2")
_PASSIVITY_RTOL = 1e-9


@dataclass(frozen=True)
class ArmParameters:
    """The eight parameters of the two-link arm (b, c in kg m^2; g in N m).

    Construction validates that every value is finite and that the mass matrix B(q) is
    symmetric positive definite for every q2; otherwise a ``ConfigError`` says why.
    """

    b1: float
    b2: float
    b3: float
    b4: float
    b5: float
    c1: float
    g1: float
    g2: float
    name: str = "custom"
    lengths: tuple[float, float] | None = None
    """Link lengths l1, l2 in m when known (``from_physical``); only drawings use them."""

    def __post_init__(self) -> None:
        for field in PARAMETER_NAMES:
            object.__setattr__(self, field, _parameter(getattr(self, field), f"arm parameter `{field}`"))
        if self.lengths is not None:
            lengths = tuple(self.lengths) if isinstance(self.lengths, (tuple, list)) else ()
            values = [_parameter(v, "arm parameter `lengths`") if is_number(v) else math.nan for v in lengths]
            if len(values) != 2 or not all(v > 0 for v in values):
                raise ConfigError(
                    f"arm parameter `lengths` must be two finite numbers > 0 (m), got {self.lengths!r}"
                )
            object.__setattr__(self, "lengths", (values[0], values[1]))
        _check_mass_matrix(self.b1, self.b2, self.b3, self.b4, self.b5)

    # -- named parameter sets -------------------------------------------------------------

    @classmethod
    def benchmark(cls) -> ArmParameters:
        """The exercise's given values, with which the report's numbers were computed."""
        return cls(200.0, 50.0, 23.5, 25.0, 122.5, -25.0, 784.8, 245.3, name="benchmark")

    @classmethod
    def mismatched(cls) -> ArmParameters:
        """The report's wrong controller model (section 3c): b1 = 180, b2 = 45."""
        return dataclasses.replace(cls.benchmark(), b1=180.0, b2=45.0, name="mismatched")

    @classmethod
    def from_physical(
        cls,
        m1: float,
        m2: float,
        m3: float,
        J1: float,
        J2: float,
        l1: float,
        l2: float,
        g: float = 9.81,
        *,
        name: str = "physical",
    ) -> ArmParameters:
        """Parameters of a rigid two-link arm (report section 1a).

        Masses m1, m2 of the links (kg, centre of mass at mid-length), m3 of a tip payload,
        inertias J1, J2 about the links' centres (kg m^2), lengths l1, l2 (m), gravity g
        (m/s^2). The result is passive: b4 = c1 = b2/2 and b5 = b3.
        """
        given = {"m1": m1, "m2": m2, "m3": m3, "J1": J1, "J2": J2, "l1": l1, "l2": l2, "g": g}
        values: dict[str, float] = {}
        for key, value in given.items():
            if not is_number(value) or (isinstance(value, (float, np.floating)) and not math.isfinite(value)):
                raise ConfigError(f"physical parameter `{key}` must be a finite number, got {value!r}")
            values[key] = _parameter(value, f"physical parameter `{key}`")
        for key in ("m1", "m2", "m3", "J1", "J2", "g"):
            if values[key] < 0.0:
                raise ConfigError(f"physical parameter `{key}` must be >= 0, got {values[key]}")
        for key in ("l1", "l2"):
            if values[key] <= 0.0:
                raise ConfigError(f"physical parameter `{key}` must be > 0, got {values[key]}")
        m1, m2, m3, J1, J2, l1, l2, g = (values[key] for key in given)
        try:
            b1 = J1 + J2 + l1**2 * m1 / 4 + l1**2 * m2 + l1**2 * m3 + l2**2 * m2 / 4 + l2**2 * m3
            b2 = l1 * l2 * m2 + 2 * l1 * l2 * m3
            b3 = J2 + l2**2 * m2 / 4 + l2**2 * m3
            g1 = (m1 / 2 + m2 + m3) * l1 * g
            g2 = (m2 / 2 + m3) * l2 * g
            overflow = None if all(math.isfinite(v) for v in (b1, b2, b3, g1, g2)) else "inf"
        except OverflowError:
            overflow = "an overflow"
        if overflow is not None:
            largest = max(values, key=lambda key: abs(values[key]))
            raise ConfigError(
                f"physical parameters out of the range of floating point: their products (b1 = J1 + J2 "
                f"+ l1^2 (m1/4 + m2 + m3) + ..., g1 = (m1/2 + m2 + m3) l1 g, ...) give {overflow}; "
                f"the largest is `{largest}` = {values[largest]:g} (use other units)"
            )
        return cls(
            b1=b1,
            b2=b2,
            b3=b3,
            b4=b2 / 2,
            b5=b3,
            c1=b2 / 2,
            g1=g1,
            g2=g2,
            name=name,
            lengths=(l1, l2),
        )

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, name: str = "custom") -> ArmParameters:
        """Parameters from a mapping with exactly the keys b1..b5, c1, g1, g2 (and optional name)."""
        allowed = set(PARAMETER_NAMES) | {"name"}
        unknown = sorted(set(data) - allowed)
        if unknown:
            raise ConfigError(f"unknown arm parameter `{unknown[0]}`; allowed: {', '.join(PARAMETER_NAMES)}")
        missing = [key for key in PARAMETER_NAMES if key not in data]
        if missing:
            raise ConfigError(f"arm parameter `{missing[0]}` is missing")
        values = {key: data[key] for key in PARAMETER_NAMES}
        return cls(**values, name=str(data.get("name", name)))

    @classmethod
    def from_toml(cls, path: str | Path) -> ArmParameters:
        """Read parameters from a TOML file.

        The file holds either the eight parameters at top level (or in an ``[arm]`` table),
        or a ``[physical]`` table with m1, m2, m3, J1, J2, l1, l2 and optional g.
        """
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"parameter file `{path}` does not exist") from None
        except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
            raise ConfigError(f"parameter file `{path}` cannot be read: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"parameter file `{path}` is not valid TOML: {exc}") from None
        if "physical" in data:
            if not isinstance(data["physical"], dict):
                raise ConfigError(f"`physical` in `{path}` must be a table of m1, m2, m3, J1, J2, l1, l2, g")
            physical = dict(data["physical"])
            allowed = {"m1", "m2", "m3", "J1", "J2", "l1", "l2", "g"}
            unknown = sorted(set(physical) - allowed)
            if unknown:
                raise ConfigError(
                    f"unknown physical parameter `{unknown[0]}` in `{path}`; allowed: "
                    + ", ".join(sorted(allowed))
                )
            missing = sorted(allowed - {"g"} - set(physical))
            if missing:
                raise ConfigError(f"physical parameter `{missing[0]}` is missing in `{path}`")
            extra = sorted(set(data) - {"physical"})
            if extra:
                raise ConfigError(f"unknown key `{extra[0]}` in `{path}` beside the `[physical]` table")
            return cls.from_physical(**physical, name=path.stem)
        if "arm" in data:
            extra = sorted(set(data) - {"arm"})
            if extra:
                raise ConfigError(f"unknown key `{extra[0]}` in `{path}` beside the `[arm]` table")
            if not isinstance(data["arm"], dict):
                raise ConfigError(f"`arm` in `{path}` must be a table of b1..b5, c1, g1, g2")
        table = data.get("arm", data)
        return cls.from_mapping(table, name=path.stem)

    @classmethod
    def named(cls, spec: str) -> ArmParameters:
        """``"benchmark"``, ``"mismatched"`` or the path of a TOML file."""
        if spec == "benchmark":
            return cls.benchmark()
        if spec == "mismatched":
            return cls.mismatched()
        if spec.endswith(".toml"):
            return cls.from_toml(spec)
        raise ConfigError(f"parameters must be `benchmark`, `mismatched` or a FILE.toml, got `{spec}`")

    # -- properties ----------------------------------------------------------------------

    @property
    def link_lengths(self) -> tuple[float, float]:
        """``lengths``, or nominal 1 m links when the parameters do not fix them."""
        return self.lengths if self.lengths is not None else (1.0, 1.0)

    def as_dict(self) -> dict[str, float]:
        """The eight parameters by name."""
        return {key: float(getattr(self, key)) for key in PARAMETER_NAMES}

    def scaled(self, **factors: float) -> ArmParameters:
        """A copy with some parameters multiplied by factors, e.g. ``scaled(b1=0.9, b2=1.1)``."""
        unknown = sorted(set(factors) - set(PARAMETER_NAMES))
        if unknown:
            raise ConfigError(f"unknown arm parameter `{unknown[0]}`")
        changes = {
            key: getattr(self, key) * _parameter(factor, f"factor of `{key}`")
            for key, factor in factors.items()
        }
        return dataclasses.replace(self, **changes, name=f"{self.name}-scaled")

    @property
    def is_passive(self) -> bool:
        """True when dB/dt - 2C is skew-symmetric (b2 = 2 c1 = 2 b4).

        Then the mechanical energy obeys dE/dt = dq' u. Rigid-body arms are passive; the
        benchmark set (c1 = -b4) is not.
        """
        scale = max(abs(self.b2), abs(self.b4), abs(self.c1), 1.0)
        return (
            abs(self.b2 - 2 * self.c1) <= _PASSIVITY_RTOL * scale
            and abs(self.b4 - self.c1) <= _PASSIVITY_RTOL * scale
        )

    @property
    def is_rigid_body(self) -> bool:
        """True when the parameters can come from ``from_physical``: passive and b5 = b3."""
        return self.is_passive and abs(self.b5 - self.b3) <= _PASSIVITY_RTOL * max(abs(self.b3), 1.0)


def _parameter(value: Any, what: str) -> float:
    """A finite number (not bool) as a float; ``what`` names it (e.g. "arm parameter `b1`")."""
    if not is_number(value):
        raise ConfigError(f"{what} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:
        raise ConfigError(
            f"{what} must be a finite number within the range of floating point (about 1.8e308), "
            f"got an integer of {len(str(abs(int(value))))} digits"
        ) from None
    if not math.isfinite(number):
        raise ConfigError(f"{what} must be finite, got {number}")
    return number


def _check_mass_matrix(b1: float, b2: float, b3: float, b4: float, b5: float) -> None:
    """Refuse b1..b5 unless B(q) is symmetric positive definite for every q2, and its
    determinant (which the dynamics divide by) is a normal float.

    B11 = b1 + b2 cos q2 is linear in cos q2 and det B is concave in cos q2 (its cos^2
    coefficient is -b4^2), so both are smallest at cos q2 = +-1. The signs are decided on
    the b's scaled by a power of two near their largest magnitude: exact scaling, so the
    decision is that of the unscaled arithmetic wherever that does not overflow or
    underflow, and it stays right where it would (b1 = b5 = 1e300).
    """
    largest = max(abs(b1), abs(b2), abs(b3), abs(b4), abs(b5))
    exponent = math.frexp(largest)[1] if largest > 0 else 0
    n1, n2, n3, n4, n5 = (math.ldexp(b, -exponent) for b in (b1, b2, b3, b4, b5))
    for cos_q2 in (1.0, -1.0):
        q2_text = "0" if cos_q2 > 0 else "pi"
        b11 = b1 + b2 * cos_q2
        if n1 + n2 * cos_q2 <= 0.0:
            raise ConfigError(
                f"arm parameters make B(q) indefinite: B11 = b1 + b2 cos q2 = {b11:g} <= 0 "
                f"at q2 = {q2_text}; need b1 > |b2|"
            )
        if b5 <= 0.0:
            raise ConfigError(f"arm parameters make B(q) indefinite: b5 = {b5:g} <= 0")
        b12_scaled = n3 + n4 * cos_q2
        det_scaled = (n1 + n2 * cos_q2) * n5 - b12_scaled * b12_scaled
        if det_scaled <= 0.0:
            raise ConfigError(
                f"arm parameters make B(q) singular or indefinite: det B = "
                f"{_scaled_text(det_scaled, 2 * exponent)} <= 0 at q2 = {q2_text}; "
                "need (b1 +- b2) b5 > (b3 +- b4)^2"
            )
        # The dynamics form det B unscaled, from the products of the b's: it must be a
        # normal, finite float there too.
        b12 = b3 + b4 * cos_q2
        det = b11 * b5 - b12 * b12
        if not (math.isfinite(det) and det >= sys.float_info.min):
            raise ConfigError(
                f"arm parameters out of the range of floating point: det B = "
                f"{_scaled_text(det_scaled, 2 * exponent)} at q2 = {q2_text}, which the dynamics divide "
                "by, is not a normal float there (scale b1..b5 into about 1e-150..1e150, e.g. other units)"
            )


def _scaled_text(mantissa: float, exponent: int) -> str:
    """mantissa * 2**exponent in %g form, also beyond the range of floating point."""
    if mantissa == 0.0:
        return "0"
    try:
        value = math.ldexp(mantissa, exponent)
    except OverflowError:
        value = math.inf
    if math.isfinite(value) and value != 0.0:
        return f"{value:g}"
    log10 = math.log10(abs(mantissa)) + exponent * math.log10(2.0)
    digits, power = math.modf(log10)
    if digits < 0:
        digits, power = digits + 1, power - 1
    return f"{'-' if mantissa < 0 else ''}{10**digits:.6g}e{int(power):+d}"


# -- expression builders (CasADi symbols or numbers) ----------------------------------------


def mass_matrix(p: ArmParameters, q: Any) -> Any:
    """B(q), 2x2, kg m^2; q = [q1, q2] in rad."""
    c2 = ca.cos(q[1])
    b12 = p.b3 + p.b4 * c2
    return ca.vertcat(ca.horzcat(p.b1 + p.b2 * c2, b12), ca.horzcat(b12, p.b5))


def coriolis_matrix(p: ArmParameters, q: Any, dq: Any) -> Any:
    """C(q, dq), 2x2, kg m^2/s; the Coriolis and centrifugal torques are C(q, dq) dq."""
    s2 = ca.sin(q[1])
    return -p.c1 * s2 * ca.vertcat(ca.horzcat(dq[1], dq[0] + dq[1]), ca.horzcat(-dq[0], 0))


def gravity_vector(p: ArmParameters, q: Any) -> Any:
    """g(q), 2x1, N m."""
    c12 = ca.cos(q[0] + q[1])
    return ca.vertcat(p.g1 * ca.cos(q[0]) + p.g2 * c12, p.g2 * c12)


def potential_energy(p: ArmParameters, q: Any) -> Any:
    """V(q) = g1 sin q1 + g2 sin(q1 + q2), J; its gradient is g(q)."""
    return p.g1 * ca.sin(q[0]) + p.g2 * ca.sin(q[0] + q[1])


def mechanical_energy(p: ArmParameters, x: Any) -> Any:
    """E(x) = dq' B(q) dq / 2 + V(q), J."""
    q, dq = x[0:2], x[2:4]
    return 0.5 * ca.dot(dq, ca.mtimes(mass_matrix(p, q), dq)) + potential_energy(p, q)


def state_derivative(p: ArmParameters, x: Any, u: Any) -> Any:
    """dx/dt = [dq, B(q)^-1 (u - C(q, dq) dq - g(q))], 4x1."""
    q, dq = x[0:2], x[2:4]
    rhs = u - ca.mtimes(coriolis_matrix(p, q, dq), dq) - gravity_vector(p, q)
    # Closed-form inverse of the 2x2 mass matrix: cheaper to differentiate than ca.solve.
    b = mass_matrix(p, q)
    det = b[0, 0] * b[1, 1] - b[0, 1] * b[1, 0]
    ddq1 = (b[1, 1] * rhs[0] - b[0, 1] * rhs[1]) / det
    ddq2 = (-b[1, 0] * rhs[0] + b[0, 0] * rhs[1]) / det
    return ca.vertcat(dq[0], dq[1], ddq1, ddq2)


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


# -- the model ------------------------------------------------------------------------------

REPORT_START = (-5.0, -4.0, 0.0, 0.0)
"""The report's start state [q1, q2, dq1, dq2] (rad, rad/s)."""
REPORT_TARGET = (math.pi / 2, 0.0, 0.0, 0.0)
"""The report's target: the arm upright at rest, where g(q) = 0."""
REPORT_BOUNDS = Bounds.arm(u_max=(1000.0, 1000.0), dq_max=(1.5 * math.pi, 1.5 * math.pi))
"""The report's bounds: |u_i| <= 1000 N m, |dq_i| <= 3 pi / 2 rad/s."""


@dataclass(frozen=True, eq=False)
class TwoLinkArm:
    """The two-link arm of one parameter set as a ``Model``: CasADi functions, built once.

    ``nq = 2``, x = [q1, q2, dq1, dq2] (rad, rad/s), u = [u1, u2] (N m). The default task
    is the report's (start, target, bounds). Two arms are equal when their parameters are.

    Attributes
    ----------
    f (= ode): ``f(x[4], u[2]) -> xdot[4]``, the state derivative.
    inverse: ``inverse(x[4], ddq[2]) -> u[2]``, the torques that give the accelerations ddq.
    energy: ``energy(x[4]) -> E``, the mechanical energy in J.
    mass, coriolis, gravity: B(q), C(q, dq) and g(q) as functions of x.
    """

    params: ArmParameters
    f: ca.Function
    inverse: ca.Function
    energy: ca.Function
    mass: ca.Function
    coriolis: ca.Function
    gravity: ca.Function
    # Fixed by the arm (not fields: an arm is its parameters, and compares, hashes and
    # pickles as them).
    nq: ClassVar[int] = 2
    x_names: ClassVar[tuple[str, ...]] = ("q1", "q2", "dq1", "dq2")
    u_names: ClassVar[tuple[str, ...]] = ("u1", "u2")
    x_units: ClassVar[tuple[str, ...]] = ("rad", "rad", "rad/s", "rad/s")
    u_units: ClassVar[tuple[str, ...]] = ("N m", "N m")
    bounds: ClassVar[Bounds] = REPORT_BOUNDS
    default_start: ClassVar[tuple[float, ...] | None] = REPORT_START
    default_target: ClassVar[tuple[float, ...] | None] = REPORT_TARGET

    @classmethod
    def build(cls, params: ArmParameters) -> TwoLinkArm:
        if not isinstance(params, ArmParameters):
            raise ConfigError(f"`params` must be ArmParameters, got {type(params).__name__}")
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_INPUTS)
        ddq = ca.SX.sym("ddq", 2)
        q, dq = x[0:2], x[2:4]
        torque = (
            ca.mtimes(mass_matrix(params, q), ddq)
            + ca.mtimes(coriolis_matrix(params, q, dq), dq)
            + gravity_vector(params, q)
        )
        return cls(
            params=params,
            f=ca.Function("f", [x, u], [state_derivative(params, x, u)], ["x", "u"], ["xdot"]),
            inverse=ca.Function("inverse_dynamics", [x, ddq], [torque], ["x", "ddq"], ["u"]),
            energy=ca.Function("energy", [x], [mechanical_energy(params, x)], ["x"], ["E"]),
            mass=ca.Function("B", [x], [mass_matrix(params, q)], ["x"], ["B"]),
            coriolis=ca.Function("C", [x], [coriolis_matrix(params, q, dq)], ["x"], ["C"]),
            gravity=ca.Function("g", [x], [gravity_vector(params, q)], ["x"], ["g"]),
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, TwoLinkArm) and other.params == self.params

    def __hash__(self) -> int:
        return hash(("TwoLinkArm", self.params))

    def __reduce__(self) -> tuple[Any, tuple[ArmParameters]]:
        return (arm_model, (self.params,))  # pickled as its parameters, rebuilt on load

    @property
    def name(self) -> str:
        return self.params.name

    @property
    def link_lengths(self) -> tuple[float, float]:
        """Lengths used to draw the arm, m (nominal 1 m when the parameters do not fix them)."""
        return self.params.link_lengths

    @property
    def nx(self) -> int:
        return N_STATES

    @property
    def nu(self) -> int:
        return N_INPUTS

    @property
    def ode(self) -> ca.Function:
        return self.f

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Numeric dx/dt for x of shape (4,) or (n, 4) and u of shape (2,) or (n, 2)."""
        return batched_call(self.f, x, u)

    def equilibrium_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """u_s = g(q) for a state at rest (dq = 0); ConfigError for a moving state."""
        state = np.asarray(finite_vector(x, N_STATES, "x"))
        if np.any(state[2:] != 0.0):
            raise ConfigError(f"the arm is at rest only with dq = 0, got dq = {state[2:].tolist()}")
        return np.asarray(self.gravity(state), dtype=float).ravel()

    def guide_expression(self, x: Any) -> Any:
        """dq1 - dq2: the report's guiding constraints bound its sign (``GuidingConstraints``)."""
        return x[2] - x[3]

    def link_points(self, q: ArrayLike) -> NDArray[np.float64]:
        """Base, elbow and tip in the arm's plane, shape (3, 2), m (q1 from the horizontal)."""
        q1, q2 = np.asarray(q, dtype=float)[:2]
        l1, l2 = self.link_lengths
        elbow = np.array([l1 * np.cos(q1), l1 * np.sin(q1)])
        tip = elbow + np.array([l2 * np.cos(q1 + q2), l2 * np.sin(q1 + q2)])
        return np.vstack([np.zeros(2), elbow, tip])


def offers_joint_order(model: Any) -> bool:
    """True for the two-link arm, whose solutions ``joint_order`` classifies."""
    return isinstance(model, TwoLinkArm)


def joint_order(result: Any) -> str:
    """Which local optimum a two-link solution is, by the criterion of the report's guiding
    constraints: ``"joint2-later"`` when joint 1 is the faster one early on (the mean of
    dq1 - dq2 over t < tf/6 is >= 0), else ``"joint2-earlier"``. ``result`` has t, x, tf."""
    early = result.t < result.t[0] + (result.tf - result.t[0]) / 6
    lead = float(np.mean(result.x[early, 2] - result.x[early, 3]))
    return "joint2-later" if lead >= 0 else "joint2-earlier"


ArmModel = TwoLinkArm
"""The former name of ``TwoLinkArm`` (kept for scripts written against robotmpc 0.1)."""


@lru_cache(maxsize=64)
def arm_model(params: ArmParameters) -> TwoLinkArm:
    """The compiled model of a parameter set (memoised: parameters are immutable)."""
    return TwoLinkArm.build(params)


def as_model(value: Any, name: str = "model") -> Any:
    """A ``Model`` from a model or ``ArmParameters`` (the two-link arm of that set)."""
    if isinstance(value, ArmParameters):
        return arm_model(value)
    if not isinstance(value, Model):
        raise ConfigError(
            f"`{name}` must be a model (TwoLinkArm, OdeModel, ...) or ArmParameters, got {type(value).__name__}"
        )
    return value


def forward_dynamics(params: ArmParameters, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """dx/dt of the arm, numeric.

    Parameters
    ----------
    params: the arm.
    x: state(s), shape (4,) or (n, 4): [q1, q2, dq1, dq2] in rad and rad/s.
    u: input(s), shape (2,) or (n, 2): joint torques in N m.

    Returns
    -------
    array of shape (4,), or (n, 4) for a batch: [dq1, dq2, ddq1, ddq2].

    A ``ConfigError`` names ``params``, ``x`` or ``u`` when one is not what it should be
    (every entry of x and u a finite number).
    """
    if not isinstance(params, ArmParameters):
        raise ConfigError(f"`params` must be ArmParameters, got {type(params).__name__}")
    for name, value in (("x", x), ("u", u)):
        if not np.all(np.isfinite(real_array(value, name))):
            raise ConfigError(f"all components of `{name}` must be finite")
    return arm_model(params).state_derivative(x, u)
