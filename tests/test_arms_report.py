"""``robotmpc run`` on a real arm: the scenario is checked before work, the run writes a page
about that arm with its own numbers, and the benchmark's run keeps its keys and sections."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from robotmpc import ConfigError
from robotmpc.cli import main
from robotmpc.models.arms.catalogue import arm_file
from robotmpc.reports.animation import ARM_FRAMES
from robotmpc.reports.arm_run import ARM_PARTS, ArmRun
from robotmpc.reports.html import build_report
from robotmpc.reports.page import number
from robotmpc.reports.run import PARTS, MainScenario, check_scenario, load_scenario, rebuild_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

SCENARIO = """
model = "twodofs"
[task]
tf = 2.0
N = 10
[loop]
delta = 0.4
noise_std = 0.001
"""

# What the benchmark's page says and an arm's must not: the report's values and its comparison.
BENCHMARK_WORDS = (
    "6.5404",
    "6.1185",
    "2.303",
    "2.268",
    "Table 3",
    "Figure 10",
    "Figure 12",
    "report's",
    "Section 2",
    "Section 3",
    "two-link arm",
    "relative",
    "Chen and Allgower",
)


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A whole arm run through the command line: twodofs, N = 10, five closed-loop steps."""
    folder = tmp_path_factory.mktemp("arm")
    scenario = folder / "twodofs.toml"
    scenario.write_text(SCENARIO)
    out = folder / "out"
    assert main(["run", str(scenario), "--out", str(out)]) == 0
    return out


def _page(out: Path) -> str:
    return (out / "report.html").read_text(encoding="utf-8")


def _json(path: Path) -> dict:
    return json.loads(path.read_text(encoding="utf-8"))


def test_the_page_describes_that_arm_and_its_task(arm_run: Path) -> None:
    page = _page(arm_run)
    assert "<h1>twodofs: rest-to-rest motion and NMPC</h1>" in page
    assert "<title>robotmpc: twodofs, rest-to-rest motion</title>" in page
    assert "TwoDofs.urdf" in page and "<code>Tip</code>" in page
    for joint in ("J1", "J2"):
        assert f"<code>{joint}</code>" in page
    assert "ASR two-DoF planar arm" in page
    # Limits, start and target as the URDF and the catalogue give them.
    assert "-3.14" in page and "30" in page
    assert "[0, 0] rad" in page and "[0.8, -0.6] rad" in page
    assert "2 s" in page and "10 (h = 0.2 s)" in page
    for section in ("The arm", "The task", "Open loop: optimal control", "Closed loop", "Animations"):
        assert f"<h2>{section}" in page
    assert "<h2>Not run for an arm</h2>" in page and "stability" in page


def test_the_page_has_this_runs_numbers_and_none_of_the_benchmarks(arm_run: Path) -> None:
    page = _page(arm_run)
    open_loop = _json(arm_run / "data" / "arm_open_loop.json")
    closed_loop = _json(arm_run / "data" / "arm_closed_loop.json")
    assert open_loop["fixed_time"]["success"] and open_loop["minimum_time"]["success"]
    assert number(open_loop["fixed_time"]["cost"]) in page
    assert f"{open_loop['minimum_time']['tf']:.4f} s" in page
    assert number(closed_loop["energy"]) in page
    assert closed_loop["steps"] == 5 and closed_loop["plant_ok"]
    # The arm moves by 1.4 rad in total: a working loop ends close to the target.
    assert closed_loop["max_abs_terminal_error"] < 0.05
    for words in BENCHMARK_WORDS:
        assert words not in page, words
    assert "figure2_local_optima" not in page and "open_loop_rows" not in page


def test_the_run_wrote_the_arms_files(arm_run: Path) -> None:
    manifest = _json(arm_run / "manifest.json")
    assert manifest["parts"] == list(ARM_PARTS) == manifest["parts_done"]
    assert manifest["arm"] == {"name": "twodofs", "spec": "twodofs"}
    assert manifest["scenario"]["model"] == "twodofs" and "params" not in manifest["scenario"]
    assert set(manifest["skipped_parts"]) == {"stability"}
    figures = sorted(p.name for p in (arm_run / "figures").iterdir())
    assert figures == ["arm_closed_loop.png", "arm_minimum_time.png", "arm_open_loop.png"]
    gifs = sorted(p.name for p in (arm_run / "animations").iterdir())
    assert gifs == ["closed_loop.gif", "minimum_time.gif", "open_loop_optimum.gif"]
    with Image.open(arm_run / "animations" / "open_loop_optimum.gif") as gif:
        assert gif.n_frames == ARM_FRAMES
    page = _page(arm_run)
    sources = re.findall(r"src='([^']*)'", page)
    assert len(sources) == 6 and "http://" not in page and "https://" not in page
    trajectories = _json(arm_run / "data" / "trajectories.json")
    start = trajectories["open_loop_optimum"]["x"][0]
    np.testing.assert_allclose(start, [0.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_the_page_is_rebuilt_from_the_stored_data(arm_run: Path) -> None:
    before = _page(arm_run)
    (arm_run / "report.html").unlink()
    rebuild_report(arm_run)
    assert _page(arm_run) == before


def test_arm_scenarios_are_checked_before_any_work(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"

    def check(text: str) -> ArmRun | None:
        path.write_text(text)
        return check_scenario(load_scenario(path))

    run = check('model = "twodofs"\n[task]\ntarget = [0.5, 0.5]\n')
    assert run is not None and run.x_target == (0.5, 0.5, 0.0, 0.0) and run.x0 == (0.0,) * 4
    with pytest.raises(ConfigError, match=r"model: must be an arm"):
        check('model = "benchmark"\n')
    with pytest.raises(ConfigError, match=r"seeds: applies to the report's two-link benchmark"):
        check('model = "twodofs"\nseeds = 3\n')
    with pytest.raises(ConfigError, match=r"parts: `stability` does not run for an arm"):
        check('model = "twodofs"\nparts = ["open_loop", "stability"]\n')
    with pytest.raises(ConfigError, match=r"task\.start: needs one value per joint \(2\), got 3"):
        check('model = "twodofs"\n[task]\nstart = [0.0, 0.0, 0.0]\n')
    with pytest.raises(ConfigError, match=r"task\.target: joint `J2` at 4\.0 rad lies outside its limits"):
        check('model = "twodofs"\n[task]\ntarget = [0.0, 4.0]\n')
    with pytest.raises(ConfigError, match=r"loop: `delta` = 0\.3 s must be a multiple of `h` = 0\.2 s"):
        check('model = "twodofs"\n[task]\nN = 10\n[loop]\ndelta = 0.3\n')
    with pytest.raises(ConfigError, match=r"task\.tf: Input should be greater than 0"):
        check('model = "twodofs"\n[task]\ntf = 0\n')
    with pytest.raises(ConfigError, match=r"loop\.estimater: Extra inputs are not permitted"):
        check('model = "twodofs"\n[loop]\nestimater = "ekf"\n')
    with pytest.raises(ConfigError, match=r"model: arm file `.*missing\.urdf` does not exist"):
        check('model = "missing.urdf"\n')


def test_a_urdf_beside_the_scenario_is_found(tmp_path: Path) -> None:
    shutil.copy(arm_file("twodofs"), tmp_path / "arm.urdf")
    path = tmp_path / "s.toml"
    path.write_text('model = "arm.urdf"\n[task]\ntarget = [0.3, 0.2]\n')
    scenario = load_scenario(path)
    assert scenario.model == str(tmp_path / "arm.urdf")
    run = check_scenario(scenario)
    assert run is not None and run.arm.chain.source == str(tmp_path / "arm.urdf")
    assert run.arm.joint_names == ("J1", "J2")


def test_the_benchmarks_scenario_keeps_its_keys_and_parts() -> None:
    default = MainScenario()
    assert set(default.record()) == {
        "parts",
        "seeds",
        "n_sweep",
        "min_time_n",
        "params",
        "horizon",
        "region_grid",
    }
    assert default.run_parts == PARTS and not default.is_arm
    assert check_scenario(default) is None


def test_a_benchmark_folder_still_gets_the_benchmarks_page(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text(json.dumps({"written_by": "robotmpc run", "scenario": {}}))
    page = build_report(tmp_path).read_text(encoding="utf-8")
    assert "<h1>Rest-to-rest control of a two-link arm</h1>" in page


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_arm_page_in_a_browser(arm_run: Path, tmp_path: Path) -> None:
    dom = subprocess.run(
        [
            str(CHROMIUM),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'dom'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            (arm_run / "report.html").as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    body = re.search(r"<body([^>]*)>", dom)
    assert body is not None
    verdict = dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))
    assert verdict.get("checked") == "yes"
    assert (verdict["images"], verdict["broken-images"], verdict["errors"]) == ("6", "0", "0")
