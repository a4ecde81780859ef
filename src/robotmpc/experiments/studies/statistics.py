"""Statistics of a study per configuration: the answer to single random draws.

Per configuration and metric: mean, median, standard deviation (ddof = 1), 90th percentile
and maximum, over the runs that produced numbers (runs that raised are counted in
``errors`` and left out; runs with a failed solve are real outcomes of the controller and
stay in, counted in ``failures``).

Metrics: ``abs_err_q1 .. abs_err_dq2`` the absolute terminal error per state (rad, rad/s),
``energy`` integral u'Ru dt of the commanded input, ``tv_u1, tv_u2`` the input trembling:
total variation of each input over the last second (N m).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from robotmpc.experiments.studies.storage import STATE_NAMES, StudyStore

__all__ = [
    "METRICS",
    "METRIC_UNITS",
    "ConfigurationStatistics",
    "MetricSummary",
    "StudyStatistics",
    "study_statistics",
    "summarize",
]

METRICS: tuple[str, ...] = (*(f"abs_err_{s}" for s in STATE_NAMES), "energy", "tv_u1", "tv_u2")
METRIC_UNITS = {
    "abs_err_q1": "rad",
    "abs_err_q2": "rad",
    "abs_err_dq1": "rad/s",
    "abs_err_dq2": "rad/s",
    "energy": "N^2 m^2 s",
    "tv_u1": "N m",
    "tv_u2": "N m",
}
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

    def to_dict(self) -> dict[str, Any]:
        """One JSON-ready object; ``rows`` holds per configuration the settings and statistics."""
        return {
            "name": self.name,
            "axes": list(self.axes),
            "n_runs": self.n_runs,
            "stored_runs": self.stored_runs,
            "metrics": {name: METRIC_UNITS[name] for name in METRICS},
            "rows": [row.to_dict() for row in self.rows],
        }

    def format_table(self, metrics: Sequence[str] = METRICS) -> str:
        """The table as text: a header line per configuration, a line per metric."""
        lines = [
            f"study {self.name}: {self.stored_runs} of {self.n_runs} runs stored, "
            f"{len(self.rows)} configurations"
        ]
        head = f"  {'metric':<13}{'unit':<11}" + "".join(f"{name:>12}" for name in STATISTICS)
        for row in self.rows:
            lines.append("")
            lines.append(
                f"[{row.config_id}] {row.label}: {row.runs} runs, {row.failures} failed "
                f"({row.errors} raised, {row.step_failures} failed solves)"
            )
            lines.append(head)
            for name in metrics:
                summary = row.metrics[name]
                cells = "".join(f"{_cell(getattr(summary, s)):>12}" for s in STATISTICS)
                lines.append(f"  {name:<13}{METRIC_UNITS[name]:<11}{cells}")
        return "\n".join(lines)


def _cell(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.4e}"


def _json_float(value: float) -> float | None:
    return value if math.isfinite(value) else None


def metric_columns(table: pa.Table) -> dict[str, np.ndarray]:
    """The metrics of every row of a summary table, as float arrays."""
    columns: dict[str, np.ndarray] = {}
    for state in STATE_NAMES:
        columns[f"abs_err_{state}"] = np.abs(np.asarray(table.column(f"err_{state}"), dtype=float))
    for name in ("energy", "tv_u1", "tv_u2"):
        columns[name] = np.asarray(table.column(name), dtype=float)
    return columns


def summarize(table: pa.Table, manifest: Mapping[str, Any]) -> StudyStatistics:
    """The statistics of a summary table (``StudyStore.read_summary``) of the study in ``manifest``."""
    configurations = manifest["configurations"]
    stored = table.num_rows
    rows: list[ConfigurationStatistics] = []
    if stored:
        config_ids = np.asarray(table.column("config_id"))
        status = np.asarray(table.column("status").to_pylist(), dtype=object)
        step_failures = np.asarray(table.column("step_failures"))
        metrics = metric_columns(table)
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
                metrics={name: MetricSummary.of(metrics[name][mask]) for name in METRICS},
            )
        )
    return StudyStatistics(
        name=str(manifest["name"]),
        axes=tuple(manifest.get("axes", ())),
        n_runs=int(manifest["n_runs"]),
        stored_runs=stored,
        rows=tuple(rows),
    )


def study_statistics(directory: str | Path) -> StudyStatistics:
    """The statistics of the study stored in ``directory``."""
    store = StudyStore(directory)
    return summarize(store.read_summary(), store.read_manifest())
