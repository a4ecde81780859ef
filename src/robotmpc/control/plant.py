"""The "true" arm of a closed-loop simulation: SciPy integration of the CasADi model.

The plant integrates ``dx/dt = f(x, u)`` of its own model (any ``Model``, e.g. the two-link
arm of some ``ArmParameters``, which may differ from the controller's model) with
``scipy.integrate.solve_ivp``, as the report's plant used MATLAB's ``ode45`` (section 3b).
All shapes come from the model: states (nx,), inputs (nu,). How the input acts between its samples is an
``InputHold``:

- ``InputHold.ZERO_ORDER`` -- each input is held constant over its interval, as the
  optimal-control problem assumes (MATLAB's ``interp1(..., "previous")``). The plant
  restarts the integrator at every switch, so no step straddles a jump of the input.
- ``InputHold.LINEAR`` -- the input is interpolated linearly between the values at the
  interval starts (the last one held over the last interval), and the whole span is one
  integration. This is the report's wrong variant (``"linear"``, its figure 9b), kept to
  reproduce that figure; the states then drift away from the optimal-control solution.
  Its one integration runs across the kinks of u(t), where the step-size control is
  fooled: at the default tolerances of 1e-10 expect errors of about 1e-7, not 1e-10.

An optional ``TorqueDisturbance`` adds Gaussian torque noise to the input, one draw per
hold interval. Every integration has a budget of right-hand-side evaluations per hold
interval (``Plant.max_evaluations``) and ends at a non-finite state, so that an absurd
input ends the run with a message instead of running without end.

The right-hand side and its Jacobian are CasADi functions evaluated through CasADi's
``FunctionBuffer`` (no conversion per call), so the remaining cost per call is SciPy's own
Python overhead; the Jacobian lets the implicit methods (``"Radau"``, ``"BDF"``,
``"LSODA"``) run without finite differences.

What a closed loop needs of its plant is ``PlantLike``: ``simulate``. A plant with state
beyond x (``robotmpc.control.mujoco_plant.MujocoPlant``) is also a ``PlantWithRuns``: the
loop ``start``s one run of it and simulates that. A ``Plant`` has no such state: its
``start`` returns the plant itself.
"""

from __future__ import annotations

import difflib
import enum
import inspect
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import KW_ONLY, dataclass, field
from typing import Any, Protocol, cast, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import BDF, LSODA, OdeSolver, Radau, solve_ivp

from robotmpc._random import RngLike, StdSpec, as_generator, noise_std
from robotmpc._validation import MAX_TIME_S, integer_count, within_limit
from robotmpc._validation import finite_array as _finite_array
from robotmpc._validation import finite_number as _finite_float
from robotmpc._validation import positive_number as _positive_float
from robotmpc.errors import ConfigError, SolveFailedError
from robotmpc.models.base import Model, ModelSizes
from robotmpc.models.two_link import as_model

__all__ = [
    "METHOD_NAMES",
    "CompiledRK4",
    "InputHold",
    "Plant",
    "PlantLike",
    "PlantTrajectory",
    "PlantWithRuns",
    "RngLike",
    "TorqueDisturbance",
    "as_generator",
]

logger = logging.getLogger(__name__)

METHOD_NAMES = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
_IMPLICIT_SOLVERS: tuple[type[OdeSolver], ...] = (Radau, BDF, LSODA)
_RTOL_FLOOR = 100 * np.finfo(float).eps  # solve_ivp raises smaller rtol to this, with a warning
MAX_EVALUATIONS = 20_000
"""The default budget of right-hand-side evaluations per hold interval (``Plant.max_evaluations``)."""


# -- options ------------------------------------------------------------------------------------


class InputHold(enum.Enum):
    """How the plant applies a sequence of inputs between their sample times."""

    ZERO_ORDER = "previous"
    """Piecewise constant: u[k] acts on [t[k], t[k+1]) (the OCP's assumption, correct)."""
    LINEAR = "linear"
    """Linear between u[k] at t[k] and u[k+1] at t[k+1]; the report's wrong variant (Fig. 9b)."""


@dataclass(frozen=True)
class TorqueDisturbance(StdSpec):
    """Additive Gaussian torque noise on the plant input, constant over each hold interval.

    Parameters
    ----------
    std:
        Standard deviation per input in the input's unit (N m for an arm's torques): a
        scalar (every input, of any model) or one value per input (which fixes the input
        count; the ``Plant`` checks it against its model), each finite and >= 0. Stored as
        given: a float or a tuple.
    """

    std: float | Sequence[float] = 0.0

    _STD_WHAT = "input"

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", noise_std(self.std, "std"))

    @property
    def _std_value(self) -> float | tuple[float, ...]:
        return cast(float | tuple[float, ...], self.std)

    def std_for(self, nu: int, name: str = "disturbance.std") -> NDArray[np.float64]:
        """The standard deviations for a model with nu inputs, shape (nu,); a ``ConfigError``
        naming ``name`` when the record fixes another count."""
        return self._std_for(nu, name)

    def sample(self, n: int, rng: np.random.Generator, nu: int | None = None) -> NDArray[np.float64]:
        """``n`` input offsets, shape (n, nu).

        ``nu`` defaults to the count the std fixes (required for a scalar std). The draw is
        ``std * z`` with ``z`` standard normal, so a zero std gives exact zeros and runs with
        different std but the same seed share their random numbers.
        """
        count = self.size if nu is None else nu
        if count is None:
            raise ConfigError("`nu` is required to sample a scalar-std disturbance (it fits any input count)")
        return np.asarray(rng.standard_normal((n, count)) * self.std_for(count), dtype=np.float64)


# -- result ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlantTrajectory:
    """A plant simulation over n hold intervals.

    Attributes
    ----------
    t: switch grid t0 + k h, shape (n+1,), s.
    x: states at the switch grid, shape (n+1, nx); rows after a failed integration are NaN.
    t_dense: the grid refined ``samples_per_interval`` times, shape (n s + 1,), s, for plots
        (shorter after a failure).
    x_dense: states at ``t_dense``, shape (len(t_dense), nx).
    u_applied: the inputs at the interval starts as applied, disturbance included,
        shape (n, nu).
    hold: how the inputs were held between the switches.
    nfev: right-hand-side evaluations, all intervals together.
    njev: Jacobian evaluations (implicit methods only).
    success: False when an integration failed (solve_ivp status < 0, the plant's evaluation
        budget exceeded, or a non-finite state).
    message: what happened, in words.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    t_dense: NDArray[np.float64]
    x_dense: NDArray[np.float64]
    u_applied: NDArray[np.float64]
    hold: InputHold
    nfev: int
    njev: int
    success: bool
    message: str

    @property
    def x_final(self) -> NDArray[np.float64]:
        """The state at the end of the last interval, shape (nx,)."""
        return self.x[-1]

    def raise_for_status(self) -> PlantTrajectory:
        """Return self if the integration succeeded, else raise ``SolveFailedError``."""
        if self.success:
            return self
        raise SolveFailedError(self.message, status="FAILED", solver_status="solve_ivp status -1")


# -- what a loop needs of a plant -----------------------------------------------------------------


class PlantLike(Protocol):
    """What ``drive_loop`` (and so every closed loop) needs of a plant, or of one run of it:
    ``simulate``, whose ``PlantTrajectory`` gives the states ``x``, the inputs received
    ``u_applied``, ``t_dense``/``x_dense``, ``success`` and ``message``. (``nx`` and ``nu``,
    where a plant has them, are checked against the controller's by ``run_receding_horizon``.)"""

    def simulate(
        self, x0: ArrayLike, u: ArrayLike, h: float, *, t0: float, rng: RngLike = None
    ) -> PlantTrajectory:
        """Apply the inputs u (n, nu), each held over an interval of h s, from the state x0
        (nx,) at time t0 (s); ``rng`` seeds the plant's randomness (a loop passes its one
        ``Generator``)."""
        ...


@runtime_checkable
class PlantWithRuns(Protocol):
    """A plant whose state is more than x (an actuator's delay line, an elastic joint's
    rotor): ``start`` begins one run, and a loop simulates that run sample after sample, each
    call from where the last one ended. ``drive_loop`` starts a run of every plant that has
    ``start`` and simulates any other plant itself."""

    def start(self, x0: ArrayLike, rng: RngLike = None, *, t0: float = 0.0) -> PlantLike:
        """A fresh run from the state x0 (nx,) at time t0 (s); ``rng`` seeds what the run
        draws at its start (a loop passes its one ``Generator``)."""
        ...


# -- what every plant checks ---------------------------------------------------------------------


def check_disturbance(disturbance: object, nu: int) -> None:
    """A ``ConfigError`` unless ``disturbance`` is None or a ``TorqueDisturbance`` that fits nu inputs."""
    if disturbance is None:
        return
    if not isinstance(disturbance, TorqueDisturbance):
        raise ConfigError(
            f"`disturbance` must be a TorqueDisturbance or None, got {type(disturbance).__name__}"
        )
    disturbance.std_for(nu)


def start_time(t0: float) -> float:
    """A simulation's start time t0 (s), finite and within +-``MAX_TIME_S``."""
    start = _finite_float(t0, "t0")
    if abs(start) > MAX_TIME_S:
        raise ConfigError(f"`t0` must lie within +-{MAX_TIME_S:g} s, got {start:g}")
    return start


def simulate_arguments(
    plant: ModelSizes, x0: ArrayLike, u: ArrayLike, h: float, t0: float, samples_per_interval: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float, int]:
    """A ``simulate`` call's arguments, checked against the plant's sizes: x0 (nx,), u (n, nu),
    h (s, > 0), t0 (s) and the dense samples per interval (an integer >= 1)."""
    x_start = _finite_array(x0, (plant.nx,), "x0")
    u_in = _finite_array(u, (None, plant.nu), "u")
    step = _positive_float(h, "h", maximum=MAX_TIME_S)
    start = start_time(t0)
    spi = samples_per_interval
    if isinstance(spi, bool) or not isinstance(spi, (int, np.integer)) or spi < 1:
        raise ConfigError(f"`samples_per_interval` must be an integer >= 1, got {spi!r}")
    return x_start, u_in, step, start, int(spi)


# -- the plant ------------------------------------------------------------------------------------


_RK4_BLOCK = 10  # substeps per compiled call


@dataclass(frozen=True)
class CompiledRK4:
    """Fixed-step classical Runge-Kutta in compiled C, a fast alternative to solve_ivp.

    Every hold interval is cut into substeps of at most ``max_step`` s (a multiple of 10
    per output sample); ten substeps are one call of a code-generated CasADi function
    (cached on disk, ``robotmpc.ocp.codegen``). With the default 1 ms the states agree with
    RK45 at rtol = atol = 1e-10 to about 1e-9 on the report's motions (tested to 1e-8).
    Zero-order hold only.
    """

    max_step: float = 1e-3
    compile: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "max_step", _positive_float(self.max_step, "max_step"))


def _rk4_block(f: ca.Function) -> ca.Function:
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    dt = ca.SX.sym("dt")
    xk = x
    for _ in range(_RK4_BLOCK):
        k1 = f(xk, u)
        k2 = f(xk + dt / 2 * k1, u)
        k3 = f(xk + dt / 2 * k2, u)
        k4 = f(xk + dt * k3, u)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("robotmpc_plant_rk4_block", [x, u, dt], [xk], ["x", "u", "dt"], ["x_next"])


def _states(sol: Any, nx: int) -> NDArray[np.float64]:
    """solve_ivp's states at t_eval as rows, (m, nx); m = 0 when no point was reached (solve_ivp
    then returns an empty list)."""
    return np.asarray(sol.y, dtype=float).reshape(nx, -1).T


class _IntegrationStopped(Exception):
    """Raised from solve_ivp's right-hand side to end an integration (caught by the plant)."""


class _Evaluator:
    """f(x, u) and df/dx(x, u) through CasADi FunctionBuffers bound to fixed numpy arrays.

    One evaluator serves one simulation (the buffers are its private memory), so a
    ``Plant`` stays safe to use from several threads. It counts the evaluations of f and
    ends an integration (``_IntegrationStopped``) beyond its budget or at a non-finite state.
    """

    def __init__(self, rhs: ca.Function, jac: ca.Function) -> None:
        self.count = 0  # right-hand-side evaluations since ``start``
        self.budget = 0
        self.nx = nx = rhs.size1_in(0)
        self.x = np.zeros(nx)
        self.u = np.zeros(rhs.size1_in(1))
        self._xdot = np.zeros(nx)
        self._dfdx = np.zeros(nx * nx)
        # Typed Any: CasADi's stub asks for a byte size that its runtime takes from the buffer
        # (and checks against the function's input and output sizes).
        self._f_buffer: Any
        self._j_buffer: Any
        self._f_buffer, self._f_eval = rhs.buffer()
        self._j_buffer, self._j_eval = jac.buffer()
        for buffer, out in ((self._f_buffer, self._xdot), (self._j_buffer, self._dfdx)):
            buffer.set_arg(0, self.x.data)
            buffer.set_arg(1, self.u.data)
            buffer.set_res(0, out.data)

    def start(self, budget: int) -> None:
        """Count the evaluations of a new integration, at most ``budget`` of them."""
        self.count, self.budget = 0, budget

    def f(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        self.count += 1
        if self.count > self.budget:
            raise _IntegrationStopped(
                f"the integrator needed more than {self.budget} evaluations of the right-hand side "
                "(the plant's `max_evaluations`): the motion is far faster than the interval"
            )
        # A non-finite value at a trial point is the solver's to reject (it shrinks the step);
        # the budget above ends an integration that cannot get on, the interval check below
        # one whose accepted states are not finite.
        self.x[:] = x
        self._f_eval()
        return self._xdot.copy()

    def dfdx(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        self.x[:] = x
        self._j_eval()
        return self._dfdx.reshape(self.nx, self.nx).T.copy()  # CasADi is column-major


def _method_name(method: str | type[OdeSolver] | CompiledRK4) -> str:
    if isinstance(method, CompiledRK4):
        return "compiled RK4"
    return method if isinstance(method, str) else method.__name__


def _takes_jacobian(method: str | type[OdeSolver] | CompiledRK4) -> bool:
    if isinstance(method, CompiledRK4):
        return False
    if isinstance(method, str):
        return method in ("Radau", "BDF", "LSODA")
    if issubclass(method, _IMPLICIT_SOLVERS):
        return True
    return "jac" in inspect.signature(method.__init__).parameters


@dataclass(frozen=True)
class Plant(ModelSizes):
    """The simulated system: its model, integrator options, disturbance and input hold.

    Parameters
    ----------
    model:
        The true system (may differ from the controller's model): any ``Model``, or
        ``ArmParameters`` for the two-link arm of that set (``Plant(ArmParameters.benchmark())``);
        stored as the model.
    rtol, atol:
        solve_ivp's relative and absolute tolerances (absolute in the states' units).
    method:
        A solve_ivp method name (one of ``METHOD_NAMES``), an ``OdeSolver`` subclass, or
        ``CompiledRK4()`` (compiled fixed-step integration, much faster; ``rtol`` and
        ``atol`` do not apply to it). Implicit methods get the CasADi Jacobian.
    disturbance:
        Noise on the input, or None for none; a std of fixed length must have nu values.
    hold:
        How inputs act between their sample times (see ``InputHold``).
    max_evaluations:
        The budget of one hold interval (the linear hold: of all intervals together,
        ``max_evaluations`` each) in evaluations of the right-hand side by solve_ivp. An
        integration that needs more, or reaches a non-finite state, ends there: the
        trajectory says so (``success`` False), and a closed loop stops. The default is
        about 300 times what the report's runs need (at most 62 per 0.1 s interval at
        1e-10); a torque disturbance of 1e8 N m needs more than 29,000 in its first interval,
        and one of 1e12 runs without end. Not used by ``CompiledRK4`` (a fixed number of steps).
    """

    model: Model
    _: KW_ONLY
    rtol: float = 1e-10
    atol: float = 1e-10
    method: str | type[OdeSolver] | CompiledRK4 = "RK45"
    disturbance: TorqueDisturbance | None = None
    hold: InputHold = InputHold.ZERO_ORDER
    max_evaluations: int = MAX_EVALUATIONS
    _rhs: ca.Function = field(init=False, repr=False, compare=False)
    _jac: ca.Function = field(init=False, repr=False, compare=False)
    _block: ca.Function | None = field(init=False, repr=False, compare=False, default=None)
    _runs: dict[int, ca.Function] = field(init=False, repr=False, compare=False, default_factory=dict)

    def __post_init__(self) -> None:
        model = as_model(self.model, "model")
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "rtol", _positive_float(self.rtol, "rtol"))
        object.__setattr__(self, "atol", _positive_float(self.atol, "atol"))
        if self.rtol < _RTOL_FLOOR:
            raise ConfigError(f"`rtol` must be >= {_RTOL_FLOOR:.3g} (solve_ivp's floor), got {self.rtol:g}")
        if isinstance(self.method, str):
            if self.method not in METHOD_NAMES:
                close = difflib.get_close_matches(self.method, METHOD_NAMES, n=1)
                hint = f"; did you mean `{close[0]}`?" if close else ""
                raise ConfigError(
                    f"`method` must be one of {', '.join(METHOD_NAMES)} or an OdeSolver subclass, "
                    f"got `{self.method}`{hint}"
                )
        elif isinstance(self.method, CompiledRK4):
            if self.hold is not InputHold.ZERO_ORDER:
                raise ConfigError("`CompiledRK4` supports the zero-order hold only")
        elif not (isinstance(self.method, type) and issubclass(self.method, OdeSolver)):
            raise ConfigError(
                f"`method` must be a solve_ivp method name or an OdeSolver subclass, got {self.method!r}"
            )
        check_disturbance(self.disturbance, model.nu)
        if not isinstance(self.hold, InputHold):
            raise ConfigError(f"`hold` must be an InputHold, got {self.hold!r}")
        object.__setattr__(self, "max_evaluations", integer_count(self.max_evaluations, "max_evaluations"))
        f = model.ode
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        xdot = f(x, u)
        rhs = ca.Function("plant_rhs", [x, u], [ca.densify(xdot)], ["x", "u"], ["xdot"])
        jac = ca.Function("plant_jac", [x, u], [ca.densify(ca.jacobian(xdot, x))], ["x", "u"], ["dfdx"])
        object.__setattr__(self, "_rhs", rhs)
        object.__setattr__(self, "_jac", jac)
        if isinstance(self.method, CompiledRK4):
            object.__setattr__(self, "_block", _rk4_block(f))  # compiled per run length, on first use

    # -- numeric model ------------------------------------------------------------------------

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """dx/dt at state x (nx,) and input u (nu,), shape (nx,)."""
        xv = _finite_array(x, (self.nx,), "x")
        uv = _finite_array(u, (self.nu,), "u")
        return np.asarray(self._rhs(xv, uv), dtype=float).ravel()

    def jacobian(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """d(dx/dt)/dx at state x (nx,) and input u (nu,), shape (nx, nx)."""
        xv = _finite_array(x, (self.nx,), "x")
        uv = _finite_array(u, (self.nu,), "u")
        return np.asarray(self._jac(xv, uv), dtype=float)

    # -- simulation ---------------------------------------------------------------------------

    def start(self, x0: ArrayLike, rng: RngLike = None, *, t0: float = 0.0) -> Plant:
        """A closed loop's run of this plant (``PlantWithRuns``): the plant itself, whose state
        is all in x (so ``x0``, ``rng`` and ``t0`` change nothing, and nothing is drawn)."""
        return self

    def simulate(
        self,
        x0: ArrayLike,
        u: ArrayLike,
        h: float,
        *,
        t0: float = 0.0,
        rng: RngLike = None,
        samples_per_interval: int = 10,
    ) -> PlantTrajectory:
        """Apply the inputs u[k] over [t0 + k h, t0 + (k+1) h) from x0.

        Parameters
        ----------
        x0: start state, shape (nx,).
        u: inputs at the interval starts, shape (n, nu).
        h: interval length, s.
        t0: start time, s.
        rng: seed of the torque disturbance (unused without one). In a loop of calls pass
            one ``Generator``: an integer re-seeds, and repeats the same draws, every call.
        samples_per_interval: points per interval in ``t_dense``/``x_dense``.

        Returns
        -------
        PlantTrajectory; a failed integration is reported there (``success`` False), not raised.
        """
        x_start, u_in, step, start, spi = simulate_arguments(self, x0, u, h, t0, samples_per_interval)
        generator = as_generator(rng)

        n = u_in.shape[0]
        u_applied = u_in.copy()
        if self.disturbance is not None:
            u_applied = u_applied + self.disturbance.sample(n, generator, self.nu)
        t_dense = start + step * (np.arange(n * spi + 1) / spi)
        if isinstance(self.method, CompiledRK4):
            x_dense, nfev = self._integrate_compiled(self.method, x_start, u_applied, step, spi)
            finite = np.isfinite(x_dense).all(axis=1)
            compiled_message = f"integrated {n} interval(s) with compiled RK4 ({nfev} evaluations)"
            if not finite.all():
                k = (int(np.argmin(finite)) - 1) // spi
                compiled_message = (
                    f"interval {k} (t = {t_dense[k * spi]:g} s) failed: the state is no longer finite "
                    "(compiled RK4)"
                )
                logger.warning("plant integration failed: %s", compiled_message)
            return PlantTrajectory(
                t=t_dense[::spi].copy(),
                x=x_dense[::spi].copy(),
                t_dense=t_dense,
                x_dense=x_dense,
                u_applied=u_applied,
                hold=self.hold,
                nfev=nfev,
                njev=0,
                success=bool(finite.all()),
                message=compiled_message,
            )
        evaluator = _Evaluator(self._rhs, self._jac)
        if self.hold is InputHold.ZERO_ORDER:
            outcome = self._integrate_zero_order(evaluator, x_start, u_applied, t_dense, spi)
        else:
            outcome = self._integrate_linear(evaluator, x_start, u_applied, t_dense, spi, start, step)
        x_dense, nfev, njev, message = outcome
        success = message is None
        if message is None:
            message = f"integrated {n} interval(s) with {_method_name(self.method)} ({nfev} evaluations)"
        else:
            logger.warning("plant integration failed: %s", message)
        x_grid = np.full((n + 1, self.nx), np.nan)
        reached = x_dense[::spi]
        x_grid[: reached.shape[0]] = reached
        return PlantTrajectory(
            t=t_dense[::spi].copy(),
            x=x_grid,
            t_dense=t_dense[: x_dense.shape[0]].copy(),
            x_dense=x_dense,
            u_applied=u_applied,
            hold=self.hold,
            nfev=nfev,
            njev=njev,
            success=success,
            message=message,
        )

    def _run_function(self, count: int) -> ca.Function:
        """``count`` blocks of substeps in one compiled call, every block's end state out."""
        run = self._runs.get(count)
        if run is None:
            from robotmpc.ocp.codegen import compile_function

            assert self._block is not None and isinstance(self.method, CompiledRK4)
            # (From the symbolic block: a compiled one would be an external call in the code.)
            chained = self._block.mapaccum(f"robotmpc_plant_rk4_run{count}", count, 1)
            run = compile_function(chained, enabled=self.method.compile).function
            self._runs[count] = run
        return run

    def _integrate_compiled(
        self, method: CompiledRK4, x0: NDArray[np.float64], u: NDArray[np.float64], h: float, spi: int
    ) -> tuple[NDArray[np.float64], int]:
        sample = h / spi
        blocks = max(1, math.ceil(sample / (_RK4_BLOCK * method.max_step) - 1e-12))
        count = blocks * spi  # blocks per hold interval: one call each
        # One compiled function chains them all, like the intervals of one problem: bounded so.
        within_limit(count, "intervals", "h / (10 max_step)")
        run = self._run_function(count)
        nx, nu = self.nx, self.nu
        x_in = np.array(x0, dtype=float)
        u_in = np.zeros(nu * count)
        dt = np.full(count, sample / (blocks * _RK4_BLOCK))
        x_out = np.zeros(nx * count)
        buffer: Any
        buffer, evaluate = run.buffer()
        buffer.set_arg(0, x_in.data)
        buffer.set_arg(1, u_in.data)
        buffer.set_arg(2, dt.data)
        buffer.set_res(0, x_out.data)
        u_columns = u_in.reshape(count, nu)
        ends = x_out.reshape(count, nx)  # CasADi is column-major: one row per block
        n = u.shape[0]
        x_dense = np.empty((n * spi + 1, nx))
        x_dense[0] = x0
        for k in range(n):
            u_columns[:] = u[k]
            evaluate()
            x_dense[1 + k * spi : 1 + (k + 1) * spi] = ends[blocks - 1 :: blocks]
            x_in[:] = ends[-1]
        return x_dense, 4 * _RK4_BLOCK * blocks * spi * n

    def _solve(
        self,
        fun: Callable[[float, NDArray[np.float64]], NDArray[np.float64]],
        jac: Callable[[float, NDArray[np.float64]], NDArray[np.float64]],
        t_span: tuple[float, float],
        x0: NDArray[np.float64],
        t_eval: NDArray[np.float64],
    ) -> Any:
        options: dict[str, Any] = {"rtol": self.rtol, "atol": self.atol}
        if _takes_jacobian(self.method):
            options["jac"] = jac
        # Overflow inside a step (a step size shrunk towards zero, a state racing off) is
        # reported by the result, not by warnings; an implicit method's linear algebra on
        # such numbers raises ValueError, which ends the integration like the budget.
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                return solve_ivp(fun, t_span, x0, method=self.method, t_eval=t_eval, **options)
        except ValueError as exc:
            raise _IntegrationStopped(f"the integrator's step failed: {exc}") from None

    def _integrate_zero_order(
        self,
        evaluator: _Evaluator,
        x0: NDArray[np.float64],
        u: NDArray[np.float64],
        t_dense: NDArray[np.float64],
        spi: int,
    ) -> tuple[NDArray[np.float64], int, int, str | None]:
        def fun(_t: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
            return evaluator.f(x)

        def jac(_t: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
            return evaluator.dfdx(x)

        pieces = [x0[None, :]]
        nfev = njev = 0
        x = x0
        for k in range(u.shape[0]):
            evaluator.u[:] = u[k]
            t_eval = t_dense[k * spi : (k + 1) * spi + 1]
            evaluator.start(self.max_evaluations)
            try:
                sol = self._solve(fun, jac, (float(t_eval[0]), float(t_eval[-1])), x, t_eval)
            except _IntegrationStopped as stop:
                message = f"interval {k} (t = {t_eval[0]:g} s) failed: {stop}"
                return np.concatenate(pieces), nfev + evaluator.count, njev, message
            nfev += int(sol.nfev)
            njev += int(sol.njev)
            pieces.append(_states(sol, self.nx)[1:])  # t_eval[0], the start, is already in
            if sol.status < 0:
                message = f"interval {k} (t = {t_eval[0]:g} s) failed: {sol.message}"
                return np.concatenate(pieces), nfev, njev, message
            if not np.isfinite(sol.y).all():
                message = f"interval {k} (t = {t_eval[0]:g} s) failed: the state is not finite"
                return np.concatenate(pieces), nfev, njev, message
            x = sol.y[:, -1]
        return np.concatenate(pieces), nfev, njev, None

    def _integrate_linear(
        self,
        evaluator: _Evaluator,
        x0: NDArray[np.float64],
        u: NDArray[np.float64],
        t_dense: NDArray[np.float64],
        spi: int,
        t0: float,
        h: float,
    ) -> tuple[NDArray[np.float64], int, int, str | None]:
        n = u.shape[0]
        # Slopes per interval; the last interval holds its value (the report's interp1 of the
        # interval-start values has nothing to interpolate towards there).
        slopes = np.zeros_like(u)
        slopes[:-1] = u[1:] - u[:-1]

        def set_input(t: float) -> None:
            k = min(max(int((t - t0) / h), 0), n - 1)
            s = min(max((t - t0) / h - k, 0.0), 1.0)
            evaluator.u[:] = u[k] + s * slopes[k]

        def fun(t: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
            set_input(t)
            return evaluator.f(x)

        def jac(t: float, x: NDArray[np.float64]) -> NDArray[np.float64]:
            set_input(t)
            return evaluator.dfdx(x)

        evaluator.start(self.max_evaluations * n)
        try:
            sol = self._solve(fun, jac, (float(t_dense[0]), float(t_dense[-1])), x0, t_dense)
        except _IntegrationStopped as stop:
            return x0[None, :].copy(), evaluator.count, 0, f"failed after t = {t_dense[0]:g} s: {stop}"
        # The start is x0 itself; solve_ivp returns nothing at all if the first step fails.
        x_dense = np.concatenate([x0[None, :], _states(sol, self.nx)[1:]])
        if sol.status < 0:
            reached = float(t_dense[x_dense.shape[0] - 1])
            message = f"failed after t = {reached:g} s: {sol.message}"
            return x_dense, int(sol.nfev), int(sol.njev), message
        if not np.isfinite(x_dense).all():
            return x_dense, int(sol.nfev), int(sol.njev), "failed: the state is not finite"
        return x_dense, int(sol.nfev), int(sol.njev), None
