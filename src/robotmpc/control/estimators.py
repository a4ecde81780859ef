"""The estimator block of the closed loop (report section 3b, figure 8).

A ``Sensor`` measures the full state with additive Gaussian noise, ``y = x + v`` with
``v ~ N(0, diag(sigma^2))``. An ``Estimator`` turns the measurements into the state
estimate the controller starts its OCP from.

How the report's noise is read
------------------------------
The report's figure 12 speaks of "noise variation 0.1" and "0.2" without defining the
term (variance? standard deviation? relative?). robotmpc takes it as the standard
deviation sigma of the Gaussian noise added to every state component, in the
component's own unit: ``Sensor(noise_std=0.2)`` adds noise of sigma = 0.2 rad to q1 and
q2 and sigma = 0.2 rad/s to dq1 and dq2. This is our reading, not the report's statement.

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
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotmpc._validation import finite_array as _finite_array
from robotmpc._validation import positive_number as _positive_float
from robotmpc._validation import std_vector as _std_vector
from robotmpc.control.plant import RngLike, as_generator
from robotmpc.errors import ConfigError
from robotmpc.models.integrators import RK4, Integrator
from robotmpc.models.two_link import N_INPUTS, N_STATES, ArmParameters, arm_model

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


def _measurement(y: ArrayLike, name: str = "y") -> NDArray[np.float64]:
    return _finite_array(y, (N_STATES,), name)


def _applied_inputs(u_applied: ArrayLike) -> NDArray[np.float64]:
    """The inputs since the previous sample, shape (m, 2) with m >= 0."""
    try:
        u = np.array(u_applied, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"`u_applied` must be an array of numbers, got {u_applied!r}") from None
    if u.ndim != 2 or u.shape[1] != N_INPUTS:
        raise ConfigError(f"`u_applied` must have shape (m, 2), got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ConfigError("all components of `u_applied` must be finite")
    return u


# -- the sensor -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sensor:
    """Full-state measurement ``y = x + v``, ``v ~ N(0, diag(noise_std^2))``.

    Parameters
    ----------
    noise_std:
        Standard deviation per state component (rad, rad, rad/s, rad/s): a scalar for
        all four, or four values; each finite and >= 0. See the module docstring for how
        the report's "noise variation" maps onto it.
    """

    noise_std: float | Sequence[float] = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "noise_std", _std_vector(self.noise_std, N_STATES, "noise_std"))

    @property
    def std_vector(self) -> NDArray[np.float64]:
        """The standard deviations, shape (4,)."""
        return np.asarray(self.noise_std, dtype=float)

    @property
    def covariance(self) -> NDArray[np.float64]:
        """The noise covariance diag(noise_std^2), shape (4, 4)."""
        return np.diag(self.std_vector**2)

    def measure(self, x: ArrayLike, rng: RngLike = None) -> NDArray[np.float64]:
        """A noisy measurement of x.

        Parameters
        ----------
        x: true state, shape (4,), or a batch of shape (n, 4); rad and rad/s.
        rng: seed (SPEC 7). In a loop pass one ``Generator``: an integer seed re-seeds,
            and repeats the same noise, on every call.

        Returns
        -------
        y of x's shape. The noise is ``noise_std * z`` with z standard normal, drawn even
        for a zero std (which then gives exactly x), so runs with different std but the
        same seed share their random numbers.
        """
        array = np.asarray(x)
        shape: tuple[int | None, ...] = (None, N_STATES) if array.ndim == 2 else (N_STATES,)
        xv = _finite_array(x, shape, "x")
        generator = as_generator(rng)
        return xv + generator.standard_normal(xv.shape) * self.std_vector


# -- estimator protocol ----------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimatorState:
    """What an estimator carries from one sample to the next (read-only arrays).

    Attributes
    ----------
    x_hat: the state estimate, shape (4,), rad and rad/s.
    covariance: its error covariance, shape (4, 4), or None for estimators without one.
    """

    x_hat: NDArray[np.float64]
    covariance: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_hat", _frozen(_finite_array(self.x_hat, (N_STATES,), "x_hat")))
        if self.covariance is not None:
            covariance = _finite_array(self.covariance, (N_STATES, N_STATES), "covariance")
            object.__setattr__(self, "covariance", _frozen(covariance))


@runtime_checkable
class Estimator(Protocol):
    """The estimator contract: explicit state in, explicit state out."""

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """The state after the first measurement y0, shape (4,)."""
        ...

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """The estimate x_hat (4,) at a new measurement y (4,) and the next state.

        ``u_applied`` (m, 2), N m, are the inputs applied since the previous sample, each
        held for ``h`` seconds (m may be 0).
        """
        ...


# -- implementations --------------------------------------------------------------------------------


@dataclass(frozen=True)
class MeasuredState:
    """The estimate is the measurement itself; with a noise-free sensor, the exact state."""

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """EstimatorState with x_hat = y0 (4,) and no covariance."""
        return EstimatorState(x_hat=_measurement(y0, "y0"))

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """x_hat = y; the inputs are checked and otherwise ignored."""
        if not isinstance(state, EstimatorState):
            raise ConfigError(f"`state` must be an EstimatorState, got {type(state).__name__}")
        yv = _measurement(y)
        _applied_inputs(u_applied)
        _positive_float(h, "h")
        return yv.copy(), EstimatorState(x_hat=yv)


@dataclass(frozen=True)
class ExtendedKalmanFilter:
    """An extended Kalman filter on the controller's model, with full-state measurement.

    Predict: for each applied input u_k, ``x <- Phi(x, u_k, h)`` with ``Phi`` the
    ``integrator``'s step of the model, and ``P <- F P F' + Q h`` with ``F = dPhi/dx``
    (CasADi) and ``Q = diag(process_noise_std^2)``. Correct (H = I):
    ``K = P (P + R)^-1``, ``x <- x + K (y - x)``, and the Joseph form
    ``P <- (I - K) P (I - K)' + K R K'`` with ``R = diag(measurement_noise_std^2)``.

    Parameters
    ----------
    params:
        The controller's model of the arm (it may differ from the plant's).
    process_noise_std:
        Model-error intensity per state, rad/sqrt(s) and rad/s/sqrt(s): the covariance
        added over an interval of h seconds is ``diag(process_noise_std^2) h``. A scalar
        or four values, >= 0.
    measurement_noise_std:
        The sensor's noise standard deviation (rad, rad/s), scalar or four values, > 0.
    initial_std:
        Standard deviation of the first estimate x_hat = y0; the measurement noise's
        when None. Scalar or four values, > 0.
    integrator:
        An explicit scheme (``ExplicitEuler``, ``Heun`` or ``RK4``, with its substeps)
        for the prediction; RK4 with 4 substeps per hold interval by default.
    """

    params: ArmParameters
    process_noise_std: float | Sequence[float]
    measurement_noise_std: float | Sequence[float]
    initial_std: float | Sequence[float] | None = None
    integrator: Integrator = field(default_factory=lambda: RK4(substeps=4))
    _transition: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.params, ArmParameters):
            raise ConfigError(f"`params` must be ArmParameters, got {type(self.params).__name__}")
        object.__setattr__(
            self, "process_noise_std", _std_vector(self.process_noise_std, N_STATES, "process_noise_std")
        )
        object.__setattr__(
            self,
            "measurement_noise_std",
            _std_vector(self.measurement_noise_std, N_STATES, "measurement_noise_std", positive=True),
        )
        initial = self.measurement_noise_std if self.initial_std is None else self.initial_std
        object.__setattr__(self, "initial_std", _std_vector(initial, N_STATES, "initial_std", positive=True))
        if not isinstance(self.integrator, Integrator):
            raise ConfigError(f"`integrator` must be an Integrator, got {type(self.integrator).__name__}")
        f = arm_model(self.params).f
        x = ca.SX.sym("x", N_STATES)
        u = ca.SX.sym("u", N_INPUTS)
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
        """Process-noise covariance per second, diag(process_noise_std^2), shape (4, 4)."""
        return np.diag(np.asarray(self.process_noise_std, dtype=float) ** 2)

    @property
    def R(self) -> NDArray[np.float64]:
        """Measurement-noise covariance, diag(measurement_noise_std^2), shape (4, 4)."""
        return np.diag(np.asarray(self.measurement_noise_std, dtype=float) ** 2)

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """x_hat = y0 (4,) with covariance diag(initial_std^2)."""
        yv = _measurement(y0, "y0")
        p0 = np.diag(np.asarray(self.initial_std, dtype=float) ** 2)
        return EstimatorState(x_hat=yv, covariance=p0)

    def _check_state(self, state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if not isinstance(state, EstimatorState):
            raise ConfigError(f"`state` must be an EstimatorState, got {type(state).__name__}")
        if state.covariance is None:
            raise ConfigError("`state` has no 4x4 covariance; make it with `initial_state`")
        return np.array(state.x_hat, dtype=float), np.array(state.covariance, dtype=float)

    def predict(self, state: EstimatorState, u_applied: ArrayLike, h: float) -> EstimatorState:
        """The state propagated over the inputs u_applied (m, 2), N m, each held h s."""
        x, p = self._check_state(state)
        u = _applied_inputs(u_applied)
        step = _positive_float(h, "h")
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
        """The state after the measurement y (4,), rad and rad/s (H = I, Joseph form)."""
        x, p = self._check_state(state)
        yv = _measurement(y)
        r = self.R
        s = p + r
        gain = np.linalg.solve(s, p).T  # K = P S^-1, with P and S symmetric
        x = x + gain @ (yv - x)
        i_minus_k = np.eye(N_STATES) - gain
        p = i_minus_k @ p @ i_minus_k.T + gain @ r @ gain.T
        p = 0.5 * (p + p.T)
        return EstimatorState(x_hat=x, covariance=p)

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """Predict over u_applied (m, 2), each held h s, then correct with y (4,).

        Returns the estimate x_hat (4,) and the next state.
        """
        new = self.correct(self.predict(state, u_applied, h), y)
        return np.array(new.x_hat), new
