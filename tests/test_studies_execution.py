"""Running studies: the same table with 1 and 2 workers and on a Dask LocalCluster; failures are data."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from robotmpc.errors import ConfigError
from robotmpc.experiments.studies import execution
from robotmpc.experiments.studies.config import parse_study
from robotmpc.experiments.studies.execution import DaskExecutor, LocalExecutor, plan_chunks, run_study
from robotmpc.experiments.studies.storage import TIMING_COLUMNS, StudyStore

# Three intervals of 1 s: a run takes a few tens of milliseconds.
TINY = """
[study]
name = "tiny"
seed = 5
seeds = 4
chunk = 2

[base]
tf = 3.0
h = 1.0
delta = 1.0
noise_std = 0.05

[axes]
noise_std = [0.05, 0.1]
schedule = ["fixed", "shrinking"]
"""


def _results(directory) -> pa.Table:
    return StudyStore(directory).read_summary().drop_columns(list(TIMING_COLUMNS))


def test_the_table_does_not_depend_on_workers_or_executor(tmp_path):
    study = parse_study(TINY)
    tables = {}
    executors = {
        "serial": lambda: LocalExecutor(1),
        "pool": lambda: LocalExecutor(2),
        "dask": lambda: DaskExecutor.local(2),
    }
    for name, make in executors.items():
        with make() as executor:
            run = run_study(study, tmp_path / name, executor=executor)
        rows = StudyStore(tmp_path / name).read_summary().to_pylist()
        assert (run.completed, run.failed, run.skipped) == (16, 0, 0), (name, {r["error"] for r in rows})
        tables[name] = _results(tmp_path / name)
    reference = tables["serial"]
    assert reference.num_rows == 16
    assert reference.column("run_id").to_pylist() == list(range(16))
    assert set(reference.column("status").to_pylist()) == {"ok"}
    assert tables["pool"].equals(reference)  # bitwise: same code path, same seeds
    assert tables["dask"].equals(reference)
    trajectories = [StudyStore(tmp_path / name).read_trajectories() for name in executors]
    assert trajectories[0].num_rows == 16 * 4
    for other in trajectories[1:]:  # the last input of each run is NaN: compare NaN-aware
        assert other.schema == trajectories[0].schema
        for name in other.column_names:
            assert np.array_equal(other.column(name), trajectories[0].column(name), equal_nan=True), name


def test_the_noise_seed_matters_and_the_summary_matches_a_direct_run(tmp_path):
    from dataclasses import replace

    from robotmpc.experiments.scenarios import run_scenario

    study = parse_study(TINY)
    run_study(study, tmp_path / "s", executor=LocalExecutor(1), limit=8)
    table = StudyStore(tmp_path / "s").read_summary()
    row = table.slice(5, 1).to_pylist()[0]  # replicate 1, configuration 1
    assert (row["replicate"], row["config_id"]) == (1, 1)
    direct = run_scenario(replace(study.configurations[1].scenario, seed=row["seed"]))
    assert [row[f"err_{s}"] for s in ("q1", "q2", "dq1", "dq2")] == direct.terminal_error.tolist()
    assert [row["tv_u1"], row["tv_u2"]] == direct.input_variation(1.0).tolist()
    assert row["energy"] == direct.energy
    errors = np.asarray(table.column("err_q1"))
    assert errors[1] != errors[5]  # another seed, another run
    assert row["noise_std"] == 0.05 and row["schedule"] == "shrinking"


def test_chunks_hold_runs_of_one_configuration_and_cover_every_configuration_first():
    study = parse_study(TINY)
    tasks = plan_chunks(study, study.runs())
    assert sorted(r.run_id for t in tasks for r in t.runs) == list(range(16))
    assert all(len({r.config_id for r in t.runs}) == 1 and len(t.runs) <= 2 for t in tasks)
    assert [t.config_id for t in tasks[:4]] == [0, 1, 2, 3]


def test_a_run_that_raises_is_recorded_and_the_study_goes_on(tmp_path, monkeypatch):
    study = parse_study(TINY)
    real = execution.run_scenario
    bad_seed = study.replicate_seeds[1]

    def flaky(scenario, controller=None, **kwargs):
        if scenario.seed == bad_seed and scenario.settings.schedule.value == "shrinking":
            raise RuntimeError("simulated failure\nsecond line")
        return real(scenario, controller, **kwargs)

    monkeypatch.setattr(execution, "run_scenario", flaky)
    run = run_study(study, tmp_path / "s", executor=LocalExecutor(1))
    assert (run.completed, run.failed) == (16, 2)
    table = StudyStore(tmp_path / "s").read_summary()
    failed = [row for row in table.to_pylist() if row["status"] != "ok"]
    assert [(row["replicate"], row["schedule"]) for row in failed] == [(1, "shrinking"), (1, "shrinking")]
    assert all(
        row["status"] == "error" and row["error"] == "RuntimeError: simulated failure" for row in failed
    )
    assert all(np.isnan(row["err_q1"]) for row in failed)


class _BrokenExecutor:
    """Every other task fails as a whole (a worker that died)."""

    description = "broken"

    def map_unordered(self, fn, tasks):
        for index, task in enumerate(tasks):
            yield index, (OSError("worker lost") if index % 2 else fn(task))

    def close(self):
        pass


def test_a_task_that_fails_as_a_whole_records_its_runs(tmp_path):
    run = run_study(parse_study(TINY), tmp_path / "s", executor=_BrokenExecutor())
    assert run.completed == 16 and run.failed == 8
    rows = StudyStore(tmp_path / "s").read_summary().to_pylist()
    assert {row["error"] for row in rows if row["status"] == "error"} == {"task failed: OSError: worker lost"}


def test_solver_failures_are_classified(tmp_path, monkeypatch):
    from robotmpc.ocp.results import SolveStatus

    real = execution.run_scenario

    def failing_steps(scenario, controller=None, **kwargs):
        result = real(scenario, controller, **kwargs)
        from dataclasses import replace

        steps = list(result.steps)
        steps[1] = replace(
            steps[1], status=SolveStatus.MAX_ITERATIONS, solver_status="Maximum_Iterations_Exceeded"
        )
        return replace(result, steps=tuple(steps))

    monkeypatch.setattr(execution, "run_scenario", failing_steps)
    run_study(parse_study(TINY), tmp_path / "s", executor=LocalExecutor(1), limit=2)
    row = StudyStore(tmp_path / "s").read_summary().to_pylist()[0]
    assert row["status"] == "solver_failed" and row["step_failures"] == 1
    assert row["error"] == "1 of 3 solves failed, first at t=1 s (Maximum_Iterations_Exceeded)"
    assert np.isfinite(row["err_q1"])  # a failed solve is an outcome of the controller


def test_executor_and_limit_validation(tmp_path):
    with pytest.raises(ConfigError, match=r"`workers` must be an integer >= 1, got 0"):
        LocalExecutor(0)
    with pytest.raises(ConfigError, match=r"`limit` must be an integer >= 1, got 0"):
        run_study(parse_study(TINY), tmp_path / "s", limit=0)
