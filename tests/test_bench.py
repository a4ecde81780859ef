"""A very small smoke run of the benchmark harness: its JSON contract, not its speed."""

from __future__ import annotations

import json

import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.bench import BENCH_MODES, MODE_NAMES, BenchConfig, BenchMode, parse_modes, run_bench

MODE_KEYS = {
    "name",
    "step_median_s",
    "step_p95_s",
    "step_max_s",
    "first_step_s",
    "loop_wall_s",
    "terminal_error",
    "ratio_vs_baseline",
}


def test_bench_report_has_every_mode_and_key():
    config = BenchConfig(repetitions=1, mc_runs=2, workers=1, tf=0.5, modes=("baseline", "sqp", "rti"))
    report = run_bench(config)
    record = json.loads(json.dumps(report.to_dict()))
    assert [mode["name"] for mode in record["modes"]] == ["baseline", "sqp", "rti"]
    for mode in record["modes"]:
        assert set(mode) >= MODE_KEYS
        assert mode["step_median_s"] > 0 and mode["terminal_error"] >= 0
    assert record["modes"][0]["ratio_vs_baseline"] == pytest.approx(1.0)
    assert record["monte_carlo"]["runs"] == 2 and record["monte_carlo"]["runs_per_minute"] > 0
    rti = record["modes"][2]
    assert "u_deviation_vs_converged" in rti and "preparation_median_s" in rti
    assert "median" in report.table()
    # Which plant each mode used, and the preparation apart from the build.
    assert record["modes"][0]["plant"].startswith("solve_ivp RK45")
    assert all(mode["plant"].startswith("compiled RK4") for mode in record["modes"][1:])
    assert record["modes"][0]["prepare_time_s"] == 0 and record["modes"][1]["prepare_time_s"] > 0
    monte_carlo = record["monte_carlo"]
    assert monte_carlo["first_step_median_s"] > 0 and monte_carlo["failures"] == 0
    assert monte_carlo["plant"].startswith("compiled RK4")
    assert monte_carlo["run_scenario"]["plant"].startswith("solve_ivp RK45")
    assert monte_carlo["run_scenario"]["runs_per_minute"] > 0


def test_bench_cli_json(capsys):
    argv = ["bench", "--json", "--repetitions", "1", "--mc-runs", "0", "--modes", "baseline,rti"]
    # The full horizon (N = 30) in CLI form, without Monte Carlo.
    assert main(argv) == 0
    record = json.loads(capsys.readouterr().out)
    assert [mode["name"] for mode in record["modes"]] == ["baseline", "rti"]
    assert set(record["modes"][1]) >= MODE_KEYS


def test_bench_config_validation(capsys):
    with pytest.raises(ConfigError, match="unknown bench mode `fast`"):
        BenchConfig(modes=("baseline", "fast"))
    with pytest.raises(ConfigError, match="must include `baseline`"):
        BenchConfig(modes=("sqp",))
    assert main(["bench", "--repetitions", "0"]) == 2


def test_the_mode_registry_names_every_mode_once_and_is_parsed_once():
    assert MODE_NAMES == ("baseline", "ipopt-per-horizon", "ipopt-pinned", "fatrop-pinned", "sqp", "rti")
    assert all(
        isinstance(mode, BenchMode) and BENCH_MODES[name] is mode for name, mode in BENCH_MODES.items()
    )
    assert all(mode.name == name and mode.description for name, mode in BENCH_MODES.items())
    with pytest.raises(TypeError):
        BENCH_MODES["fast"] = BENCH_MODES["sqp"]  # type: ignore[index]
    config = BenchConfig(modes=("baseline", "rti"))
    assert config.strategies == (BENCH_MODES["baseline"], BENCH_MODES["rti"])
    assert parse_modes("baseline,sqp") == (BENCH_MODES["baseline"], BENCH_MODES["sqp"])
    assert BENCH_MODES["rti"].reference == "sqp"


def test_an_unknown_mode_is_a_one_line_error_naming_the_modes(capsys):
    with pytest.raises(ConfigError) as info:
        parse_modes(("baseline", "turbo"))
    message = str(info.value)
    assert "\n" not in message
    assert message == "unknown bench mode `turbo`; modes: " + ", ".join(MODE_NAMES)
    with pytest.raises(ConfigError, match=r"bench mode `sqp` is given twice"):
        BenchConfig(modes=("baseline", "sqp", "sqp"))
    assert main(["bench", "--mc-runs", "0", "--modes", "baseline,turbo"]) == 2
    err = capsys.readouterr().err
    assert "unknown bench mode `turbo`; modes: baseline, ipopt-per-horizon" in err
    assert err.strip().count("\n") == 0
