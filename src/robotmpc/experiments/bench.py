"""``robotmpc bench``: the report's closed loop, timed per controller mode, side by side.

A benchmark harness, not a test. One process runs the same closed loop (N = 30 at
h = 0.1 s, delta = 0.1 s, shrinking horizon, soft terminal weight 1e7, the mismatched
controller model on the benchmark plant: the last column of the report's Table 3 with the
report's soft terminal) with every mode, interleaved repetition by repetition:

- ``baseline`` -- a plain CasADi Opti + IPOPT loop as a typical user script writes it (one
  Opti per horizon length, built before the loop, ``expand`` on, primal warm start from the
  shifted previous solution; plant by ``solve_ivp`` RK45 at 1e-10 with a Python right-hand side);
  it lives here, and only here, for this purpose;
- ``ipopt-per-horizon`` -- robotmpc's original controller (one IPOPT solver per horizon
  length) with robotmpc's RK45 plant;
- ``ipopt-pinned``, ``fatrop-pinned`` -- IPOPT (warm-started with duals) and fatrop on the
  pinned fixed-size NLP;
- ``sqp`` -- robotmpc's default controller: compiled exact-Hessian SQP to convergence;
- ``rti`` -- the real-time iteration; its time is the feedback phase only, and its inputs
  are compared with the converged controller's from the same estimates.

The robotmpc modes but ``ipopt-per-horizon`` use the compiled plant (``CompiledRK4``, which
agrees with RK45 at 1e-10 to about 1e-9); every mode's record names its plant. The robotmpc
modes but ``ipopt-per-horizon`` and ``fatrop-pinned`` are *prepared* before the loops: the first step's problem is
solved once from the nominal start (``ShrinkingHorizonMpc.prepare``, time reported as
``prepare_time_s``, apart from ``build_time_s``), and each run's first step then solves the
problem from its own estimate, warm-started from that solution. Per mode: per-step solve time
median, 95th percentile and max over the warm steps (step 0 excluded) of all repetitions, the
first step (median over repetitions), the closed loop's wall time (plant included), the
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
from scipy.integrate import solve_ivp

from robotmpc._cache import worker_cache
from robotmpc.control.backends import ControllerBackend, PerHorizonIpopt, PinnedFatrop, PinnedIpopt
from robotmpc.control.estimators import MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, Plant
from robotmpc.control.rti import RealTimeIterationMpc
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.limits import check_limit
from robotmpc.models.base import Model
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import SoftTerminal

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


# -- the baseline: a plain Opti + IPOPT script ----------------------------------------------------


def _bounded(opti: ca.Opti, expression: Any, low: float, high: float) -> None:
    """low <= expression <= high, leaving out infinite sides (a free component adds nothing)."""
    if math.isfinite(low) and math.isfinite(high):
        opti.subject_to(opti.bounded(low, expression, high))
    elif math.isfinite(low):
        opti.subject_to(expression >= low)
    elif math.isfinite(high):
        opti.subject_to(expression <= high)


class OptiBaseline:
    """A shrinking-horizon loop as a typical CasADi user writes it (kept for the benchmark).

    One ``casadi.Opti`` per horizon length, built before the loop; RK4 written out on the
    controller model's ODE; IPOPT with default options except printing, ``expand`` on (as
    CasADi's examples advise); the shifted previous solution as the (primal) guess. The plant
    is ``solve_ivp`` RK45 on ``plant_model``'s ODE with a Python right-hand side.
    """

    def __init__(self, settings: ShrinkingHorizonSettings, plant_model: Model) -> None:
        started = time.perf_counter()
        self.settings = settings
        self.plant_model = plant_model
        model = settings.model
        f = model.ode
        x = ca.SX.sym("x", model.nx)
        u = ca.SX.sym("u", model.nu)
        h = settings.h
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        self.F = ca.Function("F", [x, u], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
        self.problems: dict[int, tuple[ca.Opti, Any, Any, Any, Any]] = {}
        for k in range(settings.steps):
            n = settings.intervals_total - k * settings.intervals_per_step
            self.problems[n] = self._build(n)
        self.build_time_s = time.perf_counter() - started

    def _build(self, n: int) -> tuple[ca.Opti, Any, Any, Any, Any]:
        s = self.settings
        nx, nu = s.model.nx, s.model.nu
        opti = ca.Opti()
        X = opti.variable(nx, n + 1)
        U = opti.variable(nu, n)
        X0 = opti.parameter(nx)
        W = opti.parameter()
        cost: Any = 0
        for k in range(n):
            r = np.atleast_1d(s.R)
            terms = [r[i] * U[i, k] ** 2 for i in range(nu)]
            cost += s.h * sum(terms[1:], terms[0])
            opti.subject_to(X[:, k + 1] == self.F(X[:, k], U[:, k]))
        target = ca.DM(s.x_target)
        opti.minimize(cost + W * ca.sumsqr(X[:, n] - target))
        opti.subject_to(X[:, 0] == X0)
        for i in range(nu):
            _bounded(opti, U[i, :], s.bounds.u_min[i], s.bounds.u_max[i])
        for i in range(nx):  # the start node is the measurement: never bounded
            _bounded(opti, X[i, 1:], s.bounds.x_min[i], s.bounds.x_max[i])
        opti.solver(
            "ipopt", {"print_time": False, "expand": True}, {"print_level": 0, "sb": "yes", "tol": 1e-8}
        )
        return opti, X, U, X0, W

    def run(self, x0: Sequence[float]) -> tuple[list[float], NDArray[np.float64], float]:
        """The closed loop from x0: (step solve times, final state, wall time incl. plant)."""
        s = self.settings
        nx, nu = s.model.nx, s.model.nu
        plant_ode = self.plant_model.ode
        started = time.perf_counter()
        x = np.asarray(x0, dtype=float)
        times: list[float] = []
        previous: tuple[NDArray, NDArray] | None = None
        m = s.intervals_per_step
        for k in range(s.steps):
            n = s.intervals_total - k * m
            opti, X, U, X0, W = self.problems[n]
            opti.set_value(X0, x)
            opti.set_value(W, float(s.terminal_weight_at(k * s.delta) or 0.0))
            if previous is None:
                fraction = np.linspace(0, 1, n + 1)
                opti.set_initial(X, x[:, None] + fraction[None, :] * (np.asarray(s.x_target) - x)[:, None])
                opti.set_initial(U, np.zeros((nu, n)))
            else:
                opti.set_initial(X, previous[0][:, m:])
                opti.set_initial(U, previous[1][:, m:])
            t = time.perf_counter()
            solution = opti.solve()
            times.append(time.perf_counter() - t)
            xs = np.asarray(solution.value(X)).reshape(nx, n + 1)
            us = np.asarray(solution.value(U)).reshape(nu, n)
            previous = (xs, us)
            for j in range(min(m, n)):
                uk = us[:, j]
                sol = solve_ivp(
                    lambda _t, xv, uk=uk: np.asarray(plant_ode(xv, uk)).ravel(),
                    (0.0, s.h),
                    x,
                    method="RK45",
                    rtol=1e-10,
                    atol=1e-10,
                )
                x = sol.y[:, -1]
        return times, x, time.perf_counter() - started


# -- modes: one registry from the CLI/JSON name to a strategy record -------------------------------

_RunOutcome = tuple[list[float], NDArray[np.float64], float, dict[str, Any]]


class BenchSetup:
    """What every mode is built from: the controller settings, the true model and the start.

    ``plant(kind)`` gives the plant of a mode: a new RK45 plant, or the one compiled plant
    that every compiled-plant mode shares (compiled, or loaded from the cache, on first use).
    """

    def __init__(self, settings: ShrinkingHorizonSettings, plant_model: Model, x0: Sequence[float]) -> None:
        self.settings = settings
        self.plant_model = plant_model
        self.x0 = tuple(float(v) for v in x0)
        self._compiled: Plant | None = None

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
    baseline = OptiBaseline(setup.settings, setup.plant_model)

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

    return _Runner(run, build_time, prepare_time, controller)


def _shrinking(
    backend: Callable[[], ControllerBackend | None], plant_kind: str, *, prepare: bool
) -> Callable[[BenchSetup], _Runner]:
    def build(setup: BenchSetup) -> _Runner:
        started = time.perf_counter()
        controller = ShrinkingHorizonMpc(replace(setup.settings, backend=backend()))
        return _controller_runner(setup, controller, plant_kind, prepare=prepare, started=started)

    return build


def _build_rti(setup: BenchSetup) -> _Runner:
    started = time.perf_counter()
    controller = RealTimeIterationMpc(setup.settings)
    return _controller_runner(setup, controller, COMPILED_PLANT, prepare=True, started=started)


def _sqp_extras(result: ClosedLoopResult) -> dict[str, Any]:
    plans = result.plans
    return {
        "sqp_qp_solver_steps": int(sum(bool(p.stats.get("sqp_qp_solver_calls")) for p in plans)),
        "sqp_conic_qp_steps": int(sum(bool(p.stats.get("sqp_conic_qp_calls")) for p in plans)),
        "ipopt_fallback_steps": int(sum(bool(p.stats.get("sqp_fallback_to_ipopt")) for p in plans)),
    }


def _rti_extras(result: ClosedLoopResult) -> dict[str, Any]:
    preparation = [p.stats.get("preparation_time_s", 0.0) for p in result.plans[1:]]
    return {
        "preparation_median_s": float(np.median(preparation)) if preparation else 0.0,
        "feedback_steps": len(result.plans) - 1,
        "feedback_qp_steps": int(sum(p.stats.get("feedback") == "qp" for p in result.plans)),
    }


def _registry(*modes: BenchMode) -> Mapping[str, BenchMode]:
    return MappingProxyType({mode.name: mode for mode in modes})


BENCH_MODES: Mapping[str, BenchMode] = _registry(
    BenchMode("baseline", "Opti + IPOPT script", RK45_PLANT, _build_baseline),
    BenchMode(
        "ipopt-per-horizon",
        "robotmpc's original controller (cold first step)",
        RK45_PLANT,
        _shrinking(PerHorizonIpopt, RK45_PLANT, prepare=False),
    ),
    BenchMode(
        "ipopt-pinned",
        "IPOPT on the pinned NLP, warm duals, prepared",
        COMPILED_PLANT,
        _shrinking(PinnedIpopt, COMPILED_PLANT, prepare=True),
    ),
    BenchMode(
        # fatrop's first step is IPOPT's cold solve anyway: not prepared
        "fatrop-pinned",
        "fatrop on the pinned NLP (cold first step by IPOPT)",
        COMPILED_PLANT,
        _shrinking(PinnedFatrop, COMPILED_PLANT, prepare=False),
    ),
    BenchMode(
        "sqp",
        "default: compiled SQP to convergence, prepared",
        COMPILED_PLANT,
        _shrinking(lambda: None, COMPILED_PLANT, prepare=True),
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

    ``modes`` are names of ``BENCH_MODES``, parsed once into ``strategies``.
    """

    repetitions: int = 5
    mc_runs: int = 400
    workers: int | None = None
    tf: float = 3.0
    modes: tuple[str, ...] = MODE_NAMES
    mc_noise_std: float = 0.005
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
        strategies = parse_modes(self.modes)
        object.__setattr__(self, "modes", tuple(mode.name for mode in strategies))
        object.__setattr__(self, "strategies", strategies)
        if BASELINE not in self.modes:
            raise ConfigError(f"the modes must include `{BASELINE}` (the ratios refer to it)")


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

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "description": self.description,
            "step_median_s": self.step_median_s,
            "step_p95_s": self.step_p95_s,
            "step_max_s": self.step_max_s,
            "first_step_s": self.first_step_s,
            "loop_wall_s": self.loop_wall_s,
            "terminal_error": self.terminal_error,
            "ratio_vs_baseline": self.ratio_vs_baseline,
            "build_time_s": self.build_time_s,
            "prepare_time_s": self.prepare_time_s,
            "plant": self.plant,
            **self.extra,
        }


@dataclass(frozen=True)
class BenchReport:
    modes: tuple[ModeResult, ...]
    monte_carlo: dict[str, Any]
    machine: dict[str, Any]
    config: BenchConfig
    total_time_s: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "modes": [mode.to_dict() for mode in self.modes],
            "monte_carlo": self.monte_carlo,
            "machine": self.machine,
            "repetitions": self.config.repetitions,
            "total_time_s": self.total_time_s,
        }

    def table(self) -> str:
        """A readable table (times in ms)."""
        header = (
            f"{'mode':<18} {'median':>9} {'p95':>9} {'max':>9} {'first':>9} {'loop':>9} "
            f"{'term.err':>9} {'speedup':>8} {'build':>8} {'prepare':>8}  plant"
        )
        lines = [
            "closed loop: N = 30, h = delta = 0.1 s, soft terminal 1e7, mismatched model; "
            "times per MPC step in ms (warm steps; first: step 0), loop, build and prepare in s",
            header,
            "-" * len(header),
        ]
        for m in self.modes:
            lines.append(
                f"{m.name:<18} {m.step_median_s * 1e3:9.3f} {m.step_p95_s * 1e3:9.3f} {m.step_max_s * 1e3:9.3f} "
                f"{m.first_step_s * 1e3:9.2f} {m.loop_wall_s:9.3f} {m.terminal_error:9.2e} "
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


def _build_worker(tf: float, noise: float) -> _MonteCarloWorker:
    settings = report_settings(tf)
    controller = ShrinkingHorizonMpc(settings)
    controller.prepare()  # built and prepared once per process
    plant_model = bench_plant_model()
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


def _worker(tf: float, noise: float) -> _MonteCarloWorker:
    """This process's Monte Carlo worker (built on first use: the pool's initializer)."""
    worker, _ = worker_cache("bench-monte-carlo", 1).get((tf, noise), lambda: _build_worker(tf, noise))
    return worker


def _worker_setup(tf: float, noise: float) -> None:
    _worker(tf, noise)


def _worker_run(tf: float, noise: float, seed: int) -> tuple[float, float, int]:
    """One noisy closed loop: (max |terminal error|, first step's solve time, failures)."""
    worker = _worker(tf, noise)
    result = simulate_closed_loop(
        worker.controller,
        worker.plant,
        worker.scenario.x0,
        estimator=MeasuredState(),
        sensor=worker.sensor,
        rng=seed,
    )
    return float(np.max(np.abs(result.terminal_error))), float(result.solve_times[0]), result.failures


def _worker_scenario(tf: float, noise: float, seed: int) -> tuple[float, float, int]:
    """The same run as a study runs it: ``run_scenario`` with the scenario's own plant."""
    worker = _worker(tf, noise)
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
    key = (config.tf, config.mc_noise_std)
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


def run_bench(
    config: BenchConfig | None = None, *, progress: Callable[[str], None] | None = None
) -> BenchReport:
    """Build every mode, run them interleaved ``repetitions`` times, then the Monte Carlo."""
    config = config or BenchConfig()
    say = progress or (lambda message: logger.info("%s", message))
    started = time.perf_counter()
    settings = report_settings(config.tf)
    plant_model = bench_plant_model()
    if settings.model.default_start is None:  # pragma: no cover - the arms have one
        raise ConfigError(f"model `{settings.model.name}` has no default start")
    setup = BenchSetup(settings, plant_model, settings.model.default_start)
    say("building the modes' solvers")
    runners = {mode.name: mode.build(setup) for mode in config.strategies}
    samples: dict[str, dict[str, list[Any]]] = {
        name: {"steps": [], "first": [], "wall": [], "x_final": [], "extra": []} for name in runners
    }
    for repetition in range(config.repetitions):
        say(f"repetition {repetition + 1}/{config.repetitions}")
        for name, runner in runners.items():
            times, x_final, wall, run_extra = runner.run()
            record = samples[name]
            record["steps"] += times[1:]
            record["first"].append(times[0])
            record["wall"].append(wall)
            record["x_final"].append(x_final)
            record["extra"].append(run_extra)
    target = np.asarray(settings.x_target)
    baseline_median = float(np.median(samples[BASELINE]["steps"]))
    results: dict[str, ModeResult] = {}
    for mode in config.strategies:
        record = samples[mode.name]
        runner = runners[mode.name]
        steps = np.asarray(record["steps"]) if record["steps"] else np.asarray(record["first"])
        error = float(np.max(np.abs(record["x_final"][-1] - target)))
        extra: dict[str, Any] = {
            "terminal_error_vector": (record["x_final"][-1] - target).tolist(),
            "failures": int(sum(e.get("failures", 0) for e in record["extra"])),
        }
        last = record["extra"][-1].get("_result")
        if mode.extras is not None and last is not None:
            extra.update(mode.extras(last))
        if mode.reference is not None and mode.reference in runners and last is not None:
            extra.update(_rti_accuracy(last, runners[mode.reference].controller))
        median = float(np.median(steps))
        results[mode.name] = ModeResult(
            name=mode.name,
            description=mode.description,
            step_median_s=median,
            step_p95_s=float(np.percentile(steps, 95)),
            step_max_s=float(np.max(steps)),
            first_step_s=float(np.median(record["first"])),
            loop_wall_s=float(np.median(record["wall"])),
            terminal_error=error,
            ratio_vs_baseline=baseline_median / median if median > 0 else math.inf,
            build_time_s=runner.build_time_s,
            plant=mode.plant,
            prepare_time_s=runner.prepare_time_s,
            extra=extra,
        )
    for mode in config.strategies:
        if mode.reference is not None and mode.reference in results:
            result, converged = results[mode.name], results[mode.reference].terminal_error
            relative = (result.terminal_error - converged) / converged
            results[mode.name] = replace(
                result, extra={**result.extra, "terminal_error_vs_converged": relative}
            )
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
    )
