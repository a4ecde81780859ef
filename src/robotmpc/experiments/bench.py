"""``robotmpc bench``: a closed loop, timed per controller mode and peer, side by side.

A benchmark harness, not a test. One process runs the same closed loop with every mode,
interleaved repetition by repetition. The loop is a task (a strategy record):

- ``TwoLinkTask`` (the default) -- the report's closed loop: N = 30 at h = 0.1 s,
  delta = 0.1 s, shrinking horizon, soft terminal weight 1e7, the mismatched controller model
  on the benchmark plant (the last column of the report's Table 3 with the report's soft
  terminal), every controller with its own defaults;
- ``ArmTask`` (``--model ARM``) -- a rest-to-rest move of a real arm (N = 30, h = delta =
  0.05 s, home -> target, the file's bounds, a payload on the plant); the SQP and RTI modes
  take the arm options (``robotmpc.control.arm_options.arm_sqp_options``: Gauss-Newton
  steps, the Jacobian chained over the integrator's stages from the inverse dynamics, steps
  on the last factorisation, cold problems by SQP first), see ``ArmTask``.

The modes (``BENCH_MODES``):

- ``baseline`` -- a plain CasADi Opti + IPOPT loop as a typical user script writes it
  (``robotmpc.experiments.peers.OptiBaseline``: one Opti per horizon length, built before the
  loop, RK4, primal warm start from the shifted previous solution; ``expand`` on for the
  two-link arm, off for arms; plant by ``solve_ivp`` RK45 at 1e-10 with a Python right-hand side);
- ``ipopt-per-horizon`` -- robotmpc's original controller (one IPOPT solver per horizon
  length) with robotmpc's RK45 plant;
- ``ipopt-pinned``, ``fatrop-pinned`` -- IPOPT (warm-started with duals) and fatrop on the
  pinned fixed-size NLP;
- ``sqp`` -- robotmpc's default controller: compiled SQP to convergence;
- ``rti`` -- the real-time iteration; its time is the feedback phase only, and its inputs
  are compared with the converged controller's from the same estimates.

The peers (``BENCH_PEERS``, where installed; "not installed" otherwise): the Opti + IPOPT
script (the baseline mode itself) and crocoddyl's box-constrained FDDP (``pip install
'robotmpc[peers]'``, arms from a URDF only), on the same estimates and plant.

The robotmpc modes but ``ipopt-per-horizon`` use the compiled plant (``CompiledRK4``, which
agrees with RK45 at 1e-10 to about 1e-9); every mode's record names its plant. The robotmpc
modes but ``ipopt-per-horizon`` and ``fatrop-pinned`` are *prepared* before the loops: the first step's problem is
solved once from the nominal start (``ShrinkingHorizonMpc.prepare``, time reported as
``prepare_time_s``, apart from ``build_time_s``), and each run's first step then solves the
problem from its own estimate, warm-started from that solution. Per mode: per-step solve time
median, 95th percentile and max over the warm steps (step 0 excluded) of all repetitions, the
first step (median over repetitions), the cold step (the first step's problem solved without
any previous solution: the prepared solve of a prepared mode, by SQP in the arm task's sqp
mode when it converges, else the first step; the sqp mode's line compares its point with
IPOPT's cold solution of the same problem), the closed loop's wall time (plant included), the
terminal error and ``ratio_vs_baseline`` = baseline median step / the mode's (a speedup, > 1
is faster). Monte Carlo throughput: noisy closed loops of the default controller per minute on
all cores (one process per core, each building and preparing its controller once), with the
first step's time from the noisy estimates.
"""

from __future__ import annotations

import functools
import logging
import math
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from robotmpc._cache import worker_cache
from robotmpc._validation import integer_count
from robotmpc.control.arm_options import arm_sqp_options
from robotmpc.control.backends import (
    ControllerBackend,
    PerHorizonIpopt,
    PinnedFatrop,
    PinnedIpopt,
    PinnedSqp,
)
from robotmpc.control.estimators import MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, Plant
from robotmpc.control.rti import RealTimeIterationMpc, RtiOptions
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.peers import (
    CROCODDYL_REQUIREMENT,
    CrocoddylBoxFddp,
    OptiBaseline,
    PeerOutcome,
    missing_modules,
)
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.limits import check_limit
from robotmpc.models.arms.catalogue import ARMS, arm_file
from robotmpc.models.arms.model import RobotArm
from robotmpc.models.base import Model
from robotmpc.models.geometry import Obstacles
from robotmpc.models.integrators import Heun, Integrator
from robotmpc.models.loading import load
from robotmpc.models.ode import OdeModel
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import DEFAULT_MARGIN, obstacle_constraint
from robotmpc.ocp.problems import SoftTerminal, StateConstraint
from robotmpc.ocp.results import OcpResult
from robotmpc.ocp.sqp import SqpOptions
from robotmpc.ocp.tail_solvers import PinnedNlpSolver

__all__ = [
    "BENCH_MODES",
    "MODE_NAMES",
    "BenchConfig",
    "BenchMode",
    "BenchReport",
    "BenchSetup",
    "ModeResult",
    "bench_plant_model",
    "parse_modes",
    "report_settings",
    "run_bench",
]

logger = logging.getLogger(__name__)

RK45_PLANT = "solve_ivp RK45, rtol = atol = 1e-10"
COMPILED_PLANT = "compiled RK4, 1 ms substeps"


def report_settings(tf: float = 3.0, **changes: Any) -> ShrinkingHorizonSettings:
    """The benchmark's controller settings (mismatched model, soft terminal 1e7, delta = h = 0.1 s)."""
    base: dict[str, Any] = {
        "model": arm_model(ArmParameters.mismatched()),
        "tf": tf,
        "h": 0.1,
        "delta": 0.1,
        "terminal": SoftTerminal(1e7),
    }
    base.update(changes)
    return ShrinkingHorizonSettings(**base)


def bench_plant_model() -> Model:
    """The benchmark's true system: the report's benchmark arm."""
    return arm_model(ArmParameters.benchmark())


# -- the tasks: what closed loop is timed -------------------------------------------------------


@dataclass(frozen=True)
class TwoLinkTask:
    """The report's closed loop (the default task): the mismatched two-link model controls
    the benchmark arm, N = tf / 0.1 s, delta = h, soft terminal 1e7; the controllers' own
    defaults (exact-Hessian SQP); the baseline's Opti expanded to SX."""

    tf: float = 3.0

    name = "two-link"
    baseline_expand = True

    @property
    def default_modes(self) -> tuple[str, ...]:
        """Every mode."""
        return MODE_NAMES

    def settings(self) -> ShrinkingHorizonSettings:
        return report_settings(self.tf)

    def plant_model(self) -> Model:
        return bench_plant_model()

    def sqp_options(self) -> SqpOptions | None:
        """None: the controllers' default options (the two-link path is left as it is)."""
        return None

    def urdf(self) -> tuple[str, tuple[str, ...]] | None:
        """The arm's URDF file and locked joints, for peers that load URDFs (none here)."""
        return None

    def describe(self) -> str:
        return "closed loop: N = 30, h = delta = 0.1 s, soft terminal 1e7, mismatched model"


def _default_arm_integrator() -> Integrator:
    """Heun's method: measured on the Panda (h = 0.05 s, 0.5 kg payload) the fastest
    converged step of Euler, Heun and RK4 (1.2 against 1.9 and 5.7 ms, one run), with RK4's
    closed-loop terminal error (1.27e-2 against 1.26e-2; Euler 1.94e-2: the payload
    dominates); its own error over one interval is 1.8e-4 (Euler 5e-3, RK4 2e-7) and over
    the open-loop move 1.1e-3 (Euler 6.1e-2, RK4 6e-7), against an accurate simulation of
    the same inputs."""
    return Heun()


@dataclass(frozen=True)
class ArmTask:
    """A rest-to-rest move of a real arm: home -> target (the catalogue's poses) in N
    intervals of h s, delta = h, energy cost h sum u' R u, soft terminal ``weight``, the
    file's effort, position and velocity bounds. The plant is the arm carrying a payload of
    ``payload_kg`` at its tip (the controller does not know it), integrated accurately.

    ``model`` is what ``--model`` accepts for an arm (a catalogue name, a URDF or MJCF file).
    ``integrator`` discretises the controllers' problem; ``sqp`` (default
    ``arm_sqp_options(integrator)``) are the SQP and RTI modes' options.

    ``gravity_compensated``: the input is the torque on top of the robot's own compensation
    of its (nominal) gravity, as a Franka arm's torque interface takes it, so the energy
    cost penalises the motion, not the holding (the controllers' model is the arm without
    gravity; the plant adds g(q) of the arm and its payload to the input).
    ``armature``: rotor inertia added to every joint, kg m^2 (the URDF has none; MuJoCo
    Menagerie's Panda uses 0.1). Both measured on the Panda: with the raw torque cost and no
    armature the optimal move rushes through low-gravity poses with 43 velocity bounds
    active, IPOPT finds mid-loop problems infeasible (the payload pushes the measured
    velocity past its bound) and no SQP converges; with both, no bound is active.
    """

    model: str = "panda"
    N: int = 30
    h: float = 0.05
    R: float = 1.0
    weight: float = 1e7
    payload_kg: float = 0.5
    integrator: Integrator = field(default_factory=_default_arm_integrator)
    sqp: SqpOptions | None = None
    gravity_compensated: bool = True
    armature: float = 0.1
    obstacles: Obstacles | None = None
    obstacle_margin: float = DEFAULT_MARGIN

    name = "arm"
    baseline_expand = False

    @property
    def default_modes(self) -> tuple[str, ...]:
        """Every mode but ``ipopt-per-horizon`` (ask for it with ``modes``): its 30 IPOPT NLPs
        with exact Hessians (one per horizon length) of a 7-joint arm need more memory than
        this kind of machine has with Heun's method (killed at 23.8 GB; 371,139 SX
        instructions per stage Hessian); with explicit Euler (100,045) it ran: build 103 s,
        86 ms a step. With ``obstacles``: the baseline, IPOPT on the pinned NLP, the SQP and
        the real-time iteration (fatrop takes the rows too: ask for ``fatrop-pinned``; 628 ms
        a step on the Panda, a build of 25 s)."""
        if self.obstacles is not None:
            return ("baseline", "ipopt-pinned", "sqp", "rti")
        return tuple(name for name in MODE_NAMES if name != "ipopt-per-horizon")

    def __post_init__(self) -> None:
        if not isinstance(self.model, str) or not self.model:
            raise ConfigError(f"`model` must name an arm, got {self.model!r}")
        integer_count(self.N, "N", limit="intervals")
        for field_name in ("h", "R", "weight"):
            value = getattr(self, field_name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"`{field_name}` must be a finite number > 0, got {value!r}")
        for field_name, unit in (("payload_kg", "kg"), ("armature", "kg m^2")):
            value = getattr(self, field_name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"`{field_name}` must be a finite number >= 0 {unit}, got {value!r}")
        if self.obstacles is not None and not isinstance(self.obstacles, Obstacles):
            raise ConfigError(f"`obstacles` must be Obstacles or None, got {type(self.obstacles).__name__}")
        if not isinstance(self.gravity_compensated, bool):
            raise ConfigError(f"`gravity_compensated` must be a bool, got {self.gravity_compensated!r}")
        if not isinstance(self.integrator, Integrator) or not self.integrator.is_explicit:
            raise ConfigError(f"`integrator` must be an explicit Integrator, got {self.integrator!r}")
        if self.sqp is None:
            object.__setattr__(self, "sqp", arm_sqp_options(self.integrator))
        if not isinstance(self.sqp, SqpOptions):
            raise ConfigError(f"`sqp` must be SqpOptions or None, got {self.sqp!r}")

    def true_arm(self) -> RobotArm:
        """The loaded arm with the task's armature, gravity on (before any payload)."""
        arm = load(self.model)
        if not isinstance(arm, RobotArm):
            raise ConfigError(
                f"bench `--model` must be a robot arm (robotmpc robots, .urdf, .xml), got `{self.model}`"
            )
        if arm.default_target is None:
            raise ConfigError(f"arm `{self.model}` has no target pose: give one in an [arm] table")
        joints = tuple(replace(j, armature=j.armature + self.armature) for j in arm.chain.joints)
        return replace(arm, chain=replace(arm.chain, joints=joints))

    def arm(self) -> RobotArm:
        """The controllers' model: the true arm, without gravity when it is compensated."""
        arm = self.true_arm()
        if not self.gravity_compensated:
            return arm
        chain = replace(arm.chain, gravity=(0.0, 0.0, 0.0))
        return replace(arm, chain=chain, label=f"{arm.name} (gravity-compensated)")

    def settings(self) -> ShrinkingHorizonSettings:
        arm = self.arm()
        constraints: tuple[StateConstraint, ...] = ()
        if self.obstacles is not None:  # the rows at the nodes (the 3 ms goal's setting)
            constraints = (
                obstacle_constraint(arm, self.obstacles, margin=self.obstacle_margin, intermediate=0),
            )
        return ShrinkingHorizonSettings(
            model=arm,
            constraints=constraints,
            tf=self.N * self.h,
            h=self.h,
            delta=self.h,
            R=self.R,
            terminal=SoftTerminal(self.weight),
            integrator=self.integrator,
        )

    def plant_model(self) -> Model:
        """The true arm with the payload; with gravity compensation the robot adds g(q) of
        the arm with its payload to the input (told its load, as a Franka arm is): the
        controllers do not know the payload's inertia."""
        nominal = self.true_arm()
        arm = nominal.with_payload(self.payload_kg) if self.payload_kg > 0 else nominal
        if not self.gravity_compensated:
            return arm
        x, u = ca.SX.sym("x", arm.nx), ca.SX.sym("u", arm.nu)
        xdot = arm.ode(x, u + arm.gravity(x[: arm.nq]))
        controller = self.arm()
        return OdeModel.from_expression(
            x,
            u,
            xdot,
            name=f"{arm.name} (gravity-compensated)",
            bounds=controller.bounds,
            default_start=controller.default_start,
            default_target=controller.default_target,
        )

    def sqp_options(self) -> SqpOptions | None:
        return self.sqp

    def urdf(self) -> tuple[str, tuple[str, ...]] | None:
        if self.model in ARMS:
            return str(arm_file(self.model)), ARMS[self.model].locked
        if self.model.endswith(".urdf"):
            return self.model, ()
        return None

    def describe(self) -> str:
        gravity = "gravity-compensated input" if self.gravity_compensated else "raw torque input"
        return (
            f"closed loop: {self.model} ({gravity}, armature {self.armature:g}), N = {self.N}, "
            f"h = delta = {self.h:g} s, {self.integrator.name}, R = {self.R:g}, soft terminal "
            f"{self.weight:g}, plant with a {self.payload_kg:g} kg payload"
            + (
                ""
                if self.obstacles is None
                else f", {len(self.obstacles)} obstacles at {self.obstacle_margin:g} m"
            )
        )


BenchTask = TwoLinkTask | ArmTask


# -- modes: one registry from the CLI/JSON name to a strategy record -------------------------------

_RunOutcome = tuple[list[float], NDArray[np.float64], float, dict[str, Any]]


class BenchSetup:
    """What every mode is built from: the controller settings, the true model and the start.

    ``plant(kind)`` gives the plant of a mode: a new RK45 plant, or the one compiled plant
    that every compiled-plant mode shares (compiled, or loaded from the cache, on first use).
    """

    def __init__(
        self,
        settings: ShrinkingHorizonSettings,
        plant_model: Model,
        x0: Sequence[float],
        task: BenchTask | None = None,
    ) -> None:
        self.settings = settings
        self.plant_model = plant_model
        self.x0 = tuple(float(v) for v in x0)
        self.task: BenchTask = task or TwoLinkTask()
        self._compiled: Plant | None = None

    def sqp_backend(self) -> PinnedSqp | None:
        """The SQP backend of the task (None: the settings' default)."""
        options = self.task.sqp_options()
        if options is None:
            return None
        return PinnedSqp(sqp=options, ipopt=PinnedIpopt(cold=self.settings.ipopt))

    def plant(self, kind: str) -> Plant:
        if kind == RK45_PLANT:
            return Plant(self.plant_model)
        if self._compiled is None:
            self._compiled = Plant(self.plant_model, method=CompiledRK4())
            self._compiled.simulate(self.x0, np.zeros((1, self.plant_model.nu)), self.settings.h)
        return self._compiled


@dataclass
class _Runner:
    """A built mode: one closed loop per ``run()`` call, and what building it cost."""

    run: Callable[[], _RunOutcome]
    build_time_s: float
    prepare_time_s: float = 0.0
    controller: Any = None
    probe: dict[str, Any] = field(default_factory=dict)
    cold_step_s: float | None = None
    """The solve time of the prepared (cold) solve; None: the first step is the cold one."""


@dataclass(frozen=True)
class BenchMode:
    """One controller mode of the benchmark (a strategy record of ``BENCH_MODES``).

    ``name`` is its CLI and JSON name; ``plant`` the plant it runs on (``RK45_PLANT`` or
    ``COMPILED_PLANT``); ``build(setup)`` builds it (solvers, preparation). ``extras(result)``
    adds mode-specific figures from its last closed loop; ``reference`` names the converged
    mode whose inputs this one's are compared with (from the same estimates) when both run.
    """

    name: str
    description: str
    plant: str
    build: Callable[[BenchSetup], _Runner] = field(repr=False)
    extras: Callable[[ClosedLoopResult], dict[str, Any]] | None = field(default=None, repr=False)
    reference: str | None = None


def _build_baseline(setup: BenchSetup) -> _Runner:
    baseline = OptiBaseline(setup.settings, setup.plant_model, expand=setup.task.baseline_expand)

    def run() -> _RunOutcome:
        times, x, wall = baseline.run(setup.x0)
        return times, x, wall, {}

    return _Runner(run, baseline.build_time_s)


def _controller_runner(
    setup: BenchSetup, controller: Any, plant_kind: str, *, prepare: bool, started: float
) -> _Runner:
    controller.prebuild()
    build_time = time.perf_counter() - started
    # The first step's problem solved once from the nominal start, before any loop (its
    # time reported apart); unprepared modes keep the cold first step.
    prepare_time = controller.prepare() if prepare else 0.0
    prepared = _prepared(controller) if prepare else None
    plant = setup.plant(plant_kind)

    def run() -> _RunOutcome:
        begun = time.perf_counter()
        result = simulate_closed_loop(controller, plant, setup.x0)
        wall = time.perf_counter() - begun
        return (
            list(result.solve_times),
            result.x_final,
            wall,
            {"failures": result.failures, "_result": result},
        )

    cold = prepared.solve_time_s if prepared is not None else (prepare_time if prepare else None)
    return _Runner(run, build_time, prepare_time, controller, cold_step_s=cold)


def _prepared(controller: Any) -> Any:
    """A prepared controller's prepared solution (an ``OcpResult``), or None."""
    engine = getattr(controller, "engine", None)  # the real-time iteration's
    if engine is None:
        intervals = controller.settings.intervals_total
        engine = getattr(controller.solver(intervals), "engine", None)
    return None if engine is None else engine.prepared  # (None: per-horizon solvers)


def _shrinking(
    backend: Callable[[BenchSetup], ControllerBackend | None],
    plant_kind: str,
    *,
    prepare: bool,
    probe: Callable[[BenchSetup, Any], dict[str, Any]] | None = None,
) -> Callable[[BenchSetup], _Runner]:
    def build(setup: BenchSetup) -> _Runner:
        started = time.perf_counter()
        controller = ShrinkingHorizonMpc(replace(setup.settings, backend=backend(setup)))
        runner = _controller_runner(setup, controller, plant_kind, prepare=prepare, started=started)
        if probe is not None:
            runner.probe = probe(setup, controller)
        return runner

    return build


def _build_rti(setup: BenchSetup) -> _Runner:
    started = time.perf_counter()
    options = setup.task.sqp_options()
    controller = RealTimeIterationMpc(setup.settings, None if options is None else RtiOptions(sqp=options))
    return _controller_runner(setup, controller, COMPILED_PLANT, prepare=True, started=started)


def _cold_step(setup: BenchSetup, controller: Any) -> dict[str, Any]:
    """The sqp mode's cold first step: the prepared solve (the first step's problem from the
    nominal start and the interpolated guess, no previous solution), by SQP when its options
    say ``cold_start`` and it converges, by IPOPT otherwise; when by SQP, IPOPT's cold solve
    of the same problem (here, apart) and the largest difference of their points."""
    prepared = _prepared(controller)
    engine = getattr(controller.solver(setup.settings.intervals_total), "engine", None)
    if prepared is None or prepared.warm_start is None or engine is None:
        return {}
    by_sqp = bool(prepared.stats.get("sqp_converged")) and not prepared.stats.get("sqp_fallback_to_ipopt")
    probe: dict[str, Any] = {
        "cold_step_s": prepared.solve_time_s,
        "cold_step_solver": "SQP" if by_sqp else "IPOPT",
        "cold_step_iterations": prepared.iterations,
    }
    if by_sqp:
        settings, nlp = setup.settings, engine.nlp
        x0, target = settings.nominal_start(), np.asarray(settings.x_target)
        weight = float(settings.terminal_weight_at(0.0) or 0.0)
        ipopt = PinnedNlpSolver(nlp, settings.ipopt)
        raw = ipopt.solve(nlp.parameters(x0, target, weight, 0), 0, nlp.default_guess(x0, target, 0))
        probe["cold_ipopt_s"] = raw.solve_time_s
        probe["cold_step_vs_ipopt"] = float(np.abs(prepared.warm_start.w - raw.w).max())
    return probe


def _path_row_extras(plans: Sequence[OcpResult], stat: str) -> dict[str, Any]:
    """How many of the plans' last QPs held path-constraint rows (their count in ``stat``)."""
    return {
        "plan_steps": len(plans),
        "path_row_steps": int(sum(bool(p.stats.get(stat)) for p in plans)),
        "path_rows_max": int(max((p.stats.get(stat, 0) for p in plans), default=0)),
    }


def _sqp_extras(result: ClosedLoopResult) -> dict[str, Any]:
    plans = result.plans
    return {
        "sqp_qp_solver_steps": int(sum(bool(p.stats.get("sqp_qp_solver_calls")) for p in plans)),
        "sqp_conic_qp_steps": int(sum(bool(p.stats.get("sqp_conic_qp_calls")) for p in plans)),
        "ipopt_fallback_steps": int(sum(bool(p.stats.get("sqp_fallback_to_ipopt")) for p in plans)),
        **_path_row_extras(plans, "sqp_active_rows"),
    }


def _rti_extras(result: ClosedLoopResult) -> dict[str, Any]:
    preparation = [p.stats.get("preparation_time_s", 0.0) for p in result.plans[1:]]
    return {
        "preparation_median_s": float(np.median(preparation)) if preparation else 0.0,
        "feedback_steps": len(result.plans) - 1,
        "feedback_qp_steps": int(sum(p.stats.get("feedback") == "qp" for p in result.plans)),
        **_path_row_extras(result.plans, "active_rows"),
    }


def _registry(*modes: BenchMode) -> Mapping[str, BenchMode]:
    return MappingProxyType({mode.name: mode for mode in modes})


BENCH_MODES: Mapping[str, BenchMode] = _registry(
    BenchMode("baseline", "Opti + IPOPT script", RK45_PLANT, _build_baseline),
    BenchMode(
        "ipopt-per-horizon",
        "robotmpc's original controller (cold first step)",
        RK45_PLANT,
        _shrinking(lambda _: PerHorizonIpopt(), RK45_PLANT, prepare=False),
    ),
    BenchMode(
        "ipopt-pinned",
        "IPOPT on the pinned NLP, warm duals, prepared",
        COMPILED_PLANT,
        _shrinking(lambda _: PinnedIpopt(), COMPILED_PLANT, prepare=True),
    ),
    BenchMode(
        # fatrop's first step is IPOPT's cold solve anyway: not prepared
        "fatrop-pinned",
        "fatrop on the pinned NLP (cold first step by IPOPT)",
        COMPILED_PLANT,
        _shrinking(lambda _: PinnedFatrop(), COMPILED_PLANT, prepare=False),
    ),
    BenchMode(
        "sqp",
        "default: compiled SQP to convergence, prepared",
        COMPILED_PLANT,
        _shrinking(BenchSetup.sqp_backend, COMPILED_PLANT, prepare=True, probe=_cold_step),
        extras=_sqp_extras,
    ),
    BenchMode(
        "rti",
        "real-time iteration (feedback phase timed), prepared",
        COMPILED_PLANT,
        _build_rti,
        extras=_rti_extras,
        reference="sqp",
    ),
)
"""Every bench mode by its CLI and JSON name, in the order the report lists them."""

MODE_NAMES = tuple(BENCH_MODES)
BASELINE = "baseline"


def parse_modes(names: Sequence[str]) -> tuple[BenchMode, ...]:
    """The registry's records of ``names``; a one-line ``ConfigError`` names an unknown one."""
    if isinstance(names, str):
        names = tuple(part.strip() for part in names.split(","))
    unknown = [name for name in names if name not in BENCH_MODES]
    if unknown:
        raise ConfigError(f"unknown bench mode `{unknown[0]}`; modes: {', '.join(MODE_NAMES)}")
    if len(set(names)) != len(names):
        duplicate = next(name for name in names if list(names).count(name) > 1)
        raise ConfigError(f"bench mode `{duplicate}` is given twice")
    return tuple(BENCH_MODES[name] for name in names)


@dataclass(frozen=True)
class BenchConfig:
    """What ``run_bench`` runs: repetitions per mode, Monte Carlo size, horizon, modes.

    ``modes`` are names of ``BENCH_MODES``, parsed once into ``strategies``; None: the
    task's ``default_modes``.
    """

    repetitions: int = 5
    mc_runs: int = 400
    workers: int | None = None
    tf: float = 3.0
    modes: tuple[str, ...] | None = None
    mc_noise_std: float = 0.005
    task: BenchTask | None = None
    peers: bool = True
    strategies: tuple[BenchMode, ...] = field(init=False, repr=False, compare=False, default=())

    def __post_init__(self) -> None:
        if (
            isinstance(self.repetitions, bool)
            or not isinstance(self.repetitions, int)
            or self.repetitions < 1
        ):
            raise ConfigError(f"`repetitions` must be an integer >= 1, got {self.repetitions!r}")
        if isinstance(self.mc_runs, bool) or not isinstance(self.mc_runs, int) or self.mc_runs < 0:
            raise ConfigError(f"`mc_runs` must be an integer >= 0, got {self.mc_runs!r}")
        check_limit(self.repetitions, "runs", "repetitions")
        check_limit(self.mc_runs, "runs", "mc_runs")
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ConfigError(f"`workers` must be an integer >= 1 or None, got {self.workers!r}")
        if self.task is None:
            object.__setattr__(self, "task", TwoLinkTask(self.tf))
        if not isinstance(self.task, (TwoLinkTask, ArmTask)):
            raise ConfigError(f"`task` must be a TwoLinkTask or an ArmTask, got {self.task!r}")
        strategies = parse_modes(self.task.default_modes if self.modes is None else self.modes)
        names = tuple(mode.name for mode in strategies)
        object.__setattr__(self, "modes", names)
        object.__setattr__(self, "strategies", strategies)
        if BASELINE not in names:
            raise ConfigError(f"the modes must include `{BASELINE}` (the ratios refer to it)")
        if not isinstance(self.peers, bool):
            raise ConfigError(f"`peers` must be a bool, got {self.peers!r}")

    @property
    def resolved_task(self) -> BenchTask:
        """The task (``TwoLinkTask(tf)`` when none was given)."""
        assert self.task is not None  # set in __post_init__
        return self.task


@dataclass(frozen=True)
class ModeResult:
    """One mode's figures (seconds; terminal error as the max norm, rad or rad/s)."""

    name: str
    description: str
    step_median_s: float
    step_p95_s: float
    step_max_s: float
    first_step_s: float
    loop_wall_s: float
    terminal_error: float
    ratio_vs_baseline: float
    build_time_s: float
    plant: str = ""
    prepare_time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    cold_step_s: float = math.nan
    """The solve of the first step's problem without a previous solution: the prepared solve
    of a prepared mode, else the first step (median over repetitions)."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "step_median_s": self.step_median_s,
            "step_p95_s": self.step_p95_s,
            "step_max_s": self.step_max_s,
            "first_step_s": self.first_step_s,
            "cold_step_s": self.cold_step_s,
            "loop_wall_s": self.loop_wall_s,
            "terminal_error": self.terminal_error,
            "ratio_vs_baseline": self.ratio_vs_baseline,
            "build_time_s": self.build_time_s,
            "prepare_time_s": self.prepare_time_s,
            "plant": self.plant,
            **self.extra,
        }


@dataclass(frozen=True)
class PeerResult:
    """One peer's figures (as ``ModeResult``'s), or why it has none: ``status`` is "ok",
    "not installed" (``detail`` says what to install), "not applicable" or "failed"."""

    name: str
    description: str
    status: str
    detail: str = ""
    step_median_s: float = math.nan
    step_p95_s: float = math.nan
    step_max_s: float = math.nan
    first_step_s: float = math.nan
    loop_wall_s: float = math.nan
    terminal_error: float = math.nan
    ratio_vs_baseline: float = math.nan
    build_time_s: float = math.nan
    plant: str = ""
    version: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass
class _PeerRunner:
    run: Callable[[], PeerOutcome]
    build_time_s: float
    version: str


class PeerUnavailable(Exception):
    """A peer that cannot run this task (e.g. no URDF for it)."""


@dataclass(frozen=True)
class BenchPeer:
    """A peer of ``BENCH_PEERS``: ``modules`` it imports (absent: "not installed", with
    ``requirement`` as the advice); ``build(setup)`` builds it, or ``same_as`` names the mode
    whose figures are this peer's (the baseline is the Opti + IPOPT peer)."""

    name: str
    description: str
    plant: str
    modules: tuple[str, ...] = ()
    requirement: str = ""
    build: Callable[[BenchSetup], _PeerRunner] | None = field(default=None, repr=False)
    same_as: str | None = None


def _build_crocoddyl(setup: BenchSetup) -> _PeerRunner:
    if setup.settings.constraints:
        raise PeerUnavailable("takes no path constraints (its box FDDP has input bounds only)")
    urdf = setup.task.urdf()
    if urdf is None:
        raise PeerUnavailable("needs an arm from a URDF file (crocoddyl loads it through Pinocchio)")
    plant = setup.plant(COMPILED_PLANT)
    h = setup.settings.h

    def advance(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(plant.simulate(x, u[None, :], h).x[-1], dtype=float)

    task = setup.task
    assert isinstance(task, ArmTask)  # (only an arm has a URDF)
    peer = CrocoddylBoxFddp(
        setup.settings,
        urdf[0],
        urdf[1],
        advance,
        armature=task.armature,
        gravity=not task.gravity_compensated,
    )
    return _PeerRunner(lambda: peer.run(setup.x0), peer.build_time_s, f"crocoddyl {peer.version}")


BENCH_PEERS: Mapping[str, BenchPeer] = MappingProxyType(
    {
        peer.name: peer
        for peer in (
            BenchPeer(
                "opti-ipopt",
                "CasADi Opti + IPOPT, RK4 multiple shooting, as a user writes it (the baseline mode)",
                RK45_PLANT,
                ("casadi",),
                same_as="baseline",
            ),
            BenchPeer(
                "crocoddyl-boxfddp",
                "crocoddyl SolverBoxFDDP, RK4, same N, h, cost and input bounds (no velocity bounds)",
                COMPILED_PLANT,
                ("crocoddyl", "pinocchio"),
                f"pip install 'robotmpc[peers]' ({CROCODDYL_REQUIREMENT})",
                _build_crocoddyl,
            ),
        )
    }
)
"""The peers that ``robotmpc bench`` times where they are installed, by name."""


def _peer_figures(
    peer: BenchPeer,
    outcomes: list[PeerOutcome],
    target: NDArray[np.float64],
    baseline_median: float,
    **extra: Any,
) -> PeerResult:
    steps = np.asarray([t for times, _, _ in outcomes for t in times[1:]] or [outcomes[0][0][0]])
    median = float(np.median(steps))
    return PeerResult(
        name=peer.name,
        description=peer.description,
        status="ok",
        step_median_s=median,
        step_p95_s=float(np.percentile(steps, 95)),
        step_max_s=float(np.max(steps)),
        first_step_s=float(np.median([times[0] for times, _, _ in outcomes])),
        loop_wall_s=float(np.median([wall for _, _, wall in outcomes])),
        terminal_error=float(np.max(np.abs(outcomes[-1][1] - target))),
        ratio_vs_baseline=baseline_median / median if median > 0 else math.inf,
        plant=peer.plant,
        **extra,
    )


def run_peer(
    peer: BenchPeer,
    setup: BenchSetup,
    repetitions: int,
    baseline_median: float,
    results: Mapping[str, ModeResult],
) -> PeerResult:
    """One peer's figures over ``repetitions`` closed loops, or why there are none."""
    missing = missing_modules(*peer.modules)
    if missing:
        return PeerResult(
            peer.name, peer.description, "not installed", f"no module {missing[0]}: {peer.requirement}"
        )
    if peer.same_as is not None:
        mode = results.get(peer.same_as)
        if mode is None:
            return PeerResult(peer.name, peer.description, "not run", f"mode `{peer.same_as}` was not run")
        fields = {
            name: getattr(mode, name) for name in PeerResult.__dataclass_fields__ if hasattr(mode, name)
        }
        fields.update(name=peer.name, description=peer.description, plant=mode.plant)
        return PeerResult(status="ok", detail=f"the `{peer.same_as}` mode", **fields)
    assert peer.build is not None
    try:
        runner = peer.build(setup)
        outcomes = [runner.run() for _ in range(repetitions)]
    except PeerUnavailable as exc:
        return PeerResult(peer.name, peer.description, "not applicable", str(exc))
    except Exception as exc:  # a peer's own failure is reported, not raised
        logger.warning("peer %s failed: %s", peer.name, exc)
        return PeerResult(peer.name, peer.description, "failed", f"{type(exc).__name__}: {exc}")
    target = np.asarray(setup.settings.x_target)
    return _peer_figures(
        peer, outcomes, target, baseline_median, build_time_s=runner.build_time_s, version=runner.version
    )


@dataclass(frozen=True)
class BenchReport:
    modes: tuple[ModeResult, ...]
    monte_carlo: dict[str, Any]
    machine: dict[str, Any]
    config: BenchConfig
    total_time_s: float
    peers: tuple[PeerResult, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.config.resolved_task.describe(),
            "modes": [mode.to_dict() for mode in self.modes],
            "peers": [peer.to_dict() for peer in self.peers],
            "monte_carlo": self.monte_carlo,
            "machine": self.machine,
            "repetitions": self.config.repetitions,
            "total_time_s": self.total_time_s,
        }

    def _peer_lines(self) -> list[str]:
        lines = []
        for peer in self.peers:
            if peer.status != "ok":
                lines.append(f"peer {peer.name}: {peer.status} ({peer.detail})")
                continue
            lines.append(
                f"peer {peer.name:<18} {peer.step_median_s * 1e3:9.3f} {peer.step_p95_s * 1e3:9.3f} "
                f"{peer.step_max_s * 1e3:9.3f} {peer.first_step_s * 1e3:9.2f} {peer.first_step_s * 1e3:9.2f} "
                f"{peer.loop_wall_s:9.3f} "
                f"{peer.terminal_error:9.2e} {peer.ratio_vs_baseline:8.1f} {peer.build_time_s:8.2f}  "
                f"{peer.plant}{'; ' + peer.version if peer.version else ''}"
                f"{'; ' + peer.detail if peer.detail else ''}"
            )
        return lines

    def table(self) -> str:
        """A readable table (times in ms)."""
        header = (
            f"{'mode':<18} {'median':>9} {'p95':>9} {'max':>9} {'first':>9} {'cold':>9} {'loop':>9} "
            f"{'term.err':>9} {'speedup':>8} {'build':>8} {'prepare':>8}  plant"
        )
        lines = [
            f"{self.config.resolved_task.describe()}; "
            "times per MPC step in ms (warm steps; first: step 0; cold: the first problem without a "
            "previous solution, the prepared solve of a prepared mode), loop, build and prepare in s",
            header,
            "-" * len(header),
        ]
        for m in self.modes:
            lines.append(
                f"{m.name:<18} {m.step_median_s * 1e3:9.3f} {m.step_p95_s * 1e3:9.3f} {m.step_max_s * 1e3:9.3f} "
                f"{m.first_step_s * 1e3:9.2f} {m.cold_step_s * 1e3:9.2f} {m.loop_wall_s:9.3f} {m.terminal_error:9.2e} "
                f"{m.ratio_vs_baseline:8.1f} {m.build_time_s:8.2f} {m.prepare_time_s:8.3f}  {m.plant}"
            )
        for m in self.modes:  # modes compared with a converged reference (the real-time iteration)
            extra = m.extra
            if "u_deviation_vs_converged" not in extra:
                continue
            line = (
                f"{m.name}: max |u - u_converged| {extra['u_deviation_vs_converged']:.3g} N m along the loop"
            )
            if "terminal_error_vs_converged" in extra:
                line += f"; terminal error {extra['terminal_error_vs_converged']:+.2%} vs converged"
            if "preparation_median_s" in extra:
                line += (
                    f"; preparation median {extra['preparation_median_s'] * 1e3:.2f} ms; feedback by QP "
                    f"solver in {extra['feedback_qp_steps']} of {extra['feedback_steps']} steps"
                )
            lines.append(line)
        for m in self.modes:  # the cold first step (the probe of the sqp mode)
            if "cold_step_s" in m.extra:
                extra = m.extra
                line = (
                    f"{m.name}: cold first step (the first problem from the interpolated guess, no "
                    f"previous solution) by {extra['cold_step_solver']}: {extra['cold_step_s'] * 1e3:.2f} ms, "
                    f"{extra['cold_step_iterations']} iterations"
                )
                if "cold_step_vs_ipopt" in extra:
                    line += (
                        f"; max |w - IPOPT's| {extra['cold_step_vs_ipopt']:.1e} (IPOPT's cold solve "
                        f"{extra['cold_ipopt_s'] * 1e3:.0f} ms)"
                    )
                lines.append(line)
        for m in self.modes:  # path constraints held by the SQP's QPs (obstacles)
            if m.extra.get("path_row_steps"):
                lines.append(
                    f"{m.name}: path-constraint rows held by the last QP of {m.extra['path_row_steps']} "
                    f"of {m.extra['plan_steps']} steps (at most {m.extra['path_rows_max']} at once)"
                )
        lines += self._peer_lines()
        mc = self.monte_carlo
        if mc.get("runs"):
            lines.append(
                f"monte carlo: {mc['runs']} noisy closed loops (default controller, prepared; "
                f"{mc['plant']} plant) on {mc['workers']} process(es): "
                f"{mc['runs_per_minute']:.0f} runs/min ({mc['wall_s']:.2f} s; worker setup {mc['setup_s']:.2f} s); "
                f"first step from the noisy estimate: median {mc['first_step_median_s'] * 1e3:.2f} ms, "
                f"max {mc['first_step_max_s'] * 1e3:.2f} ms; failures {mc['failures']}"
            )
            sc = mc["run_scenario"]
            lines.append(
                f"monte carlo as a study runs it (run_scenario, prepare=True; {sc['plant']} plant): "
                f"{sc['runs_per_minute']:.0f} runs/min ({sc['wall_s']:.2f} s); failures {sc['failures']}"
            )
        lines.append(f"total bench time {self.total_time_s:.1f} s")
        return "\n".join(lines)


def _rti_accuracy(result: ClosedLoopResult, converged: Any) -> dict[str, Any]:
    """Each RTI step's first input against the converged controller's from the same estimate."""
    previous = None
    worst = 0.0
    for k, (x_hat, plan) in enumerate(zip(result.x_hat, result.plans, strict=True)):
        reference, _, _ = converged.plan(k, x_hat, previous)
        previous = reference if reference.success else previous
        worst = max(worst, float(np.max(np.abs(plan.u[0] - reference.u[0]))))
    return {"u_deviation_vs_converged": worst}


# -- Monte Carlo ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _MonteCarloWorker:
    """One pool process's prepared controller, plant, sensor and scenario."""

    controller: ShrinkingHorizonMpc
    plant: Plant
    sensor: Sensor
    scenario: ClosedLoopScenario


def _build_worker(task: BenchTask, noise: float) -> _MonteCarloWorker:
    settings = task.settings()
    options = task.sqp_options()
    if options is not None:
        settings = replace(settings, backend=PinnedSqp(sqp=options, ipopt=PinnedIpopt(cold=settings.ipopt)))
    controller = ShrinkingHorizonMpc(settings)
    controller.prepare()  # built and prepared once per process
    plant_model = task.plant_model()
    return _MonteCarloWorker(
        controller=controller,
        plant=Plant(plant_model, method=CompiledRK4()),
        sensor=Sensor(noise),
        scenario=ClosedLoopScenario(
            settings=settings,
            plant_model=plant_model,
            estimator=EstimatorKind.NOISY,
            noise_std=(noise,) * settings.model.nx,
            seed=0,
        ),
    )


def _worker(task: BenchTask, noise: float) -> _MonteCarloWorker:
    """This process's Monte Carlo worker (built on first use: the pool's initializer)."""
    worker, _ = worker_cache("bench-monte-carlo", 1).get((task, noise), lambda: _build_worker(task, noise))
    return worker


def _worker_setup(task: BenchTask, noise: float) -> None:
    _worker(task, noise)


def _worker_run(task: BenchTask, noise: float, seed: int) -> tuple[float, float, int]:
    """One noisy closed loop: (max |terminal error|, first step's solve time, failures)."""
    worker = _worker(task, noise)
    result = simulate_closed_loop(
        worker.controller,
        worker.plant,
        worker.scenario.x0,
        estimator=MeasuredState(),
        sensor=worker.sensor,
        rng=seed,
    )
    return float(np.max(np.abs(result.terminal_error))), float(result.solve_times[0]), result.failures


def _worker_scenario(task: BenchTask, noise: float, seed: int) -> tuple[float, float, int]:
    """The same run as a study runs it: ``run_scenario`` with the scenario's own plant."""
    worker = _worker(task, noise)
    result = run_scenario(replace(worker.scenario, seed=seed), worker.controller, prepare=True)
    return float(np.max(np.abs(result.terminal_error))), float(result.solve_times[0]), result.failures


def _pool_runs(pool: Any, run: Callable[[int], Any], runs: int, workers: int) -> dict[str, Any]:
    chunksize = max(1, min(16, runs // (4 * workers)))
    started = time.perf_counter()
    outcomes = pool.map(run, range(1000, 1000 + runs), chunksize=chunksize)
    wall = time.perf_counter() - started
    errors, firsts, failures = zip(*outcomes, strict=True)
    return {
        "chunksize": chunksize,
        "wall_s": wall,
        "runs_per_minute": 60.0 * runs / wall,
        "terminal_error_median": float(np.median(errors)),
        "first_step_median_s": float(np.median(firsts)),
        "first_step_max_s": float(np.max(firsts)),
        "failures": int(sum(failures)),
    }


def _monte_carlo(config: BenchConfig) -> dict[str, Any]:
    """Noisy closed loops on a process pool (one prepared controller per process): first
    with the compiled plant, then ``run_scenario`` with the scenario's RK45 plant, as
    ``robotmpc study`` runs them (``run_scenario``, apart, under ``"run_scenario"``)."""
    workers = config.workers or os.cpu_count() or 1
    if config.mc_runs == 0:
        return {"runs": 0, "workers": workers}
    workers = min(workers, config.mc_runs)  # no idle process started (nor a thousand by mistake)
    started = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    key = (config.resolved_task, config.mc_noise_std)
    run = functools.partial(_worker_run, *key)
    scenario_run = functools.partial(_worker_scenario, *key)
    with context.Pool(workers, initializer=_worker_setup, initargs=key) as pool:
        pool.map(run, range(workers), chunksize=1)  # every worker built and warm
        pool.map(scenario_run, range(workers), chunksize=1)
        setup = time.perf_counter() - started
        compiled = _pool_runs(pool, run, config.mc_runs, workers)
        scenario = _pool_runs(pool, scenario_run, config.mc_runs, workers)
    return {
        "runs": config.mc_runs,
        "workers": workers,
        "setup_s": setup,
        "noise_std": config.mc_noise_std,
        "plant": COMPILED_PLANT,
        **compiled,
        "run_scenario": {"plant": RK45_PLANT, **scenario},
    }


# -- the harness ------------------------------------------------------------------------------------


def _setup(task: BenchTask) -> BenchSetup:
    settings = task.settings()
    if settings.model.default_start is None:  # pragma: no cover - the arms have one
        raise ConfigError(f"model `{settings.model.name}` has no default start")
    return BenchSetup(settings, task.plant_model(), settings.model.default_start, task)


def _sample_modes(
    runners: Mapping[str, _Runner], repetitions: int, say: Callable[[str], None]
) -> dict[str, dict[str, list[Any]]]:
    """Every mode's closed loop ``repetitions`` times, interleaved repetition by repetition."""
    samples: dict[str, dict[str, list[Any]]] = {
        name: {"steps": [], "first": [], "wall": [], "x_final": [], "extra": []} for name in runners
    }
    for repetition in range(repetitions):
        say(f"repetition {repetition + 1}/{repetitions}")
        for name, runner in runners.items():
            times, x_final, wall, run_extra = runner.run()
            record = samples[name]
            record["steps"] += times[1:]
            record["first"].append(times[0])
            record["wall"].append(wall)
            record["x_final"].append(x_final)
            record["extra"].append(run_extra)
    return samples


def _mode_result(
    mode: BenchMode,
    record: dict[str, list[Any]],
    runners: Mapping[str, _Runner],
    target: NDArray[np.float64],
    baseline_median: float,
) -> ModeResult:
    runner = runners[mode.name]
    steps = np.asarray(record["steps"]) if record["steps"] else np.asarray(record["first"])
    error = float(np.max(np.abs(record["x_final"][-1] - target)))
    extra: dict[str, Any] = {
        "terminal_error_vector": (record["x_final"][-1] - target).tolist(),
        "failures": int(sum(e.get("failures", 0) for e in record["extra"])),
        **runner.probe,
    }
    last = record["extra"][-1].get("_result")
    if mode.extras is not None and last is not None:
        extra.update(mode.extras(last))
    if mode.reference is not None and mode.reference in runners and last is not None:
        extra.update(_rti_accuracy(last, runners[mode.reference].controller))
    median = float(np.median(steps))
    first = float(np.median(record["first"]))
    return ModeResult(
        name=mode.name,
        description=mode.description,
        step_median_s=median,
        step_p95_s=float(np.percentile(steps, 95)),
        step_max_s=float(np.max(steps)),
        first_step_s=first,
        loop_wall_s=float(np.median(record["wall"])),
        terminal_error=error,
        ratio_vs_baseline=baseline_median / median if median > 0 else math.inf,
        build_time_s=runner.build_time_s,
        plant=mode.plant,
        prepare_time_s=runner.prepare_time_s,
        extra=extra,
        cold_step_s=first if runner.cold_step_s is None else runner.cold_step_s,
    )


def _with_references(config: BenchConfig, results: dict[str, ModeResult]) -> None:
    """The terminal error of modes with a converged reference, relative to it (in place)."""
    for mode in config.strategies:
        if mode.reference is not None and mode.reference in results:
            result, converged = results[mode.name], results[mode.reference].terminal_error
            relative = (result.terminal_error - converged) / converged
            results[mode.name] = replace(
                result, extra={**result.extra, "terminal_error_vs_converged": relative}
            )


def run_bench(
    config: BenchConfig | None = None, *, progress: Callable[[str], None] | None = None
) -> BenchReport:
    """Build every mode, run them interleaved ``repetitions`` times, then the peers (where
    installed and ``config.peers``) and the Monte Carlo."""
    config = config or BenchConfig()
    say = progress or (lambda message: logger.info("%s", message))
    started = time.perf_counter()
    setup = _setup(config.resolved_task)
    say("building the modes' solvers")
    runners: dict[str, _Runner] = {}
    for mode in config.strategies:
        say(f"building {mode.name}")
        runners[mode.name] = mode.build(setup)
    samples = _sample_modes(runners, config.repetitions, say)
    target = np.asarray(setup.settings.x_target)
    baseline_median = float(np.median(samples[BASELINE]["steps"]))
    results = {
        mode.name: _mode_result(mode, samples[mode.name], runners, target, baseline_median)
        for mode in config.strategies
    }
    _with_references(config, results)
    peers: list[PeerResult] = []
    if config.peers:
        for peer in BENCH_PEERS.values():
            say(f"peer {peer.name}")
            peers.append(run_peer(peer, setup, config.repetitions, baseline_median, results))
    say("monte carlo")
    monte_carlo = _monte_carlo(config)
    machine = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": ca.CasadiMeta.version(),
        "platform": platform.platform(),
    }
    return BenchReport(
        modes=tuple(results.values()),
        monte_carlo=monte_carlo,
        machine=machine,
        config=config,
        total_time_s=time.perf_counter() - started,
        peers=tuple(peers),
    )
