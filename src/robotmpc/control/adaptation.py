"""Joint estimation of the state and of model parameters: offset-free and adaptive NMPC.

The ``AugmentedKalmanFilter`` is the extended Kalman filter of
``robotmpc.control.estimators`` on the augmented state z = [x, theta], with theta the
parameters of a ``ParametricModel`` (``robotmpc.models.parametric``):

- ``ParametricModel(base, input_offset=True)``: theta = d, a torque per joint added to the
  input, xdot = f(x, u + d). Its estimate makes the NMPC offset-free: a controller that adds
  d over its horizon cancels a constant unknown torque (a load, friction, a sensor bias).
- ``ParametricModel(base, adapted=TwoLinkCoefficients(("b1", "b2")))`` or
  ``adapted=TipPayload()``: theta = chosen model parameters (adaptive NMPC). The solvers take
  theta as a parameter of the NLP, so the estimate changes at every step without a rebuild.

Both may be combined (theta = [adapted parameters, d]). theta is a random walk,
d theta/dt = w with w white noise of intensity ``parameter_std``, so the filter predicts

    d/dt [x; theta] = [f(x, u, theta); 0]

with the explicit integrator and its Jacobian with respect to [x, theta] (CasADi, built once),
and corrects with the full-state measurement y = x + v (H = [I 0], Joseph form). After each
correction theta is clipped to the parameters' physical range [lower, upper] (a payload mass
stays >= 0); the covariance is kept as it is. The estimator's state (``EstimatorState``)
carries the estimate in ``theta`` and the covariance over [x, theta]; ``theta_std`` gives the
parameters' standard deviations.

Which parameters can be estimated depends on the motion (observability): an inertia shows
only while the arm accelerates, a payload's mass through gravity and acceleration, its
centre of mass only along the directions in which the arm moves it. Along an unexcited
direction the covariance stays large and the estimate stays near its prior.

A payload of nominal 0 kg is a degenerate start: there the centre of mass has no effect,
so the first corrections attribute everything to the mass. With a very small
``measurement_noise_std`` (1e-4 on the ``twodofs`` arm) they overshoot and the filter may
settle on a wrong payload; 1e-3, or a nominal mass above 0 (``TipPayload(mass=...)``),
converged on every seeded run we tried.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import KW_ONLY, dataclass, field
from typing import cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import block_diag

from robotmpc._validation import finite_array as _finite_array
from robotmpc._validation import std_vector as _std_vector
from robotmpc.control.estimators import (
    EstimatorState,
    KalmanSteps,
    diagonal_covariance,
    explicit_transition,
)
from robotmpc.errors import ConfigError
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.parametric import ModelParameters, ParametricModel

__all__ = ["AugmentedKalmanFilter", "parameter_history", "parameter_scale"]

_FALLBACK_SCALE = {"kg": 1.0, "m": 0.1}
"""Typical magnitudes of parameters whose nominal is 0: a payload of 1 kg, an offset of 0.1 m."""
_OFFSET_SHARE = 0.1
"""An input offset's typical magnitude: this share of the input's bound (1 unit when unbounded)."""
INITIAL_SHARE = 0.5
"""The default initial standard deviation of theta, as a share of ``parameter_scale``."""
DRIFT_SHARE = 0.01
"""The default ``parameter_std`` of adapted parameters, as a share of ``parameter_scale`` per sqrt(s)."""
OFFSET_DRIFT_SHARE = 0.1
"""The default ``parameter_std`` of input offsets, as a share of ``parameter_scale`` per sqrt(s):
an offset stands for what changes along the motion (friction, an untold load's weight), so it
must follow faster than a physical parameter. Measured on the report's mismatched loop
(offset-free, 10 N m/sqrt(s)): terminal errors 1.5e-4, 1.6e-4 rad against 5.3e-3, 2.1e-3 at
1 N m/sqrt(s)."""


def parameter_scale(model: ParametricModel) -> NDArray[np.float64]:
    """The typical magnitude of each parameter of ``model``, shape (n_theta,), in its unit.

    |nominal| when the nominal is not 0; otherwise, for an input offset, 10 % of the input's
    bound max(|u_min|, |u_max|) (1 when the input is unbounded), for a mass 1 kg, for a
    length 0.1 m, and 1 for anything else. The filter's default standard deviations are
    shares of it.
    """
    parameters = model.parameters
    bounds = model.bounds
    scale = np.ones(parameters.size)
    for i, (nominal, unit) in enumerate(zip(parameters.nominal, parameters.units, strict=True)):
        if nominal != 0.0:
            scale[i] = abs(nominal)
        elif i >= model.n_adapted:
            j = i - model.n_adapted
            bound = max(abs(bounds.u_min[j]), abs(bounds.u_max[j]))
            scale[i] = _OFFSET_SHARE * bound if math.isfinite(bound) else 1.0
        else:
            scale[i] = _FALLBACK_SCALE.get(unit, 1.0)
    return scale


def _parametric_model(model: object) -> ParametricModel:
    if not isinstance(model, ParametricModel):
        name = getattr(model, "name", None)
        shown = type(model).__name__ + (f" `{name}`" if isinstance(name, str) else "")
        raise ConfigError(
            "`model` must be a ParametricModel (robotmpc.models.parametric: input_offset=True "
            "or adapted parameters), got " + shown + "; for a model without parameters use the "
            "ExtendedKalmanFilter"
        )
    return model


def _augmented_ode(model: ParametricModel) -> ca.Function:
    """(z = [x, theta], u) -> [f(x, u, theta); 0], the random walk of theta."""
    nx, n_theta = model.nx, model.n_theta
    z = ca.SX.sym("z", nx + n_theta)
    u = ca.SX.sym("u", model.nu)
    xdot = model.ode_p(z[:nx], u, z[nx:])
    zdot = ca.vertcat(xdot, ca.SX.zeros(n_theta, 1))
    return ca.Function("f_augmented", [z, u], [zdot], ["x", "u"], ["xdot"])


@dataclass(frozen=True)
class AugmentedKalmanFilter(KalmanSteps):
    """An extended Kalman filter on [x, theta], theta the parameters of a ``ParametricModel``.

    Predict: for each applied input u_k, ``z <- Phi(z, u_k, h)`` with ``Phi`` the
    ``integrator``'s step of ``d/dt [x; theta] = [f(x, u, theta); 0]``, and
    ``P <- F P F' + Q h`` with ``F = dPhi/dz`` and
    ``Q = blockdiag(diag(process_noise_std^2), diag(parameter_std^2))``. Correct with the
    full-state measurement (H = [I 0], Joseph form, ``R = diag(measurement_noise_std^2)``),
    then clip theta to the parameters' [lower, upper]. ``update`` returns x_hat (nx,) and an
    ``EstimatorState`` with ``theta`` (n_theta,) and a covariance of (nx + n_theta)^2.

    Parameters
    ----------
    model:
        The controller's ``ParametricModel`` (a plain model is refused: use the
        ``ExtendedKalmanFilter``). theta starts at its nominal parameters
        (``model.with_nominal(theta0)`` starts elsewhere).
    process_noise_std:
        Model-error intensity per state, in the state's unit per sqrt(s), as for the
        ``ExtendedKalmanFilter``: a scalar or nx values, >= 0.
    measurement_noise_std:
        The sensor's noise standard deviation (the states' units), scalar or nx values, > 0.
    parameter_std:
        The random walk's intensity per parameter, in the parameter's unit per sqrt(s)
        (kg m^2/sqrt(s) for b1, N m/sqrt(s) for an offset, kg/sqrt(s) for a mass): over T
        seconds a parameter is expected to drift by ``parameter_std * sqrt(T)``. Scalar or
        n_theta values, >= 0. How to choose it: 0 declares theta constant (the gain then
        decays like that of recursive least squares: the estimate settles, and stops
        following later changes; an early estimate made from a poor linearization can then
        stay); to follow a change of about D within T seconds take ``D / sqrt(T)``; larger
        values track faster and let more measurement noise into the estimate. None
        (default): 1 % of ``parameter_scale(model)`` per sqrt(s) for adapted parameters, which
        also lets the filter forget its first, poorly linearized corrections, and 10 % for
        input offsets (``OFFSET_DRIFT_SHARE``: 1 % of the input's bound).
    initial_std:
        Standard deviation of the first state estimate x_hat = y0 (states' units); the
        measurement noise's when None. Scalar or nx values, > 0.
    initial_parameter_std:
        Standard deviation of the nominal theta as the first estimate (the parameters'
        units): how far the truth may be from the nominal. Scalar or n_theta values, > 0.
        None (default): 50 % of ``parameter_scale(model)`` (for the two-link b1 = 180 kg m^2,
        90 kg m^2; for a payload mass of nominal 0, 0.5 kg; for a centre of mass 0.05 m;
        for an offset, 5 % of the input's bound).
    integrator:
        An explicit scheme (``ExplicitEuler``, ``Heun`` or ``RK4``, with its substeps) for the
        prediction; RK4 with 4 substeps per hold interval by default.
    """

    model: ParametricModel
    process_noise_std: float | Sequence[float]
    measurement_noise_std: float | Sequence[float]
    _: KW_ONLY
    parameter_std: float | Sequence[float] | None = None
    initial_std: float | Sequence[float] | None = None
    initial_parameter_std: float | Sequence[float] | None = None
    integrator: Integrator = field(default_factory=lambda: RK4(substeps=4))

    def __post_init__(self) -> None:
        model = _parametric_model(self.model)
        nx, n_theta = model.nx, model.n_theta
        self._set_std("process_noise_std", self.process_noise_std, nx)
        self._set_std("measurement_noise_std", self.measurement_noise_std, nx, positive=True)
        initial = self.measurement_noise_std if self.initial_std is None else self.initial_std
        self._set_std("initial_std", initial, nx, positive=True)
        scale = parameter_scale(model)
        shares = np.where(np.arange(n_theta) < model.n_adapted, DRIFT_SHARE, OFFSET_DRIFT_SHARE)
        drift = shares * scale if self.parameter_std is None else self.parameter_std
        hint = f" (one per parameter: {', '.join(model.parameters.names)})"
        self._set_std("parameter_std", drift, n_theta, hint=hint)
        spread = INITIAL_SHARE * scale if self.initial_parameter_std is None else self.initial_parameter_std
        self._set_std("initial_parameter_std", spread, n_theta, positive=True, hint=hint)
        if not isinstance(self.integrator, Integrator):
            raise ConfigError(f"`integrator` must be an Integrator, got {type(self.integrator).__name__}")
        if not self.integrator.is_explicit:
            raise ConfigError(
                f"`integrator` must be an explicit scheme (ExplicitEuler, Heun, RK4), got {self.integrator!r}"
            )

    @functools.cached_property
    def _transition(self) -> ca.Function:  # type: ignore[override]
        """The prediction's step and Jacobian, built on first use (a filter can be made, and
        its arguments checked, without the seconds a 7-joint arm's Jacobian takes)."""
        return explicit_transition(_augmented_ode(self.model), self.integrator, "augmented_ekf")

    def _set_std(
        self, name: str, value: object, length: int, *, positive: bool = False, hint: str = ""
    ) -> None:
        """Store the field ``name`` as ``length`` checked standard deviations; a bad value
        raises the ``ConfigError`` of ``std_vector`` with ``hint`` appended."""
        try:
            checked = _std_vector(value, length, name, positive=positive)
        except ConfigError as error:
            raise ConfigError(f"{error}{hint}") from None
        object.__setattr__(self, name, checked)

    # -- sizes and covariances ----------------------------------------------------------------

    @property
    def parameters(self) -> ModelParameters:
        """The estimated parameters: names, units, nominal (the first estimate) and range."""
        return self.model.parameters

    @property
    def n_theta(self) -> int:
        """The number of estimated parameters."""
        return self.model.n_theta

    @property
    def Q_rate(self) -> NDArray[np.float64]:
        """Process-noise covariance per second over [x, theta],
        blockdiag(diag(process_noise_std^2), diag(parameter_std^2)), (nx + n_theta)^2."""
        return cast(
            NDArray[np.float64],
            block_diag(
                diagonal_covariance(cast(Sequence[float], self.process_noise_std)),
                diagonal_covariance(cast(Sequence[float], self.parameter_std)),
            ),
        )

    @property
    def R(self) -> NDArray[np.float64]:
        """Measurement-noise covariance, diag(measurement_noise_std^2), shape (nx, nx)."""
        return diagonal_covariance(cast(Sequence[float], self.measurement_noise_std))

    # -- the estimator ------------------------------------------------------------------------

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """x_hat = y0 (nx,), theta = the nominal parameters (n_theta,), covariance
        blockdiag(diag(initial_std^2), diag(initial_parameter_std^2))."""
        yv = _finite_array(y0, (self.nx,), "y0")
        p0 = block_diag(
            diagonal_covariance(cast(Sequence[float], self.initial_std)),
            diagonal_covariance(cast(Sequence[float], self.initial_parameter_std)),
        )
        return EstimatorState(x_hat=yv, covariance=p0, theta=np.array(self.parameters.nominal, dtype=float))

    def _unpack(self, state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        p = self._checked_covariance(state, self.nx + self.n_theta)
        if state.theta is None or state.theta.shape != (self.n_theta,):
            held = "no theta" if state.theta is None else f"{state.theta.shape[0]} parameters"
            raise ConfigError(
                f"`state` holds {held}, the model has {self.n_theta} ({', '.join(self.parameters.names)}); "
                "make it with `initial_state`"
            )
        return np.concatenate([state.x_hat, state.theta]), p

    def _pack(self, z: NDArray[np.float64], p: NDArray[np.float64]) -> EstimatorState:
        parameters = self.parameters
        theta = np.clip(z[self.nx :], parameters.lower, parameters.upper)
        return EstimatorState(x_hat=z[: self.nx], covariance=p, theta=theta)


def parameter_history(states: Sequence[EstimatorState]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The parameter estimates and their standard deviations over a run, each (K, n_theta),
    from K estimator states that hold ``theta`` and a covariance (e.g. for
    ``robotmpc.reports.estimate_figures.plot_parameter_estimates``)."""
    if not states:
        raise ConfigError("`states` must hold at least one EstimatorState")
    thetas, stds = [], []
    for k, state in enumerate(states):
        std = state.theta_std if isinstance(state, EstimatorState) else None
        if std is None or state.theta is None:
            raise ConfigError(f"`states[{k}]` holds no parameter estimate with a covariance")
        thetas.append(state.theta)
        stds.append(std)
    if len({theta.shape for theta in thetas}) != 1:
        raise ConfigError("`states` hold parameter vectors of different lengths")
    return np.array(thetas), np.array(stds)
