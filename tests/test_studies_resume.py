"""Storage that loses nothing: kill -9 mid-study, resume, and every run is there exactly once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pyarrow as pa
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import parse_study
from robotmpc.experiments.studies.execution import LocalExecutor, run_study
from robotmpc.experiments.studies.storage import TIMING_COLUMNS, StudyStore

# Three intervals of 1 s: a run takes a few tens of milliseconds; 80 runs in chunks of 2.
STUDY = """
[study]
name = "resumable"
seed = 99
seeds = 40
chunk = 2

[base]
tf = 3.0
h = 1.0
delta = 1.0
noise_std = 0.05

[axes]
schedule = ["fixed", "shrinking"]
"""


def _results(directory) -> pa.Table:
    return StudyStore(directory).read_summary().drop_columns(list(TIMING_COLUMNS))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted study."""
    directory = tmp_path_factory.mktemp("reference") / "study"
    run_study(parse_study(STUDY), directory, executor=LocalExecutor(1))
    return _results(directory)


def test_kill_9_mid_study_then_resume_runs_each_missing_run_once(tmp_path, reference):
    path = tmp_path / "study.toml"
    path.write_text(STUDY)
    out = tmp_path / "out"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "robotmpc",
            "study",
            str(path),
            "--out",
            str(out),
            "--workers",
            "1",
            "--quiet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(list((out / "runs").glob("chunk-*.parquet"))) < 5:
            time.sleep(0.01)
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL
    store = StudyStore(out)
    done = store.done_run_ids()  # every file on disk is readable
    assert 10 <= len(done) < 80, "the study was killed mid-run"
    store.read_trajectories()

    code = main(["study", str(path), "--out", str(out), "--resume", "--workers", "1", "--quiet"])
    assert code == 0
    resumed = _results(out)
    ids = resumed.column("run_id").to_pylist()
    assert ids == list(range(80))  # every run exactly once
    assert resumed.equals(reference)
    trajectory_ids = store.read_trajectories().column("run_id").to_pylist()
    assert sorted(set(trajectory_ids)) == list(range(80)) and len(trajectory_ids) == 80 * 4
    sessions = store.read_manifest()["sessions"]
    assert [s["resume"] for s in sessions] == [False, True]
    assert sessions[1]["skipped"] == len(done) and sessions[1]["completed"] == 80 - len(done)


def test_an_interrupted_session_resumes_to_the_same_table(tmp_path, reference):
    study = parse_study(STUDY)
    chunks = []

    def interrupt(progress):
        chunks.append(progress.done)
        if len(chunks) == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path / "s", executor=LocalExecutor(1), on_progress=interrupt)
    store = StudyStore(tmp_path / "s")
    assert len(store.done_run_ids()) == 6
    assert store.read_manifest()["sessions"][0]["completed"] == 6
    run = run_study(study, tmp_path / "s", executor=LocalExecutor(1), resume=True, limit=40)
    assert (run.skipped, run.completed) == (6, 34)
    run = run_study(study, tmp_path / "s", executor=LocalExecutor(1), resume=True)
    assert (run.skipped, run.completed) == (40, 40)
    assert _results(tmp_path / "s").equals(reference)
    run = run_study(study, tmp_path / "s", executor=LocalExecutor(1), resume=True)
    assert (run.scheduled, run.completed) == (0, 0)


def test_leftovers_of_a_kill_are_ignored_and_cleaned(tmp_path):
    study = parse_study(STUDY)
    run_study(study, tmp_path / "s", executor=LocalExecutor(1), limit=4)
    store = StudyStore(tmp_path / "s")
    stale = store.runs_dir / ".tmp-half-written"
    stale.write_bytes(b"PAR1 not a whole file")
    orphan = store.trajectories_dir / "chunk-0000100-0000102.parquet"  # summary never written
    orphan.write_bytes(b"")
    assert store.done_run_ids() == {0, 1, 2, 3}
    run_study(study, tmp_path / "s", executor=LocalExecutor(1), resume=True, limit=6)
    assert not stale.exists() and not orphan.exists()
    assert store.done_run_ids() == set(range(6))


def test_a_directory_belongs_to_one_study(tmp_path):
    study = parse_study(STUDY)
    run_study(study, tmp_path / "s", executor=LocalExecutor(1), limit=2)
    with pytest.raises(ConfigError, match=r"already holds study `resumable`; pass --resume"):
        run_study(study, tmp_path / "s", executor=LocalExecutor(1))
    other = parse_study(STUDY.replace("seed = 99", "seed = 98"))
    with pytest.raises(ConfigError, match=r"holds another definition of the study"):
        run_study(other, tmp_path / "s", executor=LocalExecutor(1), resume=True)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(ConfigError, match=r"exists and is not a study directory"):
        run_study(study, tmp_path / "junk", executor=LocalExecutor(1))
    with pytest.raises(ConfigError, match=r"not a study directory \(no manifest.json\)"):
        StudyStore(tmp_path / "junk").read_manifest()


def test_the_manifest_records_config_seeds_and_versions(tmp_path):
    study = parse_study(STUDY)
    run_study(study, tmp_path / "s", executor=LocalExecutor(1), limit=2)
    manifest = StudyStore(tmp_path / "s").read_manifest()
    assert manifest["fingerprint"] == study.fingerprint()
    assert manifest["config"]["study"]["seeds"] == 40
    assert manifest["config"]["base"]["h"] == 1.0
    assert manifest["seeds"]["replicates"] == list(study.replicate_seeds)
    assert manifest["versions"]["casadi"] and manifest["versions"]["pyarrow"]
    assert manifest["configurations"][1] == {
        "config_id": 1,
        "label": "schedule=shrinking",
        "settings": {"schedule": "shrinking"},
    }
    assert "git" in manifest
