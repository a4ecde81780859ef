"""Models with parameters that a controller changes between solves without rebuilding.

A ``ParametricModel`` is a model (the ``Model`` protocol of ``robotmpc.models.base``) whose
ODE also takes a parameter vector theta: ``ode_p(x[nx], u[nu], theta[n_theta]) -> xdot``.
Its ``ode`` is ``ode_p`` at the nominal theta, so it serves wherever a model does; the
solvers of ``robotmpc.ocp`` and ``robotmpc.control`` take theta as a parameter of the NLP
(nothing is rebuilt when it changes), and the estimators of ``robotmpc.control`` can
estimate it. Which parameters, and how they enter, is a strategy (``ParameterEffect``):

- ``InputOffset``: an unknown constant torque d per input, xdot = f(x, u + d) (offset-free
  NMPC; theta = d in the inputs' units, nominal 0);
- ``TwoLinkCoefficients``: some of the two-link arm's eight coefficients (b1..g2), nominal
  the model's own (adaptive NMPC of the report's arm);
- ``TipPayload``: a point mass m (kg) at c (m, in the tip frame) carried by a ``RobotArm``,
  nominal 0 kg at the frame's origin (adaptive NMPC of a URDF arm).

One dynamics effect (``TwoLinkCoefficients`` or ``TipPayload``) and ``InputOffset`` may be
combined; theta is then [dynamics parameters, d].
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc.errors import ConfigError
from robotmpc.models.arms.dynamics import ArmDynamics
from robotmpc.models.arms.model import RobotArm, ode_and_jacobian
from robotmpc.models.base import BaseModelNames, Model, batched_call, solve_equilibrium_input
from robotmpc.models.bounds import Bounds
from robotmpc.models.two_link import PARAMETER_NAMES, TwoLinkArm, state_derivative

__all__ = [
    "InputOffset",
    "ModelParameters",
    "ParameterEffect",
    "ParametricModel",
    "TipPayload",
    "TwoLinkCoefficients",
    "model_parameters",
    "parameter_vector",
    "parametric_ode",
]

Vector = NDArray[np.float64]


@dataclass(frozen=True)
class ModelParameters:
    """Names, units, nominal values and the physically allowed range [lower, upper] of a
    model's parameters (each a tuple of n_theta entries; +-inf where unbounded)."""

    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()
    nominal: tuple[float, ...] = ()
    lower: tuple[float, ...] = ()
    upper: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        sizes = {len(self.names), len(self.units), len(self.nominal), len(self.lower), len(self.upper)}
        if len(sizes) != 1:
            raise ConfigError("model parameters need as many units, nominal values and limits as names")

    @property
    def size(self) -> int:
        return len(self.names)

    def __add__(self, other: ModelParameters) -> ModelParameters:
        return ModelParameters(
            self.names + other.names,
            self.units + other.units,
            self.nominal + other.nominal,
            self.lower + other.lower,
            self.upper + other.upper,
        )

    def vector(self, values: ArrayLike | None, name: str = "theta") -> Vector:
        """``values`` as a (n_theta,) array (None: the nominal), checked finite and in range."""
        if values is None:
            return np.array(self.nominal, dtype=float)
        theta = np.asarray(values, dtype=float).ravel()
        if theta.shape != (self.size,):
            raise ConfigError(
                f"`{name}` must have {self.size} entries ({', '.join(self.names)}), got {theta.size}"
            )
        for value, label, low, high in zip(theta, self.names, self.lower, self.upper, strict=True):
            if not (math.isfinite(value) and low <= value <= high):
                raise ConfigError(
                    f"`{name}` entry `{label}` must be finite in [{low:g}, {high:g}], got {value!r}"
                )
        return theta


@runtime_checkable
class ParameterEffect(Protocol):
    """A strategy: which parameters a model gets and how they enter its ODE."""

    def parameters(self, model: Model) -> ModelParameters:
        """The parameters this effect adds to ``model``."""

    def check(self, model: Model) -> None:
        """``ConfigError`` when the effect does not apply to ``model``."""


@dataclass(frozen=True)
class InputOffset:
    """theta = d (nu,): xdot = f(x, u + d), a constant unknown torque per input (offset-free
    NMPC; d in the inputs' units, nominal 0)."""

    def check(self, model: Model) -> None:
        return None

    def parameters(self, model: Model) -> ModelParameters:
        nu = model.nu
        return ModelParameters(
            tuple(f"d:{n}" for n in model.u_names),
            tuple(model.u_units),
            (0.0,) * nu,
            (-math.inf,) * nu,
            (math.inf,) * nu,
        )


class _DynamicsEffect(Protocol):
    def parameters(self, model: Model) -> ModelParameters: ...

    def check(self, model: Model) -> None: ...

    def xdot(self, model: Model, x: Any, u: Any, theta: Any) -> Any: ...


@dataclass(frozen=True)
class TwoLinkCoefficients:
    """theta = the named coefficients of the two-link arm (a ``TwoLinkArm``; b and c in
    kg m^2, g in N m), nominal the model's own values; the rest stay the model's."""

    names: tuple[str, ...] = ("b1", "b2")

    def __post_init__(self) -> None:
        names = tuple(self.names) if isinstance(self.names, (tuple, list)) else ()
        unknown = [n for n in names if n not in PARAMETER_NAMES]
        if not names or unknown or len(set(names)) != len(names):
            raise ConfigError(
                f"adapted two-link parameters must be distinct names of {', '.join(PARAMETER_NAMES)}, "
                f"got {self.names!r}"
            )
        object.__setattr__(self, "names", names)

    def check(self, model: Model) -> None:
        if not isinstance(model, TwoLinkArm):
            raise ConfigError(
                f"adapting {', '.join(self.names)} needs the two-link arm, got model `{model.name}`"
            )

    def parameters(self, model: Model) -> ModelParameters:
        assert isinstance(model, TwoLinkArm)
        values = model.params.as_dict()
        # b1, b2, b5 (diagonal inertias) and c1 stay positive; b3, b4 and g may have either sign.
        lower = tuple(0.0 if n in ("b1", "b2", "b5", "c1") else -math.inf for n in self.names)
        units = tuple("N m" if n.startswith("g") else "kg m^2" for n in self.names)
        return ModelParameters(
            self.names, units, tuple(values[n] for n in self.names), lower, (math.inf,) * len(self.names)
        )

    def xdot(self, model: Model, x: Any, u: Any, theta: Any) -> Any:
        assert isinstance(model, TwoLinkArm)
        values: dict[str, Any] = dict(model.params.as_dict())
        for i, n in enumerate(self.names):
            values[n] = theta[i]
        return state_derivative(SimpleNamespace(**values), x, u)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TipPayload:
    """theta = [m, cx, cy, cz]: a point mass m (kg, >= 0) at c (m, in ``frame``'s
    coordinates, default the arm's tip) carried by a ``RobotArm``; nominal ``mass`` at
    ``com``. ``com=False`` estimates the mass alone at ``com``."""

    mass: float = 0.0
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str | None = None
    estimate_com: bool = True

    def check(self, model: Model) -> None:
        if not isinstance(model, RobotArm):
            raise ConfigError(f"adapting a payload needs a URDF or MJCF arm, got model `{model.name}`")
        model.chain.frame(self.frame or model.tip)  # ConfigError for an unknown frame

    def parameters(self, model: Model) -> ModelParameters:
        if not self.estimate_com:
            return ModelParameters(("payload mass",), ("kg",), (float(self.mass),), (0.0,), (math.inf,))
        names = ("payload mass", "payload com x", "payload com y", "payload com z")
        return ModelParameters(
            names,
            ("kg", "m", "m", "m"),
            (float(self.mass), *map(float, self.com)),
            (0.0, -math.inf, -math.inf, -math.inf),
            (math.inf,) * 4,
        )

    def dynamics(self, model: RobotArm, theta: Any) -> ArmDynamics:
        """The arm's dynamics with the payload's spatial inertia in symbols theta."""
        where = model.chain.frame(self.frame or model.tip)
        mass = theta[0]
        local = theta[1:4] if self.estimate_com else ca.DM(self.com)
        rotation = ca.DM(np.array(where.placement.rotation))
        c = ca.mtimes(rotation, local) + ca.DM(np.array(where.placement.translation))
        cx = ca.skew(c)
        spatial = ca.blockcat([[mass * ca.mtimes(cx, cx.T), mass * cx], [mass * cx.T, mass * ca.SX.eye(3)]])
        return ArmDynamics(model.chain, damping=model.damping, extra_inertia={where.body: spatial})

    def xdot(self, model: Model, x: Any, u: Any, theta: Any) -> Any:
        """[dq, ddq] with the payload; the robot's own gravity compensation (of its chain
        without the payload) added to u."""
        assert isinstance(model, RobotArm)
        n = model.nq
        torque = u + model.compensation_torque(x[:n])
        return ca.vertcat(x[n:], self.dynamics(model, theta).aba(x[:n], x[n:], torque))


@dataclass(frozen=True)
class ParametricModel(BaseModelNames):
    """``base`` with parameters: ``adapted`` (a dynamics effect or None) and, with
    ``input_offset``, an input offset d; theta = [adapted parameters, d]. ``nominal``
    overrides the effects' nominal theta (None: theirs).

    A ``Model`` (names, units, bounds, tasks are ``base``'s; ``ode`` at the nominal theta)
    with ``parameters`` (``ModelParameters``), ``ode_p`` (x, u, theta) -> xdot and
    ``ode_jacobian_p`` (x, u, theta) -> (xdot, d xdot / d(x, u)).
    """

    base: Model
    adapted: TwoLinkCoefficients | TipPayload | None = None
    input_offset: bool = False
    nominal: tuple[float, ...] | None = field(default=None)

    def __post_init__(self) -> None:
        if isinstance(self.base, ParametricModel):
            raise ConfigError(
                "`base` of a ParametricModel must be a plain model, not another ParametricModel"
            )
        if self.adapted is not None and not isinstance(self.adapted, (TwoLinkCoefficients, TipPayload)):
            raise ConfigError(f"`adapted` must be TwoLinkCoefficients or TipPayload, got {self.adapted!r}")
        if not isinstance(self.input_offset, bool):
            raise ConfigError(f"`input_offset` must be true or false, got {self.input_offset!r}")
        if self.adapted is None and not self.input_offset:
            raise ConfigError("a ParametricModel needs `adapted` parameters or `input_offset`")
        if self.adapted is not None:
            self.adapted.check(self.base)
        if self.nominal is not None:
            theta = self._declared.vector(self.nominal, "nominal")
            object.__setattr__(self, "nominal", tuple(float(v) for v in theta))

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k in ("base", "adapted", "input_offset", "nominal")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def __hash__(self) -> int:
        return hash((type(self).__name__, self.base, self.adapted, self.input_offset, self.nominal))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ParametricModel) and self.__getstate__() == other.__getstate__()

    # -- parameters ------------------------------------------------------------------------
    @functools.cached_property
    def _declared(self) -> ModelParameters:
        declared = ModelParameters() if self.adapted is None else self.adapted.parameters(self.base)
        return declared + InputOffset().parameters(self.base) if self.input_offset else declared

    @property
    def parameters(self) -> ModelParameters:
        """The parameters, nominal values included (``nominal`` when given)."""
        declared = self._declared
        if self.nominal is None:
            return declared
        return ModelParameters(declared.names, declared.units, self.nominal, declared.lower, declared.upper)

    @property
    def n_theta(self) -> int:
        return self._declared.size

    @property
    def n_adapted(self) -> int:
        """How many of theta's entries are the adapted parameters (the rest is d)."""
        return self.n_theta - (self.base.nu if self.input_offset else 0)

    def with_nominal(self, theta: ArrayLike) -> ParametricModel:
        """The same model with ``theta`` as its nominal parameters."""
        return ParametricModel(
            self.base, self.adapted, self.input_offset, tuple(self._declared.vector(theta))
        )

    # -- the ODE ---------------------------------------------------------------------------
    def _symbols(self) -> tuple[Any, Any, Any]:
        return ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu), ca.SX.sym("theta", self.n_theta)

    def _torque(self, u: Any, theta: Any) -> Any:
        return u + theta[self.n_adapted :] if self.input_offset else u

    @functools.cached_property
    def ode_p(self) -> ca.Function:
        """(x[nx], u[nu], theta[n_theta]) -> xdot[nx]."""
        x, u, theta = self._symbols()
        torque = self._torque(u, theta)
        if self.adapted is None:
            xdot = self.base.ode(x, torque)
        else:
            xdot = self.adapted.xdot(self.base, x, torque, theta[: self.n_adapted])
        return ca.Function("f_p", [x, u, theta], [xdot], ["x", "u", "theta"], ["xdot"])

    @functools.cached_property
    def ode_jacobian_p(self) -> ca.Function:
        """(x, u, theta) -> (xdot (nx,), d xdot / d(x, u) (nx, nx + nu)): by the inverse
        dynamics for an arm (``RobotArm.ode_jacobian``), else by CasADi's differentiation."""
        x, u, theta = self._symbols()
        torque = self._torque(u, theta)
        if isinstance(self.base, RobotArm) and isinstance(self.adapted, TipPayload):
            dynamics = self.adapted.dynamics(self.base, theta[: self.n_adapted])
            xdot, jac = ode_and_jacobian(dynamics, x, torque, self.base.compensation_torque)
        elif isinstance(self.base, RobotArm) and self.adapted is None:
            xdot, jac = self.base.ode_jacobian(x, torque)
        else:
            xdot = self.ode_p(x, u, theta)
            jac = ca.densify(ca.jacobian(xdot, ca.vertcat(x, u)))
        names = ["x", "u", "theta"]
        return ca.Function("f_jac_p", [x, u, theta], [xdot, jac], names, ["xdot", "jac"], {"cse": True})

    @functools.cached_property
    def ode(self) -> ca.Function:
        """(x, u) -> xdot at the nominal theta."""
        x, u, _ = self._symbols()
        theta = ca.DM(self.parameters.nominal) if self.n_theta else ca.DM.zeros(0, 1)
        return ca.Function("f", [x, u], [self.ode_p(x, u, theta)], ["x", "u"], ["xdot"])

    @functools.cached_property
    def ode_jacobian(self) -> ca.Function:
        """(x, u) -> (xdot, d xdot / d(x, u)) at the nominal theta."""
        x, u, _ = self._symbols()
        theta = ca.DM(self.parameters.nominal) if self.n_theta else ca.DM.zeros(0, 1)
        xdot, jac = self.ode_jacobian_p(x, u, theta)
        return ca.Function("f_jac", [x, u], [xdot, jac], ["x", "u"], ["xdot", "jac"])

    def state_derivative_p(self, x: ArrayLike, u: ArrayLike, theta: ArrayLike) -> Vector:
        """Numeric dx/dt for x (nx,), u (nu,) and theta (n_theta,)."""
        value = self.ode_p(
            np.asarray(x, dtype=float), np.asarray(u, dtype=float), np.asarray(theta, dtype=float)
        )
        return np.asarray(value, dtype=np.float64).ravel()

    # -- the Model protocol (base's names, units, bounds and tasks) ----------------------------
    @property
    def bounds(self) -> Bounds:
        return self.base.bounds

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> Vector:
        """Numeric dx/dt at the nominal theta, x (nx,) or (n, nx), u (nu,) or (n, nu)."""
        return batched_call(self.ode, x, u)

    def equilibrium_input(self, x: ArrayLike) -> Vector:
        """The input that holds the model at rest at x at the nominal theta."""
        return solve_equilibrium_input(self.ode, np.asarray(x, dtype=float))

    def guide_expression(self, x: Any) -> Any | None:
        return self.base.guide_expression(x)

    @property
    def tip_arm(self) -> RobotArm | None:
        """The base arm when it is a ``RobotArm`` (results report its tip), else None."""
        return self.base if isinstance(self.base, RobotArm) else None


def model_parameters(model: Model) -> ModelParameters:
    """The model's parameters (none for a model that is not a ``ParametricModel``)."""
    return model.parameters if isinstance(model, ParametricModel) else ModelParameters()


def parametric_ode(model: Model) -> ca.Function:
    """(x[nx], u[nu], theta[n_theta]) -> xdot for any model (n_theta = 0 without parameters)."""
    if isinstance(model, ParametricModel):
        return model.ode_p
    x, u, theta = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu), ca.SX.sym("theta", 0)
    return ca.Function("f_p", [x, u, theta], [model.ode(x, u)], ["x", "u", "theta"], ["xdot"])


def parameter_vector(model: Model, theta: ArrayLike | None) -> Vector:
    """theta checked for ``model`` ((n_theta,); None: the nominal; () for a plain model)."""
    parameters = model_parameters(model)
    if parameters.size == 0 and theta is not None and np.asarray(theta).size:
        raise ConfigError(f"model `{model.name}` has no parameters, got theta of {np.asarray(theta).size}")
    return parameters.vector(theta)
