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
- ``robotmpc.control.adaptation.AugmentedKalmanFilter`` -- the same on [x, theta], theta
  the parameters of a ``ParametricModel`` (an input offset, inertias, a payload); its states
  carry ``theta`` and a covariance over [x, theta].

Both filters are ``KalmanSteps``: ``explicit_transition`` (one hold interval and its
Jacobian, CasADi), ``propagate`` (the prediction) and ``joseph_correction`` (H = [I 0]).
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
    covariance: its error covariance, or None for estimators without one: shape (nx, nx),
        or (nx + n_theta, nx + n_theta) over [x, theta] when the state holds ``theta``.
    theta: the estimate of the model's parameters (``robotmpc.models.parametric``),
        shape (n_theta,), in the parameters' units; None for estimators of x alone. A
        closed loop passes it to a controller on a ``ParametricModel``.
    """

    x_hat: NDArray[np.float64]
    covariance: NDArray[np.float64] | None = None
    theta: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        x_hat = _finite_array(self.x_hat, (None,), "x_hat")
        object.__setattr__(self, "x_hat", _frozen(x_hat))
        size = x_hat.shape[0]
        if self.theta is not None:
            theta = _finite_array(self.theta, (None,), "theta")
            object.__setattr__(self, "theta", _frozen(theta))
            size += theta.shape[0]
        if self.covariance is not None:
            covariance = _finite_array(self.covariance, (size, size), "covariance")
            object.__setattr__(self, "covariance", _frozen(covariance))

    @property
    def n_theta(self) -> int:
        """The number of estimated parameters (0 without ``theta``)."""
        return 0 if self.theta is None else int(self.theta.shape[0])

    @property
    def x_std(self) -> NDArray[np.float64] | None:
        """The standard deviations of x_hat, sqrt(diag P_xx), shape (nx,); None without a covariance."""
        if self.covariance is None:
            return None
        nx = self.x_hat.shape[0]
        return np.sqrt(np.clip(np.diag(self.covariance)[:nx], 0.0, None))

    @property
    def theta_std(self) -> NDArray[np.float64] | None:
        """The standard deviations of theta, sqrt(diag P_theta theta), shape (n_theta,), in the
        parameters' units; None without ``theta`` or a covariance."""
        if self.covariance is None or self.theta is None:
            return None
        nx = self.x_hat.shape[0]
        return np.sqrt(np.clip(np.diag(self.covariance)[nx:], 0.0, None))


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


def explicit_transition(f: ca.Function, integrator: Integrator, tag: str) -> ca.Function:
    """One hold interval of ``dz/dt = f(z, u)`` by an explicit ``integrator``.

    Returns the CasADi function (z (nz,), u (nu,), h s) -> (z_next (nz,), F = dz_next/dz
    (nz, nz)), built once; a ``ConfigError`` naming ``integrator`` when it is not an
    ``Integrator`` or not explicit. ``tag`` names the function (``"<tag>_transition"``).
    """
    if not isinstance(integrator, Integrator):
        raise ConfigError(f"`integrator` must be an Integrator, got {type(integrator).__name__}")
    z = ca.SX.sym("z", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    h = ca.SX.sym("h")
    step = integrator.interval(f, z, u, h, tag)
    if step.variables.numel() != 0:
        raise ConfigError(
            f"`integrator` must be an explicit scheme (ExplicitEuler, Heun, RK4), "
            f"got {type(integrator).__name__}"
        )
    return ca.Function(
        f"{tag}_transition",
        [z, u, h],
        [ca.densify(step.x_end), ca.densify(ca.jacobian(step.x_end, z))],
        ["x", "u", "h"],
        ["x_next", "F"],
    )


def propagate(
    transition: ca.Function,
    z: NDArray[np.float64],
    p: NDArray[np.float64],
    u: NDArray[np.float64],
    h: float,
    q_rate: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The EKF prediction of z (nz,) and its covariance p (nz, nz) over the inputs u (m, nu),
    each held h s: ``z <- Phi(z, u_k, h)``, ``P <- F P F' + q_rate h`` per input."""
    q = q_rate * h
    for uk in u:
        z_next, F = transition(z, uk, h)
        z = np.asarray(z_next, dtype=float).ravel()
        F = np.asarray(F, dtype=float)
        p = F @ p @ F.T + q
        p = 0.5 * (p + p.T)
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p))):
        logger.warning("Kalman prediction is not finite (estimate = %s)", z)
    return z, p


def joseph_correction(
    z: NDArray[np.float64], p: NDArray[np.float64], y: NDArray[np.float64], r: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Kalman correction of z (nz,), p (nz, nz) by a measurement y (m,) of z's first m
    components (H = [I 0]) with noise covariance r (m, m), the covariance in Joseph form:
    ``K = P H' (H P H' + R)^-1``, ``z <- z + K (y - H z)``,
    ``P <- (I - K H) P (I - K H)' + K R K'``."""
    m = y.shape[0]
    s = p[:m, :m] + r
    gain = np.linalg.solve(s, p[:m, :]).T  # K = P H' S^-1, with P and S symmetric
    z = z + gain @ (y - z[:m])
    i_minus_kh = np.eye(z.shape[0])
    i_minus_kh[:, :m] -= gain
    p = i_minus_kh @ p @ i_minus_kh.T + gain @ r @ gain.T
    p = 0.5 * (p + p.T)
    return z, p


class KalmanSteps(ModelSizes):
    """Predict, correct and update of an extended Kalman filter whose state z holds the
    model's state x first (measured in full, H = [I 0]) and possibly more (parameters).

    A filter gives ``_transition`` (``explicit_transition``), ``Q_rate`` (over z, per second),
    ``R`` (over x), and ``_unpack``/``_pack`` between an ``EstimatorState`` and (z, P).
    """

    _transition: ca.Function

    @property
    def Q_rate(self) -> NDArray[np.float64]:
        """Process-noise covariance per second over z, shape (nz, nz)."""
        raise NotImplementedError

    @property
    def R(self) -> NDArray[np.float64]:
        """Measurement-noise covariance over x, shape (nx, nx)."""
        raise NotImplementedError

    def _unpack(self, state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        raise NotImplementedError

    def _pack(self, z: NDArray[np.float64], p: NDArray[np.float64]) -> EstimatorState:
        raise NotImplementedError

    def _checked_covariance(self, state: EstimatorState, size: int) -> NDArray[np.float64]:
        if not isinstance(state, EstimatorState):
            raise ConfigError(f"`state` must be an EstimatorState, got {type(state).__name__}")
        if state.covariance is None:
            raise ConfigError(f"`state` has no {size}x{size} covariance; make it with `initial_state`")
        if state.x_hat.shape != (self.nx,):
            raise ConfigError(f"`state` holds {state.x_hat.shape[0]} states, the model has {self.nx}")
        return np.array(state.covariance, dtype=float)

    def predict(self, state: EstimatorState, u_applied: ArrayLike, h: float) -> EstimatorState:
        """The state propagated over the inputs u_applied (m, nu), each held h s."""
        z, p = self._unpack(state)
        u = _applied_inputs(u_applied, self.nu)
        step = _positive_float(h, "h", maximum=MAX_TIME_S)
        return self._pack(*propagate(self._transition, z, p, u, step, self.Q_rate))

    def correct(self, state: EstimatorState, y: ArrayLike) -> EstimatorState:
        """The state after the measurement y (nx,) (H = [I 0], Joseph form)."""
        z, p = self._unpack(state)
        yv = _measurement(y, self.nx)
        return self._pack(*joseph_correction(z, p, yv, self.R))

    def update(
        self, state: EstimatorState, y: ArrayLike, u_applied: ArrayLike, h: float
    ) -> tuple[NDArray[np.float64], EstimatorState]:
        """Predict over u_applied (m, nu), each held h s, then correct with y (nx,).

        Returns the estimate x_hat (nx,) and the next state.
        """
        new = self.correct(self.predict(state, u_applied, h), y)
        return np.array(new.x_hat), new


def diagonal_covariance(std: ArrayLike) -> NDArray[np.float64]:
    """diag(std^2) for standard deviations std (n,), shape (n, n)."""
    return np.diag(np.asarray(std, dtype=float) ** 2)


@dataclass(frozen=True)
class ExtendedKalmanFilter(KalmanSteps):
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
        object.__setattr__(self, "_transition", explicit_transition(model.ode, self.integrator, "ekf"))

    @property
    def Q_rate(self) -> NDArray[np.float64]:
        """Process-noise covariance per second, diag(process_noise_std^2), shape (nx, nx)."""
        return diagonal_covariance(cast(Sequence[float], self.process_noise_std))

    @property
    def R(self) -> NDArray[np.float64]:
        """Measurement-noise covariance, diag(measurement_noise_std^2), shape (nx, nx)."""
        return diagonal_covariance(cast(Sequence[float], self.measurement_noise_std))

    def initial_state(self, y0: ArrayLike) -> EstimatorState:
        """x_hat = y0 (nx,) with covariance diag(initial_std^2)."""
        yv = _measurement(y0, self.nx, "y0")
        return EstimatorState(
            x_hat=yv, covariance=diagonal_covariance(cast(Sequence[float], self.initial_std))
        )

    def _unpack(self, state: EstimatorState) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        p = self._checked_covariance(state, self.nx)
        if state.theta is not None:
            raise ConfigError(
                "`state` holds parameters theta; this filter estimates x alone (use the "
                "AugmentedKalmanFilter of robotmpc.control.adaptation)"
            )
        return np.array(state.x_hat, dtype=float), p

    def _pack(self, z: NDArray[np.float64], p: NDArray[np.float64]) -> EstimatorState:
        return EstimatorState(x_hat=z, covariance=p)
