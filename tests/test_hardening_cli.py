"""The command line refuses bad input before any work, with one line and exit code 2.

Each test reproduces a reported failure: a traceback, a silently accepted value, a file
overwritten or a message that came only after minutes of solving. Where the work must not
start, the function that would do it is replaced by one that fails the test.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from robotmpc import ConfigError
from robotmpc.cli import build_parser, main
from robotmpc.reports.figures import save_figure
from robotmpc.reports.run import MainScenario, load_scenario, run_main_job

NO_WORK = "the work started although the input is invalid"


def _no_work(*args, **kwargs):
    raise AssertionError(NO_WORK)


@pytest.fixture
def no_solving(monkeypatch):
    """Every long computation the CLI can start fails the test."""
    import robotmpc.experiments.reproduction as reproduction
    from robotmpc.cli import bench, stability
    from robotmpc.ocp.solver import OcpSolver

    monkeypatch.setattr(OcpSolver, "solve", _no_work)
    monkeypatch.setattr(reproduction, "reproduce_open_loop", _no_work)
    monkeypatch.setattr(reproduction, "reproduce_closed_loop", _no_work)
    # the package re-exports the function under the module's name: patch the module's
    monkeypatch.setattr(
        importlib.import_module("robotmpc.experiments.studies.multistart"), "multistart", _no_work
    )
    monkeypatch.setattr(stability, "design_terminal", _no_work)
    monkeypatch.setattr(bench, "run_bench", _no_work)


def _one_line_error(capsys, argv, *fragments):
    """``main(argv)`` exits 2 with one line on stderr that holds every fragment."""
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


def _tree(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _nothing_scenario(tmp_path: Path) -> Path:
    """A scenario with no part: a run writes only its manifest and report, in a second."""
    path = tmp_path / "nothing.toml"
    path.write_text("parts = []\n")
    return path


# -- 1. run --out: robotmpc writes only into an empty folder or one it made ------------------


def test_run_refuses_a_users_folder_and_leaves_its_files(tmp_path, capsys, no_solving):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "report.html").write_text("my own report")
    (folder / "manifest.json").write_text('{"my": "manifest"}')
    before = _tree(folder)
    _one_line_error(capsys, ["run", "--out", str(folder)], "not empty", "not written by `robotmpc run`")
    assert _tree(folder) == before


def test_run_refuses_a_non_empty_folder_without_a_manifest(tmp_path, capsys, no_solving):
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep")
    _one_line_error(capsys, ["run", "--out", str(folder)], "not empty")
    assert _tree(folder) == {"notes.txt": b"keep"}


def test_a_run_marks_its_folder_and_records_every_file(tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(_nothing_scenario(tmp_path)), "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["written_by"] == "robotmpc run"
    assert manifest["parts"] == []
    assert manifest["files"] == ["report.html"]
    assert sorted(_tree(out)) == ["manifest.json", "report.html"]


def test_a_forced_rerun_clears_the_earlier_runs_files_and_keeps_the_users(tmp_path, capsys):
    """The choice: a re-run with --force into an earlier run's folder removes that run's own
    files first (so two runs never mix), keeps files it did not write, and refuses to
    overwrite one (without --force or --resume it is refused: tests/test_cli_issue12.py)."""
    out = tmp_path / "results"
    scenario = _nothing_scenario(tmp_path)
    assert main(["run", str(scenario), "--out", str(out)]) == 0
    # What a longer earlier run left: recorded files, a temporary file of a hard kill, and a user's note.
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["files"] += ["data/open_loop_rows.json", "figures/figure2_local_optima.png"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    (out / "data").mkdir()
    (out / "data" / "open_loop_rows.json").write_text('{"rows": []}')
    (out / "data" / ".open_loop_rows.json.x1y2.tmp").write_text("half")
    (out / "figures").mkdir()
    (out / "figures" / "figure2_local_optima.png").write_bytes(b"png")
    (out / "notes.txt").write_text("my notes")
    assert main(["run", str(scenario), "--out", str(out), "--force"]) == 0
    assert sorted(_tree(out)) == ["manifest.json", "notes.txt", "report.html"]
    assert (out / "notes.txt").read_text() == "my notes"
    assert json.loads((out / "manifest.json").read_text())["files"] == ["report.html"]


def test_a_rerun_refuses_a_file_the_earlier_run_did_not_write(tmp_path, capsys, no_solving):
    out = tmp_path / "results"
    scenario = _nothing_scenario(tmp_path)
    assert main(["run", str(scenario), "--out", str(out)]) == 0
    (out / "figures").mkdir()
    (out / "figures" / "figure2_local_optima.png").write_bytes(b"the user's figure")
    before = _tree(out)
    for again in ("--force", "--resume"):
        _one_line_error(
            capsys, ["run", "--out", str(out), again], "figures/figure2_local_optima.png", "did not write"
        )
    assert _tree(out) == before


def test_run_out_at_a_file_or_under_a_file(tmp_path, capsys, no_solving):
    file = tmp_path / "file.txt"
    file.write_text("x")
    _one_line_error(capsys, ["run", "--out", str(file)], "--out", "is a file")
    _one_line_error(capsys, ["run", "--out", str(file / "sub")], "--out", "which is a file")
    assert file.read_text() == "x"


def test_run_out_in_an_immutable_folder(tmp_path, capsys, no_solving):
    folder = tmp_path / "frozen"
    folder.mkdir()
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here")
    try:
        _one_line_error(capsys, ["run", "--out", str(folder / "results")], "--out", "cannot write in")
        _one_line_error(capsys, ["run", "--out", str(folder)], "--out", "cannot write in")
    finally:
        subprocess.run([chattr, "-i", str(folder)], check=True)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes in read-only folders")
def test_run_out_in_a_read_only_folder(tmp_path, capsys, no_solving):
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        _one_line_error(capsys, ["run", "--out", str(folder / "results")], "--out", "cannot write in")
    finally:
        folder.chmod(0o700)


def test_report_writes_only_into_a_runs_folder(tmp_path, capsys):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "manifest.json").write_text('{"scenario": {}}')
    _one_line_error(capsys, ["report", str(foreign)], "not written by `robotmpc run`")
    assert not (foreign / "report.html").exists()
    out = tmp_path / "results"
    assert main(["run", str(_nothing_scenario(tmp_path)), "--out", str(out)]) == 0
    assert main(["report", str(out)]) == 0  # its own report.html is rebuilt


def test_report_with_a_corrupt_manifest(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("{")
    _one_line_error(capsys, ["report", str(tmp_path)], "manifest.json", "is not valid JSON")
    (tmp_path / "manifest.json").write_text("[1, 2]")
    _one_line_error(capsys, ["report", str(tmp_path)], "is not a run's manifest")


def test_report_with_corrupt_stored_data(tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(_nothing_scenario(tmp_path)), "--out", str(out)]) == 0
    (out / "data").mkdir()
    (out / "data" / "open_loop_rows.json").write_text("{not json")
    _one_line_error(capsys, ["report", str(out)], "open_loop_rows.json", "is not valid JSON")


# -- 2. run --seeds is validated as a scenario file's seeds are -------------------------------


def test_run_seeds_beyond_the_scenarios_bound(tmp_path, capsys, no_solving):
    out = tmp_path / "results"
    _one_line_error(
        capsys,
        ["run", "--seeds", "100000", "--out", str(out)],
        "--seeds: seeds: Input should be less than or equal to 10000",
    )
    assert not out.exists()


# -- 3. size limits, refused before any work ---------------------------------------------------


def test_multistart_beyond_the_starts_limit(capsys, no_solving):
    _one_line_error(
        capsys, ["ocp", "--multistart", "100000000"], "`--multistart` = 100000000", "ROBOTMPC_MAX_STARTS"
    )


def test_stability_samples_and_grid_limits(tmp_path, capsys, no_solving, monkeypatch):
    _one_line_error(
        capsys, ["stability", "--samples", "1000000000000"], "`--samples`", "ROBOTMPC_MAX_SAMPLES"
    )
    _one_line_error(capsys, ["stability", "--samples", "1"], "--samples", ">= 2")
    plot = str(tmp_path / "map.png")
    _one_line_error(capsys, ["stability", "--grid", "1000", "--plot", plot], "`--grid x --grid` = 1000000")
    monkeypatch.setenv("ROBOTMPC_MAX_GRID", "100")
    _one_line_error(capsys, ["stability", "--grid", "11", "--plot", plot], "ROBOTMPC_MAX_GRID")


def test_sample_check_refuses_more_samples_than_the_limit():
    from robotmpc.control.terminal import sample_check

    with pytest.raises(ConfigError, match="`n_samples` = 1000000000000 exceeds the limit"):
        sample_check(None, 10**12)  # type: ignore[arg-type]  # refused before the ingredients are used


def test_a_scenarios_region_grid_within_the_grid_limit(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOTMPC_MAX_GRID", "50")
    with pytest.raises(ConfigError, match="region_grid x region_grid"):
        run_main_job(MainScenario(region_grid=8), tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- 4. the file system: checked before any work, one line -----------------------------------


@pytest.mark.parametrize("command", ["ocp", "mintime", "stability"])
def test_plot_paths_are_checked_before_solving(tmp_path, capsys, no_solving, command):
    (tmp_path / "dir.png").mkdir()
    (tmp_path / "file").write_text("x")
    cases = [
        (str(tmp_path), "must be a file name ending in .png"),
        (str(tmp_path / "dir.png"), "is a directory"),
        (str(tmp_path / "missing" / "x.png"), "does not exist"),
        (str(tmp_path / "file" / "x.png"), "is not a directory"),
        (str(tmp_path / "figure.pdf"), "ending in .png"),
        (str(tmp_path / ("a" * 300 + ".png")), "File name too long"),
    ]
    for plot, message in cases:
        _one_line_error(capsys, [command, "--plot", plot], "argument --plot", message)


def test_plot_in_an_immutable_folder(tmp_path, capsys, no_solving):
    folder = tmp_path / "frozen"
    folder.mkdir()
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode:
        pytest.skip("chattr +i is not available here")
    try:
        _one_line_error(
            capsys, ["ocp", "--plot", str(folder / "x.png")], "argument --plot", "cannot write in"
        )
    finally:
        subprocess.run([chattr, "-i", str(folder)], check=True)


def test_save_figure_at_a_directory_is_a_config_error(tmp_path):
    from matplotlib.figure import Figure

    (tmp_path / "dir.png").mkdir()
    with pytest.raises(ConfigError, match="is a directory"):
        save_figure(Figure(), tmp_path / "dir.png")


def test_reproduce_out_is_checked_before_solving(tmp_path, capsys, no_solving):
    file = tmp_path / "table.txt"
    file.write_text("x")
    _one_line_error(capsys, ["reproduce", "open-loop", "--out", str(file)], "--out", "is a file")
    _one_line_error(capsys, ["reproduce", "closed-loop", "--out", str(file / "x")], "which is a file")


def test_reproduce_closed_loop_seeds_within_the_runs_limit(capsys, monkeypatch):
    monkeypatch.setenv("ROBOTMPC_MAX_RUNS", "10")
    _one_line_error(capsys, ["reproduce", "closed-loop", "--seeds", "100"], "ROBOTMPC_MAX_RUNS")


def test_scenario_files_that_cannot_be_read(tmp_path, capsys, no_solving):
    (tmp_path / "folder.toml").mkdir()
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x00\xff\xfe\x80")
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    out = str(tmp_path / "out")
    _one_line_error(capsys, ["run", str(tmp_path / "folder.toml"), "--out", out], "is a directory")
    _one_line_error(capsys, ["run", str(binary), "--out", out], "is not UTF-8 text")
    _one_line_error(capsys, ["run", str(loop), "--out", out], "Too many levels of symbolic links")
    with pytest.raises(ConfigError, match="is not UTF-8"):
        load_scenario(binary)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("option", ["--params", "--model"])
def test_model_files_that_cannot_be_read(tmp_path, capsys, no_solving, option):
    loop = tmp_path / "loop.toml"
    loop.symlink_to(loop)
    _one_line_error(
        capsys, ["ocp", option, str(loop)], "--model/--params", "Too many levels of symbolic links"
    )
    long = str(tmp_path / ("a" * 300 + ".toml"))
    _one_line_error(capsys, ["ocp", option, long], "--model/--params", "File name too long")
    _one_line_error(capsys, ["stability", option, str(loop)], "Too many levels of symbolic links")
    _one_line_error(capsys, ["reproduce", "open-loop", "--params", long], "--params", "File name too long")


# -- 5. nothing silently accepted ----------------------------------------------------------


def test_no_abbreviated_options(capsys, no_solving):
    _one_line_error(capsys, ["mintime", "--tf", "3"], "unrecognized arguments: --tf 3")
    _one_line_error(capsys, ["ocp", "--multi", "3"], "unrecognized arguments: --multi")
    _one_line_error(capsys, ["stability", "--sam", "3"], "unrecognized arguments: --sam")


def test_every_parser_refuses_abbreviations():
    parser = build_parser()
    parsers = [parser]
    for action in parser._actions:
        if getattr(action, "choices", None) and isinstance(action.choices, dict):
            parsers += list(action.choices.values())
    assert len(parsers) > 10
    assert all(not p.allow_abbrev for p in parsers)


@pytest.mark.parametrize("modes", ["", ",", "baseline,", " , rti"])
def test_bench_refuses_an_empty_mode_list(capsys, no_solving, modes):
    _one_line_error(
        capsys, ["bench", "--modes", modes], "argument --modes", "must be comma-separated mode names"
    )


# -- 6. messages that come early and name the option -------------------------------------------


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ocp", "--R", "-1,2"], "argument --R: must be one or more comma-separated numbers >= 0"),
        (["ocp", "--R", "-1"], "argument --R: must be one or more comma-separated numbers >= 0"),
        (["ocp", "--weight", "-1e5"], "argument --weight: must be a finite number >= 0"),
        (["ocp", "--tf", "-inf"], "argument --tf: must be a finite number > 0"),
        (["ocp", "--N", "-5"], "argument --N: must be an integer >= 1"),
        (["ocp", "--u-max", "-.5"], "argument --u-max: must be one or more comma-separated numbers > 0"),
    ],
)
def test_negative_values_reach_the_options_type(capsys, no_solving, argv, message):
    _one_line_error(capsys, argv, message)


def test_signed_lists_parse():
    args = build_parser().parse_args(["ocp", "--x0", "-1,0,-0.5,0", "--target", "-3.14,1,0,0"])
    assert args.x0 == (-1.0, 0.0, -0.5, 0.0) and args.target == (-3.14, 1.0, 0.0, 0.0)


def test_a_bad_params_in_a_scenario_fails_before_anything_is_written(tmp_path, capsys, no_solving):
    scenario = tmp_path / "s.toml"
    scenario.write_text('params = "nowhere.toml"\n')
    out = tmp_path / "out"
    _one_line_error(capsys, ["run", str(scenario), "--out", str(out)], "params:", "does not exist")
    assert not out.exists()
    scenario.write_text('params = "wrong"\n')
    _one_line_error(capsys, ["run", str(scenario), "--out", str(out)], "params:")
    assert not out.exists()


def test_an_option_given_dashes_with_equals_is_checked(capsys):
    """Python 3.11 stored `--terminal=--` as [] without checking it (a TypeError later)."""
    _one_line_error(capsys, ["ocp", "--terminal=--"], "argument --terminal: invalid choice: '--'")
    _one_line_error(capsys, ["ocp", "--N=--"], "argument --N: must be an integer >= 1, got '--'")


def test_an_error_quoting_a_line_break_stays_one_line(capsys, no_solving):
    _one_line_error(capsys, ["bench", "--modes", "baseline,a\nb"], "unknown bench mode")


def test_an_os_error_no_check_caught_is_one_line(tmp_path, capsys):
    _one_line_error(capsys, ["study-report", "a" * 300], "File name too long")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["stability", "--Q", "1e308"], "the LQR design fails for these `Q` and `R`"),
        (["stability", "--R", "1e-300"], "the LQR design fails for these `Q` and `R`"),
        (["stability", "--R", "1e308"], "the LQR design fails for these `Q` and `R`"),
        (["stability", "--u-max", "1e308"], "`u_max` must be at most 1e+150 in magnitude"),
    ],
)
def test_badly_scaled_weights_and_bounds_of_the_terminal_design(capsys, argv, fragment):
    """Found by the slow fuzz run: LinAlgError and OverflowError from the LQR, Lyapunov and
    alpha_1 computations of ``robotmpc stability`` are one-line errors now."""
    _one_line_error(capsys, [*argv, "--samples", "10"], fragment)


def test_a_folder_of_an_earlier_robotmpc_is_adopted(tmp_path, capsys):
    """A results folder written before folders were marked (its manifest has the old keys) is
    robotmpc's: ``report`` rebuilds it, and its files count as the earlier run's."""
    out = tmp_path / "robotmpc-results"
    (out / "data").mkdir(parents=True)
    (out / "manifest.json").write_text('{"scenario": {}, "versions": {}, "parts_done": []}', encoding="utf-8")
    (out / "data" / "open_loop_rows.json").write_text('{"rows": []}', encoding="utf-8")
    assert main(["report", str(out)]) == 0, capsys.readouterr().err
    assert (out / "report.html").is_file()


def test_clearing_an_earlier_run_keeps_a_users_empty_folder(tmp_path):
    from robotmpc.reports.files import _remove_empty_folders

    figures = tmp_path / "figures"
    (figures / "mine").mkdir(parents=True)
    (figures / "mine" / "keep.txt").write_text("mine", encoding="utf-8")
    (figures / "empty").mkdir()
    _remove_empty_folders(figures)
    assert (figures / "mine" / "keep.txt").is_file() and not (figures / "empty").exists()


def test_a_write_that_fails_after_the_work_exits_1(tmp_path, capsys, monkeypatch):
    """Inputs are checked before any work (exit 2); a result that cannot be written afterwards
    (a full disk) is exit 1 with one line."""
    from matplotlib.figure import Figure

    from robotmpc.errors import OutputError

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full_disk)
    with pytest.raises(OutputError, match="No space left"):
        save_figure(Figure(), tmp_path / "f.png")
    code = main(["ocp", "--N", "10", "--plot", str(tmp_path / "f.png")])
    err = capsys.readouterr().err
    assert code == 1 and "No space left" in err and len(err.strip().splitlines()) == 1, err
