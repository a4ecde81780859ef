"""The command line: its JSON contract, exit codes and one-line errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from robotmpc.cli import main

OCP_KEYS = {
    "status",
    "cost",
    "stage_cost",
    "terminal_cost",
    "tf",
    "iterations",
    "solve_time_s",
    "x_final",
    "terminal_error",
    "t",
    "x",
    "u",
}


def _json_run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_ocp_json_defaults_are_the_reports(capsys):
    code, record = _json_run(capsys, ["ocp", "--json"])
    assert code == 0
    assert set(record) >= OCP_KEYS
    assert record["status"] == "solved"
    assert record["tf"] == 3.0
    assert len(record["u"]) == 30 and len(record["x"]) == 31
    assert record["cost"] <= 6.5404e6
    assert max(abs(e) for e in record["terminal_error"]) < 1e-6


def test_ocp_soft_terminal_options(capsys):
    code, record = _json_run(capsys, ["ocp", "--json", "--terminal", "soft", "--weight", "1e8", "--N", "20"])
    assert code == 0
    error = np.asarray(record["terminal_error"])
    assert record["terminal_cost"] == pytest.approx(1e8 * float(error @ error), rel=1e-8)
    assert len(record["u"]) == 20


def test_ocp_integrator_and_guide_options(capsys):
    code, record = _json_run(
        capsys,
        ["ocp", "--json", "--integrator", "collocation", "--scheme", "radau", "--guide", "joint2-later"],
    )
    assert code == 0 and record["status"] == "solved"
    x = np.asarray(record["x"])
    t = np.asarray(record["t"])
    early = t < 0.5 - 1e-9
    assert np.all(x[early, 2] - x[early, 3] >= -1e-8)


def test_mintime_json(capsys):
    code, record = _json_run(capsys, ["mintime", "--json"])
    assert code == 0
    assert set(record) >= OCP_KEYS
    assert record["tf"] <= 2.303
    assert record["t"][-1] == pytest.approx(record["tf"])


def test_mintime_regulariser(capsys):
    code, record = _json_run(capsys, ["mintime", "--json", "--R", "0,1e-6"])
    assert code == 0
    assert 2.25 < record["tf"] < 2.35
    assert record["stage_cost"] > 0


def test_human_readable_output(capsys):
    assert main(["ocp", "--N", "10"]) == 0
    out = capsys.readouterr().out
    assert "status          solved" in out and "cost" in out and "terminal error" in out


def test_infeasible_request_exits_1_with_a_message(capsys):
    code, record = _json_run(capsys, ["ocp", "--json", "--tf", "1"])
    assert code == 1
    assert record["status"] == "infeasible"
    assert "infeasible" in record["message"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["ocp", "--N", "0"], "argument --N: must be an integer >= 1, got 0"),
        (["ocp", "--N", "x"], "argument --N: must be an integer >= 1"),
        (["ocp", "--tf", "-1"], "argument --tf: must be a finite number > 0"),
        (["ocp", "--tf", "0"], "argument --tf: must be a finite number > 0"),
        (["ocp", "--integrator", "foo"], "argument --integrator: invalid choice: 'foo'"),
        (["ocp", "--R", "1,a"], "argument --R: must be one or more comma-separated numbers >= 0"),
        (["ocp", "--R", "1,2,3"], "`R` must have shape (2,), got (3,)"),
        (["ocp", "--R=-1,2"], "argument --R: must be one or more comma-separated numbers >= 0"),
        (["ocp", "--weight", "-3"], "argument --weight: must be a finite number >= 0"),
        (["ocp", "--params", "nowhere.toml"], "parameter file `nowhere.toml` does not exist"),
        (["ocp", "--params", "wrong"], "model must be benchmark, mismatched, FILE.toml"),
        (["ocp", "--model", "nosuchmodule:f"], "cannot import `nosuchmodule`"),
        (["ocp", "--model", "robotmpc:nothing"], "`robotmpc` has no callable `nothing`"),
        (["ocp", "--x0", "1,2"], "`x0` must have shape (4,), got (2,)"),
        (["ocp", "--u-max", "1,2,3"], "`u_max` needs 1 or 2 values, got 3"),
        (["ocp", "--windowed"], "--windowed needs --guide"),
        (["ocp", "--bogus"], "unrecognized arguments: --bogus"),
        (["mintime", "--tf-guess", "50"], "`tf_guess` must lie in"),
    ],
)
def test_bad_input_is_one_line_with_exit_2(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_params_from_toml(tmp_path, capsys):
    path = tmp_path / "arm.toml"
    path.write_text("[physical]\nm1 = 10.0\nm2 = 5.0\nm3 = 1.0\nJ1 = 1.0\nJ2 = 0.5\nl1 = 1.0\nl2 = 0.8\n")
    code, record = _json_run(capsys, ["ocp", "--json", "--params", str(path), "--N", "15"])
    assert code == 0 and record["status"] == "solved"


def test_console_script_contract():
    """The installed entry point: one JSON object on stdout, even with the solver's log on."""
    result = subprocess.run(
        [sys.executable, "-m", "robotmpc", "ocp", "--json", "--verbose", "--N", "10"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    record = json.loads(result.stdout)
    assert record["status"] == "solved"
    assert "iter" in result.stderr  # IPOPT's iteration log went to stderr
    bad = subprocess.run(
        [sys.executable, "-m", "robotmpc", "ocp", "--N", "-2"], capture_output=True, text=True, check=False
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0
    assert math.isfinite(record["cost"])
