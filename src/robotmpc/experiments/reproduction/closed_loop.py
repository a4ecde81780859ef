"""Reproduction of the report's section 3: Table 3, the figure-10 check and figure 12's noisy runs.

Two controller settings are compared with Table 3:

- the report's stated settings: soft terminal weight w = 1e7 (P = I), fixed, h = 0.1 s;
- robotmpc's: the exact terminal state, with a soft retry at w = 1e10 where it is out of
  reach (the last step, whose single interval has fewer inputs than terminal conditions).

With a fixed soft weight the nominal loop repeats the open-loop soft solution (principle of
optimality), whose terminal error at w = 1e7 is about 0.22 rad: far above Table 3's. The
report's Table 3 therefore cannot come from its stated weight; the exact terminal state does
meet its magnitudes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from robotmpc.control.loop import ClosedLoopResult
from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.reproduction.table import ComparisonRow
from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, run_scenario
from robotmpc.limits import check_limit
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import ExactTerminal, SoftTerminal

__all__ = [
    "TABLE3_COLUMNS",
    "ClosedLoopReproduction",
    "NoisyConfiguration",
    "NoisyStatistics",
    "reproduce_closed_loop",
]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Table3Column:
    """One column of Table 3: the controller's model and the control interval (None: open loop)."""

    name: str
    mismatched: bool
    delta: float | None
    report: tuple[float, ...]


TABLE3_COLUMNS = (
    Table3Column("open loop, correct", False, None, (0.0462, 0.0674, 0.1091, 0.0859)),
    Table3Column("closed loop, correct, 0.2 s", False, 0.2, (0.0088, 0.0051, 0.0030, 0.0010)),
    Table3Column("open loop, mismatched", True, None, (0.4742, 0.6235, 1.077, 0.8646)),
    Table3Column("closed loop, mismatched, 0.2 s", True, 0.2, (0.0062, 0.0055, 0.0341, 0.0129)),
    Table3Column("closed loop, mismatched, 0.1 s", True, 0.1, (0.0012, 0.0043, 0.01695, 0.0026)),
)


@dataclass(frozen=True)
class NoisyConfiguration:
    """One of figure 12's cases; ``report`` is the report's single draw where it shows one."""

    delta: float
    noise_std: float
    schedule: TerminalWeightSchedule
    report: tuple[float, ...] | None = None

    @property
    def label(self) -> str:
        return f"delta {self.delta:g} s, noise {self.noise_std:g}, {self.schedule.value} weight"


# Figure 12's panels (a) to (f). Panel (f) is captioned "fixed" although it repeats (e)'s
# settings with other numbers; by its place in the grid it is the shrinking case.
FIGURE12 = (
    NoisyConfiguration(0.2, 0.2, TerminalWeightSchedule.FIXED, (0.1092, 0.0024, -0.1122, -0.0196)),
    NoisyConfiguration(0.2, 0.2, TerminalWeightSchedule.SHRINKING, (-0.2969, -0.1291, 0.0160, 0.0417)),
    NoisyConfiguration(0.1, 0.2, TerminalWeightSchedule.FIXED, (0.0092, 0.0250, -0.0814, -0.0552)),
    NoisyConfiguration(0.1, 0.2, TerminalWeightSchedule.SHRINKING, (-0.1042, -0.2038, -0.1002, -0.3449)),
    NoisyConfiguration(0.2, 0.1, TerminalWeightSchedule.FIXED, (0.0837, 0.0061, 0.0754, -0.1243)),
    NoisyConfiguration(0.2, 0.1, TerminalWeightSchedule.SHRINKING, (-0.0700, -0.1177, -0.3115, 0.0254)),
    NoisyConfiguration(0.1, 0.1, TerminalWeightSchedule.FIXED),
    NoisyConfiguration(0.1, 0.1, TerminalWeightSchedule.SHRINKING),
)


@dataclass(frozen=True)
class NoisyStatistics:
    """Terminal errors and trembling of one configuration over many seeds.

    ``errors`` is (seeds, nx) of |x(tf) - x_target|; ``variation`` (seeds, nu) the total variation
    of each input over the last second (N m); ``failures`` the failed solves over all runs.
    """

    configuration: NoisyConfiguration
    seeds: tuple[int, ...]
    errors: np.ndarray
    variation: np.ndarray
    failures: int

    @property
    def median_error(self) -> np.ndarray:
        return np.median(self.errors, axis=0)

    @property
    def worst_error(self) -> np.ndarray:
        return np.max(self.errors, axis=0)

    @property
    def median_variation(self) -> np.ndarray:
        return np.median(self.variation, axis=0)


@dataclass(frozen=True)
class ClosedLoopReproduction:
    """Table 3 under both settings, the figure-10 check, and figure 12's statistics."""

    rows: tuple[ComparisonRow, ...]
    table3: dict[str, dict[str, ClosedLoopResult]] = field(default_factory=dict)
    figure10: dict[str, ClosedLoopResult] = field(default_factory=dict)
    noisy: tuple[NoisyStatistics, ...] = ()


def report_settings(**changes: object) -> ShrinkingHorizonSettings:
    """The report's stated controller: soft terminal w = 1e7, P = I, fixed weight, h = 0.1 s."""
    return ShrinkingHorizonSettings(terminal=SoftTerminal(1e7), **changes)  # type: ignore[arg-type]


def robotmpc_settings(**changes: object) -> ShrinkingHorizonSettings:
    """robotmpc's controller for Table 3: exact terminal state, soft retry at w = 1e10."""
    return ShrinkingHorizonSettings(terminal=ExactTerminal(), fallback_weight=1e10, **changes)  # type: ignore[arg-type]


def reproduce_closed_loop(
    *,
    seeds: int = 20,
    configurations: Sequence[NoisyConfiguration] = FIGURE12,
    progress: Callable[[str], None] | None = None,
) -> ClosedLoopReproduction:
    """Run Table 3 (both settings), the figure-10 check and ``seeds`` draws of each noisy case."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"`seeds` must be an integer >= 1, got {seeds!r}")
    check_limit(seeds * max(1, len(configurations)), "runs", "seeds x noisy configurations")
    say = progress or (lambda message: logger.info("%s", message))
    benchmark, mismatched = arm_model(ArmParameters.benchmark()), arm_model(ArmParameters.mismatched())
    states = tuple(zip(benchmark.x_names, benchmark.x_units, strict=True))
    rows: list[ComparisonRow] = []
    table3: dict[str, dict[str, ClosedLoopResult]] = {}
    controllers: dict[ShrinkingHorizonSettings, ShrinkingHorizonMpc] = {}

    def run(scenario: ClosedLoopScenario) -> ClosedLoopResult:
        controller = controllers.get(scenario.settings)
        if controller is None:
            controller = controllers[scenario.settings] = ShrinkingHorizonMpc(scenario.settings)
        return run_scenario(scenario, controller)

    for label, make in (
        ("report's settings (w = 1e7)", report_settings),
        ("robotmpc (exact terminal)", robotmpc_settings),
    ):
        table3[label] = {}
        for column in TABLE3_COLUMNS:
            say(f"Table 3, {label}: {column.name}")
            settings = make(
                model=mismatched if column.mismatched else benchmark,
                delta=column.delta if column.delta is not None else 3.0,
            )
            result = run(ClosedLoopScenario(settings=settings, plant_model=benchmark))
            table3[label][column.name] = result
            for i, (name, unit) in enumerate(states):
                note = f"{result.failures} failed steps" if result.failures else ""
                rows.append(
                    ComparisonRow(
                        f"Table 3, {column.name}; {label}",
                        f"|error {name}|",
                        float(abs(result.terminal_error[i])),
                        column.report[i],
                        unit,
                        note,
                    )
                )

    figure10 = {
        "report's settings (w = 1e7)": table3["report's settings (w = 1e7)"]["closed loop, correct, 0.2 s"],
        "robotmpc (exact terminal)": table3["robotmpc (exact terminal)"]["closed loop, correct, 0.2 s"],
    }
    for label, result in figure10.items():
        rows.append(
            ComparisonRow(
                f"figure 10, no noise, no mismatch, delta 0.2 s; {label}",
                "max plan deviation",
                result.max_plan_deviation(),
                None,
                "N m",
                "consecutive plans on their common interval; 0 in exact arithmetic",
            )
        )

    noisy: list[NoisyStatistics] = []
    for configuration in configurations:
        say(f"figure 12: {configuration.label}, {seeds} seeds")
        settings = report_settings(
            model=benchmark, delta=configuration.delta, schedule=configuration.schedule
        )
        results = [
            run(
                ClosedLoopScenario(
                    settings=settings,
                    plant_model=benchmark,
                    estimator=EstimatorKind.NOISY,
                    noise_std=(configuration.noise_std,) * benchmark.nx,
                    seed=seed,
                )
            )
            for seed in range(seeds)
        ]
        stats = NoisyStatistics(
            configuration=configuration,
            seeds=tuple(range(seeds)),
            errors=np.array([np.abs(r.terminal_error) for r in results]),
            variation=np.array([r.input_variation(1.0) for r in results]),
            failures=sum(r.failures for r in results),
        )
        noisy.append(stats)
        for i, (name, unit) in enumerate(states):
            report = None if configuration.report is None else abs(configuration.report[i])
            rows.append(
                ComparisonRow(
                    f"figure 12, {configuration.label}",
                    f"median |error {name}| over {seeds} seeds",
                    float(stats.median_error[i]),
                    report,
                    unit,
                    f"worst {stats.worst_error[i]:.4f}; report: one draw",
                )
            )
        rows.append(
            ComparisonRow(
                f"figure 12, {configuration.label}",
                "median input variation, last 1 s (u1, u2)",
                float(stats.median_variation[0]),
                None,
                "N m",
                f"u2: {stats.median_variation[1]:.1f} N m; failed steps {stats.failures}",
            )
        )
    return ClosedLoopReproduction(rows=tuple(rows), table3=table3, figure10=figure10, noisy=tuple(noisy))
