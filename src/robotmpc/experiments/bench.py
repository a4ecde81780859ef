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

import logging
import math
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from robotmpc.control.backends import ControllerBackend, PerHorizonIpopt, PinnedFatrop, PinnedIpopt
from robotmpc.control.estimators import MeasuredState, Sensor
from robotmpc.control.loop import ClosedLoopResult, simulate_closed_loop
from robotmpc.control.plant import CompiledRK4, Plant
from robotmpc.control.rti import RealTimeIterationMpc
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import REPORT_START, SoftTerminal

__all__ = ["MODE_NAMES", "BenchConfig", "BenchReport", "ModeResult", "report_settings", "run_bench"]

logger = logging.getLogger(__name__)

MODE_NAMES = ("baseline", "ipopt-per-horizon", "ipopt-pinned", "fatrop-pinned", "sqp", "rti")


def report_settings(tf: float = 3.0, **changes: Any) -> ShrinkingHorizonSettings:
    """The benchmark's controller settings (mismatched model, soft terminal 1e7, delta = h = 0.1 s)."""
    base: dict[str, Any] = {
        "params": ArmParameters.mismatched(),
        "tf": tf,
        "h": 0.1,
        "delta": 0.1,
        "terminal": SoftTerminal(1e7),
    }
    base.update(changes)
    return ShrinkingHorizonSettings(**base)


@dataclass(frozen=True)
class BenchConfig:
    """What ``run_bench`` runs: repetitions per mode, Monte Carlo size, horizon, modes."""

    repetitions: int = 5
    mc_runs: int = 400
    workers: int | None = None
    tf: float = 3.0
    modes: tuple[str, ...] = MODE_NAMES
    mc_noise_std: float = 0.005

    def __post_init__(self) -> None:
        if (
            isinstance(self.repetitions, bool)
            or not isinstance(self.repetitions, int)
            or self.repetitions < 1
        ):
            raise ConfigError(f"`repetitions` must be an integer >= 1, got {self.repetitions!r}")
        if isinstance(self.mc_runs, bool) or not isinstance(self.mc_runs, int) or self.mc_runs < 0:
            raise ConfigError(f"`mc_runs` must be an integer >= 0, got {self.mc_runs!r}")
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ConfigError(f"`workers` must be an integer >= 1 or None, got {self.workers!r}")
        unknown = [m for m in self.modes if m not in MODE_NAMES]
        if unknown:
            raise ConfigError(f"unknown bench mode `{unknown[0]}`; modes: {', '.join(MODE_NAMES)}")
        if "baseline" not in self.modes:
            raise ConfigError("the modes must include `baseline` (the ratios refer to it)")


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
        rti = next((m for m in self.modes if m.name == "rti"), None)
        if rti is not None and "u_deviation_vs_converged" in rti.extra:
            lines.append(
                f"rti: max |u - u_converged| {rti.extra['u_deviation_vs_converged']:.3g} N m along the loop; "
                f"terminal error {rti.extra['terminal_error_vs_converged']:+.2%} vs converged; "
                f"preparation median {rti.extra['preparation_median_s'] * 1e3:.2f} ms; "
                f"feedback by QP solver in {rti.extra['feedback_qp_steps']} of {rti.extra['feedback_steps']} steps"
            )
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


# -- the baseline: a plain Opti + IPOPT script ----------------------------------------------------


class OptiBaseline:
    """A shrinking-horizon loop as a typical CasADi user writes it (kept for the benchmark).

    One ``casadi.Opti`` per horizon length, built before the loop; RK4 written out; IPOPT
    with default options except printing, ``expand`` on (as CasADi's examples advise); the
    shifted previous solution as the (primal) guess.
    """

    def __init__(self, settings: ShrinkingHorizonSettings) -> None:
        started = time.perf_counter()
        self.settings = settings
        p = settings.params
        x = ca.SX.sym("x", 4)
        u = ca.SX.sym("u", 2)
        c2, s2 = ca.cos(x[1]), ca.sin(x[1])
        B = ca.vertcat(ca.horzcat(p.b1 + p.b2 * c2, p.b3 + p.b4 * c2), ca.horzcat(p.b3 + p.b4 * c2, p.b5))
        C = -p.c1 * s2 * ca.vertcat(ca.horzcat(x[3], x[2] + x[3]), ca.horzcat(-x[2], 0))
        g = ca.vertcat(p.g1 * ca.cos(x[0]) + p.g2 * ca.cos(x[0] + x[1]), p.g2 * ca.cos(x[0] + x[1]))
        ddq = ca.solve(B, u - ca.mtimes(C, x[2:4]) - g)
        f = ca.Function("f", [x, u], [ca.vertcat(x[2:4], ddq)])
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
        self._previous: tuple[NDArray, NDArray] | None = None

    def _build(self, n: int) -> tuple[ca.Opti, Any, Any, Any, Any]:
        s = self.settings
        opti = ca.Opti()
        X = opti.variable(4, n + 1)
        U = opti.variable(2, n)
        X0 = opti.parameter(4)
        W = opti.parameter()
        cost: Any = 0
        for k in range(n):
            cost += s.h * (s.R[0] * U[0, k] ** 2 + s.R[1] * U[1, k] ** 2)
            opti.subject_to(X[:, k + 1] == self.F(X[:, k], U[:, k]))
        target = ca.DM(s.x_target)
        opti.minimize(cost + W * ca.sumsqr(X[:, n] - target))
        opti.subject_to(X[:, 0] == X0)
        opti.subject_to(opti.bounded(-s.bounds.u_max[0], U[0, :], s.bounds.u_max[0]))
        opti.subject_to(opti.bounded(-s.bounds.u_max[1], U[1, :], s.bounds.u_max[1]))
        opti.subject_to(opti.bounded(-s.bounds.dq_max[0], X[2, 1:], s.bounds.dq_max[0]))
        opti.subject_to(opti.bounded(-s.bounds.dq_max[1], X[3, 1:], s.bounds.dq_max[1]))
        opti.solver(
            "ipopt", {"print_time": False, "expand": True}, {"print_level": 0, "sb": "yes", "tol": 1e-8}
        )
        return opti, X, U, X0, W

    def run(self, x0: Sequence[float]) -> tuple[list[float], NDArray[np.float64], float]:
        """The closed loop from x0: (step solve times, final state, wall time incl. plant)."""
        s = self.settings
        plant_model = arm_model(ArmParameters.benchmark()).f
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
                opti.set_initial(U, np.zeros((2, n)))
            else:
                opti.set_initial(X, previous[0][:, m:])
                opti.set_initial(U, previous[1][:, m:])
            t = time.perf_counter()
            solution = opti.solve()
            times.append(time.perf_counter() - t)
            xs = np.asarray(solution.value(X)).reshape(4, n + 1)
            us = np.asarray(solution.value(U)).reshape(2, n)
            previous = (xs, us)
            for j in range(min(m, n)):
                uk = us[:, j]
                sol = solve_ivp(
                    lambda _t, xv, uk=uk: np.asarray(plant_model(xv, uk)).ravel(),
                    (0.0, s.h),
                    x,
                    method="RK45",
                    rtol=1e-10,
                    atol=1e-10,
                )
                x = sol.y[:, -1]
        return times, x, time.perf_counter() - started


# -- modes -------------------------------------------------------------------------------------------


RK45_PLANT = "solve_ivp RK45, rtol = atol = 1e-10"
COMPILED_PLANT = "compiled RK4, 1 ms substeps"


@dataclass
class _Mode:
    name: str
    description: str
    run: Callable[[], tuple[list[float], NDArray[np.float64], float, dict[str, Any]]]
    build_time_s: float
    plant: str
    prepare_time_s: float = 0.0


def _robotmpc_mode(
    name: str, description: str, controller: Any, plant: Plant, settings: ShrinkingHorizonSettings
) -> _Mode:
    def run() -> tuple[list[float], NDArray[np.float64], float, dict[str, Any]]:
        started = time.perf_counter()
        result = simulate_closed_loop(controller, plant, REPORT_START)
        wall = time.perf_counter() - started
        extra: dict[str, Any] = {"failures": result.failures, "_result": result}
        return list(result.solve_times), result.x_final, wall, extra

    plant_name = COMPILED_PLANT if isinstance(plant.method, CompiledRK4) else RK45_PLANT
    return _Mode(name, description, run, controller.build_time_s, plant_name)


def _build_modes(config: BenchConfig) -> tuple[list[_Mode], dict[str, Any]]:
    settings = report_settings(config.tf)
    fast_plant = Plant(ArmParameters.benchmark(), method=CompiledRK4())
    fast_plant.simulate(REPORT_START, np.zeros((1, 2)), settings.h)  # compiled (or loaded) now
    modes: list[_Mode] = []
    helpers: dict[str, Any] = {}
    for name in config.modes:
        started = time.perf_counter()
        if name == "baseline":
            baseline = OptiBaseline(settings)

            def run_baseline(
                b: OptiBaseline = baseline,
            ) -> tuple[list[float], NDArray, float, dict[str, Any]]:
                times, x, wall = b.run(REPORT_START)
                return times, x, wall, {}

            modes.append(_Mode(name, "Opti + IPOPT script", run_baseline, baseline.build_time_s, RK45_PLANT))
            continue
        if name == "rti":
            controller: Any = RealTimeIterationMpc(settings)
            description = "real-time iteration (feedback phase timed), prepared"
        else:
            backends: dict[str, ControllerBackend | None] = {
                "ipopt-per-horizon": PerHorizonIpopt(),
                "ipopt-pinned": PinnedIpopt(),
                "fatrop-pinned": PinnedFatrop(),
                "sqp": None,
            }
            backend = backends[name]
            controller = ShrinkingHorizonMpc(replace(settings, backend=backend))
            description = {
                "ipopt-per-horizon": "robotmpc's original controller (cold first step)",
                "ipopt-pinned": "IPOPT on the pinned NLP, warm duals, prepared",
                "fatrop-pinned": "fatrop on the pinned NLP (cold first step by IPOPT)",
                "sqp": "default: compiled SQP to convergence, prepared",
            }[name]
            if name == "sqp":
                helpers["converged"] = controller
        controller.prebuild()
        build_time = time.perf_counter() - started
        # The first step's problem solved once from the nominal start, before any loop (its
        # time reported apart); the original controller stays unprepared for reference, and
        # fatrop's first step is IPOPT's cold solve anyway.
        unprepared = ("ipopt-per-horizon", "fatrop-pinned")
        prepare_time = 0.0 if name in unprepared else controller.prepare()
        plant = Plant(ArmParameters.benchmark()) if name == "ipopt-per-horizon" else fast_plant
        mode = _robotmpc_mode(name, description, controller, plant, settings)
        mode.build_time_s = build_time
        mode.prepare_time_s = prepare_time
        modes.append(mode)
    return modes, helpers


def _rti_accuracy(result: ClosedLoopResult, converged: ShrinkingHorizonMpc) -> dict[str, Any]:
    """Each RTI step's first input against the converged controller's from the same estimate."""
    previous = None
    worst = 0.0
    for k, (x_hat, plan) in enumerate(zip(result.x_hat, result.plans, strict=True)):
        reference, _, _ = converged.plan(k, x_hat, previous)
        previous = reference if reference.success else previous
        worst = max(worst, float(np.max(np.abs(plan.u[0] - reference.u[0]))))
    return {"u_deviation_vs_converged": worst}


# -- Monte Carlo ---------------------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_setup(tf: float, noise: float) -> None:
    settings = report_settings(tf)
    controller = ShrinkingHorizonMpc(settings)
    controller.prepare()  # built and prepared once per process
    _WORKER.update(
        controller=controller,
        plant=Plant(ArmParameters.benchmark(), method=CompiledRK4()),
        sensor=Sensor(noise),
        scenario=ClosedLoopScenario(
            settings=settings, estimator=EstimatorKind.NOISY, noise_std=(noise,) * 4, seed=0
        ),
    )


def _worker_run(seed: int) -> tuple[float, float, int]:
    """One noisy closed loop: (max |terminal error|, first step's solve time, failures)."""
    result = simulate_closed_loop(
        _WORKER["controller"],
        _WORKER["plant"],
        REPORT_START,
        estimator=MeasuredState(),
        sensor=_WORKER["sensor"],
        rng=seed,
    )
    return float(np.max(np.abs(result.terminal_error))), float(result.solve_times[0]), result.failures


def _worker_scenario(seed: int) -> tuple[float, float, int]:
    """The same run as a study runs it: ``run_scenario`` with the scenario's own plant."""
    scenario = replace(_WORKER["scenario"], seed=seed)
    result = run_scenario(scenario, _WORKER["controller"], prepare=True)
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
    started = time.perf_counter()
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_worker_setup, initargs=(config.tf, config.mc_noise_std)) as pool:
        pool.map(_worker_run, range(workers), chunksize=1)  # every worker built and warm
        pool.map(_worker_scenario, range(workers), chunksize=1)
        setup = time.perf_counter() - started
        compiled = _pool_runs(pool, _worker_run, config.mc_runs, workers)
        scenario = _pool_runs(pool, _worker_scenario, config.mc_runs, workers)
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
    say("building the modes' solvers")
    modes, helpers = _build_modes(config)
    samples: dict[str, dict[str, list[Any]]] = {
        m.name: {"steps": [], "first": [], "wall": [], "x_final": [], "extra": []} for m in modes
    }
    for repetition in range(config.repetitions):
        say(f"repetition {repetition + 1}/{config.repetitions}")
        for mode in modes:
            times, x_final, wall, run_extra = mode.run()
            record = samples[mode.name]
            record["steps"] += times[1:]
            record["first"].append(times[0])
            record["wall"].append(wall)
            record["x_final"].append(x_final)
            record["extra"].append(run_extra)
    target = np.asarray(report_settings(config.tf).x_target)
    baseline_median = float(np.median(samples["baseline"]["steps"]))
    results = []
    converged_error = None
    for mode in modes:
        record = samples[mode.name]
        steps = np.asarray(record["steps"]) if record["steps"] else np.asarray(record["first"])
        error = float(np.max(np.abs(record["x_final"][-1] - target)))
        extra: dict[str, Any] = {
            "terminal_error_vector": (record["x_final"][-1] - target).tolist(),
            "failures": int(sum(e.get("failures", 0) for e in record["extra"])),
        }
        if mode.name == "sqp":
            converged_error = error
            last = record["extra"][-1]["_result"]
            extra["sqp_qp_solver_steps"] = int(
                sum(bool(p.stats.get("sqp_qp_solver_calls")) for p in last.plans)
            )
            extra["sqp_conic_qp_steps"] = int(
                sum(bool(p.stats.get("sqp_conic_qp_calls")) for p in last.plans)
            )
            extra["ipopt_fallback_steps"] = int(
                sum(bool(p.stats.get("sqp_fallback_to_ipopt")) for p in last.plans)
            )
        if mode.name == "rti":
            last = record["extra"][-1]["_result"]
            preparation = [p.stats.get("preparation_time_s", 0.0) for p in last.plans[1:]]
            extra["preparation_median_s"] = float(np.median(preparation)) if preparation else 0.0
            extra["feedback_steps"] = len(last.plans) - 1
            extra["feedback_qp_steps"] = int(sum(p.stats.get("feedback") == "qp" for p in last.plans))
            converged = helpers.get("converged")
            if converged is not None:
                extra.update(_rti_accuracy(last, converged))
        median = float(np.median(steps))
        results.append(
            ModeResult(
                name=mode.name,
                description=mode.description,
                step_median_s=median,
                step_p95_s=float(np.percentile(steps, 95)),
                step_max_s=float(np.max(steps)),
                first_step_s=float(np.median(record["first"])),
                loop_wall_s=float(np.median(record["wall"])),
                terminal_error=error,
                ratio_vs_baseline=baseline_median / median if median > 0 else math.inf,
                build_time_s=mode.build_time_s,
                plant=mode.plant,
                prepare_time_s=mode.prepare_time_s,
                extra=extra,
            )
        )
    if converged_error is not None:
        for i, result in enumerate(results):
            if result.name == "rti":
                relative = (result.terminal_error - converged_error) / converged_error
                results[i] = replace(result, extra={**result.extra, "terminal_error_vs_converged": relative})
    say("monte carlo")
    monte_carlo = _monte_carlo(config)
    machine = {
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "casadi": ca.CasadiMeta.version(),
        "platform": platform.platform(),
    }
    return BenchReport(
        modes=tuple(results),
        monte_carlo=monte_carlo,
        machine=machine,
        config=config,
        total_time_s=time.perf_counter() - started,
    )
