"""The run's HTML report: self-contained, rebuilt from stored data, and checked in a real browser."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from robotmpc import ConfigError, FixedTimeProblem, OcpSolver
from robotmpc.cli import main
from robotmpc.experiments.reproduction.table import ComparisonRow
from robotmpc.reports.figures import plot_trajectories, save_figure
from robotmpc.reports.html import build_report
from robotmpc.reports.run import MainScenario, load_scenario, write_animations, write_json_atomic

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A results folder as a run leaves it, from one small solve."""
    out = tmp_path_factory.mktemp("run")
    result = OcpSolver(FixedTimeProblem(N=10)).solve()
    rows = [
        ComparisonRow(
            "exact terminal, N=30", "cost", result.cost, 6.5404e6, "N^2 m^2 s", "N = 10 here"
        ).to_dict(),
        ComparisonRow("minimum time, R=diag(0, 0), N=30", "tf", 2.27, 2.303, "s").to_dict(),
    ]
    write_json_atomic(out / "data" / "open_loop_rows.json", {"rows": rows})
    trajectory = {"label": "test", "t": result.t.tolist(), "x": result.x.tolist(), "u": result.u.tolist()}
    write_json_atomic(out / "data" / "trajectories.json", {"open_loop_optimum": trajectory})
    save_figure(plot_trajectories([result]), out / "figures" / "figure2_local_optima.png")
    files = [
        "data/open_loop_rows.json",
        "data/trajectories.json",
        "figures/figure2_local_optima.png",
        "animations/open_loop_optimum.gif",
        "report.html",
    ]
    manifest = {
        "written_by": "robotmpc run",
        "parts": ["open_loop", "animations"],
        "files": files,
        "scenario": {"seeds": 1},
        "wall_times_s": {"open_loop": 1.0},
    }
    write_json_atomic(out / "manifest.json", manifest)
    write_animations(out)
    build_report(out)
    return out


def test_report_is_self_contained(small_run):
    page = (small_run / "report.html").read_text(encoding="utf-8")
    sources = re.findall(r"src='([^']*)'", page)
    assert len(sources) == 2  # the figure and the animation
    assert all(source.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for source in sources)
    assert "http://" not in page and "https://" not in page
    assert "6.5404e6" in page and "exact terminal, N=30" in page


def test_animation_is_a_real_gif(small_run):
    with Image.open(small_run / "animations" / "open_loop_optimum.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames > 10
        first = np.asarray(gif.convert("RGB"), dtype=float)
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"), dtype=float)
    assert np.abs(first - last).mean() > 0.5  # the arm moved


def test_report_command_rebuilds_without_solving(small_run, monkeypatch, capsys):
    def no_solving(*args, **kwargs):
        raise AssertionError("robotmpc report must not solve")

    monkeypatch.setattr(OcpSolver, "solve", no_solving)
    (small_run / "report.html").unlink()
    assert main(["report", str(small_run)]) == 0
    assert (small_run / "report.html").exists()
    assert "report.html" in capsys.readouterr().out


def test_report_command_on_an_empty_folder(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no run" in capsys.readouterr().err


def test_scenario_files(tmp_path):
    assert load_scenario(None) == MainScenario()
    path = tmp_path / "s.toml"
    path.write_text('parts = ["open_loop"]\nseeds = 3\n')
    assert load_scenario(path).seeds == 3
    path.write_text("seeds = 0\n")
    with pytest.raises(ConfigError, match=r"s\.toml: seeds: Input should be greater than or equal to 1"):
        load_scenario(path)
    path.write_text("sedes = 3\n")
    with pytest.raises(ConfigError, match=r"s\.toml: sedes: Extra inputs are not permitted"):
        load_scenario(path)
    path.write_text('parts = ["everything"]\n')
    with pytest.raises(ConfigError, match="unknown part 'everything'"):
        load_scenario(path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")


def _browse(page: Path, folder: Path) -> tuple[str, Path]:
    """The page's DOM after load and a screenshot of its first screen, from headless Chromium."""
    assert CHROMIUM is not None
    flags = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--window-size=1200,900",
    ]
    dom = subprocess.run(
        [
            *flags,
            f"--user-data-dir={folder / 'dom'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    shot = folder / "screen.png"
    subprocess.run(
        [*flags, f"--user-data-dir={folder / 'shot'}", f"--screenshot={shot}", page.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    return dom, shot


def _verdict(dom: str) -> dict[str, str]:
    body = re.search(r"<body([^>]*)>", dom)
    assert body is not None
    return dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_report_in_a_browser(small_run, tmp_path):
    dom, shot = _browse(small_run / "report.html", tmp_path)
    verdict = _verdict(dom)
    assert verdict.get("checked") == "yes", "the page's own checks did not run"
    assert verdict["images"] == "2" and verdict["broken-images"] == "0"
    assert verdict["errors"] == "0"
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("L"), dtype=float)
    assert pixels.shape == (900, 1200) and pixels.std() > 5  # not a blank page


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_browser_check_catches_a_broken_image_and_a_script_error(small_run, tmp_path):
    page = (small_run / "report.html").read_text(encoding="utf-8")
    broken = page.replace("data:image/gif;base64,", "data:image/gif;base64,AAAA", 1)
    broken = broken.replace("</body>", "<script>undefinedFunction();</script></body>")
    path = tmp_path / "broken.html"
    path.write_text(broken, encoding="utf-8")
    verdict = _verdict(_browse(path, tmp_path)[0])
    assert verdict["broken-images"] == "1"
    assert verdict["errors"] == "1"
    assert verdict["too-wide"] == "0"


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
def test_the_browser_check_catches_an_element_wider_than_the_window(small_run, tmp_path):
    page = (small_run / "report.html").read_text(encoding="utf-8")
    wide = page.replace(
        "</body>", "<table><tr><td style='white-space: nowrap'>" + "9" * 400 + "</td></tr></table></body>"
    )
    path = tmp_path / "wide.html"
    path.write_text(wide, encoding="utf-8")
    verdict = _verdict(_browse(path, tmp_path)[0])
    assert int(verdict["too-wide"]) >= 1 and "9999" in verdict["too-wide-first"]
    assert int(verdict["scroll-width"]) > int(verdict["viewport-width"])
