"""Hardening of studies: file contents in the fingerprint, a lock per study folder, corrupted,
foreign and duplicated chunks, file modes, result-neutral keys, size limits, bad inputs,
and no process left behind after kill -9, SIGTERM or an early stop."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies import locking, storage
from robotmpc.experiments.studies.config import load_study, parse_study
from robotmpc.experiments.studies.execution import LocalExecutor, run_study
from robotmpc.experiments.studies.locking import LOCK_NAME, StudyLock
from robotmpc.experiments.studies.multistart import diverse_guesses
from robotmpc.experiments.studies.storage import TIMING_COLUMNS, StudyStore
from robotmpc.ocp.problems import FixedTimeProblem

ROOT = Path(__file__).resolve().parents[1]
LINUX = sys.platform.startswith("linux")

# Two intervals of 0.5 s: a run takes a few milliseconds.
TINY = """
[study]
name = "hard"
seed = 4
seeds = 6
chunk = 2

[base]
tf = 1.0
h = 0.5
delta = 0.5
noise_std = 0.05
plant_integrator = "compiled-rk4"
"""

PLANT = "b1 = 200.0\nb2 = 50.0\nb3 = 23.5\nb4 = 25.0\nb5 = 122.5\nc1 = -25.0\ng1 = 784.8\ng2 = 245.3\n"

# Long enough to be stopped mid-run from outside (a few hundred runs of ~10 ms).
LONG = """
[study]
name = "long"
seed = 8
seeds = 400
chunk = 2

[base]
tf = 3.0
h = 0.5
delta = 0.5
noise_std = 0.05
"""


def _write(directory: Path, name: str, text: str) -> Path:
    path = directory / name
    path.write_text(text)
    return path


def _results(directory) -> pa.Table:
    return StudyStore(directory).read_summary().drop_columns(list(TIMING_COLUMNS))


# -- 1. files a study reads are part of its fingerprint -------------------------------------


def test_resume_refuses_a_changed_parameter_file_naming_it(tmp_path):
    plant = _write(tmp_path, "plant.toml", PLANT)
    path = _write(tmp_path, "s.toml", TINY.replace("[base]", '[base]\nplant_params = "plant.toml"'))
    first = load_study(path)
    assert first.files["plant.toml"]["values"]["b1"] == 200.0
    run_study(first, tmp_path / "out", executor=LocalExecutor(1), limit=1)
    manifest = StudyStore(tmp_path / "out").read_manifest()
    assert manifest["files"]["plant.toml"]["values"]["b1"] == 200.0
    assert manifest["files"]["plant.toml"]["path"] == str(plant.resolve())
    assert manifest["files"]["plant.toml"]["keys"] == ["base.plant_params"]

    plant.write_text(PLANT.replace("b1 = 200.0", "b1 = 180.0"))
    changed = load_study(path)
    assert changed.fingerprint() != first.fingerprint()
    with pytest.raises(
        ConfigError, match=r"`plant\.toml` .*has changed since the study was started \(b1 = 180"
    ):
        run_study(changed, tmp_path / "out", executor=LocalExecutor(1), resume=True)
    assert StudyStore(tmp_path / "out").done_run_ids() == {0}  # nothing mixed in

    plant.write_text("# the same values, other text\n" + PLANT.replace("b1 = 200.0", "b1 = 200"))
    same = load_study(path)
    assert same.fingerprint() == first.fingerprint()  # the values count, not the bytes
    run = run_study(same, tmp_path / "out", executor=LocalExecutor(1), resume=True, limit=2)
    assert (run.skipped, run.completed) == (1, 1)


def test_resume_refuses_a_changed_python_model_file(tmp_path, capsys):
    model = _write(
        tmp_path,
        "arm.py",
        "from robotmpc.models.two_link import ArmParameters\n\n\ndef arm():\n    return ArmParameters.benchmark()\n",
    )
    path = _write(tmp_path, "s.toml", TINY.replace("[base]", '[base]\nmodel = "arm.py:arm"'))
    study = load_study(path)
    assert study.files["arm.py:arm"]["kind"] == "python" and len(study.files["arm.py:arm"]["sha256"]) == 64
    run_study(study, tmp_path / "out", executor=LocalExecutor(1), limit=1)
    model.write_text(model.read_text() + "# edited\n")
    code = main(["study", str(path), "--out", str(tmp_path / "out"), "--resume", "--quiet", "--workers", "1"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "`arm.py:arm`" in err and "SHA-256 differs" in err


def test_shipped_studies_keep_their_fingerprints():
    """Studies that read no file (only `benchmark`, `mismatched`) hash as before."""
    assert load_study(ROOT / "studies" / "figure12.toml").fingerprint() == (
        "30cb8975a5b8bdc3da80c9af0f913d8d6b456ecc368b5f03fd7fa584a6887c66"
    )
    assert load_study(ROOT / "studies" / "mismatch.toml").fingerprint() == (
        "71210561be495f257e53c70027eb013960fd8e1e1cf35dae85745b05d706db0a"
    )
    assert not load_study(ROOT / "studies" / "figure12.toml").files


def test_a_folder_made_before_files_were_recorded_resumes_and_records_them(tmp_path, caplog):
    _write(tmp_path, "plant.toml", PLANT)
    path = _write(tmp_path, "s.toml", TINY.replace("[base]", '[base]\nplant_params = "plant.toml"'))
    study = load_study(path)
    run_study(study, tmp_path / "out", executor=LocalExecutor(1), limit=1)
    manifest_path = tmp_path / "out" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    del manifest["files"]  # as an older robotmpc wrote it, with the fingerprint of the config alone
    manifest_path.write_text(json.dumps(manifest))
    with caplog.at_level(logging.WARNING):
        run = run_study(study, tmp_path / "out", executor=LocalExecutor(1), resume=True, limit=2)
    assert run.completed == 1 and "cannot check that `plant.toml`" in caplog.text
    assert json.loads(manifest_path.read_text())["files"]["plant.toml"]["values"]["b1"] == 200.0


def test_a_parameter_file_outside_the_study_folder_is_allowed_and_fingerprinted(tmp_path):
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    _write(outside, "plant.toml", PLANT)
    (tmp_path / "studies").mkdir()
    path = _write(
        tmp_path / "studies",
        "s.toml",
        TINY.replace("[base]", '[base]\nplant_params = "../elsewhere/plant.toml"'),
    )
    study = load_study(path)
    assert study.files["../elsewhere/plant.toml"]["path"] == str((outside / "plant.toml").resolve())


# -- 5. description and chunk do not change results --------------------------------------------


def test_description_and_chunk_may_change_on_resume(tmp_path):
    run_study(parse_study(TINY), tmp_path / "out", executor=LocalExecutor(1), limit=3)
    edited = TINY.replace("chunk = 2", 'chunk = 3\ndescription = "now described"')
    run = run_study(parse_study(edited), tmp_path / "out", executor=LocalExecutor(1), resume=True)
    assert (run.skipped, run.completed) == (3, 3)
    manifest = StudyStore(tmp_path / "out").read_manifest()
    assert manifest["sessions"][-1]["changed"] == ["study.description", "study.chunk"]
    assert manifest["fingerprint"] == parse_study(TINY).fingerprint()  # the folder keeps its identity
    with pytest.raises(
        ConfigError, match=r"another definition of the study \(`base\.h` is 0\.5 in the directory"
    ):
        run_study(parse_study(edited.replace("h = 0.5", "h = 0.25")), tmp_path / "out", resume=True)


# -- 2. one session per study folder ---------------------------------------------------------


def test_a_second_lock_is_refused_naming_folder_and_pid(tmp_path):
    with StudyLock(tmp_path):
        assert (tmp_path / LOCK_NAME).is_file()
        with pytest.raises(
            ConfigError, match=rf"{tmp_path} is in use by another robotmpc session \(pid {os.getpid()} "
        ):
            StudyLock(tmp_path).acquire()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_stale_lock_is_taken_over_with_a_message(tmp_path, caplog, monkeypatch):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / LOCK_NAME).write_text(
        json.dumps({"pid": dead.pid, "host": socket.gethostname(), "token": "old"})
    )
    with caplog.at_level(logging.WARNING), StudyLock(tmp_path) as lock:
        assert lock.held and "taking over a stale lock" in caplog.text and str(dead.pid) in caplog.text
    (tmp_path / LOCK_NAME).write_text("")  # half-written or garbage: stale after a short grace
    monkeypatch.setattr(locking, "_UNREADABLE_GRACE_S", 0.2)
    with StudyLock(tmp_path) as lock:
        assert lock.held
    assert not (tmp_path / LOCK_NAME).exists()


def test_the_lock_is_released_on_exceptions_and_ctrl_c(tmp_path):
    def interrupt(progress):
        if progress.done:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_study(parse_study(TINY), tmp_path / "out", executor=LocalExecutor(1), on_progress=interrupt)
    assert not (tmp_path / "out" / LOCK_NAME).exists()
    with pytest.raises(ConfigError):  # refused after taking the lock
        run_study(parse_study(TINY.replace("seed = 4", "seed = 5")), tmp_path / "out", resume=True)
    assert not (tmp_path / "out" / LOCK_NAME).exists()


def _marked_processes(marker: str) -> list[int]:
    """Pids of the live (not zombie) processes whose environment holds ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if marker.encode() not in (entry / "environ").read_bytes():
                continue
            state = (entry / "stat").read_text().rpartition(")")[2].split()[0]
        except OSError:
            continue
        if state != "Z":
            found.append(int(entry.name))
    return found


def _start_study(tmp_path: Path, workers: int, *extra: str) -> tuple[subprocess.Popen[bytes], Path, str]:
    path = _write(tmp_path, "long.toml", LONG)
    out = tmp_path / "out"
    marker = f"ROBOTMPC_TEST_MARKER={uuid.uuid4().hex}"
    env = dict(os.environ)
    env[marker.split("=")[0]] = marker.split("=")[1]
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
            str(workers),
            "--quiet",
            *extra,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list((out / "runs").glob("chunk-*.parquet"))) < 3:
        assert process.poll() is None, process.stderr.read() if process.stderr else ""
        time.sleep(0.02)
    return process, out, marker


def _wait_gone(marker: str, seconds: float = 8.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        left = _marked_processes(marker)
        if not left:
            return []
        time.sleep(0.1)
    return _marked_processes(marker)


@pytest.mark.skipif(not LINUX, reason="finds processes through /proc")
def test_a_second_session_is_refused_and_sigterm_stops_the_first_cleanly(tmp_path, capsys):
    process, out, marker = _start_study(tmp_path, 2)
    try:
        assert (out / LOCK_NAME).is_file()
        assert len(_marked_processes(marker)) >= 3  # the study, its 2 workers (and the resource tracker)
        code = main(
            ["study", str(tmp_path / "long.toml"), "--out", str(out), "--resume", "--quiet", "--workers", "1"]
        )
        assert code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert f"{out} is in use by another robotmpc session (pid {process.pid} " in err
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=30) == 130  # handled like Ctrl-C
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert _wait_gone(marker) == []
    assert not (out / LOCK_NAME).exists()
    session = StudyStore(out).read_manifest()["sessions"][0]
    assert "finished" in session and session["failed"] == 0  # no interrupted solve was stored
    limit = session["completed"] + 20
    run = run_study(
        load_study(tmp_path / "long.toml"), out, executor=LocalExecutor(1), resume=True, limit=limit
    )
    assert run.skipped == session["completed"]
    ids = StudyStore(out).read_summary().column("run_id").to_pylist()
    assert ids[:limit] == list(range(limit)) and len(set(ids)) == len(ids)  # every run exactly once


# -- 7. no worker outlives its parent ------------------------------------------------------------


@pytest.mark.skipif(not LINUX, reason="finds processes through /proc")
def test_kill_9_of_a_study_leaves_no_worker_and_the_stale_lock_is_taken_over(tmp_path, caplog):
    process, out, marker = _start_study(tmp_path, 2)
    killed = False
    try:
        workers = [pid for pid in _marked_processes(marker) if pid != process.pid]
        assert len(workers) >= 2
        os.kill(process.pid, signal.SIGKILL)
        killed = True
    finally:
        if not killed:  # an assertion failed before the kill: leave nothing running
            for pid in _marked_processes(marker):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        process.wait(timeout=30)
    assert _wait_gone(marker) == [], "workers (or the resource tracker) outlived their parent"
    assert (out / LOCK_NAME).is_file()  # left by the kill: stale
    with caplog.at_level(logging.WARNING):
        run = run_study(
            load_study(tmp_path / "long.toml"), out, executor=LocalExecutor(1), resume=True, limit=40
        )
    assert "taking over a stale lock" in caplog.text and f"pid {process.pid}" in caplog.text
    assert StudyStore(out).read_summary().column("run_id").to_pylist()[:40] == list(range(40))
    assert run.skipped + run.completed == 40


def test_a_pool_stopped_early_terminates_its_workers():
    executor = LocalExecutor(2)
    started = time.monotonic()
    results = executor.map_unordered(time.sleep, [0.0, 60.0, 60.0])
    assert next(results)[0] == 0
    pool = executor._pool
    assert pool is not None
    processes = list(pool._processes.values())
    results.close()  # the caller leaves (an exception, Ctrl-C)
    assert executor._pool is None
    for worker in processes:
        worker.join(5)
        assert not worker.is_alive()
    assert time.monotonic() - started < 30
    executor.close()


# -- 3. corrupted, foreign and duplicated chunks ---------------------------------------------------


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    directory = tmp_path_factory.mktemp("reference") / "out"
    run_study(parse_study(TINY), directory, executor=LocalExecutor(1))
    return _results(directory)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("truncated", r"runs/chunk-0000000-0000001\.parquet is corrupted: not a readable Parquet file"),
        ("random", r"runs/chunk-0000000-0000001\.parquet is corrupted: not a readable Parquet file"),
        ("empty", r"runs/chunk-0000000-0000001\.parquet is corrupted: the file is empty"),
        ("trajectory", r"trajectories/chunk-0000000-0000001\.parquet is corrupted"),
        ("foreign", r"runs/chunk-0000000-0000001\.parquet is foreign: another study wrote it"),
    ],
)
def test_a_damaged_chunk_is_reported_in_one_line_and_resume_reruns_its_runs(
    tmp_path, reference, capsys, damage, message
):
    out = tmp_path / "out"
    run_study(parse_study(TINY), out, executor=LocalExecutor(1))
    name = "chunk-0000000-0000001.parquet"
    if damage == "truncated":
        _truncate(out / "runs" / name)
    elif damage == "random":
        (out / "runs" / name).write_bytes(os.urandom(3000))
    elif damage == "empty":
        (out / "runs" / name).write_bytes(b"")
    elif damage == "trajectory":
        _truncate(out / "trajectories" / name)
    else:  # the same runs of a study with another seed
        run_study(
            parse_study(TINY.replace("seed = 4", "seed = 3")),
            tmp_path / "other",
            executor=LocalExecutor(1),
            limit=2,
        )
        shutil.copy(tmp_path / "other" / "runs" / name, out / "runs" / name)
    assert main(["study-report", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert re.search(message, err), err
    assert "--resume" in err
    with pytest.raises(ConfigError, match=message):
        StudyStore(out).read_trajectories()

    run = run_study(parse_study(TINY), out, executor=LocalExecutor(1), resume=True)
    assert run.completed == 2 and run.skipped == 4
    assert (out / "quarantine" / "runs" / name).is_file()
    assert _results(out).equals(reference)
    trajectory_ids = StudyStore(out).read_trajectories().column("run_id").to_pylist()
    assert sorted(set(trajectory_ids)) == list(range(6))
    (repair,) = StudyStore(out).read_manifest()["sessions"][-1]["repairs"]
    assert re.search(message, repair) and "moved to quarantine/" in repair


def test_a_chunk_of_another_study_without_a_stamp_is_foreign_by_its_seeds(tmp_path):
    out = tmp_path / "out"
    run_study(parse_study(TINY), out, executor=LocalExecutor(1), limit=2)
    run_study(
        parse_study(TINY.replace("seed = 4", "seed = 3")),
        tmp_path / "other",
        executor=LocalExecutor(1),
        limit=4,
    )
    table = pq.read_table(tmp_path / "other" / "runs" / "chunk-0000002-0000003.parquet")
    pq.write_table(table.replace_schema_metadata(None), out / "runs" / "chunk-0000002-0000003.parquet")
    with pytest.raises(ConfigError, match=r"is foreign: run 2 has seed \d+, this study's replicate 2 \d+"):
        StudyStore(out).read_summary()
    pq.write_table(
        table.replace_schema_metadata(None).drop_columns(["energy"]),
        out / "runs" / "chunk-0000002-0000003.parquet",
    )
    with pytest.raises(ConfigError, match=r"is foreign: not this study's columns \(no column `energy`\)"):
        StudyStore(out).read_summary()


def test_runs_stored_twice_are_repaired_by_repair(tmp_path, reference, capsys):
    out = tmp_path / "out"
    path = _write(tmp_path, "s.toml", TINY)
    run_study(parse_study(TINY), out, executor=LocalExecutor(1))
    # what two sessions at once left: runs 2..5 once more, in one chunk
    for folder in ("runs", "trajectories"):
        both = pa.concat_tables(
            [pq.read_table(out / folder / f"chunk-000000{a}-000000{a + 1}.parquet") for a in (2, 4)]
        )
        pq.write_table(both, out / folder / "chunk-0000002-0000005.parquet")
    assert main(["study-report", str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert "run 2 is stored twice" in err and "--repair" in err and len(err.splitlines()) == 1
    assert main(["study", str(path), "--out", str(out), "--resume", "--quiet", "--workers", "1"]) == 2
    assert "pass --repair" in capsys.readouterr().err
    assert main(["study", str(path), "--out", str(out), "--repair", "--quiet", "--workers", "1"]) == 0
    assert _results(out).equals(reference)
    trajectory_ids = StudyStore(out).read_trajectories().column("run_id").to_pylist()
    assert sorted(set(trajectory_ids)) == list(range(6)) and len(trajectory_ids) == 6 * 3
    assert sorted(p.name for p in (out / "quarantine" / "runs").iterdir()) == [
        "chunk-0000002-0000005.parquet",
        "chunk-0000004-0000005.parquet",
    ]
    assert len(StudyStore(out).read_manifest()["sessions"][-1]["repairs"]) == 2


# -- 4. file modes -------------------------------------------------------------------------------


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o002, 0o664)])
def test_results_get_the_mode_the_umask_gives(tmp_path, umask, mode):
    previous = os.umask(umask)
    try:
        run_study(parse_study(TINY), tmp_path / "out", executor=LocalExecutor(1), limit=2)
    finally:
        os.umask(previous)
    files = [tmp_path / "out" / "manifest.json", *(tmp_path / "out").glob("*/chunk-*.parquet")]
    assert len(files) == 3
    assert {stat.S_IMODE(p.stat().st_mode) for p in files} == {mode}


# -- 8. size limits --------------------------------------------------------------------------------


def test_a_study_beyond_the_runs_limit_is_refused_before_any_work(monkeypatch):
    monkeypatch.setenv("ROBOTMPC_MAX_RUNS", "10")
    with pytest.raises(
        ConfigError,
        match=r"`configurations x seeds` = 12 exceeds the limit of 10 runs; set ROBOTMPC_MAX_RUNS",
    ):
        parse_study(TINY.replace("[axes]", "") + '\n[axes]\nschedule = ["fixed", "shrinking"]\n')
    monkeypatch.delenv("ROBOTMPC_MAX_RUNS")
    huge = (
        TINY
        + "\n[axes]\n"
        + "\n".join(f"{k} = [{', '.join(['1.0'] * 100)}]" for k in ("b1_scale", "b2_scale", "b3_scale"))
    )
    started = time.monotonic()
    with pytest.raises(
        ConfigError, match=r"`configurations x seeds` = 6000000 exceeds the limit of 100,000 runs"
    ):
        parse_study(huge)
    assert time.monotonic() - started < 2  # refused before the million configurations are built


def test_intervals_and_steps_beyond_their_limits_are_refused_naming_the_keys(monkeypatch):
    monkeypatch.setenv("ROBOTMPC_MAX_INTERVALS", "3")
    with pytest.raises(ConfigError, match=r"`base\.tf / base\.h` = 4 exceeds the limit of 3 intervals"):
        parse_study(TINY.replace("h = 0.5", "h = 0.25"))
    with pytest.raises(ConfigError, match=r"configuration h=0\.25: `base\.tf / axes\.h` = 4 exceeds"):
        parse_study(TINY + "\n[axes]\nh = [0.5, 0.25]\n")
    monkeypatch.delenv("ROBOTMPC_MAX_INTERVALS")
    monkeypatch.setenv("ROBOTMPC_MAX_STEPS", "3")
    with pytest.raises(ConfigError, match=r"`base\.tf / base\.delta` = 4 exceeds the limit of 3 steps"):
        parse_study(TINY.replace("delta = 0.5", "delta = 0.25"))
    assert parse_study(TINY.replace("delta = 0.5", "delta = 0.25\nopen_loop = true")).n_runs == 6


def test_multistart_starts_beyond_the_limit_are_refused(monkeypatch):
    monkeypatch.setenv("ROBOTMPC_MAX_STARTS", "3")
    with pytest.raises(ConfigError, match=r"`starts` = 4 exceeds the limit of 3 starts"):
        diverse_guesses(FixedTimeProblem(N=10), 4)
    assert len(diverse_guesses(FixedTimeProblem(N=10), 3)) == 3


# -- 9. strict study files and bad paths -------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "table", "message"),
    [
        ('seeds = "20"', "study", r"study\.seeds: must be an integer, got \"20\""),
        ('trajectories = "true"', "study", r"study\.trajectories: must be true or false"),
        ('tf = "1.0"', "base", r"base\.tf: must be a number"),
        ("substeps = 2.0", "base", r"base\.substeps: must be an integer"),
        ('delta = ["0.5"]', "axes", r"axes\.delta\[0\]: must be a number"),
    ],
)
def test_numbers_and_booleans_given_as_strings_are_refused(line, table, message):
    text = TINY.replace("seeds = 6\n", "").replace("tf = 1.0\n", "") + "\n[axes]\n"
    text = text.replace(f"[{table}]", f"[{table}]\n{line}", 1)
    with pytest.raises(ConfigError, match=message):
        parse_study(text)


def _one_line_exit_2(capsys, argv) -> str:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_bad_study_files_end_in_one_line(tmp_path, capsys):
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "binary.toml").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 20)
    (tmp_path / "nul.toml").write_bytes(b'[study]\nname = "x"\x00\n')
    os.symlink(tmp_path / "loop2.toml", tmp_path / "loop1.toml")
    os.symlink(tmp_path / "loop1.toml", tmp_path / "loop2.toml")
    out = tmp_path / "out"
    for name, message in [
        ("folder.toml", "is a folder, not a study file"),
        ("binary.toml", "not a text file"),
        ("nul.toml", "not a text file"),
        ("loop1.toml", "cannot be read"),
    ]:
        assert message in _one_line_exit_2(capsys, ["study", str(tmp_path / name), "--out", str(out)])
    assert not out.exists()


def test_bad_study_folders_end_in_one_line_before_any_run(tmp_path, capsys, monkeypatch):
    path = _write(tmp_path, "s.toml", TINY)
    a_file = _write(tmp_path, "a-file", "x")
    assert "not a study directory (a file, not a folder)" in _one_line_exit_2(
        capsys, ["study-report", str(a_file)]
    )
    assert "is a file, not a folder" in _one_line_exit_2(capsys, ["study", str(path), "--out", str(a_file)])
    err = _one_line_exit_2(capsys, ["study", str(path), "--out", str(a_file / "sub")])
    assert "cannot be made" in err and "is a file, not a folder" in err
    read_only = tmp_path / "read-only"
    read_only.mkdir()
    read_only.chmod(0o555)
    if os.geteuid() == 0:  # root writes anywhere: let the folder look read-only to the check
        real = os.access
        monkeypatch.setattr(
            storage.os, "access", lambda p, mode, **kw: Path(p) != read_only and real(p, mode, **kw)
        )
    try:
        err = _one_line_exit_2(capsys, ["study", str(path), "--out", str(read_only / "out")])
        assert "is not writable" in err
        assert "is not writable" in _one_line_exit_2(capsys, ["study", str(path), "--out", str(read_only)])
    finally:
        read_only.chmod(0o755)
    assert not (read_only / "out").exists()
