"""Issue 12, the command line as a user meets it: trajectories as CSV and Parquet, shipped
studies by name, one run per results folder (``--force``, ``--resume``), progress bars with
``--quiet``, the notes of ``mpc`` and ``ocp`` on the report's problem, plurals, and the
payload keys of a study.

Runs are small (N = 10, the two-joint catalogue arm ``twodofs``, runs of no part); where a
long computation would start, the test replaces it.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from robotmpc.cli import build_parser, main
from robotmpc.cli.common import counted
from robotmpc.errors import ConfigError

NO_WORK = "the work started although the input is invalid"


def _no_work(*args, **kwargs):
    raise AssertionError(NO_WORK)


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array([[float(cell) for cell in row] for row in rows[1:]])


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _one_line_error(capsys, argv, *fragments) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


# -- 1. --csv and --parquet --------------------------------------------------------------------


def test_ocp_writes_its_trajectory_as_csv_and_parquet(tmp_path, capsys):
    table, parquet = tmp_path / "plan.csv", tmp_path / "plan.parquet"
    code = main(["ocp", "--N", "10", "--json", "--csv", str(table), "--parquet", str(parquet)])
    captured = capsys.readouterr()
    assert code == 0
    record = json.loads(captured.out)  # stdout stays one JSON object
    header, values = _read_csv(table)
    assert header[:7] == [
        "t [s]",
        "q1 [rad]",
        "q2 [rad]",
        "dq1 [rad/s]",
        "dq2 [rad/s]",
        "u1 [N m]",
        "u2 [N m]",
    ]
    t, x, u = np.array(record["t"]), np.array(record["x"]), np.array(record["u"])
    assert values.shape == (11, 7)
    np.testing.assert_array_equal(values[:, 0], t)
    np.testing.assert_array_equal(values[:, 1:5], x)
    np.testing.assert_array_equal(values[:-1, 5:7], u)
    assert np.isnan(values[-1, 5:7]).all()  # u[k] acts on [t_k, t_k+1): none at tf
    read = pq.read_table(parquet)
    assert read.column_names == header
    np.testing.assert_array_equal(read.column("q2 [rad]").to_numpy(), x[:, 1])
    assert read.schema.field("u1 [N m]").metadata[b"unit"] == b"N m"
    assert f"wrote {table}" in captured.err


def test_ocp_multistart_writes_the_best_optimum(tmp_path, capsys):
    table = tmp_path / "best.csv"
    code = main(["ocp", "--N", "10", "--multistart", "3", "--workers", "1", "--json", "--csv", str(table)])
    record = json.loads(capsys.readouterr().out)
    assert code == 0
    costs = [optimum["cost"] for optimum in record["multistart"]["optima"]]
    assert record["cost"] == min(costs)
    _, values = _read_csv(table)
    np.testing.assert_array_equal(values[:, 1:5], np.array(record["x"]))


def test_mpc_writes_its_closed_loop_in_both_modes(tmp_path, capsys):
    shrinking = tmp_path / "loop.csv"
    assert main(["mpc", "--tf", "0.4", "--json", "--csv", str(shrinking)]) == 0
    record = json.loads(capsys.readouterr().out)
    header, values = _read_csv_prefix(shrinking, 5)
    assert header[0] == "t [s]"
    np.testing.assert_allclose(values[0, 1:5], [-5.0, -4.0, 0.0, 0.0])  # the report's start
    np.testing.assert_allclose(values[-1, 1:5], record["x_final"])
    receding = tmp_path / "regulation.parquet"
    assert main(["mpc", "--mode", "receding", "--duration", "0.4", "--parquet", str(receding)]) == 0
    capsys.readouterr()
    read = pq.read_table(receding)
    assert read.column_names[:5] == ["t [s]", "q1 [rad]", "q2 [rad]", "dq1 [rad/s]", "dq2 [rad/s]"]
    assert read.column("t [s]").to_numpy()[-1] == pytest.approx(0.4)


def _read_csv_prefix(path: Path, columns: int) -> tuple[list[str], np.ndarray]:
    """The header and the first ``columns`` numeric columns (a closed loop has text columns too)."""
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array([[float(cell) for cell in row[:columns]] for row in rows[1:]])


@pytest.mark.parametrize(
    ("option", "value", "fragment"),
    [
        ("--csv", "missing/plan.csv", "the folder `missing` does not exist"),
        ("--csv", "plan.txt", "must be a file name ending in .csv"),
        ("--csv", "adir.csv", "is a directory"),
        ("--parquet", "plan.csv", "must be a file name ending in .parquet or .pq"),
        ("--csv", "afile/plan.csv", "afile"),
    ],
)
@pytest.mark.parametrize("command", ["ocp", "mintime", "mpc"])
def test_a_bad_table_path_exits_2_before_any_work(
    tmp_path, monkeypatch, capsys, command, option, value, fragment
):
    from robotmpc.ocp.solver import OcpSolver

    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir.csv").mkdir()
    (tmp_path / "afile").write_text("x")
    monkeypatch.setattr(OcpSolver, "__init__", _no_work)
    monkeypatch.setattr("robotmpc.cli.mpc.ShrinkingHorizonMpc", _no_work)
    _one_line_error(capsys, [command, option, value], f"argument {option}", fragment)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir.csv", "afile"]


# -- 2. shipped studies ------------------------------------------------------------------------


def test_studies_lists_the_shipped_studies(capsys):
    from robotmpc.experiments.studies import shipped_studies

    assert main(["studies"]) == 0
    out = capsys.readouterr().out
    for name, description in shipped_studies().items():
        assert any(line.startswith(name) and description in line for line in out.splitlines())
    assert "figure12" in out and "1600 runs" in out
    assert main(["studies", "--json"]) == 0
    records = json.loads(capsys.readouterr().out)["studies"]
    figure12 = next(r for r in records if r["name"] == "figure12")
    assert figure12["runs"] == 1600 and Path(figure12["file"]).is_file()


def test_study_takes_a_name_or_a_file(capsys):
    help_text = build_parser()._subparsers._group_actions[0].choices["study"].format_help()  # type: ignore[union-attr]
    assert "NAME|FILE.toml" in help_text and "figure12" in help_text
    _one_line_error(capsys, ["study", "figur12", "--out", "x"], "no such study file", "`figure12`?")


TINY_STUDY = """
[study]
name = "tiny"
seed = 1
seeds = 1

[base]
tf = 1.0
h = 0.1
delta = 0.5
"""


def test_one_run_is_one_run(tmp_path, capsys):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_STUDY)
    assert main(["study", str(path), "--out", str(tmp_path / "s"), "--workers", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    # a count of one is never "1 runs"; a rate such as "518.1 runs/min" is not a count
    assert "1 run done" in out and not re.search(r"(?<![\d.])1 runs\b", out)


# -- 3. one run per results folder -------------------------------------------------------------

ARM_SCENARIO = """model = "twodofs"
parts = {parts}
[task]
N = {n}
minimum_time = false
"""


def _arm_scenario(folder: Path, parts: str = '["open_loop"]', n: int = 10, name: str = "arm.toml") -> Path:
    path = folder / name
    path.write_text(ARM_SCENARIO.format(parts=parts, n=n))
    return path


def _nothing(folder: Path) -> Path:
    path = folder / "nothing.toml"
    path.write_text("parts = []\n")
    return path


def test_a_second_run_into_a_used_folder_is_refused(tmp_path, capsys, monkeypatch):
    out = tmp_path / "results"
    assert main(["run", str(_nothing(tmp_path)), "--out", str(out)]) == 0
    capsys.readouterr()
    before = _tree(out)
    monkeypatch.setattr("robotmpc.experiments.reproduction.reproduce_open_loop", _no_work)
    for argv in (["run", str(_nothing(tmp_path))], ["run"]):
        _one_line_error(capsys, [*argv, "--out", str(out)], "holds an earlier run", "--force", "--resume")
    assert _tree(out) == before


def test_force_clears_only_robotmpcs_files(tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(_arm_scenario(tmp_path)), "--out", str(out), "--quiet"]) == 0
    written = json.loads((out / "manifest.json").read_text())["files"]
    assert "data/arm_open_loop.json" in written and (out / "figures" / "arm_open_loop.png").is_file()
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "draft.md").write_text("also mine")
    assert main(["run", str(_nothing(tmp_path)), "--out", str(out), "--force"]) == 0
    assert sorted(_tree(out)) == ["manifest.json", "mine/draft.md", "notes.txt", "report.html"]
    assert (out / "notes.txt").read_text() == "mine"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"] == ["report.html"] and manifest["parts_done"] == []


def test_resume_keeps_the_stored_parts_and_runs_the_others(tmp_path, capsys, monkeypatch):
    import robotmpc.reports.run as run_module

    out = tmp_path / "results"
    both = '["open_loop", "closed_loop"]'
    scenario = _arm_scenario(tmp_path, both)
    real_closed_loop = run_module.run_closed_loop

    def interrupted(run, folder, claim, trajectories, say):
        (folder / "data").mkdir(exist_ok=True)
        claim(folder / "data" / "half_done.json").write_text("{}")
        raise KeyboardInterrupt

    monkeypatch.setattr(run_module, "run_closed_loop", interrupted)
    assert main(["run", str(scenario), "--out", str(out), "--quiet"]) == 130  # interrupted
    assert capsys.readouterr().err == "robotmpc: interrupted\n"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["parts_done"] == ["open_loop"]
    own = [
        name for name in manifest["part_outputs"]["open_loop"]["files"] if name != "data/trajectories.json"
    ]
    kept = {name: (out / name).stat().st_mtime_ns for name in own}  # the shared trajectories are rewritten
    assert "data/arm_open_loop.json" in kept and "data/arm.json" not in kept
    stored = (out / "data" / "arm_open_loop.json").read_bytes()

    monkeypatch.setattr(run_module, "run_closed_loop", real_closed_loop)
    monkeypatch.setattr(run_module, "run_open_loop", _no_work)  # a kept part does not run again
    assert main(["run", str(scenario), "--out", str(out), "--resume", "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["parts_done"] == ["open_loop", "closed_loop"]
    assert {name: (out / name).stat().st_mtime_ns for name in kept} == kept
    assert (out / "data" / "arm_open_loop.json").read_bytes() == stored
    assert (out / "data" / "arm_closed_loop.json").is_file()
    assert not (out / "data" / "half_done.json").exists()  # the interrupted part's file is gone
    assert "half_done" not in json.dumps(manifest["files"])
    assert "resumed" in manifest
    trajectories = json.loads((out / "data" / "trajectories.json").read_text())
    assert {"open_loop_optimum", "closed_loop"} <= set(trajectories)

    # another scenario is refused, and the folder stays as it is
    before = _tree(out)
    other = _arm_scenario(tmp_path, both, n=20, name="other.toml")
    _one_line_error(
        capsys, ["run", str(other), "--out", str(out), "--resume"], "another scenario", "task.N", "--force"
    )
    assert _tree(out) == before


def test_resume_into_a_new_folder_runs_everything_and_force_excludes_resume(tmp_path, capsys):
    out = tmp_path / "fresh"
    assert main(["run", str(_nothing(tmp_path)), "--out", str(out), "--resume"]) == 0
    assert json.loads((out / "manifest.json").read_text())["written_by"] == "robotmpc run"
    _one_line_error(capsys, ["run", "--out", str(out), "--force", "--resume"], "not allowed with")


def test_resume_refuses_a_run_without_a_fingerprint(tmp_path, capsys):
    out = tmp_path / "old"
    assert main(["run", str(_nothing(tmp_path)), "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["scenario_fingerprint"]  # as a run of an earlier robotmpc left it
    (out / "manifest.json").write_text(json.dumps(manifest))
    _one_line_error(
        capsys, ["run", str(_nothing(tmp_path)), "--out", str(out), "--resume"], "no scenario fingerprint"
    )


def test_the_fingerprint_follows_the_scenario_and_its_files(tmp_path):
    from robotmpc.reports.run import load_scenario, scenario_fingerprint

    first = scenario_fingerprint(load_scenario(_arm_scenario(tmp_path)))
    assert first == scenario_fingerprint(
        load_scenario(_arm_scenario(tmp_path, '["open_loop", "animations"]'))
    )
    assert first != scenario_fingerprint(load_scenario(_arm_scenario(tmp_path, n=20)))
    params = tmp_path / "arm.toml"
    path = tmp_path / "two_link.toml"
    params.write_text("[physical]\nm1 = 10.0\nm2 = 5.0\nm3 = 1.0\nJ1 = 1.0\nJ2 = 0.5\nl1 = 1.0\nl2 = 0.8\n")
    path.write_text('params = "arm.toml"\nparts = []\n')
    before = scenario_fingerprint(load_scenario(path))
    params.write_text(params.read_text().replace("m3 = 1.0", "m3 = 2.0"))
    assert scenario_fingerprint(load_scenario(path)) != before


# -- 4. progress -------------------------------------------------------------------------------


def test_run_shows_a_bar_over_its_parts_unless_quiet(tmp_path, capsys):
    scenario = tmp_path / "animations.toml"
    scenario.write_text('parts = ["animations"]\n')  # no trajectories stored: nothing to draw
    assert main(["run", str(scenario), "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "run: 100%" in err and "1/1" in err and "part" in err
    assert main(["run", str(scenario), "--out", str(tmp_path / "b"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert captured.out.startswith("report: ")


def test_run_workers_reach_the_region_map(tmp_path, capsys, monkeypatch):
    seen = []

    def stability_part(scenario, figures, **options):
        seen.append(options["workers"])
        path = SimpleNamespace(t=np.zeros(2), x=np.zeros((2, 4)), u=np.zeros((1, 2)))
        return {"stub": True}, path

    monkeypatch.setattr("robotmpc.reports.run.stability_part", stability_part)
    scenario = tmp_path / "stability.toml"
    scenario.write_text('parts = ["stability"]\n')
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 0
    assert seen == [1]


def _fake_reproduction(count: int):
    def reproduce(*args, progress, **kwargs):
        for k in range(count):
            progress(f"experiment {k}")
        return SimpleNamespace(rows=())

    return reproduce


def test_reproduce_bar_goes_to_stderr_and_json_stays_clean(capsys, monkeypatch):
    import robotmpc.experiments.reproduction as reproduction
    from robotmpc.cli.reproduce import open_loop_steps

    monkeypatch.setattr(reproduction, "reproduce_open_loop", _fake_reproduction(open_loop_steps()))
    assert main(["reproduce", "open-loop", "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"rows": []}
    assert "100%" in captured.err and f"{open_loop_steps()}/{open_loop_steps()}" in captured.err
    assert "experiment" in captured.err
    assert main(["reproduce", "open-loop", "--json", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_the_bars_count_the_experiments_the_reproduction_announces(monkeypatch):
    """The totals of ``reproduce``'s bars are the number of progress messages of the real
    reproductions (their solves replaced by one stored result each)."""
    import robotmpc.experiments.reproduction.closed_loop as closed_loop
    import robotmpc.experiments.reproduction.open_loop as open_loop
    from robotmpc import FixedTimeProblem, OcpSolver
    from robotmpc.cli.reproduce import closed_loop_steps, open_loop_steps
    from robotmpc.control.settings import ShrinkingHorizonSettings
    from robotmpc.control.shrinking import ShrinkingHorizonMpc
    from robotmpc.experiments.scenarios import ClosedLoopScenario, run_scenario

    solution = OcpSolver(FixedTimeProblem(N=10)).solve()
    optimum = SimpleNamespace(cost=solution.cost, joint_order="joint2-later", count=1)

    class Solver:
        def __init__(self, *args, **kwargs):
            pass

        def solve(self):
            return solution

    monkeypatch.setattr(open_loop, "OcpSolver", Solver)
    monkeypatch.setattr(
        open_loop, "multistart", lambda *a, **k: SimpleNamespace(best=solution, optima=(optimum,))
    )
    messages: list[str] = []
    open_loop.reproduce_open_loop(progress=messages.append)
    assert len(messages) == open_loop_steps()
    messages.clear()
    open_loop.reproduce_open_loop(n_sweep=(10, 20), min_time_n=(30, 60), progress=messages.append)
    assert len(messages) == open_loop_steps((10, 20), (30, 60))

    settings = ShrinkingHorizonSettings(tf=0.4, h=0.1, delta=0.2)
    loop = run_scenario(ClosedLoopScenario(settings=settings), ShrinkingHorizonMpc(settings))
    monkeypatch.setattr(closed_loop, "ShrinkingHorizonMpc", lambda settings: None)
    monkeypatch.setattr(closed_loop, "run_scenario", lambda scenario, controller: loop)
    messages.clear()
    closed_loop.reproduce_closed_loop(seeds=1, progress=messages.append)
    assert len(messages) == closed_loop_steps()


# -- 5. messages -------------------------------------------------------------------------------

NOTE = "expected effect of the report's fixed soft terminal weight"


def test_mpc_explains_the_terminal_error_of_the_reports_weight(capsys):
    assert main(["mpc"]) == 0
    out = capsys.readouterr().out
    error = next(line for line in out.splitlines() if line.startswith("terminal error"))
    assert abs(float(error.split("[")[1].split(",")[0])) > 0.1  # the weight's effect is large
    assert NOTE in out and "w = 1e7" in out and "--terminal hard" in out
    assert main(["mpc", "--terminal", "hard"]) == 0
    assert NOTE not in capsys.readouterr().out


def test_the_mpc_note_follows_the_settings_not_the_number():
    from robotmpc.cli.mpc import report_weight_note
    from robotmpc.control.settings import ShrinkingHorizonSettings, TerminalWeightSchedule
    from robotmpc.experiments.scenarios import ClosedLoopScenario
    from robotmpc.models import load
    from robotmpc.ocp.problems import ExactTerminal, SoftTerminal

    def note(**changes):
        return report_weight_note(ClosedLoopScenario(settings=ShrinkingHorizonSettings(**changes)))

    assert note() is not None and NOTE in note()
    assert note(delta=0.1) is not None  # any delta: the loop follows the soft solution
    assert note(terminal=ExactTerminal(), fallback_weight=1e10) is None
    assert note(terminal=SoftTerminal(1e8)) is None
    assert note(schedule=TerminalWeightSchedule.SHRINKING) is None
    assert note(model=load("mismatched")) is None
    assert note(x_target=(1.0, 0.0, 0.0, 0.0)) is None
    other_start = ClosedLoopScenario(settings=ShrinkingHorizonSettings(), x0=(-4.0, -4.0, 0.0, 0.0))
    assert report_weight_note(other_start) is None


def test_mpc_json_keeps_the_note_off_stdout(capsys):
    assert main(["mpc", "--tf", "3", "--json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)
    assert NOTE in captured.err


def test_ocp_points_at_multistart_on_the_benchmark(capsys):
    assert main(["ocp"]) == 0
    out = capsys.readouterr().out
    assert "--multistart" in out and "the higher one" in out
    assert main(["ocp", "--N", "10"]) == 0  # the benchmark arm, not the report's problem
    out = capsys.readouterr().out
    assert "--multistart" in out and "the higher one" not in out
    assert main(["ocp", "--params", "mismatched", "--N", "10"]) == 0
    assert "--multistart" not in capsys.readouterr().out
    assert main(["ocp", "--N", "10", "--multistart", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "`--multistart K`" not in out
    assert "1 start, 1 converged, 1 distinct optimum " in out


def test_counted_words():
    assert counted(1, "run") == "1 run"
    assert counted(0, "run") == "0 runs"
    assert counted(2, "run") == "2 runs"
    assert counted(1, "local optimum", "local optima") == "1 local optimum"
    assert counted(3, "local optimum", "local optima") == "3 local optima"


def test_one_failed_solve_is_singular(capsys):
    from robotmpc.cli.mpc import _exit_code

    assert _exit_code(True, "", 1, 1) == 1
    assert "1 of 1 solve failed" in capsys.readouterr().err


def test_run_help_names_both_kinds_of_run():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if a.dest == "command")
    help_text = " ".join(parser.format_help().split())
    assert "the report's study, or your own scenario's arm and task" in help_text
    run_help = " ".join(subparsers.choices["run"].format_help().split())  # type: ignore[attr-defined]
    assert "--force" in run_help and "--resume" in run_help and "--quiet" in run_help


@pytest.mark.parametrize(("model", "label"), [("benchmark", "report's start"), ("twodofs", "start")])
def test_the_region_map_says_report_s_start_only_for_the_reports(tmp_path, capsys, monkeypatch, model, label):
    import robotmpc.control.receding as receding
    import robotmpc.reports.figures as figures

    seen = {}

    def region(settings, q1, q2, workers=None):
        return SimpleNamespace(count=1, size=4, wall_time_s=0.0, workers=1, to_dict=lambda: {})

    def plot(region, **options):
        seen.update(options)
        return "figure"

    monkeypatch.setattr(receding, "region_of_attraction", region)
    monkeypatch.setattr(figures, "plot_region_of_attraction", plot)
    monkeypatch.setattr(figures, "save_figure", lambda figure, path: path)
    argv = ["stability", "--model", model, "--samples", "100", "--plot", str(tmp_path / "map.png")]
    assert main(argv) == 0
    assert seen["start_label"] == label


# -- 6. payload keys of a study ----------------------------------------------------------------

PAYLOAD_STUDY = """
[study]
name = "payload"
seeds = 1

[base]
model = "twodofs"
tf = 1.0
h = 0.1
delta = 0.5
{base}

[axes]
{axes}
"""


def _study(base: str = "", axes: str = "payload = [0.0, 0.5]"):
    from robotmpc.experiments.studies.config import parse_study

    return parse_study(PAYLOAD_STUDY.format(base=base, axes=axes), source="payload.toml")


def test_a_study_passes_payload_and_its_centre_to_the_scenario():
    study = _study("payload_com = [0.0, 0.0, 0.05]")
    loads = [
        (c.settings["payload"], c.scenario.payload, c.scenario.payload_com) for c in study.configurations
    ]
    assert loads == [(0.0, 0.0, (0.0, 0.0, 0.05)), (0.5, 0.5, (0.0, 0.0, 0.05))]
    empty, loaded = (c.scenario for c in study.configurations)
    q = np.array([0.3, -0.4])
    inertia = [np.array(s.true_plant_model.mass(q)) for s in (empty, loaded)]  # twodofs is planar
    assert np.all(inertia[1] > inertia[0])  # the plant carries the mass
    assert empty.settings.model == loaded.settings.model  # the controller does not know it
    moved = _study("", "payload_com = [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]\npayload = [0.5]")
    assert [c.scenario.payload_com for c in moved.configurations] == [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0)]


def test_a_study_without_payload_keeps_its_fingerprint():
    from robotmpc.experiments.studies.config import parse_study

    text = PAYLOAD_STUDY.format(base="", axes="delta = [0.5]")
    study = parse_study(text, source="x.toml")
    assert "payload" not in study.resolved()["base"] and "payload_com" not in study.resolved()["base"]
    assert study.configurations[0].scenario.payload == 0.0


@pytest.mark.parametrize(
    ("base", "axes", "message"),
    [
        ("payload = -1.0", "delta = [0.5]", "base.payload: must be >= 0"),
        (
            "payload = 1.0\npayload_com = [0.0, 0.1]",
            "delta = [0.5]",
            "base.payload_com: must have at least 3",
        ),
        (
            "payload = 1.0\npayload_com = [0, 0, 0, 0]",
            "delta = [0.5]",
            "base.payload_com: must have at most 3",
        ),
        ("payload_com = [0.0, 0.0, 0.1]", "delta = [0.5]", "base.payload_com: goes with `payload`"),
        (
            "payload = 1.0\nplant_model = 'benchmark'",
            "delta = [0.5]",
            "base.payload: .*`benchmark` is no robot arm",
        ),
        ("", "payload = [1.0, inf]", "axes.payload"),
    ],
)
def test_bad_payload_keys_name_the_key(base, axes, message):
    with pytest.raises(ConfigError, match=message):
        _study(base, axes)
