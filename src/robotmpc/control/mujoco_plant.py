"""The closed loop's plant simulated by MuJoCo, with the report's Table 1 effects.

``MujocoPlant(model, effects=PlantEffects(...))`` is a drop-in for ``Plant`` in
``simulate_closed_loop``, ``run_receding_horizon`` and ``drive_loop``: the same
``simulate(x0, u, h, *, t0, rng, samples_per_interval)`` returning a ``PlantTrajectory`` (a
``MujocoTrajectory``, which also keeps every plant step's torques and forces), and
``start``, a run for a loop (``robotmpc.control.plant.PlantWithRuns``). The model is

- a ``RobotArm`` (any URDF or MJCF arm robotmpc loads): its ``Chain`` is written as MJCF by
  ``robotmpc.models.arms.mjcf_writer`` at full float precision, so MuJoCo simulates the very
  bodies robotmpc's own dynamics use (locked joints are already merged into the chain; the
  arm's viscous damping is included when the arm includes it, ``RobotArm(damping=True)``);
- or a rigid two-link arm, ``ArmParameters.from_physical(...)`` (or its ``TwoLinkArm``):
  two hinges in a vertical plane, q1 from the horizontal (``rigid_two_link_chain``). The
  benchmark's eight-parameter set is not a rigid body and has no MuJoCo model: it stays on
  ``Plant`` (a ``ConfigError`` says so).

The MuJoCo model's joints are looked up by the arm's joint names (asserted), so the state
is ``x = [q, dq]`` in the arm's joint order and the input the arm's joint torques.

Stepping: each hold interval h is cut into m equal plant steps of at most ``timestep`` (1 ms
by default; m a multiple of ``samples_per_interval``), and every step is one ``mj_step``.
The integrator is MuJoCo's ``RK4`` by default: the arm has no contacts and (without
friction) smooth dynamics, where fourth order pays. On the report's 3 s rest-to-rest motion
(a physical two-link arm) RK4 at 1 ms is within 3e-9 of DOP853 at rtol = atol = 1e-13, and
within 5e-8 of ``Plant``'s default RK45 at 1e-10 (whose own error that is). MuJoCo's
``implicitfast`` is first order (semi-implicit Euler): on the same motion it ends up 3 rad
away at 1 ms; it is offered (``MujocoIntegrator.IMPLICIT``) for stiff damping only.
Joint-limit constraints are off unless ``joint_limits=True``.

The torque path of one plant step: the commanded input (plus ``disturbance``, as ``Plant``
draws it, once per hold interval) -> ``delay`` (k steps) -> ``lag`` (first order, averaged
exactly over the step) -> ``torque`` (gain 1 + error, plus white noise) -> the joints (the
motor rotors with ``elasticity``); ``wind`` adds a random torque on the link joints;
``load`` and ``impact`` a force at the tip point (``xfrc_applied`` on a massless body
welded there). ``payload`` changes the tip body, ``friction`` the joints' ``damping`` and
``frictionloss``. ``sensor`` is not the plant's: pass ``effects.sensor_for(model.nq)`` as
the loop's ``sensor``.

Hidden state. An elastic joint's rotor, the delay line, the lag, the wind and the random
load carry state that x = [q, dq] does not hold, so a loop runs the plant through one
``MujocoRun``: ``plant.start(x0, rng, t0=)`` begins it (rotors at the static spring
deflection g(q) / K, the wind drawn from its stationary distribution, the random load
drawn; the delay line and the lag fill with the first command), and each
``run.simulate(x, u, h, t0=)`` goes on from where the last call ended, which x and t0
must be (``ConfigError`` otherwise). ``drive_loop`` does this by itself. A plain
``plant.simulate`` is a fresh run of its own. Randomness comes only from ``rng``.
"""

from __future__ import annotations

import copy
import enum
import itertools
import logging
import math
import threading
from dataclasses import KW_ONLY, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

from robotmpc._random import RngLike, as_generator
from robotmpc._validation import finite_array as _finite_array
from robotmpc._validation import positive_number as _positive_float
from robotmpc._validation import within_limit
from robotmpc.control.effects import PlantEffects, per_joint
from robotmpc.control.plant import (
    InputHold,
    PlantTrajectory,
    TorqueDisturbance,
    check_disturbance,
    simulate_arguments,
    start_time,
)
from robotmpc.errors import ConfigError
from robotmpc.models.arms.chain import BodyInertia, Chain
from robotmpc.models.arms.mjcf_writer import (
    TIP_BODY,
    MjcfOptions,
    SeriesElasticJoint,
    chain_mjcf,
    motor_joint_name,
    rigid_two_link_chain,
)
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model, ModelSizes
from robotmpc.models.two_link import ArmParameters, TwoLinkArm, as_model

__all__ = ["MujocoIntegrator", "MujocoPlant", "MujocoRun", "MujocoTrajectory"]

logger = logging.getLogger(__name__)

_RK4_STIFFNESS_LIMIT = 2.0  # largest sqrt(K / B) * timestep accepted (RK4 is stable below 2.8)


class MujocoIntegrator(enum.Enum):
    """MuJoCo's integrator (``mjOption.integrator``)."""

    RK4 = "RK4"
    """Classical fourth-order Runge-Kutta: the default (accurate for smooth arm dynamics)."""
    IMPLICIT = "implicitfast"
    """Semi-implicit Euler with implicit damping: first order, for stiff damping only."""


@dataclass(frozen=True)
class MujocoTrajectory(PlantTrajectory):
    """A ``PlantTrajectory`` with what acted at each of the call's M plant steps.

    Attributes (beyond ``PlantTrajectory``'s)
    ----------
    t_steps: the start of every plant step, shape (M,), s.
    u_steps: the torque the actuators applied over each step (delay, lag, gain error and
        noise included), shape (M, nu), N m; ``u_applied`` holds its mean per hold interval.
    wind_steps: the random joint torque of each step, shape (M, nu), N m (zeros without wind).
    tip_force_steps: the force at the tip over each step (load and impact), shape (M, 3), N,
        base frame.
    """

    t_steps: NDArray[np.float64]
    u_steps: NDArray[np.float64]
    wind_steps: NDArray[np.float64]
    tip_force_steps: NDArray[np.float64]


@dataclass(frozen=True)
class _Layout:
    """Where the arm lives in MuJoCo's vectors (indices into qpos, qvel/qfrc)."""

    qpos: NDArray[np.intp]  # the arm's joints, in its order
    qvel: NDArray[np.intp]
    drive: NDArray[np.intp]  # the dofs the actuators drive: the rotor's for an elastic joint
    elastic: NDArray[np.intp]  # positions (in the arm's order) of the elastic joints
    motor_qpos: NDArray[np.intp]
    motor_qvel: NDArray[np.intp]
    stiffness: NDArray[np.float64]  # of the elastic joints
    tip_body: int


class _Run:
    """One simulated run's state between calls: MuJoCo's data and the effects' memories."""

    def __init__(self, data: Any) -> None:
        self.data = data
        self.delay: NDArray[np.float64] | None = None  # (k, nu): the commands still on their way
        self.lag: NDArray[np.float64] | None = None  # (nu,): the lagged torque
        self.wind: NDArray[np.float64] | None = None  # (nu,): the wind torque
        self.load = np.zeros(3)  # the random part of the tip load, N
        self.load_next = math.inf  # when it is drawn again, s
        self.warnings = 0


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError:
        raise ConfigError("the MuJoCo plant needs the mujoco package: pip install 'robotmpc[arms]'") from None
    return mujoco


def _make_plant(model: Model, options: dict[str, Any]) -> MujocoPlant:
    return MujocoPlant(model, **options)


@dataclass(frozen=True)
class MujocoPlant(ModelSizes):
    """The true arm simulated by MuJoCo (see the module docstring).

    Parameters
    ----------
    model:
        A ``RobotArm``, or a rigid two-link arm as ``ArmParameters`` (``from_physical``) or
        its ``TwoLinkArm``; stored as the model (``TwoLinkArm`` for parameters).
    effects:
        The Table 1 effects, all off by default.
    timestep:
        The longest plant step, s (> 0, at most 0.1); a hold interval h is cut into equal
        steps of at most this.
    integrator:
        ``MujocoIntegrator.RK4`` (default) or ``MujocoIntegrator.IMPLICIT``.
    joint_limits:
        Enforce the arm's position limits as MuJoCo constraints (default off).
    disturbance:
        Gaussian noise on the commanded input, one draw per hold interval, as ``Plant`` has it.
    hold:
        ``InputHold.ZERO_ORDER`` only (the torques of the optimal-control problem).

    Attributes
    ----------
    chain: the simulated chain (the payload included); ``model`` stays the nominal arm.
    xml: its MJCF text, as MuJoCo compiled it (``mj_model`` a copy of the compiled model).
    """

    model: Model
    _: KW_ONLY
    effects: PlantEffects = field(default_factory=PlantEffects)
    timestep: float = 1e-3
    integrator: MujocoIntegrator = MujocoIntegrator.RK4
    joint_limits: bool = False
    disturbance: TorqueDisturbance | None = None
    hold: InputHold = InputHold.ZERO_ORDER
    chain: Chain = field(init=False, repr=False, compare=False)
    xml: str = field(init=False, repr=False, compare=False)
    _mj: Any = field(init=False, repr=False, compare=False)
    _layout: _Layout = field(init=False, repr=False, compare=False)
    _models: dict[float, Any] = field(init=False, repr=False, compare=False, default_factory=dict)
    _lock: Any = field(init=False, repr=False, compare=False, default_factory=threading.Lock)

    def __post_init__(self) -> None:
        arm_chain, damping = self._arm_chain()
        self._check_options()
        chain = self._with_payload(arm_chain)
        options = self._mjcf_options(chain, damping)
        if self._compensated():
            # The robot compensates its own weight, not the payload's: the payload is a body
            # of its own without compensation.
            options = replace(options, gravity_compensation=True, loads=self._loads(arm_chain))
            xml = chain_mjcf(arm_chain, options)
        else:
            xml = chain_mjcf(chain, options)
        mujoco = _mujoco()
        try:
            mj = mujoco.MjModel.from_xml_string(xml)
        except ValueError as exc:
            raise ConfigError(f"MuJoCo refuses the model of arm `{chain.name}`: {exc}") from None
        object.__setattr__(self, "chain", chain)
        object.__setattr__(self, "xml", xml)
        object.__setattr__(self, "_mj", mj)
        object.__setattr__(self, "_layout", self._find_layout(mujoco, mj, chain))
        self._models[float(mj.opt.timestep)] = mj

    def __reduce__(self) -> tuple[Any, tuple[Model, dict[str, Any]]]:
        options = {
            "effects": self.effects,
            "timestep": self.timestep,
            "integrator": self.integrator,
            "joint_limits": self.joint_limits,
            "disturbance": self.disturbance,
            "hold": self.hold,
        }
        return (_make_plant, (self.model, options))

    # -- building ------------------------------------------------------------------------------

    def _arm_chain(self) -> tuple[Chain, bool]:
        """The chain to simulate and whether the file's joint damping is in it; sets ``model``."""
        model = self.model
        if isinstance(model, ArmParameters):
            model = as_model(model, "model")
        if isinstance(model, TwoLinkArm):
            object.__setattr__(self, "model", model)
            return rigid_two_link_chain(model.params), False
        if isinstance(model, RobotArm):
            return model.chain, model.damping
        raise ConfigError(
            "`model` of a MuJoCo plant must be a RobotArm or a rigid two-link arm "
            f"(ArmParameters.from_physical), got {type(model).__name__}; other models stay on Plant"
        )

    def _check_options(self) -> None:
        step = _positive_float(self.timestep, "timestep", unit="s", maximum=0.1)
        object.__setattr__(self, "timestep", step)
        if not isinstance(self.effects, PlantEffects):
            raise ConfigError(f"`effects` must be PlantEffects, got {type(self.effects).__name__}")
        if not isinstance(self.integrator, MujocoIntegrator):
            raise ConfigError(f"`integrator` must be a MujocoIntegrator, got {self.integrator!r}")
        if not isinstance(self.joint_limits, bool):
            raise ConfigError(f"`joint_limits` must be True or False, got {self.joint_limits!r}")
        check_disturbance(self.disturbance, self.model.nu)
        if self.hold is not InputHold.ZERO_ORDER:
            raise ConfigError(
                "`hold`: the MuJoCo plant applies the zero-order hold only (InputHold.ZERO_ORDER)"
            )

    def _compensated(self) -> bool:
        """True for a gravity-compensated arm (``RobotArm.gravity_compensated``); ConfigError
        when it compensates another chain than the one simulated."""
        model = self.model
        if not isinstance(model, RobotArm) or model.compensation is None:
            return False
        if model.compensation != model.chain:
            raise ConfigError(
                "a gravity-compensated arm on the MuJoCo plant carries a payload as `effects.payload`, "
                "not through `with_payload`"
            )
        return True

    def _payload(self) -> tuple[BodyInertia, str | None] | None:
        """The payload effect as a body inertia in its frame's coordinates, and that frame
        (None: the tip); None without a payload."""
        payload = self.effects.payload
        if payload is None:
            return None
        return BodyInertia.of(payload.mass, np.asarray(payload.com), payload.inertia_matrix), payload.frame

    def _loads(self, chain: Chain) -> tuple[tuple[int, BodyInertia], ...]:
        found = self._payload()
        return () if found is None else (chain.tip_load(*found),)

    def _with_payload(self, chain: Chain) -> Chain:
        found = self._payload()
        return chain if found is None else chain.with_tip_load(*found)

    def _mjcf_options(self, chain: Chain, damping: bool) -> MjcfOptions:
        effects, dof = self.effects, chain.dof
        names = [j.name for j in chain.joints]
        extra: dict[str, float] = {}
        friction: dict[str, float] = {}
        if effects.friction is not None:
            viscous = per_joint(effects.friction.viscous, dof, "effects.friction.viscous")
            coulomb = per_joint(effects.friction.coulomb, dof, "effects.friction.coulomb")
            extra = {n: float(v) for n, v in zip(names, viscous, strict=True) if v > 0}
            friction = {n: float(c) for n, c in zip(names, coulomb, strict=True) if c > 0}
        if (effects.load is not None or effects.impact is not None) and chain.frame(
            _tip_name(chain)
        ).body < 0:
            raise ConfigError(
                f"arm `{chain.name}`: its tip frame is fixed to the base, a tip force does nothing"
            )
        return MjcfOptions(
            timestep=self.timestep,
            integrator=self.integrator.value,
            damping=damping,
            extra_damping=extra,
            frictionloss=friction,
            # MuJoCo's dry friction holds a joint as stiffly as its time step allows.
            friction_solref=(2 * self.timestep, 1.0),
            joint_limits=self.joint_limits,
            elastic=self._elastic_joints(names),
        )

    def _elastic_joints(self, names: list[str]) -> dict[str, SeriesElasticJoint]:
        elasticity = self.effects.elasticity
        if elasticity is None:
            return {}
        dof = len(names)
        k = per_joint(elasticity.stiffness, dof, "effects.elasticity.stiffness")
        d = per_joint(elasticity.damping, dof, "effects.elasticity.damping")
        b = per_joint(elasticity.rotor_inertia, dof, "effects.elasticity.rotor_inertia")
        worst = float(np.max(np.sqrt(k / b))) * self.timestep
        if worst > _RK4_STIFFNESS_LIMIT:
            raise ConfigError(
                f"`effects.elasticity.stiffness`: the rotor's frequency sqrt(K / rotor_inertia) times the "
                f"time step is {worst:.3g}, above {_RK4_STIFFNESS_LIMIT:g} (the integration would be unstable); "
                "lower the stiffness, raise the rotor inertia or shorten `timestep`"
            )
        return {n: SeriesElasticJoint(float(k[i]), float(d[i]), float(b[i])) for i, n in enumerate(names)}

    def _find_layout(self, mujoco: Any, mj: Any, chain: Chain) -> _Layout:
        def joint_id(name: str) -> int:
            index = int(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, name))
            if index < 0 or mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, index) != name:
                raise ConfigError(f"the MuJoCo model of arm `{chain.name}` has no joint `{name}`")
            return index

        names = [j.name for j in chain.joints]
        ids = [joint_id(n) for n in names]
        serial = all(j.parent == i - 1 for i, j in enumerate(chain.joints))
        if serial and ids != list(range(len(names))):
            raise ConfigError(
                f"the MuJoCo model of arm `{chain.name}` numbers its joints otherwise than the arm "
                f"({[mujoco.mj_id2name(mj, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(len(names))]} "
                f"against {names})"
            )
        elastic = list(range(len(names))) if self.effects.elasticity is not None else []
        motors = [joint_id(motor_joint_name(names[i])) for i in elastic]
        qvel = np.array([mj.jnt_dofadr[j] for j in ids], dtype=np.intp)
        drive = qvel.copy()
        motor_qvel = np.array([mj.jnt_dofadr[j] for j in motors], dtype=np.intp)
        drive[elastic] = motor_qvel
        stiffness = np.zeros(0)
        if self.effects.elasticity is not None:
            stiffness = per_joint(
                self.effects.elasticity.stiffness, len(names), "effects.elasticity.stiffness"
            )
        tip = int(mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, TIP_BODY))
        return _Layout(
            qpos=np.array([mj.jnt_qposadr[j] for j in ids], dtype=np.intp),
            qvel=qvel,
            drive=drive,
            elastic=np.array(elastic, dtype=np.intp),
            motor_qpos=np.array([mj.jnt_qposadr[j] for j in motors], dtype=np.intp),
            motor_qvel=motor_qvel,
            stiffness=stiffness,
            tip_body=tip,
        )

    # -- the model's numbers ---------------------------------------------------------------------

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The arm's joints, in the order of the state and the input."""
        return tuple(j.name for j in self.chain.joints)

    @property
    def mj_model(self) -> Any:
        """A copy of the compiled ``mujoco.MjModel`` (at ``timestep``)."""
        return copy.deepcopy(self._mj)

    def state_derivative(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """dx/dt of the MuJoCo model at state x (nx,) and joint torques u (nu,), shape (nx,):
        MuJoCo's forward dynamics with the model's damping and friction (for a series-elastic
        arm the rotors are put at the link positions, so the springs are relaxed, and u acts
        on the links)."""
        xv = _finite_array(x, (self.nx,), "x")
        uv = _finite_array(u, (self.nu,), "u")
        mujoco, layout, n = _mujoco(), self._layout, self.model.nu
        data = mujoco.MjData(self._mj)
        self._place(data, xv, motors_at=xv[:n][layout.elastic])
        data.qfrc_applied[layout.qvel] = uv
        mujoco.mj_forward(self._mj, data)
        return np.concatenate([xv[n:], data.qacc[layout.qvel]])

    def _place(self, data: Any, x: NDArray[np.float64], motors_at: NDArray[np.float64]) -> None:
        layout, n = self._layout, self.model.nu
        data.qpos[layout.qpos] = x[:n]
        data.qvel[layout.qvel] = x[n:]
        if layout.elastic.size:
            data.qpos[layout.motor_qpos] = motors_at
            data.qvel[layout.motor_qvel] = x[n:][layout.elastic]

    # -- simulation -----------------------------------------------------------------------------

    def start(self, x0: ArrayLike, rng: RngLike = None, *, t0: float = 0.0) -> MujocoRun:
        """A fresh run from the state x0 (nx,) at time t0 (s), for a loop of calls that each go
        on from where the last one ended (see the module docstring); ``rng`` seeds what the
        run draws at its start (the wind, the random load)."""
        x_start = _finite_array(x0, (self.nx,), "x0")
        return MujocoRun(self, x_start, start_time(t0), as_generator(rng))

    def simulate(
        self,
        x0: ArrayLike,
        u: ArrayLike,
        h: float,
        *,
        t0: float = 0.0,
        rng: RngLike = None,
        samples_per_interval: int = 10,
    ) -> MujocoTrajectory:
        """Apply the inputs u[k] over [t0 + k h, t0 + (k+1) h) from x0, in a fresh run
        (nothing carries over from an earlier call: a loop uses ``start``).

        Parameters
        ----------
        x0: start state, shape (nx,): [q, dq] in the arm's joint order.
        u: joint torques at the interval starts, shape (n, nu), held over each interval.
        h: interval length, s.
        t0: start time, s (the loop's clock: an impact's time is on it).
        rng: seed of every random effect and the disturbance.
        samples_per_interval: points per interval in ``t_dense``/``x_dense``.

        Returns
        -------
        MujocoTrajectory; a failed simulation (MuJoCo's state left the range of floating
        point) is reported there (``success`` False, rows after it NaN), not raised.
        """
        call = self._call(x0, u, h, t0, samples_per_interval)
        generator = as_generator(rng)
        commanded = self._commanded(call, generator)
        memory = self._start_run(call.x0, call.t0, generator)
        return _Simulation(self, call, commanded, generator).run(memory)

    def _call(self, x0: ArrayLike, u: ArrayLike, h: float, t0: float, spi: int) -> _Call:
        """A call's arguments, checked, and its plant steps per dense sample."""
        x_start, u_in, step, start, dense = simulate_arguments(self, x0, u, h, t0, spi)
        per_sample = max(1, math.ceil(step / (dense * self.timestep) - 1e-9))
        within_limit(math.ceil(per_sample * dense / 10), "intervals", "h / (10 timestep)")
        return _Call(x_start, u_in, step, start, dense, per_sample)

    def _commanded(self, call: _Call, rng: np.random.Generator) -> NDArray[np.float64]:
        """The call's inputs plus the disturbance, (n, nu)."""
        if self.disturbance is None:
            return call.u.copy()
        return call.u + self.disturbance.sample(call.u.shape[0], rng, self.nu)

    # -- runs ----------------------------------------------------------------------------------

    def _model_at(self, dt: float) -> Any:
        """The compiled model with time step dt (copies cached per step: never changed after)."""
        with self._lock:
            model = self._models.get(dt)
            if model is None:
                model = copy.deepcopy(self._mj)
                model.opt.timestep = dt
                self._models[dt] = model
            return model

    def _start_run(self, x0: NDArray[np.float64], t0: float, rng: np.random.Generator) -> _Run:
        """A fresh run at rest in its effects: rotors at the static deflection, the wind
        stationary, the random load drawn."""
        mujoco, layout = _mujoco(), self._layout
        data = mujoco.MjData(self._mj)
        n = self.model.nu
        motors = x0[:n][layout.elastic]
        if layout.elastic.size:
            resting = np.concatenate([x0[:n], np.zeros(n)])
            self._place(data, resting, motors_at=motors)
            mujoco.mj_forward(self._mj, data)
            gravity = data.qfrc_bias[layout.qvel][layout.elastic]
            motors = motors + gravity / layout.stiffness[layout.elastic]
        mujoco.mj_resetData(self._mj, data)
        self._place(data, x0, motors_at=motors)
        data.time = t0
        run = _Run(data)
        wind = self.effects.wind
        if wind is not None:
            run.wind = rng.standard_normal(n) * per_joint(wind.std, n, "effects.wind.std")
        load = self.effects.load
        if load is not None:
            run.load = rng.standard_normal(3) * load.std_vector
            run.load_next = t0 + load.interval if load.interval is not None else math.inf
        return run


class MujocoRun:
    """One run of a ``MujocoPlant`` (``MujocoPlant.start``): MuJoCo's data and the effects'
    memories, which every ``simulate`` call continues from where the last one ended.

    ``x`` (nx,) and ``t`` (s) are where that is. A run belongs to one loop (not to several
    threads at once); after a failed call it is over (the next call raises ``ConfigError``).
    """

    def __init__(
        self, plant: MujocoPlant, x0: NDArray[np.float64], t0: float, rng: np.random.Generator
    ) -> None:
        self.plant = plant
        self._memory = plant._start_run(x0, t0, rng)
        self._x = x0.copy()
        self._t = t0
        self._failure: str | None = None

    @property
    def x(self) -> NDArray[np.float64]:
        """The state where the run stands, (nx,): the start, or the last call's end."""
        return self._x.copy()

    @property
    def t(self) -> float:
        """The time where the run stands, s."""
        return self._t

    def simulate(
        self,
        x0: ArrayLike,
        u: ArrayLike,
        h: float,
        *,
        t0: float | None = None,
        rng: RngLike = None,
        samples_per_interval: int = 10,
    ) -> MujocoTrajectory:
        """Go on with the run: ``MujocoPlant.simulate``'s arguments and result, where x0 must be
        the run's state ``x`` exactly and t0 its time ``t`` (the default), to 1e-9 s relative."""
        plant = self.plant
        call = plant._call(x0, u, h, self._t if t0 is None else t0, samples_per_interval)
        if self._failure is not None:
            raise ConfigError(f"this MuJoCo run has failed ({self._failure}); start another with `start`")
        if not np.array_equal(call.x0, self._x):
            raise ConfigError(
                f"`x0` must be the state where the run stands, {self._x.tolist()}, got {call.x0.tolist()}: "
                "a run goes on from its last end; start another with `start` for another state"
            )
        if abs(call.t0 - self._t) > 1e-9 * max(1.0, abs(self._t)):
            raise ConfigError(f"`t0` must be the run's time {self._t:g} s, got {call.t0:g}")
        generator = as_generator(rng)
        commanded = plant._commanded(call, generator)
        trajectory = _Simulation(plant, call, commanded, generator).run(self._memory)
        if trajectory.success:
            self._x = trajectory.x[-1].copy()
            self._t = call.t0 + call.u.shape[0] * call.h
        else:
            self._failure = trajectory.message
        return trajectory


@dataclass(frozen=True)
class _Call:
    """One ``simulate`` call's checked arguments: x0 (nx,), u (n, nu), h and t0 in s, dense
    samples per interval, plant steps per dense sample."""

    x0: NDArray[np.float64]
    u: NDArray[np.float64]
    h: float
    t0: float
    spi: int
    per_sample: int


def _recursion(start: NDArray[np.float64], inputs: NDArray[np.float64], decay: float) -> NDArray[np.float64]:
    """s[0] = start, s[k+1] = decay s[k] + inputs[k]: all of s, shape (len(inputs) + 1, n)."""
    forced = lfilter([1.0], [1.0, -decay], inputs, axis=0)  # the part from zero
    powers = decay ** np.arange(1, inputs.shape[0] + 1, dtype=float)
    return np.vstack([start[None, :], forced + powers[:, None] * start[None, :]])


def _tip_name(chain: Chain) -> str:
    return chain.tip or chain.frames[-1].name


class _Simulation:
    """One ``simulate`` call: the per-step torques and forces, then MuJoCo's steps."""

    def __init__(
        self, plant: MujocoPlant, call: _Call, commanded: NDArray[np.float64], rng: np.random.Generator
    ) -> None:
        self.plant, self.x0, self.commanded, self.h, self.t0 = plant, call.x0, commanded, call.h, call.t0
        self.spi, self.per_sample, self.rng = call.spi, call.per_sample, rng
        self.per_interval = call.spi * call.per_sample
        self.dt = call.h / self.per_interval
        self.n = commanded.shape[0]
        self.steps = self.n * self.per_interval
        index = np.arange(self.steps)
        self.t_steps = call.t0 + call.h * (index // self.per_interval) + self.dt * (index % self.per_interval)

    # -- what acts at each step --------------------------------------------------------------------

    def actuator_torques(self, run: _Run) -> NDArray[np.float64]:
        """(steps, nu): the command through delay, lag, gain error and noise; updates ``run``."""
        effects, nu = self.plant.effects, self.plant.nu
        tau = np.repeat(self.commanded, self.per_interval, axis=0)
        if effects.delay is not None:
            if run.delay is None:
                run.delay = np.repeat(self.commanded[:1], effects.delay.steps, axis=0)
            line = np.concatenate([run.delay, tau])
            tau, run.delay = line[: self.steps], line[self.steps :]
        if effects.lag is not None:
            tau = self._lagged(run, tau, effects.lag.time_constant)
        if effects.torque is not None:
            gain = 1.0 + per_joint(effects.torque.gain_error, nu, "effects.torque.gain_error")
            std = per_joint(effects.torque.noise_std, nu, "effects.torque.noise_std")
            tau = tau * gain
            if np.any(std > 0):
                tau = tau + self.rng.standard_normal(tau.shape) * std
        return tau

    def _lagged(self, run: _Run, tau: NDArray[np.float64], time_constant: float) -> NDArray[np.float64]:
        """The first-order lag's mean over each step (exact for a command held over the step)."""
        decay = math.exp(-self.dt / time_constant)
        mean = time_constant / self.dt * (1.0 - decay)  # the mean of exp(-t / T) over the step
        start = tau[0].copy() if run.lag is None else run.lag
        lagged = _recursion(start, (1.0 - decay) * tau, decay)  # at the step starts, (steps+1, nu)
        run.lag = lagged[-1]
        return tau + (lagged[:-1] - tau) * mean

    def wind_torques(self, run: _Run) -> NDArray[np.float64]:
        """(steps, nu): the Ornstein-Uhlenbeck wind, exact at the steps; updates ``run``."""
        wind, nu = self.plant.effects.wind, self.plant.nu
        if wind is None or run.wind is None:
            return np.zeros((self.steps, nu))
        std = per_joint(wind.std, nu, "effects.wind.std")
        decay = math.exp(-self.dt / wind.correlation_time)
        shocks = self.rng.standard_normal((self.steps, nu)) * std * math.sqrt(1.0 - decay * decay)
        states = _recursion(run.wind, shocks, decay)
        run.wind = states[-1]
        return states[:-1]

    def tip_forces(self, run: _Run) -> NDArray[np.float64]:
        """(steps, 3): the load (its random part redrawn every interval) and the impact's share
        of each step (the overlap of the step with the pulse, so the impulse is exact)."""
        effects = self.plant.effects
        out = np.zeros((self.steps, 3))
        load = effects.load
        if load is not None and load.interval is None:
            out[:] = np.asarray(load.force) + run.load
        elif load is not None and load.interval is not None:
            for s in range(self.steps):
                while self.t_steps[s] >= run.load_next - 1e-12:
                    run.load = self.rng.standard_normal(3) * load.std_vector
                    run.load_next += load.interval
                out[s] = np.asarray(load.force) + run.load
        impact = effects.impact
        if impact is not None:
            begin = np.maximum(self.t_steps, impact.time)
            end = np.minimum(self.t_steps + self.dt, impact.time + impact.duration)
            share = np.clip(end - begin, 0.0, None) / self.dt
            out += share[:, None] * np.asarray(impact.force)[None, :]
        return out

    # -- stepping ------------------------------------------------------------------------------------

    def run(self, run: _Run) -> MujocoTrajectory:
        """Step ``run`` through the call (its memories go on to the end of the call)."""
        plant = self.plant
        tau = self.actuator_torques(run)
        wind = self.wind_torques(run)
        force = self.tip_forces(run)
        x_dense = np.full((self.n * self.spi + 1, plant.nx), np.nan)
        x_dense[0] = self.x0
        failure = self._step_all(run, self._generalized(tau, wind), force, x_dense)
        if failure is None:
            message = (
                f"simulated {self.n} interval(s) with MuJoCo {plant.integrator.value}, "
                f"{self.steps} steps of {self.dt:.3g} s"
            )
        else:
            logger.warning("MuJoCo plant failed: %s", failure)
            message = failure
        reached = int(np.sum(np.all(np.isfinite(x_dense), axis=1)))
        t_dense = self.t0 + self.h * (np.arange(self.n * self.spi + 1) / self.spi)
        return MujocoTrajectory(
            t=t_dense[:: self.spi].copy(),
            x=x_dense[:: self.spi].copy(),
            t_dense=t_dense[:reached].copy(),
            x_dense=x_dense[:reached].copy(),
            u_applied=self._applied(tau),
            hold=InputHold.ZERO_ORDER,
            nfev=(4 if plant.integrator is MujocoIntegrator.RK4 else 1) * self.steps,
            njev=0,
            success=failure is None,
            message=message,
            t_steps=self.t_steps,
            u_steps=tau,
            wind_steps=wind,
            tip_force_steps=force,
        )

    def _generalized(self, tau: NDArray[np.float64], wind: NDArray[np.float64]) -> NDArray[np.float64]:
        """(steps, nv): MuJoCo's applied joint forces, the actuators' on the driven dofs and
        the wind on the links'."""
        layout = self.plant._layout
        out = np.zeros((self.steps, int(self.plant._mj.nv)))
        out[:, layout.drive] += tau
        out[:, layout.qvel] += wind
        return out

    def _applied(self, tau: NDArray[np.float64]) -> NDArray[np.float64]:
        """The actuators' mean torque per hold interval, (n, nu): the command itself when no
        effect changes it."""
        e = self.plant.effects
        if e.delay is None and e.lag is None and e.torque is None:
            return self.commanded
        return tau.reshape(self.n, self.per_interval, self.plant.nu).mean(axis=1)

    def _step_all(
        self,
        run: _Run,
        generalized: NDArray[np.float64],
        force: NDArray[np.float64],
        x_dense: NDArray[np.float64],
    ) -> str | None:
        """Step through every dense sample (one ``mj_step`` call per stretch of steps over
        which nothing changes) into ``x_dense``; None, or what went wrong."""
        mujoco, plant = _mujoco(), self.plant
        model, data, layout = plant._model_at(self.dt), run.data, plant._layout
        changes = np.ones(self.steps, dtype=bool)
        changes[1:] = np.any(generalized[1:] != generalized[:-1], axis=1)
        changes[1:] |= np.any(force[1:] != force[:-1], axis=1)
        bad = [
            int(getattr(mujoco.mjtWarning, w)) for w in ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL")
        ]
        for sample in range(self.n * self.spi):
            first = sample * self.per_sample
            cuts = [first] + [first + i for i in range(1, self.per_sample) if changes[first + i]]
            for a, b in itertools.pairwise([*cuts, first + self.per_sample]):
                data.qfrc_applied[:] = generalized[a]
                if layout.tip_body >= 0:
                    data.xfrc_applied[layout.tip_body, :3] = force[a]
                mujoco.mj_step(model, data, nstep=b - a)
            x = np.concatenate([data.qpos[layout.qpos], data.qvel[layout.qvel]])
            if sum(int(data.warning[w].number) for w in bad) > run.warnings or not np.all(np.isfinite(x)):
                t = self.t0 + self.h * (sample + 1) / self.spi
                return (
                    "the state left the range MuJoCo simulates (bad accelerations, positions or "
                    f"velocities) before t = {t:g} s: the motion is far faster than the plant step"
                )
            x_dense[sample + 1] = x
        return None
