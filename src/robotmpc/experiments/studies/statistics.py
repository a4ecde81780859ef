"""Statistics of a study per configuration: the answer to single random draws.

Per configuration and metric: mean, median, standard deviation (ddof = 1), 90th percentile
and maximum, over the runs that produced numbers (runs that raised are counted in
``errors`` and left out; runs with a failed solve are real outcomes of the controller and
stay in, counted in ``failures``).

Metrics, named after the study model's states and inputs (for the two-link arm):
``abs_err_q1 .. abs_err_dq2`` the absolute terminal error per state (in the state's unit,
rad, rad/s), ``energy`` integral u'Ru dt of the commanded input, ``tv_u1, tv_u2`` the input
trembling: total variation of each input over the last second (in the input's unit, N m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from robotmpc.experiments.studies.storage import LEGACY_VARIABLES, StudyStore, manifest_variables
from robotmpc.models.base import Variables

__all__ = [
    "METRICS",
    "METRIC_UNITS",
    "ConfigurationStatistics",
    "MetricSummary",
    "StudyStatistics",
    "metric_columns",
    "metric_units",
    "metrics_of",
    "study_statistics",
    "summarize",
]


def _squared(unit: str) -> str:
    """``N m`` -> ``N^2 m^2``: each factor of a unit squared."""
    return " ".join(f"{part}^2" if part.isalnum() else f"({part})^2" for part in unit.split())


def metrics_of(variables: Variables) -> tuple[str, ...]:
    """The metrics of a study: |terminal error| per state, energy, the tip's distance from
    its target (arms with a tip frame), trembling per input."""
    return (
        *(f"abs_err_{name}" for name in variables.x_names),
        "energy",
        *(("tip_error",) if variables.tip else ()),
        *(f"tv_{name}" for name in variables.u_names),
    )


def metric_units(variables: Variables) -> dict[str, str]:
    """Each metric's unit: the state's, the input's squared times s (energy), the input's."""
    units = dict(zip((f"abs_err_{n}" for n in variables.x_names), variables.x_units, strict=True))
    input_units = set(variables.u_units)
    units["energy"] = f"{_squared(variables.u_units[0])} s".strip() if len(input_units) == 1 else "mixed"
    units.update(zip((f"tv_{n}" for n in variables.u_names), variables.u_units, strict=True))
    if variables.tip:
        units["tip_error"] = "m"
    return units


METRICS: tuple[str, ...] = metrics_of(LEGACY_VARIABLES)
"""The metrics of a two-link study (``metrics_of`` gives any study's)."""
METRIC_UNITS: dict[str, str] = metric_units(LEGACY_VARIABLES)
"""Their units (``metric_units`` gives any study's)."""
STATISTICS = ("mean", "median", "std", "p90", "max")


@dataclass(frozen=True)
class MetricSummary:
    """Mean, median, std (ddof = 1; NaN for one value), 90th percentile, max over ``n`` runs."""

    n: int
    mean: float
    median: float
    std: float
    p90: float
    max: float

    @classmethod
    def of(cls, values: np.ndarray) -> MetricSummary:
        finite = values[np.isfinite(values)]
        n = int(finite.size)
        if n == 0:
            nan = float("nan")
            return cls(0, nan, nan, nan, nan, nan)
        return cls(
            n=n,
            mean=float(np.mean(finite)),
            median=float(np.median(finite)),
            std=float(np.std(finite, ddof=1)) if n > 1 else float("nan"),
            p90=float(np.percentile(finite, 90)),
            max=float(np.max(finite)),
        )

    def to_dict(self) -> dict[str, float | int | None]:
        return {
            "n": self.n,
            **{name: _json_float(getattr(self, name)) for name in STATISTICS},
        }


@dataclass(frozen=True)
class ConfigurationStatistics:
    """One configuration: its varied settings, run counts and the metrics' summaries."""

    config_id: int
    label: str
    settings: Mapping[str, Any]
    runs: int
    failures: int
    errors: int
    step_failures: int
    metrics: Mapping[str, MetricSummary]

    def to_dict(self) -> dict[str, Any]:
        return {
            "config_id": self.config_id,
            "label": self.label,
            "settings": dict(self.settings),
            "runs": self.runs,
            "failures": self.failures,
            "errors": self.errors,
            "step_failures": self.step_failures,
            "statistics": {name: summary.to_dict() for name, summary in self.metrics.items()},
        }


@dataclass(frozen=True)
class StudyStatistics:
    """The per-configuration table of a study."""

    name: str
    axes: tuple[str, ...]
    n_runs: int
    stored_runs: int
    rows: tuple[ConfigurationStatistics, ...]
    variables: Variables = LEGACY_VARIABLES

    @property
    def metrics(self) -> tuple[str, ...]:
        return metrics_of(self.variables)

    @property
    def units(self) -> dict[str, str]:
        return metric_units(self.variables)

    def to_dict(self) -> dict[str, Any]:
        """One JSON-ready object; ``rows`` holds per configuration the settings and statistics."""
        units = self.units
        return {
            "name": self.name,
            "axes": list(self.axes),
            "n_runs": self.n_runs,
            "stored_runs": self.stored_runs,
            "metrics": {name: units[name] for name in self.metrics},
            "rows": [row.to_dict() for row in self.rows],
        }

    def format_table(self, metrics: Sequence[str] | None = None) -> str:
        """The table as text: a header line per configuration, a line per metric (default all)."""
        metrics = self.metrics if metrics is None else metrics
        units = self.units
        lines = [
            f"study {self.name}: {self.stored_runs} of {self.n_runs} runs stored, "
            f"{len(self.rows)} configurations"
        ]
        width = max([len("metric"), *(len(name) for name in metrics)]) + 2  # joint names are long
        unit_width = max([len("unit"), *(len(units[name]) for name in metrics)]) + 2
        head = f"  {'metric':<{width}}{'unit':<{unit_width}}" + "".join(f"{name:>12}" for name in STATISTICS)
        for row in self.rows:
            lines.append("")
            lines.append(
                f"[{row.config_id}] {row.label}: {_counted(row.runs, 'run')}, {row.failures} failed "
                f"({row.errors} raised, {_counted(row.step_failures, 'failed solve')})"
            )
            lines.append(head)
            for name in metrics:
                summary = row.metrics[name]
                cells = "".join(f"{_cell(getattr(summary, s)):>12}" for s in STATISTICS)
                lines.append(f"  {name:<{width}}{units[name]:<{unit_width}}{cells}")
        return "\n".join(lines)


def _counted(count: int, noun: str) -> str:
    """``1 run``, ``3 runs``."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def _cell(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.4e}"


def _json_float(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _table_variables(table: pa.Table) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """State and input names of a summary table, from its ``err_*`` and ``tv_*`` columns."""
    states = tuple(name.removeprefix("err_") for name in table.column_names if name.startswith("err_"))
    inputs = tuple(name.removeprefix("tv_") for name in table.column_names if name.startswith("tv_"))
    return states, inputs


def metric_columns(table: pa.Table, variables: Variables | None = None) -> dict[str, np.ndarray]:
    """The metrics of every row of a summary table, as float arrays (in ``metrics_of`` order).

    ``variables``: the study's states and inputs (default: read from the table's columns).
    """
    if variables is None:
        states, inputs = _table_variables(table)
    else:
        states, inputs = variables.x_names, variables.u_names
    columns: dict[str, np.ndarray] = {}
    for state in states:
        columns[f"abs_err_{state}"] = np.abs(np.asarray(table.column(f"err_{state}"), dtype=float))
    tip = ("tip_error",) if "tip_error" in table.column_names else ()
    for name in ("energy", *tip, *(f"tv_{u}" for u in inputs)):
        columns[name] = np.asarray(table.column(name), dtype=float)
    return columns


def summarize(table: pa.Table, manifest: Mapping[str, Any]) -> StudyStatistics:
    """The statistics of a summary table (``StudyStore.read_summary``) of the study in ``manifest``."""
    configurations = manifest["configurations"]
    variables = manifest_variables(manifest)
    metric_names = metrics_of(variables)
    stored = table.num_rows
    rows: list[ConfigurationStatistics] = []
    if stored:
        config_ids = np.asarray(table.column("config_id"))
        status = np.asarray(table.column("status").to_pylist(), dtype=object)
        step_failures = np.asarray(table.column("step_failures"))
        metrics = metric_columns(table, variables)
    for configuration in configurations:
        config_id = int(configuration["config_id"])
        mask = config_ids == config_id if stored else np.zeros(0, dtype=bool)
        if not mask.any():
            continue
        rows.append(
            ConfigurationStatistics(
                config_id=config_id,
                label=str(configuration["label"]),
                settings=dict(configuration["settings"]),
                runs=int(mask.sum()),
                failures=int(np.sum(status[mask] != "ok")),
                errors=int(np.sum(status[mask] == "error")),
                step_failures=int(np.sum(step_failures[mask])),
                metrics={name: MetricSummary.of(metrics[name][mask]) for name in metric_names},
            )
        )
    return StudyStatistics(
        name=str(manifest["name"]),
        axes=tuple(manifest.get("axes", ())),
        n_runs=int(manifest["n_runs"]),
        stored_runs=stored,
        rows=tuple(rows),
        variables=variables,
    )


def study_statistics(directory: str | Path) -> StudyStatistics:
    """The statistics of the study stored in ``directory``."""
    store = StudyStore(directory)
    return summarize(store.read_summary(), store.read_manifest())
