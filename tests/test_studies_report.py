"""Study statistics against numpy, ``robotmpc study-report`` (table, JSON, figures)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import parse_study
from robotmpc.experiments.studies.execution import LocalExecutor, run_study
from robotmpc.experiments.studies.statistics import METRICS, MetricSummary, study_statistics
from robotmpc.experiments.studies.storage import StudyStore

TINY = """
[study]
name = "tiny"
seed = 1
seeds = 6
chunk = 3

[base]
tf = 3.0
h = 1.0
delta = 1.0
noise_std = 0.05

[axes]
delta = [1.0, 3.0]
schedule = ["fixed", "shrinking"]
"""


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("report") / "study"
    run_study(parse_study(TINY), directory, executor=LocalExecutor(1))
    return directory


def test_statistics_agree_with_numpy(study_dir):
    statistics = study_statistics(study_dir)
    assert statistics.stored_runs == statistics.n_runs == 24
    assert [row.runs for row in statistics.rows] == [6, 6, 6, 6]
    rows = StudyStore(study_dir).read_summary().to_pylist()
    row = statistics.rows[2]
    assert dict(row.settings) == {"delta": 3.0, "schedule": "fixed"}
    values = np.abs([r["err_dq1"] for r in rows if r["config_id"] == 2])
    summary = row.metrics["abs_err_dq1"]
    assert summary.mean == pytest.approx(np.mean(values), rel=1e-15)
    assert summary.median == pytest.approx(np.median(values), rel=1e-15)
    assert summary.std == pytest.approx(np.std(values, ddof=1), rel=1e-12)
    assert summary.p90 == pytest.approx(np.percentile(values, 90), rel=1e-15)
    assert summary.max == np.max(values)
    trembling = [r["tv_u2"] for r in rows if r["config_id"] == 2]
    assert row.metrics["tv_u2"].mean == pytest.approx(np.mean(trembling), rel=1e-15)
    assert row.failures == 0 and row.errors == 0


def test_a_summary_ignores_missing_values():
    summary = MetricSummary.of(np.array([1.0, np.nan, 3.0]))
    assert (summary.n, summary.mean, summary.max) == (2, 2.0, 3.0)
    assert np.isnan(MetricSummary.of(np.array([2.0])).std)
    assert MetricSummary.of(np.array([])).n == 0


def test_study_report_prints_the_table_and_writes_figures(study_dir, tmp_path, capsys):
    figures = tmp_path / "figures"
    assert main(["study-report", str(study_dir), "--figures", str(figures)]) == 0
    out = capsys.readouterr().out
    assert "study tiny: 24 of 24 runs stored, 4 configurations" in out
    assert "[3] delta=3 schedule=shrinking: 6 runs, 0 failed" in out
    assert all(metric in out for metric in METRICS)
    names = {path.name for path in figures.iterdir()}
    assert {"boxplot_terminal_error.png", "boxplot_energy_trembling.png", "histogram_tv_u1.png"} <= names
    assert all(path.stat().st_size > 10_000 for path in figures.iterdir())


def test_study_report_json_has_rows_with_settings_and_statistics(study_dir, capsys):
    assert main(["study-report", str(study_dir), "--json", "--no-figures"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["name"] == "tiny" and record["axes"] == ["delta", "schedule"]
    assert len(record["rows"]) == 4
    row = record["rows"][1]
    assert row["settings"] == {"delta": 1.0, "schedule": "shrinking"}
    assert set(row["statistics"]) == set(METRICS)
    assert set(row["statistics"]["abs_err_q1"]) == {"n", "mean", "median", "std", "p90", "max"}
    assert row["runs"] == 6 and row["failures"] == 0


def test_study_report_of_a_partial_study(tmp_path, capsys):
    run_study(parse_study(TINY), tmp_path / "s", executor=LocalExecutor(1), limit=3)
    assert main(["study-report", str(tmp_path / "s"), "--json", "--no-figures"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["stored_runs"] == 3 and [row["runs"] for row in record["rows"]] == [1, 1, 1]


def test_study_report_of_something_else_is_one_line_exit_2(tmp_path, capsys):
    assert main(["study-report", str(tmp_path)]) == 2
    assert "not a study directory (no manifest.json)" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text("{")
    with pytest.raises(ConfigError, match=r"manifest.json: not valid JSON"):
        StudyStore(tmp_path).read_manifest()


def test_a_study_stored_before_manifests_named_their_states_still_reads(study_dir, tmp_path):
    """Manifests without ``variables`` are two-link studies: same columns, same statistics."""
    import shutil

    old = tmp_path / "old"
    shutil.copytree(study_dir, old)
    manifest = json.loads((old / "manifest.json").read_text())
    assert manifest.pop("variables")["x_names"] == ["q1", "q2", "dq1", "dq2"]
    (old / "manifest.json").write_text(json.dumps(manifest))
    assert study_statistics(old).to_dict() == study_statistics(study_dir).to_dict()
    assert (
        StudyStore(old).read_trajectories().column_names
        == StudyStore(study_dir).read_trajectories().column_names
    )
    assert study_statistics(old).metrics == METRICS
