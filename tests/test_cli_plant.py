"""``robotmpc mpc --plant {ode,mujoco} --plant-effects FILE.toml`` and the study keys ``plant``,
``plant_effects``: the MuJoCo plant from the command line and from study files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robotmpc.cli import main
from robotmpc.control.effects import EFFECT_TABLES, EncoderSensor, PlantEffects
from robotmpc.control.mujoco_plant import MujocoPlant
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import MujocoScenario, load_study, parse_study
from robotmpc.experiments.studies.execution import LocalExecutor, run_study

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[1]
EFFECTS = ROOT / "studies" / "effects"
# twodofs: two 0.55 kg links in the horizontal plane; rest to rest to (0.8, -0.6) rad.
LOOP = ["mpc", "--model", "twodofs", "--tf", "0.6", "--h", "0.05", "--delta", "0.2", "--R", "0.1", "--json"]
RECEDING = ["mpc", "--mode", "receding", "--model", "twodofs", "--duration", "0.4", "--json"]
PAYLOAD_KG = "0.5"


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, dict[str, Any], str]:
    code = main(argv)
    out, err = capsys.readouterr()
    start = out.find("{")
    return code, (json.loads(out[start:]) if start >= 0 else {}), err


@pytest.fixture(scope="module")
def shrinking_ode() -> dict[str, Any]:
    return _module_run([*LOOP])


def _module_run(argv: list[str], outcome: str = "ok") -> dict[str, Any]:
    """A run outside the capsys fixture (for module-scoped fixtures); it exits 0, or 1 when
    ``outcome`` names the loop's honest failure (every solve succeeded)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    text = out.getvalue()
    record = dict(json.loads(text[text.find("{") :]))
    expected = (0 if outcome == "ok" else 1, outcome, 0)
    assert (code, record.get("outcome", "ok"), record.get("failures", 0)) == expected, err.getvalue()
    return record


# -- the command line ---------------------------------------------------------------------------


def test_without_effects_the_mujoco_plant_is_the_ode_plant(shrinking_ode: dict[str, Any]) -> None:
    mujoco = _module_run([*LOOP, "--plant", "mujoco"])
    assert shrinking_ode["plant"] == {"kind": "ode", "model": "twodofs", "integrator": "rk45"}
    assert mujoco["plant"]["kind"] == "mujoco" and mujoco["plant"]["effects"] == {}
    assert mujoco["plant"]["timestep_s"] == 1e-3 and mujoco["plant"]["integrator"] == "RK4"
    x_ode, x_mujoco = np.array(shrinking_ode["x"]), np.array(mujoco["x"])
    assert np.abs(x_ode[-1] - x_ode[0]).max() > 0.1  # the arm moved
    np.testing.assert_allclose(x_mujoco, x_ode, rtol=0, atol=1e-6)  # MuJoCo RK4 at 1 ms


def test_a_payload_is_the_mujoco_plants_payload_effect(shrinking_ode: dict[str, Any]) -> None:
    """--payload with --plant mujoco loads MuJoCo's tip body; the final state moves away from
    the unloaded loop's, to where robotmpc's own loaded arm model (the ODE plant) goes."""
    # The untold payload takes the plant past its speed bounds at the first step (exit 1).
    mujoco = _module_run([*LOOP, "--plant", "mujoco", "--payload", PAYLOAD_KG], outcome="bounds_left")
    ode = _module_run([*LOOP, "--payload", PAYLOAD_KG], outcome="bounds_left")
    assert mujoco["plant"]["effects"]["payload"]["mass"] == float(PAYLOAD_KG)
    shift = np.abs(np.array(mujoco["x_final"]) - np.array(shrinking_ode["x_final"])).max()
    assert shift > 1e-3
    np.testing.assert_allclose(mujoco["x_final"], ode["x_final"], rtol=0, atol=1e-6)


def test_an_effects_file_reaches_the_plant(tmp_path: Path, shrinking_ode: dict[str, Any]) -> None:
    """A torque delay of 20 ms: the first 20 ms of the loop see the first command, as the
    ODE plant does; what follows differs from the ODE plant by more than RK4's error."""
    effects = tmp_path / "delay.toml"
    effects.write_text("[effects.delay]\nsteps = 20\n")
    # 20 ms of untold delay takes the plant past its speed bounds (exit 1).
    delayed = _module_run(
        [*LOOP, "--plant", "mujoco", "--plant-effects", str(effects)], outcome="bounds_left"
    )
    assert delayed["plant"]["effects"] == {"delay": {"steps": 20}}
    x_ode, x_delayed = np.array(shrinking_ode["x"]), np.array(delayed["x"])
    assert np.abs(x_delayed[-1] - x_ode[-1]).max() > 1e-4


def test_receding_mode_runs_on_either_plant_and_with_every_effect() -> None:
    ode = _module_run([*RECEDING])
    mujoco = _module_run([*RECEDING, "--plant", "mujoco"])
    assert (ode["plant"]["kind"], mujoco["plant"]["kind"]) == ("ode", "mujoco")
    assert np.abs(np.array(ode["x_final"])).max() > 0.1
    np.testing.assert_allclose(mujoco["x_final"], ode["x_final"], rtol=0, atol=1e-6)
    table1 = str(EFFECTS / "table1.toml")
    every = _module_run([*RECEDING, "--plant", "mujoco", "--plant-effects", table1, "--estimator", "ekf"])
    assert list(every["plant"]["effects"]) == list(EFFECT_TABLES)
    assert every["estimator"] == "ekf" and every["plant_ok"]
    assert np.abs(np.array(every["x_final"]) - np.array(ode["x_final"])).max() > 1e-3


def test_the_sensor_effect_is_noise_then_encoder_counts(tmp_path: Path) -> None:
    text = "[effects.sensor]\nnoise_std = 0.01\nposition_step = 0.125\n"
    effects = PlantEffects.from_mapping({"sensor": {"noise_std": 0.01, "position_step": 0.125}})
    study = _study(
        tmp_path, {"plant": '"mujoco"', "plant_effects": '"sensor.toml"'}, files={"sensor.toml": text}
    )
    scenario = study.configurations[0].scenario
    assert isinstance(scenario, MujocoScenario) and scenario.effects == effects
    assert scenario.estimator.value == "noisy"  # the sensor's noise makes the default estimator noisy
    assert scenario.noise_std == (0.01,) * 4  # the effect's noise is the scenario's
    sensor = scenario.sensor()
    assert isinstance(sensor, EncoderSensor)
    y = sensor.measure(np.array([0.3, -0.2, 0.05, 0.0]), rng=1)
    np.testing.assert_array_equal(y[:2], np.round(y[:2] / 0.125) * 0.125)  # encoder counts
    assert not np.all(y[2:] == np.array([0.05, 0.0]))  # the velocities carry the noise only


def test_every_shipped_effects_file_is_valid() -> None:
    whole = PlantEffects.from_toml(EFFECTS / "table1.toml")
    assert whole.active == tuple(EFFECT_TABLES)  # all of Table 1
    for name in EFFECT_TABLES:
        alone = PlantEffects.from_toml(EFFECTS / f"{name}.toml")
        assert alone.active == (name,)
        assert getattr(alone, name) == getattr(whole, name)  # the value of table1.toml
    MujocoPlant(_twodofs(), effects=whole)  # fits the arm the files are written for


def _twodofs() -> Any:
    from robotmpc.models.arms import load_arm

    return load_arm("twodofs")


@pytest.mark.parametrize(
    ("options", "message"),
    [
        # the benchmark's eight parameters are no rigid body: refused, saying why and what to do
        (["--plant", "mujoco"], "no rigid body"),
        (["--mode", "receding", "--plant", "mujoco"], "stays on the ODE plant"),
        (
            ["--model", "twodofs", "--plant-effects", "EFFECTS/delay.toml"],
            "--plant-effects needs --plant mujoco",
        ),
        (["--model", "twodofs", "--plant", "mujoco", "--plant-effects", "BAD"], "`effects.payload.mass`"),
        (["--model", "twodofs", "--plant", "mujoco", "--plant-effects", "MISSING"], "does not exist"),
        (
            ["--model", "twodofs", "--plant", "mujoco", "--plant-effects", "COUNT"],
            "`effects.friction.viscous` has 3 values but the arm has 2 joints",
        ),
        (
            [
                "--model",
                "twodofs",
                "--plant",
                "mujoco",
                "--plant-effects",
                "EFFECTS/payload.toml",
                "--payload",
                "1",
            ],
            "--payload and effects.payload",
        ),
        (
            [
                "--model",
                "twodofs",
                "--plant",
                "mujoco",
                "--plant-effects",
                "EFFECTS/sensor.toml",
                "--noise-std",
                "0.1",
            ],
            "--noise-std and effects.sensor.noise_std",
        ),
        (
            ["--model", "twodofs", "--plant", "mujoco", "--plant-integrator", "compiled-rk4"],
            "--plant-integrator",
        ),
    ],
)
def test_refusals_are_one_line_before_any_work(
    options: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    files = {
        "BAD": tmp_path / "bad.toml",
        "MISSING": tmp_path / "missing.toml",
        "COUNT": tmp_path / "count.toml",
    }
    files["BAD"].write_text("[effects.payload]\nmass = -1.0\n")
    files["COUNT"].write_text("[effects.friction]\nviscous = [0.1, 0.2, 0.3]\n")
    argv = ["mpc", "--tf", "0.4", *options]
    argv = [str(files[a]) if a in files else a.replace("EFFECTS", str(EFFECTS)) for a in argv]
    code, record, err = run(argv, capsys)
    assert code == 2 and record == {}
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_rigid_two_link_arm_runs_on_mujoco(tmp_path: Path) -> None:
    """A [physical] parameter file is a rigid body: MuJoCo simulates it as robotmpc does."""
    params = tmp_path / "arm.toml"
    params.write_text("[physical]\nm1 = 1.5\nm2 = 0.7\nm3 = 0.4\nJ1 = 0.02\nJ2 = 0.01\nl1 = 0.5\nl2 = 0.35\n")
    argv = ["mpc", "--model", str(params), "--tf", "0.4", "--h", "0.05", "--delta", "0.2", "--json"]
    ode = _module_run(argv)
    mujoco = _module_run([*argv, "--plant", "mujoco"])
    assert np.abs(np.array(ode["x"])[-1] - np.array(ode["x"])[0]).max() > 1e-2
    np.testing.assert_allclose(mujoco["x"], ode["x"], rtol=0, atol=1e-6)


# -- study files ---------------------------------------------------------------------------------


def _study(
    tmp_path: Path, keys: dict[str, str], *, files: dict[str, str] | None = None, extra: str = ""
) -> Any:
    for name, text in (files or {}).items():
        (tmp_path / name).write_text(text)
    lines = "\n".join(f"{key} = {value}" for key, value in keys.items())
    path = tmp_path / "study.toml"
    path.write_text(
        '[study]\nname = "plant"\nseeds = 1\n\n[base]\nmodel = "twodofs"\ntf = 0.4\nh = 0.05\n'
        f"delta = 0.2\nR = 0.1\n{lines}\n{extra}"
    )
    return load_study(path)


def test_a_study_with_the_plant_keys_validates_and_runs(tmp_path: Path) -> None:
    effects = "[effects.payload]\nmass = 0.5\n"
    study = _study(
        tmp_path, {"plant": '"mujoco"', "plant_effects": '"loaded.toml"'}, files={"loaded.toml": effects}
    )
    scenario = study.configurations[0].scenario
    assert isinstance(scenario, MujocoScenario) and scenario.effects.active == ("payload",)
    record = study.files["loaded.toml"]
    assert record["kind"] == "plant effects" and record["keys"] == ["base.plant_effects"]
    assert record["values"] == {
        "payload": PlantEffects.from_mapping({"payload": {"mass": 0.5}}).to_mapping()["payload"]
    }
    with LocalExecutor(1) as executor:
        outcome = run_study(study, tmp_path / "out", executor=executor)
    assert (outcome.completed, outcome.failed) == (1, 0)
    # the changed file is another study (its content is fingerprinted)
    before = study.fingerprint()
    (tmp_path / "loaded.toml").write_text("[effects.payload]\nmass = 0.6\n")
    assert load_study(tmp_path / "study.toml").fingerprint() != before


def test_inline_effects_go_with_the_mujoco_plant_only(tmp_path: Path) -> None:
    inline = "\n[base.plant_effects.delay]\nsteps = 5\n"
    study = _study(tmp_path, {"plant": '"mujoco"'}, extra=inline)
    assert study.configurations[0].scenario.effects == PlantEffects.from_mapping({"delay": {"steps": 5}})
    assert study.resolved()["base"]["plant_effects"] == {"delay": {"steps": 5}}
    # an axis of plants with effects: the ODE plant's configuration is refused, by its key
    with pytest.raises(ConfigError, match=r"configuration plant=ode: base.plant_effects: needs plant"):
        _study(tmp_path, {}, extra=inline + '\n[axes]\nplant = ["ode", "mujoco"]\n')


def test_an_axis_of_plants_compares_ode_and_mujoco(tmp_path: Path) -> None:
    study = _study(tmp_path, {"payload": "0.5"}, extra='\n[axes]\nplant = ["ode", "mujoco"]\n')
    kinds = [type(c.scenario).__name__ for c in study.configurations]
    assert kinds == ["ClosedLoopScenario", "MujocoScenario"]
    ode, mujoco = (c.scenario for c in study.configurations)
    assert ode.payload == 0.5 and mujoco.effects.payload is not None and mujoco.effects.payload.mass == 0.5


@pytest.mark.parametrize(
    ("keys", "extra", "message"),
    [
        ({"plant_effects": '"x.toml"'}, "", r"base.plant_effects: needs plant = \"mujoco\""),
        ({"plant": '"mujoco"', "model": '"benchmark"'}, "", r"base.plant: .*no rigid body"),
        (
            {"plant": '"mujoco"'},
            "\n[base.plant_effects.payload]\nmass = -1\n",
            r"base.plant_effects: `effects.payload.mass` must be a finite number > 0",
        ),
        ({"plant": '"mujoco"'}, "\n[base.plant_effects.payload]\nmas = 1\n", r"did you mean `mass`"),
        (
            {"plant": '"mujoco"', "payload": "1.0"},
            "\n[base.plant_effects.payload]\nmass = 1\n",
            r"base.payload: the payload is given by `plant_effects`",
        ),
        (
            {"plant": '"mujoco"', "plant_effects": '"missing.toml"'},
            "",
            r"base.plant_effects: .*does not exist",
        ),
        ({"plant": '"mujoco"', "plant_integrator": '"compiled-rk4"'}, "", r"base.plant_integrator: "),
        ({"plant": '"rigid"'}, "", r"base.plant: must be one of"),
    ],
)
def test_study_refusals_name_the_key(tmp_path: Path, keys: dict[str, str], extra: str, message: str) -> None:
    if keys.get("model") == '"benchmark"':
        text = '[study]\nname = "p"\n[base]\ncontroller_params = "benchmark"\nplant = "mujoco"\n'
        with pytest.raises(ConfigError, match=message):
            parse_study(text, base_dir=tmp_path)
        return
    with pytest.raises(ConfigError, match=message):
        _study(tmp_path, keys, extra=extra)


def test_the_shipped_studies_keep_their_fingerprints() -> None:
    """The new keys are unset in the shipped studies: their resolved definition has neither."""
    for name in ("figure12", "mismatch"):
        resolved = load_study(name).resolved()["base"]
        assert "plant" not in resolved and "plant_effects" not in resolved
