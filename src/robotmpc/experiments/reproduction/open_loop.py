"""Reproduction of the report's section 2: open-loop optimal control.

Each experiment solves one or more problems and turns the solutions into comparison rows.
The solutions are kept so that figures can be drawn from the same numbers.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from robotmpc.experiments.reproduction.table import ComparisonRow
from robotmpc.experiments.studies.multistart import multistart
from robotmpc.models.integrators import RK4, Collocation, ExplicitEuler, Heun, Integrator
from robotmpc.models.two_link import ArmParameters, arm_model, joint_order
from robotmpc.ocp.problems import (
    FixedTimeProblem,
    GuidingConstraints,
    JointOrder,
    MinimumTimeProblem,
    SoftTerminal,
)
from robotmpc.ocp.results import OcpResult
from robotmpc.ocp.solver import OcpSolver
from robotmpc.ocp.transcription import MultipleShooting

__all__ = ["OpenLoopReproduction", "extrapolate_limit", "reproduce_open_loop"]

logger = logging.getLogger(__name__)

# The report's numbers (section 2, figures 2 to 7).
REPORT_EXACT_COST = 6.5404e6
REPORT_EXACT_ITERATIONS = 25
REPORT_OTHER_OPTIMUM_COST = 6.8751e6
REPORT_SOFT = {1e6: (1.9290e6, 29), 1e7: (4.0833e6, 30), 1e8: (5.9909e6, 34)}
REPORT_MIN_TIME = {(0.0, 0.0): 2.303, (0.0, 1e-6): 2.313, (0.0, 1e-4): 3.696}

DEFAULT_N_SWEEP = (10, 20, 30, 60, 100, 200)
DEFAULT_MIN_TIME_N = (30, 60, 120, 240)


@dataclass(frozen=True)
class OpenLoopReproduction:
    """The rows of the section-2 table and the solutions behind them (by experiment name)."""

    rows: tuple[ComparisonRow, ...]
    solutions: dict[str, OcpResult] = field(default_factory=dict)
    cost_over_N: dict[int, OcpResult] = field(default_factory=dict)
    cost_over_integrator: dict[str, OcpResult] = field(default_factory=dict)
    min_time_over_N: dict[int, OcpResult] = field(default_factory=dict)
    min_time_limit_s: float | None = None


def extrapolate_limit(values: Sequence[float]) -> tuple[float, float]:
    """Richardson extrapolation of a sequence computed with h halved each time.

    Returns (limit, observed order) from the last three values.
    """
    if len(values) < 3:
        raise ValueError("extrapolation needs at least three values")
    a, b, c = values[-3:]
    d1, d2 = a - b, b - c
    if d1 == 0 or d2 == 0 or d1 * d2 < 0:
        return c, math.nan
    order = math.log2(d1 / d2)
    return c - d2 / (2**order - 1), order


def _integrator_label(integrator: Integrator) -> str:
    if isinstance(integrator, Collocation):
        return f"collocation-{integrator.scheme}-{integrator.degree}"
    return integrator.name


def _optimum_note(result: OcpResult) -> str:
    relation = ">=" if joint_order(result) == "joint2-later" else "<="
    peak1, peak2 = result.peak_times()
    return (
        f"{result.status.value}; dq1 {relation} dq2 early; speed peaks at {peak1:.1f} s (joint 1),"
        f" {peak2:.1f} s (joint 2)"
    )


def reproduce_open_loop(
    params: ArmParameters | None = None,
    *,
    n_sweep: Sequence[int] = DEFAULT_N_SWEEP,
    min_time_n: Sequence[int] = DEFAULT_MIN_TIME_N,
    starts: int = 16,
    progress: Callable[[str], None] | None = None,
) -> OpenLoopReproduction:
    """Solve the report's section-2 experiments and compare with its numbers.

    ``starts`` initial guesses are tried for the exact-terminal problem and each guided one
    (a multi-start search: the report's numbers came from one guess).
    """
    params = params or ArmParameters.benchmark()
    model = arm_model(params)
    nq = model.nq  # x = [q, dq]: angle errors first, rate errors after
    say = progress or (lambda message: logger.info("%s", message))
    rows: list[ComparisonRow] = []
    solutions: dict[str, OcpResult] = {}

    def solve(name: str, problem: FixedTimeProblem | MinimumTimeProblem, **kw: Integrator) -> OcpResult:
        say(name)
        integrator = kw.get("integrator")
        transcription = MultipleShooting(integrator) if integrator is not None else None
        result = OcpSolver(problem, transcription).solve()
        if not result.success:
            logger.warning("%s: %s (%s)", name, result.message, result.solver_status)
        solutions[name] = result
        return result

    # -- exact terminal state, N = 30: the default guess, then a multi-start search ----------
    base = FixedTimeProblem(model=model)
    exact = solve("exact terminal", base)
    error = float(np.max(np.abs(exact.terminal_error)))
    rows += [
        ComparisonRow(
            "exact terminal, N=30, linear guess",
            "cost",
            exact.cost,
            REPORT_EXACT_COST,
            "N^2 m^2 s",
            f"{exact.status.value}; optimum type {joint_order(exact)}",
        ),
        ComparisonRow(
            "exact terminal, N=30, linear guess", "iterations", exact.iterations, REPORT_EXACT_ITERATIONS
        ),
        ComparisonRow(
            "exact terminal, N=30, linear guess", "max |terminal error|", error, None, "rad, rad/s"
        ),
    ]
    say(f"exact terminal: multi-start search from {starts} guesses")
    search = multistart(base, starts, seed=0)
    best = search.best
    if best is not None:
        solutions["exact terminal, best of starts"] = best
        optima = ", ".join(f"{o.cost:.5e} ({o.joint_order}, {o.count}x)" for o in search.optima)
        rows += [
            ComparisonRow(
                f"exact terminal, N=30, best of {starts} starts",
                "cost",
                best.cost,
                REPORT_EXACT_COST,
                "N^2 m^2 s",
                f"optimum type {joint_order(best)}; local optima found: {optima}",
            ),
            ComparisonRow(
                f"exact terminal, N=30, best of {starts} starts",
                "max |terminal error|",
                float(np.max(np.abs(best.terminal_error))),
                None,
                "rad, rad/s",
            ),
        ]
    # The guiding constraints pick one optimum each (figure 2). The report attributes its lower
    # optimum, 6.5404e6, to joint2-later and 6.8751e6 to joint2-earlier. Each guided problem is
    # searched from the same starts; its best optimum is compared with the report's.
    for windowed in (False, True):
        for order, report_cost in (
            (JointOrder.JOINT2_LATER, REPORT_EXACT_COST),
            (JointOrder.JOINT2_EARLIER, REPORT_OTHER_OPTIMUM_COST),
        ):
            label = f"guide {order.value}" + (" windowed" if windowed else "")
            say(f"{label}: multi-start search from {starts} guesses")
            guided = multistart(
                FixedTimeProblem(model=model, guide=GuidingConstraints(order, windowed)), starts, seed=0
            )
            result = guided.best
            if result is None:
                continue
            solutions[label] = result
            rows.append(
                ComparisonRow(
                    f"{label}, best of {starts} starts",
                    "cost",
                    result.cost,
                    report_cost,
                    "N^2 m^2 s",
                    _optimum_note(result) + f"; {len(guided.optima)} local optima of the guided problem",
                )
            )
    trapped = solve(
        "guide joint2-later, linear guess", FixedTimeProblem(model=model, guide=GuidingConstraints())
    )
    rows.append(
        ComparisonRow(
            "guide joint2-later, linear guess only",
            "cost",
            trapped.cost,
            None,
            "N^2 m^2 s",
            f"a local optimum of the guided problem; {100 * (trapped.cost / REPORT_OTHER_OPTIMUM_COST - 1):+.2f}% "
            "from the report's 6.8751e6",
        )
    )

    # -- soft terminal state (figure 3) ---------------------------------------------------
    for weight, (report_cost, report_iterations) in REPORT_SOFT.items():
        result = solve(
            f"soft terminal w={weight:g}", FixedTimeProblem(model=model, terminal=SoftTerminal(weight))
        )
        experiment = f"soft terminal, w={weight:.0e}"
        rows += [
            ComparisonRow(experiment, "stage cost", result.stage_cost, report_cost, "N^2 m^2 s"),
            ComparisonRow(experiment, "iterations", result.iterations, report_iterations),
            ComparisonRow(
                experiment,
                "|terminal angle error|",
                float(np.linalg.norm(result.terminal_error[:nq])),
                None,
                "rad",
            ),
            ComparisonRow(
                experiment,
                "|terminal rate error|",
                float(np.linalg.norm(result.terminal_error[nq:])),
                None,
                "rad/s",
            ),
        ]

    # -- cost over N (figure 4) and over integrators (figure 5) ---------------------------
    cost_over_N: dict[int, OcpResult] = {}
    for N in n_sweep:
        result = solve(f"exact terminal N={N}", FixedTimeProblem(model=model, N=N))
        cost_over_N[N] = result
        rows.append(
            ComparisonRow(
                f"cost over N, RK4, N={N}", "cost", result.cost, None, "N^2 m^2 s", result.status.value
            )
        )
        rows.append(ComparisonRow(f"cost over N, RK4, N={N}", "iterations", result.iterations))
    cost_over_integrator: dict[str, OcpResult] = {}
    integrators: tuple[Integrator, ...] = (
        ExplicitEuler(),
        Heun(),
        RK4(),
        Collocation(3, "legendre"),
        Collocation(3, "radau"),
    )
    for integrator in integrators:
        label = _integrator_label(integrator)
        result = solve(f"integrator {label}", base, integrator=integrator)
        cost_over_integrator[label] = result
        rows.append(
            ComparisonRow(
                f"integrator {label}, N=30", "cost", result.cost, None, "N^2 m^2 s", result.status.value
            )
        )
        rows.append(ComparisonRow(f"integrator {label}, N=30", "iterations", result.iterations))

    # -- minimum time (figures 6 and 7) ---------------------------------------------------
    min_time: dict[tuple[float, float], OcpResult] = {}
    for R, report_tf in REPORT_MIN_TIME.items():
        result = solve(f"minimum time R=diag{R}", MinimumTimeProblem(model=model, R=R))
        min_time[R] = result
        note = result.status.value
        if R != (0.0, 0.0):
            increase = result.tf / min_time[(0.0, 0.0)].tf - 1
            report_increase = report_tf / REPORT_MIN_TIME[(0.0, 0.0)] - 1
            note += f"; {100 * increase:+.2f}% over R=0 (report {100 * report_increase:+.2f}%)"
        rows.append(
            ComparisonRow(
                f"minimum time, R=diag({R[0]:g}, {R[1]:g}), N=30", "tf", result.tf, report_tf, "s", note
            )
        )
    min_time_over_N: dict[int, OcpResult] = {}
    for N in min_time_n:
        result = (
            min_time[(0.0, 0.0)]
            if N == 30
            else solve(f"minimum time N={N}", MinimumTimeProblem(model=model, N=N))
        )
        min_time_over_N[N] = result
        rows.append(
            ComparisonRow(f"minimum time over N, N={N}", "tf", result.tf, None, "s", result.status.value)
        )
    limit: float | None = None
    ordered = sorted(min_time_over_N)
    halving = all(b == 2 * a for a, b in itertools.pairwise(ordered))
    if len(ordered) >= 3 and halving:
        limit, observed_order = extrapolate_limit([min_time_over_N[N].tf for N in ordered])
        rows.append(
            ComparisonRow(
                "minimum time, N -> infinity (Richardson)",
                "tf",
                limit,
                REPORT_MIN_TIME[(0.0, 0.0)],
                "s",
                f"observed order {observed_order:.2f}",
            )
        )
    return OpenLoopReproduction(
        rows=tuple(rows),
        solutions=solutions,
        cost_over_N=cost_over_N,
        cost_over_integrator=cost_over_integrator,
        min_time_over_N=min_time_over_N,
        min_time_limit_s=limit,
    )
