"""The run's page as a reader meets it: it states the problem, links every section from its
table of contents, shows Table 3 as the report's grid, writes numbers for reading, and, for a
scenario of the user's, states that scenario's arm and numbers and none of the report's.

The report's page is built from the stored reference outputs (``tests/data/reference``: the
rows of ``robotmpc reproduce``, the stability record), so nothing is re-solved for it; the
custom scenario and the arm are small runs through the command line.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from robotmpc.cli import main
from robotmpc.errors import ConfigError
from robotmpc.experiments.reproduction.closed_loop import TABLE3_COLUMNS
from robotmpc.reports.html import build_report
from robotmpc.reports.page import error_text, number, percent, seconds
from robotmpc.reports.run import (
    MainScenario,
    check_scenario,
    load_scenario,
    write_animations,
    write_json_atomic,
)
from robotmpc.reports.two_link_run import TwoLinkRun, report_problem

REFERENCE = Path(__file__).parent / "data" / "reference"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

ARM = "[physical]\nm1 = 8.0\nm2 = 5.0\nm3 = 1.0\nJ1 = 0.6\nJ2 = 0.3\nl1 = 0.9\nl2 = 0.7\n"
CUSTOM = """
params = "myarm.toml"
region_grid = 2
[task]
start = [-1.0, 0.5]
target = [1.5707963267948966, 0.0]
tf = 2.0
N = 10
[loop]
delta = 0.4
noise_std = 0.002
"""
# The report's numbers that a page about another problem must not state: its costs and
# times, and its Table 3 (the values with more than one significant digit: 0.001 and 0.003
# are too short to tell apart from any other number).
BENCHMARK_NUMBERS = (
    "6.1185",
    "6.5404",
    "6.8751",
    "6.1460",
    "2.268",
    "2.303",
    *(
        number(value)
        for column in TABLE3_COLUMNS
        for value in column.report
        if len(number(value).strip("0.")) > 1
    ),
)


# -- reading a page --------------------------------------------------------------------------------


class Page(HTMLParser):
    """A page's sections (id, heading level, heading text), its table of contents' links, its
    tables (rows of cell texts) and its visible text."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.sections: list[tuple[str, str, str]] = []
        self.links: list[str] = []
        self.tables: list[list[list[str]]] = []
        self.text: list[str] = []
        self._stack: list[str] = []
        self._pending: str | None = None
        self._heading: list[str] | None = None
        self._cell: list[str] | None = None
        self.feed(text)

    BLOCKS = frozenset(("p", "td", "th", "tr", "li", "h1", "h2", "h3", "div", "figcaption", "section", "br"))

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = dict(attrs)
        if tag in self.BLOCKS:
            self.text.append(" ")
        if tag == "section":
            self._pending = values.get("id")
        elif tag in ("h2", "h3") and self._pending is not None:
            self._heading = [tag, self._pending, ""]
            self._pending = None
        elif tag == "a" and "nav" in self._stack:
            self.links.append(str(values.get("href")))
        elif tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []
        if tag not in ("br", "img", "meta"):
            self._stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if tag in self.BLOCKS:
            self.text.append(" ")
        if tag in ("h2", "h3") and self._heading is not None:
            level, anchor, title = self._heading
            self.sections.append((anchor, level, title.strip()))
            self._heading = None
        elif tag in ("td", "th") and self._cell is not None and self.tables and self.tables[-1]:
            self.tables[-1][-1].append(" ".join("".join(self._cell).split()))
            self._cell = None
        while self._stack and self._stack.pop() != tag:
            pass

    def handle_data(self, data: str) -> None:
        if self._stack and self._stack[-1] in ("script", "style", "title"):
            return
        self.text.append(data)
        if self._heading is not None:
            self._heading[2] += data
        if self._cell is not None:
            self._cell.append(data)

    @property
    def visible(self) -> str:
        return " ".join("".join(self.text).split())

    def table_after(self, words: str) -> list[list[str]]:
        """The first table whose header row starts with the cell ``words``."""
        return next(table for table in self.tables if table and table[0] and table[0][0] == words)


def _rows(name: str) -> list[dict[str, Any]]:
    return json.loads((REFERENCE / f"{name}.json").read_text(encoding="utf-8"))["rows"]


@pytest.fixture(scope="module")
def report_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A results folder of the report's reproduction from the stored reference outputs."""
    out = tmp_path_factory.mktemp("report")
    write_json_atomic(out / "data" / "open_loop_rows.json", {"rows": _rows("open_loop")})
    write_json_atomic(out / "data" / "closed_loop_rows.json", {"rows": _rows("closed_loop")})
    stability = json.loads((REFERENCE / "stability.json").read_text(encoding="utf-8"))
    write_json_atomic(out / "data" / "stability.json", stability)
    write_json_atomic(out / "data" / "problem.json", report_problem("benchmark"))
    motion = {
        "label": "a short motion, 0.5 s",
        "t": [0.0, 0.5],
        "x": [[-5, -4, 0, 0], [-4.5, -3.5, 0, 0]],
        "u": [],
    }
    write_json_atomic(out / "data" / "trajectories.json", {"open_loop_optimum": motion})
    write_animations(out)
    manifest = {
        "written_by": "robotmpc run",
        "parts": ["open_loop", "closed_loop", "stability"],
        "files": [],
        "scenario": MainScenario(seeds=5).record(),
        "versions": {"python": "3.11.7", "robotmpc": "0.1.0"},
        "machine": {"cpus": 2, "platform": "Linux"},
        "started": "2026-01-01 00:00:00 UTC",
        "wall_times_s": {"open_loop": 27.409464410000027, "closed_loop": 135.2},
    }
    write_json_atomic(out / "manifest.json", manifest)
    build_report(out)
    return out


@pytest.fixture(scope="module")
def custom_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``robotmpc run`` on a two-link arm of the user's: a [physical] file, another start."""
    folder = tmp_path_factory.mktemp("custom")
    (folder / "myarm.toml").write_text(ARM, encoding="utf-8")
    (folder / "myscenario.toml").write_text(CUSTOM, encoding="utf-8")
    out = folder / "out"
    assert main(["run", str(folder / "myscenario.toml"), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small arm run (twodofs, open loop only)."""
    folder = tmp_path_factory.mktemp("arm")
    scenario = folder / "twodofs.toml"
    scenario.write_text('model = "twodofs"\nparts = ["open_loop"]\n[task]\nN = 10\nminimum_time = false\n')
    out = folder / "out"
    assert main(["run", str(scenario), "--out", str(out)]) == 0
    return out


def _page(out: Path) -> Page:
    return Page((out / "report.html").read_text(encoding="utf-8"))


# -- the report's page -----------------------------------------------------------------------------


def test_the_page_opens_with_the_problem_and_cites_the_report(report_run: Path) -> None:
    page = _page(report_run)
    text = page.visible
    assert page.sections[0][:2] == ("problem", "h2")
    assert "Nonlinear Model Predictive Control Project: Rest-to-Rest Control of a 2-DoF Robot" in text
    assert "Xin Ye" in text and "2018" in text
    problem = report_problem("benchmark")
    facts = dict(row for row in page.tables[0] if len(row) == 2)
    assert facts["start x0"].startswith("[-5, -4, 0, 0]")
    assert facts["target xf"].startswith(f"[{number(problem['target'][0])}, 0, 0, 0]")
    assert facts["end time"] == "3 s, fixed"
    assert facts["discretisation"].startswith("30 intervals of h = 0.1 s")
    assert "R = diag(10, 10)" in facts["cost"]
    assert "[1000, 1000] N m" in facts["bounds"] and f"{number(1.5 * 3.141592653589793)}" in facts["bounds"]
    # The table of contents comes after the problem, before the results.
    html = (report_run / "report.html").read_text(encoding="utf-8")
    assert html.index('id="problem"') < html.index("<nav") < html.index('id="open-loop"')


def test_the_contents_link_every_section(report_run: Path) -> None:
    page = _page(report_run)
    anchors = [anchor for anchor, _, _ in page.sections]
    assert len(anchors) == len(set(anchors)) and len(anchors) > 10
    assert page.links == [f"#{anchor}" for anchor in anchors]
    titles = {title for _, _, title in page.sections}
    for title in ("The problem", "Table 3: terminal errors", "Sampling check of the terminal region"):
        assert title in titles
    html = (report_run / "report.html").read_text(encoding="utf-8")
    assert html.count("<section") == html.count("</section>")
    assert len(re.findall(r"<h2[ >]", html)) == sum(level == "h2" for _, level, _ in page.sections)


def test_table3_is_the_reports_grid(report_run: Path) -> None:
    page = _page(report_run)
    rows = _rows("closed_loop")
    grids = [t for t in page.tables if t and t[0] and t[0][0] == "case" and len(t) == 7]
    assert len(grids) >= 2  # robotmpc's settings, the report's stated settings
    for table, setting in zip(
        grids[:2], ("robotmpc (exact terminal)", "report's settings (w = 1e7)"), strict=True
    ):
        header, sub, *body = table
        assert header[1:] == [
            "|error q1| [rad]",
            "|error q2| [rad]",
            "|error dq1| [rad/s]",
            "|error dq2| [rad/s]",
        ]
        assert sub == ["robotmpc", "report"] * 4
        assert [line[0] for line in body] == [column.name for column in TABLE3_COLUMNS]
        for line, column in zip(body, TABLE3_COLUMNS, strict=True):
            assert line[2::2] == [number(v, 4) for v in column.report]
            stored = [r["robotmpc"] for r in rows if r["experiment"] == f"Table 3, {column.name}; {setting}"]
            assert line[1::2] == [error_text(v) for v in stored]


def test_numbers_are_written_for_reading(report_run: Path) -> None:
    page = _page(report_run)
    text = page.visible
    assert not re.search(r"\de[+-]0\d", text)  # 6.1185e6, not 6.1185e+06
    assert "4.2585e-36" not in text and "below 1e-12" in text
    assert not re.search(r"[+-]\d{4,}\.\d\d %", text)  # no relative difference to a tiny reference
    assert not re.search(r"\d\.\d{9,}", text)  # no float as Python prints it
    html = (report_run / "report.html").read_text(encoding="utf-8")
    assert "white-space: nowrap" in html and 'class="n"' in html  # numbers in sentences do not wrap
    assert percent(-0.0645) in text


def test_the_sentences_state_this_runs_numbers(report_run: Path) -> None:
    rows = _rows("open_loop")
    best = next(r for r in rows if r["experiment"].startswith("exact terminal, N=30, best of"))
    fastest = next(r for r in rows if r["experiment"] == "minimum time, R=diag(0, 0), N=30")
    notes = _page(report_run).visible
    assert f"The lowest, {number(best['robotmpc'])} (joint2-later)" in notes
    assert (
        f"The minimum time with R = 0 is {number(fastest['robotmpc'])} s against the report's 2.303 s"
        in notes
    )
    assert "each case is run over 5 seeds" in notes


def test_the_animation_says_its_link_lengths(report_run: Path) -> None:
    html = (report_run / "report.html").read_text(encoding="utf-8")
    assert html.count("data:image/gif;base64,") == 1
    text = _page(report_run).visible
    assert "The arm is drawn with nominal 1 m links" in text and "a short motion, 0.5 s" in text


def test_settings_and_stability_are_tables(report_run: Path) -> None:
    page = _page(report_run)
    facts = {row[0]: row[1] for table in page.tables for row in table if len(row) == 2}
    assert facts["seeds"] == "5" and facts["n_sweep"] == "10, 20, 30, 60, 100, 200"
    assert facts["open loop"] == seconds(27.409464410000027) == "27.4 s"
    assert facts["closed loop"] == "2 min 15 s"
    assert facts["python"] == "3.11.7" and facts["CPUs"] == "2"
    check = json.loads((REFERENCE / "stability.json").read_text())["sample_check"]
    assert facts["points sampled"] == f"{check['n_samples']} (seed {check['seed']})"
    assert facts["verdict"] == "the sampling confirms the region"
    assert "<pre>" not in (report_run / "report.html").read_text()


def test_an_old_folder_without_a_problem_record_still_states_it(report_run: Path, tmp_path: Path) -> None:
    old = tmp_path / "old"
    shutil.copytree(report_run, old)
    (old / "data" / "problem.json").unlink()
    build_report(old)
    assert dict(row for row in _page(old).tables[0] if len(row) == 2)["end time"] == "3 s, fixed"


# -- a scenario of the user's --------------------------------------------------------------------


def test_a_custom_scenario_is_a_problem_of_its_own(tmp_path: Path) -> None:
    (tmp_path / "myarm.toml").write_text(ARM)
    path = tmp_path / "s.toml"
    path.write_text(CUSTOM)
    scenario = load_scenario(path)
    assert scenario.is_two_link and not scenario.is_report
    assert scenario.params == str(tmp_path / "myarm.toml")  # found beside the scenario
    run = check_scenario(scenario)
    assert isinstance(run, TwoLinkRun) and run.x0 == (-1.0, 0.5, 0.0, 0.0)
    assert run.arm.params.lengths == (0.9, 0.7)
    assert MainScenario().is_report and MainScenario(params="mismatched").is_two_link
    assert MainScenario(params=str(tmp_path / "myarm.toml"), reference="report").is_report
    path.write_text('params = "myarm.toml"\nseeds = 3\n')
    with pytest.raises(ConfigError, match=r"seeds: applies to the report's reproduction"):
        check_scenario(load_scenario(path))
    path.write_text('reference = "report"\n[task]\ntf = 2.0\n')
    with pytest.raises(ConfigError, match=r"reference: the report's reproduction poses the report's task"):
        check_scenario(load_scenario(path))
    path.write_text('params = "myarm.toml"\n[task]\nstart = [1.0]\n')
    with pytest.raises(ConfigError, match=r"task\.start: needs one angle per joint \(2, rad\), got 1"):
        check_scenario(load_scenario(path))


def test_the_custom_page_is_about_its_own_arm(custom_run: Path) -> None:
    page = _page(custom_run)
    text = page.visible
    assert text.startswith("myarm: rest-to-rest control of a two-link arm")
    facts = dict(row for row in page.tables[0] if len(row) == 2)
    assert facts["start (at rest)"].startswith("[-1, 0.5] rad")
    assert facts["target (at rest)"].startswith(f"[{number(1.5707963267948966)}, 0] rad")
    assert facts["end time"] == "2 s, fixed" and facts["discretisation"].startswith(
        "10 intervals of h = 0.2 s"
    )
    assert "m1 = 8, m2 = 5, m3 = 1, J1 = 0.6, J2 = 0.3, l1 = 0.9, l2 = 0.7" in text
    assert "Its links are 0.9 m and 0.7 m long." in text
    open_loop = json.loads((custom_run / "data" / "arm_open_loop.json").read_text())
    closed_loop = json.loads((custom_run / "data" / "arm_closed_loop.json").read_text())
    assert number(open_loop["fixed_time"]["cost"]) in text
    assert number(open_loop["minimum_time"]["tf"]) in text
    assert number(closed_loop["energy"]) in text
    assert "The arm is drawn with links of 0.9 m and 0.7 m" in text  # above the animations
    trajectories = json.loads((custom_run / "data" / "trajectories.json").read_text())
    assert trajectories["open_loop_optimum"]["x"][0] == pytest.approx([-1.0, 0.5, 0.0, 0.0], abs=1e-12)
    anchors = [anchor for anchor, _, _ in page.sections]
    assert page.links == [f"#{anchor}" for anchor in anchors]
    assert {"problem", "open-loop", "closed-loop", "stability", "animations", "settings"} <= set(anchors)


def test_the_custom_page_states_none_of_the_benchmarks_numbers(custom_run: Path) -> None:
    text = _page(custom_run).visible
    for value in BENCHMARK_NUMBERS:
        assert not re.search(rf"(?<![\d.]){re.escape(value)}(?!\d)", text), value
    for words in ("report", "Table 3", "Section 2", "relative", "-5, -4"):
        assert words not in text, words


def test_the_custom_runs_stability_is_at_its_own_target(custom_run: Path) -> None:
    record = json.loads((custom_run / "data" / "stability.json").read_text())
    assert "error" not in record
    assert record["x_target"][:2] == pytest.approx([1.5707963267948966, 0.0])
    assert record["receding_horizon"]["start"] == [-1.0, 0.5, 0.0, 0.0]
    text = _page(custom_run).visible
    assert f"{record['region_of_attraction']['feasible']} of 4 rest states" in text


# -- in the browser --------------------------------------------------------------------------------


def _dom(page: Path, folder: Path, width: int) -> dict[str, str]:
    assert CHROMIUM is not None
    dom = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            f"--window-size={width},900",
            f"--user-data-dir={folder / f'dom{width}'}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    body = re.search(r"<body([^>]*)>", dom)
    assert body is not None
    return dict(re.findall(r'data-([a-z-]+)="([^"]*)"', body.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)")
@pytest.mark.parametrize("which", ["report_run", "custom_run", "arm_run"])
def test_no_element_is_wider_than_the_window(
    which: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    out: Path = request.getfixturevalue(which)
    for width in (1200, 800):
        verdict = _dom(out / "report.html", tmp_path, width)
        assert verdict.get("checked") == "yes", "the page's own checks did not run"
        assert verdict["errors"] == "0" and verdict["broken-images"] == "0"
        assert int(verdict["scroll-width"]) <= int(verdict["viewport-width"]), (width, verdict)
        assert verdict["too-wide"] == "0", (width, verdict["too-wide-first"])
