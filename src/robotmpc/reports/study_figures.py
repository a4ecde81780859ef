"""Box plots and histograms of a study's runs, per configuration (Agg figures, no pyplot).

``write_study_figures`` writes

- ``boxplot_terminal_error.png``: |terminal error| per state of the study's model, one
  horizontal box per configuration;
- ``boxplot_energy_trembling.png``: energy and the trembling of each input (total variation
  over the last second);
- ``histogram_<metric>.png`` for every metric: the distribution per configuration, when the
  configurations have at least ``MIN_HISTOGRAM_RUNS`` runs (a deterministic study has one run
  per configuration and no histograms).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from robotmpc.experiments.studies.statistics import metric_columns, metric_units, metrics_of
from robotmpc.experiments.studies.storage import manifest_variables
from robotmpc.models.base import Variables

__all__ = ["MIN_HISTOGRAM_RUNS", "write_study_figures"]

MIN_HISTOGRAM_RUNS = 5
_MAX_HISTOGRAM_CONFIGURATIONS = 12


def _titles(variables: Variables) -> dict[str, str]:
    """Each metric's title: |x_i(tf) - x_i*| per state, the energy, the trembling per input."""
    titles = {f"abs_err_{name}": f"|{name}(tf) - {name}*|" for name in variables.x_names}
    titles["energy"] = "energy  ∫ u'Ru dt"
    titles.update({f"tv_{name}": f"trembling of {name} (last 1 s)" for name in variables.u_names})
    return titles


class _Metrics:
    """A study's metrics with their titles and units (from its manifest's model variables)."""

    def __init__(self, variables: Variables) -> None:
        self.names = metrics_of(variables)
        self.errors = self.names[: variables.nx]
        self.others = self.names[variables.nx :]
        self.titles = _titles(variables)
        self.units = metric_units(variables)


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _groups(
    table: pa.Table, configurations: Sequence[Mapping[str, Any]], variables: Variables
) -> tuple[list[str], list[dict[str, np.ndarray]]]:
    config_ids = np.asarray(table.column("config_id"))
    metrics = metric_columns(table, variables)
    labels, groups = [], []
    for configuration in configurations:
        mask = config_ids == int(configuration["config_id"])
        if not mask.any():
            continue
        labels.append(f"[{configuration['config_id']}] {configuration['label']}")
        groups.append({name: values[mask][np.isfinite(values[mask])] for name, values in metrics.items()})
    return labels, groups


def _boxes(
    axes: Axes,
    metric: str,
    labels: Sequence[str],
    groups: Sequence[Mapping[str, np.ndarray]],
    info: _Metrics,
) -> None:
    data = [group[metric] if group[metric].size else np.array([np.nan]) for group in groups]
    positions = np.arange(len(data))[::-1]  # the first configuration on top
    if max(len(d) for d in data) == 1:  # one run per configuration (a deterministic sweep): dots
        axes.plot([d[0] for d in data], positions, "o", color="C0", markersize=4)
        axes.set_ylim(-0.7, len(data) - 0.3)
    else:
        _draw_boxes(axes, data, positions)
    axes.set_yticks(positions, labels)
    axes.set_title(info.titles[metric], fontsize=10)
    axes.set_xlabel(info.units[metric])
    axes.grid(axis="x", alpha=0.3)
    values = np.concatenate([d for d in data if np.isfinite(d).any()]) if data else np.array([])
    positive = values[np.isfinite(values) & (values > 0)]
    if positive.size and positive.max() / max(positive.min(), 1e-300) > 1e3:
        axes.set_xscale("log")


def _draw_boxes(axes: Axes, data: Sequence[np.ndarray], positions: np.ndarray) -> None:
    axes.boxplot(
        data,
        positions=positions,
        orientation="horizontal",
        widths=0.6,
        whis=(5, 95),
        showmeans=True,
        meanprops={"marker": "D", "markerfacecolor": "white", "markeredgecolor": "C3", "markersize": 4},
        medianprops={"color": "C0", "linewidth": 1.6},
        flierprops={"marker": ".", "markersize": 3, "alpha": 0.5},
    )


def _box_figure(
    metrics: Sequence[str],
    columns: int,
    labels: Sequence[str],
    groups: Sequence[Mapping[str, np.ndarray]],
    title: str,
    info: _Metrics,
) -> Figure:
    rows = -(-len(metrics) // columns)
    height = max(2.4, 0.32 * len(labels) + 1.4) * rows
    longest = max((len(label) for label in labels), default=10)
    width = columns * 3.6 + 0.065 * longest * 1.0
    figure = _figure(width, height)
    grid = figure.subplots(rows, columns, squeeze=False, sharey=True)
    for index, metric in enumerate(metrics):
        _boxes(grid[index // columns][index % columns], metric, labels, groups, info)
    for index in range(len(metrics), rows * columns):
        grid[index // columns][index % columns].set_visible(False)
    single = max(len(group[metrics[0]]) for group in groups) == 1
    legend = "one run per configuration" if single else "box: quartiles, whiskers: 5-95 %, ◇ mean"
    figure.suptitle(f"{title}  ({legend})", fontsize=11)
    return figure


def _histogram(
    metric: str, labels: Sequence[str], groups: Sequence[Mapping[str, np.ndarray]], title: str, info: _Metrics
) -> Figure:
    figure = _figure(8.0, 4.6)
    axes = figure.subplots()
    values = np.concatenate([group[metric] for group in groups])
    bins = np.histogram_bin_edges(values, bins=30).tolist() if values.size else 10
    for index, (label, group) in enumerate(zip(labels, groups, strict=True)):
        style = "-" if index < 10 else "--"
        axes.hist(group[metric], bins=bins, histtype="step", linewidth=1.4, linestyle=style, label=label)
    axes.set_xlabel(f"{info.titles[metric]}  ({info.units[metric]})")
    axes.set_ylabel("runs")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="upper right", framealpha=0.85)
    axes.set_title(f"{title}: {info.titles[metric]}", fontsize=10)
    return figure


def write_study_figures(
    table: pa.Table, manifest: Mapping[str, Any], out: str | Path, *, dpi: int = 110
) -> list[Path]:
    """Write the study's box plots and histograms into ``out``; return the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if table.num_rows == 0:
        return []
    variables = manifest_variables(manifest)
    info = _Metrics(variables)
    labels, groups = _groups(table, manifest["configurations"], variables)
    title = f"study {manifest['name']}"
    written: list[Path] = []
    columns = 4 if len(labels) > 16 else 2  # many configurations: one tall row
    figures = {
        "boxplot_terminal_error.png": _box_figure(
            info.errors, columns, labels, groups, f"{title}: terminal error", info
        ),
        "boxplot_energy_trembling.png": _box_figure(
            info.others, 3, labels, groups, f"{title}: energy and trembling", info
        ),
    }
    enough = min(len(group[info.names[0]]) for group in groups) >= MIN_HISTOGRAM_RUNS
    if enough and len(groups) <= _MAX_HISTOGRAM_CONFIGURATIONS:
        for metric in info.names:
            figures[f"histogram_{metric}.png"] = _histogram(metric, labels, groups, title, info)
    for name, figure in figures.items():
        path = out / name
        figure.savefig(path, format="png", dpi=dpi)
        written.append(path)
    return written
