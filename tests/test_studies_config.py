"""Study definitions: TOML validation with one-line errors naming the key, axes, seeds, run ids."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.control.settings import TerminalWeightSchedule
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import EstimatorKind
from robotmpc.experiments.studies.config import load_study, parse_study, replicate_seeds
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import ExactTerminal, SoftTerminal

ROOT = Path(__file__).resolve().parents[1]

VALID = """
[study]
name = "tiny"
seed = 11
seeds = 3

[base]
tf = 3.0
h = 1.0
delta = 1.0
noise_std = 0.05

[axes]
schedule = ["fixed", "shrinking"]
b1_scale = [0.9, 1.1]
"""


def test_a_valid_study_resolves_to_configurations_and_scenarios():
    study = parse_study(VALID, source="tiny.toml")
    assert study.name == "tiny"
    assert study.axes == ("schedule", "b1_scale")
    assert len(study.configurations) == 4 and study.n_runs == 12
    first = study.configurations[0]
    assert dict(first.settings) == {"schedule": "fixed", "b1_scale": 0.9}
    assert first.label() == "schedule=fixed b1_scale=0.9"
    scenario = first.scenario
    assert scenario.seed is None
    assert scenario.settings.model.params.b1 == pytest.approx(180.0)  # the controller's model is scaled
    assert scenario.plant_model == arm_model(ArmParameters.benchmark())  # the plant is not
    assert scenario.estimator is EstimatorKind.NOISY  # noise without an estimator: the measurement
    assert scenario.noise_std == (0.05,) * 4
    assert study.configurations[2].scenario.settings.schedule is TerminalWeightSchedule.SHRINKING
    assert isinstance(scenario.settings.terminal, SoftTerminal)


def test_seeds_come_from_seed_sequence_and_run_ids_are_replicate_major():
    study = parse_study(VALID)
    children = np.random.SeedSequence(11).spawn(3)
    expected = tuple(int(c.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)) for c in children)
    assert study.replicate_seeds == expected == replicate_seeds(11, 3)
    runs = study.runs()
    assert [r.run_id for r in runs] == list(range(12))
    assert [(r.replicate, r.config_id) for r in runs[:5]] == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0)]
    assert all(r.seed == expected[r.replicate] for r in runs)  # common random numbers


def test_open_loop_ignores_the_delta_axis():
    study = parse_study(
        '[study]\nname = "x"\n[base]\nterminal = "hard"\n'
        "[axes]\nopen_loop = [true, false]\ndelta = [0.2, 0.1]\n"
    )
    labels = [c.label() for c in study.configurations]
    assert labels == ["open_loop=True delta=3", "open_loop=False delta=0.2", "open_loop=False delta=0.1"]
    assert study.configurations[0].scenario.settings.delta == 3.0
    assert isinstance(study.configurations[1].scenario.settings.terminal, ExactTerminal)


def test_the_fingerprint_follows_the_definition():
    assert parse_study(VALID).fingerprint() == parse_study(VALID).fingerprint()
    assert (
        parse_study(VALID).fingerprint() != parse_study(VALID.replace("seeds = 3", "seeds = 4")).fingerprint()
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[study]\nname = "x"\n[base]\ndelta = -1.0', r"^bad\.toml: base\.delta: must be > 0, got -1\.0$"),
        ('[study]\nname = "x"\n[base]\ndleta = 0.2', r"base\.dleta: unknown key; did you mean `delta`\?"),
        ('[study]\nname = "x"\n[axes]\ndelta = [0.2, 0.0]', r"axes\.delta\[1\]: must be > 0, got 0\.0"),
        ('[study]\nname = "x"\n[axes]\ndelta = 0.2', r"axes\.delta: must be a list"),
        ('[study]\nname = "x"\n[axes]\nschedule = []', r"axes\.schedule: must have at least 1 item"),
        (
            '[study]\nname = "x"\n[base]\nschedule = "shrink"',
            r"base\.schedule: must be one of 'fixed' or 'shrinking'",
        ),
        ('[study]\nname = "x"\n[base]\ndelta = "0.2"', r"base\.delta: must be a number"),
        (
            '[study]\nname = "x"\n[base]\nnoise_std = [0.1, 0.2]',
            r"^bad\.toml: base\.noise_std: must have 1 or 4 value\(s\), one per state of model `benchmark`, got 2$",
        ),
        (
            '[study]\nname = "x"\n[axes]\nx0 = [[0.0, 0.0, 0.0, 0.0], [1.0]]',
            r"configuration x0=\[1\.0\]: axes\.x0: must have 4 value\(s\), one per state",
        ),
        ('[study]\nname = "x"\n[base]\nnoise_std = -0.1', r"base\.noise_std\[0\]: must be >= 0"),
        ('[study]\nname = "x"\n[base]\nb1_scale = 0.0', r"base\.b1_scale: must be > 0"),
        ('[study]\nname = "x"\nseeds = 0', r"study\.seeds: must be >= 1, got 0"),
        ("[study]\nseeds = 3", r"study\.name: missing"),
        ('[stdy]\nname = "x"', r"study: missing"),
        ('[study]\nname = "x"\n[bse]\ndelta = 0.2', r"bse: unknown key; did you mean `base`\?"),
        ('[study]\nname = "x"\n[base]\ndelta = nan', r"base\.delta: must be a finite number"),
        (
            '[study]\nname = "x"\n[base]\ndelta = 0.15',
            r"configuration base: `delta` = 0\.15 s must be a multiple of `h`",
        ),
        (
            '[study]\nname = "x"\n[axes]\ndelta = [0.2, 0.25]',
            r"configuration delta=0\.25: `delta` = 0\.25 s must be a multiple",
        ),
        ('[study]\nname = "x"\n[base]\nestimator = "ekf"', r"the `ekf` estimator needs `noise_std` > 0"),
        (
            '[study]\nname = "x"\n[base]\ncontroller_params = "nope"',
            r"base\.controller_params: parameters must be `benchmark`",
        ),
        ('[study]\nname = "x"\n[base]\nmodel = "nope"', r"base\.model: model must be benchmark, mismatched"),
        ("[study\nname = 1", r"^bad\.toml: not valid TOML: .*line 1"),
    ],
)
def test_malformed_studies_give_one_line_naming_the_key(text, message):
    with pytest.raises(ConfigError, match=message) as info:
        parse_study(text, source="bad.toml")
    assert "\n" not in str(info.value)


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"no such study file"):
        load_study(tmp_path / "none.toml")


def test_parameter_files_are_relative_to_the_study_file(tmp_path):
    (tmp_path / "arm.toml").write_text(
        "b1 = 190.0\nb2 = 50.0\nb3 = 23.5\nb4 = 25.0\nb5 = 122.5\nc1 = -25.0\ng1 = 784.8\ng2 = 245.3\n"
    )
    (tmp_path / "s.toml").write_text('[study]\nname = "x"\n[base]\ncontroller_params = "arm.toml"\n')
    assert load_study(tmp_path / "s.toml").configurations[0].scenario.settings.model.params.b1 == 190.0


def test_malformed_toml_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[study]\nname = "x"\n[base]\ndelta = -1.0\n')
    code = main(["study", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().count("\n") == 0
    assert "base.delta: must be > 0" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--limit", "0"], r"--limit: must be an integer >= 1"),
        (["--workers", "0"], r"--workers: must be an integer >= 1"),
        (["--dask-local", "--scheduler", "tcp://127.0.0.1:1"], r"not allowed with argument"),
        (["--scheduler", "127.0.0.1:8786"], r"--scheduler must be an address like tcp://HOST:PORT"),
    ],
)
def test_study_command_line_errors(tmp_path, capsys, argv, message):
    path = tmp_path / "s.toml"
    path.write_text(VALID)
    code = main(["study", str(path), "--out", str(tmp_path / "out"), *argv])
    assert code == 2
    assert re.search(message, capsys.readouterr().err)


def test_the_shipped_studies_are_what_the_issue_asks_for():
    figure12 = load_study(ROOT / "studies" / "figure12.toml")
    assert len(figure12.replicate_seeds) >= 200
    settings = {tuple(sorted(c.settings.items())) for c in figure12.configurations}
    assert settings == {
        (("delta", d), ("noise_std", n), ("schedule", s))
        for d in (0.2, 0.1)
        for n in (0.1, 0.2)
        for s in ("fixed", "shrinking")
    }
    mismatch = load_study(ROOT / "studies" / "mismatch.toml")
    scales = {c.settings["b1_scale"] for c in mismatch.configurations}
    assert min(scales) == 0.8 and max(scales) == 1.2
    assert {c.settings["b2_scale"] for c in mismatch.configurations} == scales
    loops = {(c.settings["open_loop"], c.settings["delta"]) for c in mismatch.configurations}
    assert loops == {(True, 3.0), (False, 0.2), (False, 0.1)}


def test_the_two_link_study_resolves_as_before():
    """The implied values are spelled out as the fixed-size fields had them (same fingerprint)."""
    study = parse_study('[study]\nname = "x"\n[base]\nnoise_std = 0.1\n[axes]\nR = [10.0, [1.0, 2.0]]\n')
    base = study.resolved()["base"]
    assert base["noise_std"] == [0.1] * 4 and base["disturbance_std"] == [0.0, 0.0]
    assert base["x0"] == [-5.0, -4.0, 0.0, 0.0] and base["R"] == [10.0, 10.0]
    assert (base["u_max"], base["dq_max"]) == (1000.0, 1.5 * math.pi)
    assert (base["controller_params"], base["plant_params"]) == ("benchmark", "benchmark")
    assert study.resolved()["axes"]["R"] == [[10.0, 10.0], [1.0, 2.0]]
    assert [c.settings["R"] for c in study.configurations] == ["[10.0, 10.0]", "[1.0, 2.0]"]
    np.testing.assert_array_equal(study.configurations[1].scenario.settings.R, (1.0, 2.0))
