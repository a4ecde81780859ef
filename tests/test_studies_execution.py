"""Running studies: the same table with 1 and 2 workers and on a Dask LocalCluster; failures are data;
studies of any model (``model = "file.py:callable"``) with its names in the tables."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow as pa
import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies import execution
from robotmpc.experiments.studies.config import load_study, parse_study
from robotmpc.experiments.studies.execution import DaskExecutor, LocalExecutor, plan_chunks, run_study
from robotmpc.experiments.studies.statistics import study_statistics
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


# -- studies of any model ---------------------------------------------------------------------

MODELS = '''
import math

import casadi as ca

from robotmpc.models import Bounds, OdeModel


def pendulum():
    """A damped pendulum with one torque input: x = [theta, omega]."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    xdot = ca.vertcat(x[1], -9.81 * ca.sin(x[0]) - 0.5 * x[1] + u[0])
    return OdeModel.from_expression(
        x,
        u,
        xdot,
        name="pendulum",
        x_names=("theta", "omega"),
        u_names=("tau",),
        x_units=("rad", "rad/s"),
        u_units=("N m",),
        bounds=Bounds.arm(u_max=(20.0,), dq_max=(10.0,)),
        nq=1,
        default_start=(1.0, 0.0),
        default_target=(0.0, 0.0),
    )


def double_integrator():
    """A point mass pushed by a force: x = [p, v], no joints."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    return OdeModel.from_expression(
        x,
        u,
        ca.vertcat(x[1], u[0]),
        name="double-integrator",
        x_names=("p", "v"),
        u_names=("F",),
        bounds=Bounds.symmetric(u_max=(5.0,), x_max=(math.inf, 3.0)),
        default_start=(1.0, 0.0),
        default_target=(0.0, 0.0),
    )


def clock():
    """A model with a state named like a table column."""
    x = ca.SX.sym("x", 1)
    u = ca.SX.sym("u", 1)
    return OdeModel.from_expression(x, u, u, x_names=("t",), default_start=(0.0,), default_target=(1.0,))
'''

PENDULUM_STUDY = """
[study]
name = "pendulum"
seed = 7
seeds = 3
chunk = 3

[base]
model = "models.py:pendulum"
tf = 2.0
h = 0.2
delta = 0.4
noise_std = 0.01
estimator = "noisy"
R = 0.1
"""


@pytest.fixture
def models_dir(tmp_path):
    (tmp_path / "models.py").write_text(MODELS)
    return tmp_path


def _study(directory, text, name="s.toml"):
    path = directory / name
    path.write_text(text)
    return load_study(path)


def test_a_study_of_a_python_model_runs_seeded_noisy_loops_and_stores_its_names(models_dir):
    study = _study(models_dir, PENDULUM_STUDY)
    (configuration,) = study.configurations
    scenario = configuration.scenario
    assert scenario.settings.model.name == "pendulum" and scenario.plant_model is scenario.settings.model
    assert scenario.x0 == (1.0, 0.0) and scenario.noise_std == (0.01, 0.01)
    assert scenario.settings.R == (0.1,)
    assert study.variables.x_names == ("theta", "omega") and study.variables.u_names == ("tau",)
    resolved = study.resolved()["base"]
    assert resolved["noise_std"] == [0.01, 0.01] and resolved["x0"] == [1.0, 0.0]
    assert "controller_params" not in resolved and "u_max" in resolved  # the model's own bounds

    out = models_dir / "out"
    with LocalExecutor(1) as executor:
        run = run_study(study, out, executor=executor)
    assert (run.completed, run.failed) == (3, 0)
    store = StudyStore(out)
    table = store.read_summary()
    assert [n for n in table.column_names if n.startswith(("err_", "tv_"))] == [
        "err_theta",
        "err_omega",
        "tv_tau",
    ]
    rows = table.to_pylist()
    assert [row["status"] for row in rows] == ["ok"] * 3
    assert all(abs(row["err_theta"]) < 0.1 for row in rows)  # the pendulum reached the target
    assert len({row["err_theta"] for row in rows}) == 3  # three seeds, three noise draws
    trajectories = store.read_trajectories()
    assert trajectories.column_names == ["run_id", "k", "t", "theta", "omega", "tau"]
    assert trajectories.num_rows == 3 * 11  # on the h grid: tf / h + 1 points
    manifest = store.read_manifest()
    assert manifest["variables"]["x_names"] == ["theta", "omega"]
    statistics = study_statistics(out)
    assert statistics.metrics == ("abs_err_theta", "abs_err_omega", "energy", "tv_tau")
    assert statistics.units == {
        "abs_err_theta": "rad",
        "abs_err_omega": "rad/s",
        "energy": "N^2 m^2 s",
        "tv_tau": "N m",
    }
    assert statistics.rows[0].runs == 3


def test_a_python_model_study_does_not_depend_on_the_executor(models_dir):
    study = _study(
        models_dir, PENDULUM_STUDY.replace("seeds = 3", "seeds = 2").replace("chunk = 3", "chunk = 1")
    )
    with LocalExecutor(1) as serial:
        run_study(study, models_dir / "serial", executor=serial)
    with LocalExecutor(2) as pool:  # the model travels to spawned workers
        run_study(study, models_dir / "pool", executor=pool)
    tables = [
        StudyStore(models_dir / n).read_summary().drop_columns(list(TIMING_COLUMNS))
        for n in ("serial", "pool")
    ]
    assert tables[0].equals(tables[1])
    assert set(tables[1].column("status").to_pylist()) == {"ok"}


def test_study_report_names_the_models_metrics(models_dir, capsys):
    study = _study(models_dir, PENDULUM_STUDY.replace("seeds = 3", "seeds = 1"))
    run_study(study, models_dir / "out", executor=LocalExecutor(1))
    assert main(["study-report", str(models_dir / "out"), "--json", "--no-figures"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["metrics"] == {
        "abs_err_theta": "rad",
        "abs_err_omega": "rad/s",
        "energy": "N^2 m^2 s",
        "tv_tau": "N m",
    }


def test_arm_bounds_of_a_study_apply_to_a_one_joint_arm(models_dir):
    study = _study(models_dir, PENDULUM_STUDY.replace("R = 0.1", "R = 0.1\nu_max = 4.0\ndq_max = 2.0"))
    bounds = study.configurations[0].scenario.settings.bounds
    assert bounds.u_max == (4.0,) and bounds.x_max == (math.inf, 2.0)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            'model = "models.py:double_integrator"\nu_max = 4.0',
            r"base\.u_max: bounds the joint torques .* has no joints",
        ),
        ('model = "models.py:double_integrator"\ndq_max = 1.0', r"base\.dq_max: bounds the joint torques"),
        (
            'model = "models.py:pendulum"\nnoise_std = [0.1, 0.2, 0.3]',
            r"base\.noise_std: must have 1 or 2 value\(s\), one per state",
        ),
        (
            'model = "models.py:pendulum"\nR = [1.0, 2.0]',
            r"base\.R: must have 1 value\(s\), one per input of model `pendulum`, got 2",
        ),
        ('model = "models.py:pendulum"\nx0 = [0.0]', r"base\.x0: must have 2 value\(s\), one per state"),
        (
            'model = "models.py:pendulum"\nb1_scale = 0.9',
            r"base\.b1_scale: scales a parameter of the two-link arm",
        ),
        (
            'model = "models.py:pendulum"\ncontroller_params = "benchmark"',
            r"base\.controller_params: .* give one of the two",
        ),
        (
            'model = "models.py:pendulum"\nplant_params = "benchmark"',
            r"base\.plant_params: the plant has 4 states",
        ),
        (
            'model = "models.py:nothing"',
            r"base\.model: model `.*models\.py:nothing`: `.*models\.py` has no callable",
        ),
        ('model = "missing.py:pendulum"', r"base\.model: model file `.*missing\.py` does not exist"),
        ('model = "models.py:clock"', r"base\.model: a state or input named `t` clashes"),
    ],
)
def test_model_keys_give_one_line_errors_naming_the_key(models_dir, extra, message):
    with pytest.raises(ConfigError, match=message) as info:
        _study(models_dir, f'[study]\nname = "x"\n[base]\n{extra}\n')
    assert "\n" not in str(info.value)


def test_a_model_axis_needs_models_with_the_same_states(models_dir):
    text = '[study]\nname = "x"\n[axes]\nmodel = ["models.py:pendulum", "models.py:double_integrator"]\n'
    with pytest.raises(
        ConfigError, match=r"axes\.model: every configuration's model must have the same states"
    ):
        _study(models_dir, text)
    arms = _study(models_dir, '[study]\nname = "x"\n[axes]\nmodel = ["benchmark", "mismatched"]\n')
    assert [c.settings["model"] for c in arms.configurations] == ["benchmark", "mismatched"]
    assert arms.configurations[1].scenario.plant_model.name == "mismatched"  # the plant follows the model
    assert arms.resolved()["base"]["noise_std"] == [0.0] * 4
