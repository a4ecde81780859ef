"""The estimator block of the closed loop (report section 3b, figure 8).

A ``Sensor`` measures the full state with additive Gaussian noise, ``y = x + v`` with
``v ~ N(0, diag(sigma^2))``. An ``Estimator`` turns the measurements into the state
estimate the controller starts its OCP from. Any model works: states have shape (nx,)
and inputs (nu,), from the model (the EKF's) or from the data (the sensor's, the
measured state's).

How the report's noise is read
------------------------------
The report's figure 12 speaks of "noise variation 0.1" and "0.2" without defining the
term (variance? standard deviation? relative?). robotmpc takes it as the standard
deviation sigma of the Gaussian noise added to every state component, in the
component's own unit: ``Sensor(noise_std=0.2)`` adds noise of sigma = 0.2 rad to q1 and
q2 and sigma = 0.2 rad/s to dq1 and dq2 of the two-link arm. This is our reading, not the
report's statement.

Estimators have explicit state: ``initial_state(y0)`` makes an ``EstimatorState`` and
``update(state, y, u_applied, h)`` returns the estimate with the next state. Nothing is
stored in the estimator object, so one estimator serves any number of runs, in any order.

- ``MeasuredState`` -- the estimate is the measurement (the report's scheme).
- ``ExtendedKalmanFilter`` -- predicts with the controller's model over the inputs applied
  since the previous sample and corrects with the measurement (H = I).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, cast, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._random import RngLike, StdSpec, as_generator, noise_std
from robotmpc._validation import MAX_TIME_S
from robotmpc._validation import finite_array as _finite_array
from robotmpc._validation import positive_number as _positive_float
from robotmpc._validation import std_vector as _std_vector
from robotmpc.errors import ConfigError
from robotmpc.models.base import Model, ModelSizes
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.two_link import as_model

__all__ = [
    "Estimator",
    "EstimatorState",
    "ExtendedKalmanFilter",
    "MeasuredState",
    "Sensor",
]

logger = logging.getLogger(__name__)


def _frozen(array: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(array, dtype=float)
    out.flags.writeable = False
    return out


def _measurement(y: ArrayLike, nx: int | None, name: str = "y") -> NDArray[np.float64]:
    """A finite measurement of shape (nx,) (any length >= 1 when nx is None)."""
    return _finite_array(y, (nx,), name)


def _applied_inputs(u_applied: ArrayLike, nu: int | None) -> NDArray[np.float64]:
    """The inputs since the previous sample, shape (m, nu) with m >= 0 (any nu when None)."""
    try:
        u = np.array(u_applied, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`u_applied` must be an array of numbers, got {u_applied!r}") from None
    if u.ndim != 2 or (nu is not None and u.shape[1] != nu):
        raise ConfigError(f"`u_applied` must have shape (m, {'nu' if nu is None else nu}), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ConfigError("all components of `u_applied` must be finite")
    return u


# -- the sensor -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sensor(StdSpec):
    """Full-state measurement ``y = x + v``, ``v ~ N(0, diag(noise_std^2))``.

    Parameters
    ----------
    noise_std:
        Standard deviation per state component, in its unit (rad, rad, rad/s, rad/s for the
        two-link arm): a scalar for every component (of any model), or one value per state
        (which fixes the state count: ``measure`` checks it); each finite and >= 0. Stored
        as given, a float or a tuple. See the module docstring for how the report's "noise
        variation" maps onto it.
    """

    noise_std: float | Sequence[float] = 0.0

    _STD_WHAT = "state"

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_std", noise_std(self.noise_std, "noise_std"))

    @property
    def _std_value(self) -> float | tuple[float, ...]:
        return cast(float | tuple[float, ...], self.noise_std)

    def std_for(self, nx: int, name: str = "noise_std") -> NDArray[np.float64]:
        """The standard deviations for nx states, shape (nx,); a ``ConfigError`` naming
        ``name`` when the sensor fixes another count."""
        return self._std_for(nx, name)

    def covariance_for(self, nx: int) -> NDArray[np.float64]:
        """The noise covariance diag(noise_std^2) for nx states, shape (nx, nx)."""
        return np.diag(self.std_for(nx) ** 2)

    def measure(self, x: ArrayLike, rng: RngLike = None) -> NDArray[np.float64]:
        """A noisy measurement of x.

        Parameters
        ----------
        x: true state, shape (nx,), or a batch of shape (n, nx); nx must match a
            ``noise_std`` of fixed length (``ConfigError`` naming ``noise_std`` otherwise).
        rng: seed (SPEC 7). In a loop pass one ``Generator``: an integer seed re-seeds,
            and repeats the same noise, on every call.

        Returns
        -------
        y of x's shape. The noise is ``noise_std * z`` with z standard normal, drawn even
        for a zero std (which then gives exactly x), so runs with different std but the
        same seed share their random numbers.
        """
        array = np.asarray(x)
        shape: tuple[int | None, ...] = (None, self.size) if array.ndim == 2 else (self.size,)
        if array.ndim in (1, 2) and self.size is not None and array.shape[-1] != self.size:
            self.std_for(array.shape[-1])  # raises, naming noise_std
        xv = _finite_array(x, shape, "x")
        generator = as_generator(rng)
        return xv + generator.standard_normal(xv.shape) * self.std_for(xv.shape[-1])


# -- estimator protocol ----------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimatorState:
    """What an estimator carries from one sample to the next (read-only arrays).

    Attributes
    ----------
    x_hat: the state estimate, shape (nx,).
    covariance: its error covariance, shape (nx, nx), or None for estimators without one.
    """

    x_hat: NDArray[np.float64]
    covariance: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        x_hat = _finite_array(self.x_hat, (None,), "x_hat")
        object.__setattr__(self, "x_hat", _frozen(x_hat))
        if self.covariance is not None:
            nx = x_hat.shape[0]
            covariance = _finite_array(self.covariance, (nx, nx), "covariance")
            object.__setattr__(self, "covariance", _frozen(covariance))


@runtime_checkable
class Estimator(Protocol):
    """The estimator contract: explicit state in, explicit state out."""

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """The state after the first measurement y0, shape (nx,)."""
        ...

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """The estimate x_hat (nx,) at a new measurement y (nx,) and the next state.

        ``u_applied`` (m, nu) are the inputs applied since the previous sample, each held
        for ``h`` seconds (m may be 0).
        """
        ...


# -- implementations --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeasuredState:
    """The estimate is the measurement itself; with a noise-free sensor, the exact state.

    It knows no model: the first measurement fixes the state count, and every later ``y``
    must have as many components (the inputs are checked for shape (m, nu) of any nu).
    """

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """EstimatorState with x_hat = y0 (nx,) and no covariance."""
        return EstimatorState(x_hat=_measurement(y0, None, "y0"))

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """x_hat = y; the inputs are checked and otherwise ignored."""
        if not isinstance(state, EstimatorState):
            raise ConfigError(f"`state` must be an EstimatorState, got {type(state).__name__}")
        yv = _measurement(y, state.x_hat.shape[0])
        _applied_inputs(u_applied, None)
        _positive_float(h, "h", maximum=MAX_TIME_S)
        return yv.copy(), EstimatorState(x_hat=yv)


@dataclass(frozen=True)
class ExtendedKalmanFilter(ModelSizes):
    """An extended Kalman filter on the controller's model, with full-state measurement.

    Predict: for each applied input u_k, ``x <- Phi(x, u_k, h)`` with ``Phi`` the
    ``integrator``'s step of the model, and ``P <- F P F' + Q h`` with ``F = dPhi/dx``
    (CasADi) and ``Q = diag(process_noise_std^2)``. Correct (H = I):
    ``K = P (P + R)^-1``, ``x <- x + K (y - x)``, and the Joseph form
    ``P <- (I - K) P (I - K)' + K R K'`` with ``R = diag(measurement_noise_std^2)``.

    Parameters
    ----------
    model:
        The controller's model (it may differ from the plant's): any ``Model``, or
        ``ArmParameters`` for the two-link arm of that set; stored as the model.
    process_noise_std:
        Model-error intensity per state, in the state's unit per sqrt(s) (rad/sqrt(s) and
        rad/s/sqrt(s) for an arm): the covariance added over an interval of h seconds is
        ``diag(process_noise_std^2) h``. A scalar or nx values, >= 0.
    measurement_noise_std:
        The sensor's noise standard deviation (the states' units), scalar or nx values, > 0.
    initial_std:
        Standard deviation of the first estimate x_hat = y0; the measurement noise's
        when None. Scalar or nx values, > 0.
    integrator:
        An explicit scheme (``ExplicitEuler``, ``Heun`` or ``RK4``, with its substeps)
        for the prediction; RK4 with 4 substeps per hold interval by default.
    """

    model: Model
    process_noise_std: float | Sequence[float]
    measurement_noise_std: float | Sequence[float]
    initial_std: float | Sequence[float] | None = None
    integrator: Integrator = field(default_factory=lambda: RK4(substeps=4))
    _transition: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        model = as_model(self.model, "model")
        object.__setattr__(self, "model", model)
        nx = model.nx
        object.__setattr__(
            self, "process_noise_std", _std_vector(self.process_noise_std, nx, "process_noise_std")
        )
        object.__setattr__(
            self,
            "measurement_noise_std",
            _std_vector(self.measurement_noise_std, nx, "measurement_noise_std", positive=True),
        )
        initial = self.measurement_noise_std if self.initial_std is None else self.initial_std
        object.__setattr__(self, "initial_std", _std_vector(initial, nx, "initial_std", positive=True))
        if not isinstance(self.integrator, Integrator):
            raise ConfigError(f"`integrator` must be an Integrator, got {type(self.integrator).__name__}")
        f = model.ode
        x = ca.SX.sym("x", nx)
        u = ca.SX.sym("u", model.nu)
        h = ca.SX.sym("h")
        step = self.integrator.interval(f, x, u, h, "ekf")
        if step.variables.numel() != 0:
            raise ConfigError(
                f"`integrator` must be an explicit scheme (ExplicitEuler, Heun, RK4), "
                f"got {type(self.integrator).__name__}"
            )
        transition = ca.Function(
            "ekf_transition",
            [x, u, h],
            [ca.densify(step.x_end), ca.densify(ca.jacobian(step.x_end, x))],
            ["x", "u", "h"],
            ["x_next", "F"],
        )
        object.__setattr__(self, "_transition", transition)

    @property
    def Q_rate(self) -> NDArray[np.float64]:
        """Process-noise covariance per second, diag(process_noise_std^2), shape (nx, nx)."""
        return np.diag(np.asarray(self.process_noise_std, dtype=float) ** 2)

    @property
    def R(self) -> NDArray[np.float64]:
        """Measurement-noise covariance, diag(measurement_noise_std^2), shape (nx, nx)."""
        return np.diag(np.asarray(self.measurement_noise_std, dtype=float) ** 2)

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """x_hat = y0 (nx,) with covariance diag(initial_std^2)."""
        yv = _measurement(y0, self.nx, "y0")
        p0 = np.diag(np.asarray(self.initial_std, dtype=float) ** 2)
        return EstimatorState(x_hat=yv, covariance=p0)

    def _check_state(self, state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if not isinstance(state, EstimatorState):
            raise ConfigError(f"`state` must be an EstimatorState, got {type(state).__name__}")
        nx = self.nx
        if state.covariance is None:
            raise ConfigError(f"`state` has no {nx}x{nx} covariance; make it with `initial_state`")
        if state.x_hat.shape != (nx,):
            raise ConfigError(f"`state` holds {state.x_hat.shape[0]} states, the model has {nx}")
        return np.array(state.x_hat, dtype=float), np.array(state.covariance, dtype=float)

    def predict(self, state: EstimatorState, u_applied: ArrayLike, h: float) -> EstimatorState:
        """The state propagated over the inputs u_applied (m, nu), each held h s."""
        x, p = self._check_state(state)
        u = _applied_inputs(u_applied, self.nu)
        step = _positive_float(h, "h", maximum=MAX_TIME_S)
        q = self.Q_rate * step
        for uk in u:
            x_next, F = self._transition(x, uk, step)
            x = np.asarray(x_next, dtype=float).ravel()
            F = np.asarray(F, dtype=float)
            p = F @ p @ F.T + q
            p = 0.5 * (p + p.T)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p))):
            logger.warning("EKF prediction is not finite (x_hat = %s)", x)
        return EstimatorState(x_hat=x, covariance=p)

    def correct(self, state: EstimatorState, y: ArrayLike) -> EstimatorState:
        """The state after the measurement y (nx,) (H = I, Joseph form)."""
        x, p = self._check_state(state)
        yv = _measurement(y, self.nx)
        r = self.R
        s = p + r
        gain = np.linalg.solve(s, p).T  # K = P S^-1, with P and S symmetric
        x = x + gain @ (yv - x)
        i_minus_k = np.eye(self.nx) - gain
        p = i_minus_k @ p @ i_minus_k.T + gain @ r @ gain.T
        p = 0.5 * (p + p.T)
        return EstimatorState(x_hat=x, covariance=p)

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """Predict over u_applied (m, nu), each held h s, then correct with y (nx,).

        Returns the estimate x_hat (nx,) and the next state.
        """
        new = self.correct(self.predict(state, u_applied, h), y)
        return np.array(new.x_hat), new
