"""The main job: the whole report reproduced in one run, its data written to a results folder.

``run_main_job(scenario, out)`` solves the report's section-2 experiments, the closed-loop
Table 3, the figure-10 check, a figure-12 study over seeds and, where available, the
stability ingredients; it writes tables (JSON), figures (PNG), animations (GIF) and a
manifest, then the HTML report. Every part is written as soon as it is done, so an
interrupted run keeps what it finished; ``robotmpc report DIR`` rebuilds the page from the
stored data without solving again.

The scenario and the folder are checked before any work. robotmpc writes only into a new or
empty folder or an earlier run's (``robotmpc.reports.files.RunFolder``): a re-run removes
the earlier run's own files first, so one folder never mixes two runs, and never overwrites
a file that it did not write.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import subprocess
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from robotmpc.errors import ConfigError
from robotmpc.limits import check_limit
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.problems import REPORT_TARGET
from robotmpc.reports.arm_run import (
    ARM_PARTS,
    SKIPPED_FOR_ARMS,
    ArmLoop,
    ArmRun,
    ArmTask,
    arm_description,
    resolve_model_path,
    run_closed_loop,
    run_open_loop,
    write_arm_animations,
)
from robotmpc.reports.files import WRITTEN_BY, RunFolder, os_reason, write_json_atomic

__all__ = [
    "MainJobResult",
    "MainScenario",
    "check_scenario",
    "load_scenario",
    "rebuild_report",
    "run_main_job",
    "scenario_with",
    "write_json_atomic",
]

logger = logging.getLogger(__name__)

PARTS = ("open_loop", "closed_loop", "stability", "animations")


class MainScenario(BaseModel):
    """What ``robotmpc run`` does; the defaults are the built-in scenario.

    TOML form: top-level keys ``parts``, ``seeds``, ``n_sweep``, ``min_time_n``, ``params``.
    With ``model`` (an arm: a catalogue name, a URDF or MJCF file, an arm TOML) the run is
    about that arm instead of the report's benchmark: its task is the table ``[task]``, its
    closed loop ``[loop]`` (``robotmpc.reports.arm_run``), and the benchmark's keys
    (``params``, ``seeds``, ``n_sweep``, ``min_time_n``, ``horizon``, ``region_grid``) do
    not apply.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    parts: tuple[str, ...] = Field(default=PARTS, description="which parts to run")
    seeds: int = Field(default=20, ge=1, le=10_000, description="seeds per noisy closed-loop case")
    n_sweep: tuple[int, ...] = Field(default=(10, 20, 30, 60, 100, 200), min_length=1)
    min_time_n: tuple[int, ...] = Field(default=(30, 60, 120, 240), min_length=1)
    params: str = Field(default="benchmark", description="benchmark, mismatched or FILE.toml (open loop)")
    horizon: float = Field(default=3.0, gt=0, le=20, description="receding-horizon T in s (stability part)")
    region_grid: int = Field(default=7, ge=2, le=101, description="region-of-attraction grid points per axis")
    model: str | None = Field(default=None, min_length=1, description="an arm: the run is about it")
    task: ArmTask = Field(default_factory=ArmTask, description="the arm's task (with `model`)")
    loop: ArmLoop = Field(default_factory=ArmLoop, description="the arm's closed loop (with `model`)")

    def model_post_init(self, context: Any) -> None:
        unknown = [part for part in self.parts if part not in PARTS]
        if unknown:
            raise ValueError(f"unknown part {unknown[0]!r}; allowed: {', '.join(PARTS)}")
        for name in ("n_sweep", "min_time_n"):
            if any(n < 1 or n > 2000 for n in getattr(self, name)):
                raise ValueError(f"{name} values must lie in 1..2000")

    @property
    def is_arm(self) -> bool:
        """True when the run is about an arm (``model`` set), not the report's benchmark."""
        return self.model is not None

    @property
    def run_parts(self) -> tuple[str, ...]:
        """The parts that run: ``parts``, without those that do not apply to an arm."""
        if not self.is_arm:
            return self.parts
        return tuple(part for part in self.parts if part in ARM_PARTS)

    def record(self) -> dict[str, Any]:
        """The scenario as the manifest stores it: the benchmark's keys for the benchmark
        (as before arms existed), the arm's for an arm."""
        data = self.model_dump(mode="json")
        drop = BENCHMARK_KEYS if self.is_arm else ARM_KEYS
        return {key: value for key, value in data.items() if key not in drop}


BENCHMARK_KEYS = ("seeds", "n_sweep", "min_time_n", "params", "horizon", "region_grid")
"""The keys of a scenario that only the report's benchmark uses."""
ARM_KEYS = ("model", "task", "loop")
"""The keys of a scenario that only an arm's run uses."""


def _validated(data: Any, source: str) -> MainScenario:
    """``data`` as a scenario; a ConfigError ``SOURCE: KEY: message`` otherwise."""
    try:
        return MainScenario.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(part) for part in error["loc"]) or "scenario"
        raise ConfigError(f"{source}: {where}: {error['msg']}") from None


def load_scenario(path: str | Path | None) -> MainScenario:
    """The built-in scenario, or one read from a TOML file (errors name the key)."""
    if path is None:
        return MainScenario()
    path = Path(path)
    try:
        if path.is_dir():
            raise ConfigError(f"scenario file `{path}` is a directory, not a TOML file")
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"scenario file `{path}` does not exist") from None
    except OSError as exc:  # no permission, a symlink loop, a name too long
        raise ConfigError(f"scenario file `{path}` cannot be read: {os_reason(exc)}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"scenario file `{path}` is not UTF-8 text (a TOML file)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario file `{path}` is not valid TOML: {exc}") from None
    except ConfigError:
        raise
    except ValueError as exc:  # a NUL byte in the name
        raise ConfigError(f"scenario file {str(path)!r} is not a valid file name: {exc}") from None
    if "model" in data:
        data["model"] = resolve_model_path(data["model"], path.parent)
    return _validated(data, str(path))


def scenario_with(scenario: MainScenario, source: str, **updates: Any) -> MainScenario:
    """``scenario`` with ``updates`` (say command-line options), validated as a file's values
    are (``model_copy(update=...)`` would not validate); errors start with ``source``."""
    return _validated({**scenario.model_dump(), **updates}, source)


def check_scenario(scenario: MainScenario) -> ArmRun | None:
    """What the scenario's fields do not check alone, before a run writes anything: the
    arm parameters can be read, the region map's grid is within its limit; for an arm, the
    arm loads, the benchmark's keys keep their defaults and the task and loop can be posed
    (the resolved ``ArmRun`` is returned, None for the benchmark)."""
    if scenario.is_arm:
        return _check_arm_scenario(scenario)
    try:
        ArmParameters.named(scenario.params)
    except OSError as exc:
        raise ConfigError(f"params: cannot read `{scenario.params}`: {os_reason(exc)}") from None
    except ConfigError as exc:
        raise ConfigError(f"params: {exc}") from None
    if "stability" in scenario.parts:
        check_limit(scenario.region_grid**2, "grid", "region_grid x region_grid")
    return None


def _check_arm_scenario(scenario: MainScenario) -> ArmRun:
    defaults = MainScenario()
    for key in BENCHMARK_KEYS:
        if getattr(scenario, key) != getattr(defaults, key):
            raise ConfigError(
                f"{key}: applies to the report's two-link benchmark, not to an arm run "
                f"(model = {scenario.model!r}); the arm's task is [task], its closed loop [loop]"
            )
    if scenario.parts != PARTS:
        skipped = [part for part in scenario.parts if part not in ARM_PARTS]
        if skipped:
            raise ConfigError(
                f"parts: `{skipped[0]}` does not run for an arm ({SKIPPED_FOR_ARMS[skipped[0]]}); "
                f"an arm run has: {', '.join(ARM_PARTS)}"
            )
    assert scenario.model is not None
    return ArmRun.of(scenario.model, scenario.task, scenario.loop)


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for package in ("robotmpc", "casadi", "numpy", "scipy", "matplotlib", "pydantic"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


def _git_revision() -> str | None:
    try:
        result = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=False,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() or None if result.returncode == 0 else None


@dataclass(frozen=True)
class MainJobResult:
    """Where the run wrote its report, and how long each part took (s)."""

    out: Path
    report: Path
    wall_times_s: dict[str, float]


def _trajectory_record(t: Any, x: Any, u: Any, label: str) -> dict[str, Any]:
    return {
        "label": label,
        "t": list(map(float, t)),
        "x": [list(map(float, row)) for row in x],
        "u": [list(map(float, row)) for row in u],
    }


def run_main_job(
    scenario: MainScenario,
    out: str | Path,
    *,
    progress: Callable[[str], None] | None = None,
) -> MainJobResult:
    """Run the scenario and write everything into ``out``; returns where the report is.

    Everything is checked before any work: the scenario (``check_scenario``) and ``out``
    (``RunFolder.prepare``: a new or empty folder, or an earlier run's, whose files are
    removed first; never a file that robotmpc did not write).
    """
    from robotmpc.experiments.reproduction import reproduce_closed_loop, reproduce_open_loop
    from robotmpc.reports.reproduction_figures import write_closed_loop_figures, write_open_loop_figures

    say = progress or (lambda message: logger.info("%s", message))
    arm_run = check_scenario(scenario)
    out = Path(out)
    data = out / "data"
    figures = out / "figures"
    wall: dict[str, float] = {}
    manifest: dict[str, Any] = {
        "written_by": WRITTEN_BY,
        "parts": list(scenario.run_parts),
        "files": [],
        "scenario": scenario.record(),
        "versions": _versions(),
        "git_revision": _git_revision(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "wall_times_s": wall,
        "parts_done": [],
    }

    def finish(part: str, started: float) -> None:
        wall[part] = time.perf_counter() - started
        manifest["parts_done"].append(part)
        folder.save_manifest()

    folder = RunFolder.prepare(out, manifest)
    claim = folder.claim

    def store(path: Path, value: Any) -> None:
        write_json_atomic(claim(path), value)

    trajectories: dict[str, dict[str, Any]] = {}

    if arm_run is not None:
        manifest["arm"] = {"name": arm_run.arm.name, "spec": arm_run.spec}
        manifest["skipped_parts"] = {
            part: SKIPPED_FOR_ARMS[part] for part in scenario.parts if part in SKIPPED_FOR_ARMS
        }
        store(data / "arm.json", arm_description(arm_run))
        _run_arm_parts(arm_run, scenario, out, claim, trajectories, say, finish)
        return _write_report(out, claim, folder, wall)

    if "open_loop" in scenario.parts:
        started = time.perf_counter()
        say("section 2: open-loop optimal control and minimum time")
        open_loop = reproduce_open_loop(
            ArmParameters.named(scenario.params),
            n_sweep=scenario.n_sweep,
            min_time_n=scenario.min_time_n,
            progress=lambda message: say(f"  {message}"),
        )
        store(data / "open_loop_rows.json", {"rows": [row.to_dict() for row in open_loop.rows]})
        write_open_loop_figures(open_loop, figures, before_write=claim)
        best = open_loop.solutions.get("exact terminal, best of starts") or open_loop.solutions.get(
            "exact terminal"
        )
        if best is not None:
            trajectories["open_loop_optimum"] = _trajectory_record(
                best.t, best.x, best.u, "open-loop optimum, tf = 3 s"
            )
        fastest = open_loop.solutions.get("minimum time R=diag(0.0, 1e-06)") or open_loop.solutions.get(
            "minimum time R=diag(0.0, 0.0)"
        )
        if fastest is not None:
            trajectories["minimum_time"] = _trajectory_record(
                fastest.t, fastest.x, fastest.u, f"minimum time, tf = {fastest.tf:.3f} s"
            )
        store(data / "trajectories.json", trajectories)
        finish("open_loop", started)

    if "closed_loop" in scenario.parts:
        started = time.perf_counter()
        say(f"section 3: closed-loop NMPC, Table 3 and figure 12 over {scenario.seeds} seeds")
        closed_loop = reproduce_closed_loop(
            seeds=scenario.seeds, progress=lambda message: say(f"  {message}")
        )
        store(data / "closed_loop_rows.json", {"rows": [row.to_dict() for row in closed_loop.rows]})
        write_closed_loop_figures(closed_loop, figures, before_write=claim)
        run = closed_loop.table3["robotmpc (exact terminal)"]["closed loop, mismatched, 0.1 s"]
        trajectories["closed_loop"] = _trajectory_record(
            run.t_dense, run.x_dense, run.u, "closed loop, mismatched model, delta = 0.1 s"
        )
        store(data / "trajectories.json", trajectories)
        finish("closed_loop", started)

    if "stability" in scenario.parts:
        started = time.perf_counter()
        say("section 3e: terminal cost and region after Chen and Allgower, receding-horizon NMPC")
        record, receding = stability_part(
            scenario, figures, progress=lambda message: say(f"  {message}"), before_write=claim
        )
        store(data / "stability.json", record)
        trajectories["receding_horizon"] = _trajectory_record(
            receding.t,
            receding.x,
            receding.u,
            f"receding horizon T = {scenario.horizon:g} s, terminal region",
        )
        store(data / "trajectories.json", trajectories)
        finish("stability", started)

    if "animations" in scenario.parts:
        started = time.perf_counter()
        say("animations of the arm")
        write_animations(out, before_write=claim)
        finish("animations", started)

    return _write_report(out, claim, folder, wall)


def _write_report(
    out: Path, claim: Callable[[Path], Path], folder: RunFolder, wall: dict[str, float]
) -> MainJobResult:
    from robotmpc.reports.html import build_report

    started = time.perf_counter()
    claim(out / "report.html")
    report = build_report(out)
    wall["report"] = time.perf_counter() - started
    folder.save_manifest()
    build_report(out)  # once more, so that the page shows the report's own wall time
    return MainJobResult(out=out, report=report, wall_times_s=dict(wall))


def _run_arm_parts(
    run: ArmRun,
    scenario: MainScenario,
    out: Path,
    claim: Callable[[Path], Path],
    trajectories: dict[str, dict[str, Any]],
    say: Callable[[str], None],
    finish: Callable[[str, float], None],
) -> None:
    """The parts of an arm run (``robotmpc.reports.arm_run``), each finished as it is done."""
    name = run.arm.name
    steps: dict[str, tuple[str, Callable[[], object]]] = {
        "open_loop": (
            f"{name}: open-loop optimal control" + (" and minimum time" if run.task.minimum_time else ""),
            lambda: run_open_loop(run, out, claim, trajectories, say),
        ),
        "closed_loop": (
            f"{name}: closed-loop NMPC",
            lambda: run_closed_loop(run, out, claim, trajectories, say),
        ),
        "animations": (
            f"{name}: animations in 3D",
            lambda: write_arm_animations(run, trajectories, out, claim),
        ),
    }
    for part in ARM_PARTS:
        if part in scenario.run_parts:
            started = time.perf_counter()
            message, step = steps[part]
            say(message)
            step()
            finish(part, started)


def rebuild_report(out: str | Path) -> Path:
    """Rebuild ``out/report.html`` from a run's stored data (``robotmpc report``), only in a
    folder that ``robotmpc run`` wrote and never over a report.html it did not write."""
    from robotmpc.reports.html import build_report

    folder = RunFolder.existing(out)
    folder.claim(folder.out / "report.html")
    try:
        return build_report(folder.out)
    except OSError as exc:
        raise ConfigError(f"cannot write the report in `{folder.out}`: {os_reason(exc)}") from None


def stability_part(
    scenario: MainScenario,
    figures: Path,
    *,
    progress: Callable[[str], None],
    before_write: Callable[[Path], object] | None = None,
) -> tuple[dict[str, Any], Any]:
    """Terminal ingredients, their sampling check, a receding-horizon loop and a region map."""
    import numpy as np

    from robotmpc.control.plant import Plant
    from robotmpc.control.receding import (
        RecedingHorizonMpc,
        RecedingHorizonSettings,
        region_of_attraction,
        run_receding_horizon,
    )
    from robotmpc.control.terminal import design_terminal, sample_check
    from robotmpc.ocp.problems import REPORT_START
    from robotmpc.reports.figures import plot_receding_horizon, plot_region_of_attraction, save_figure

    progress("terminal cost, region and sampling check")
    ingredients = design_terminal()
    check = sample_check(ingredients, 20_000, rng=0)
    record: dict[str, Any] = ingredients.to_dict()
    record["sample_check"] = check.to_dict()
    settings = RecedingHorizonSettings(ingredients, horizon=scenario.horizon, h=0.1, delta=0.2)
    progress(f"receding-horizon closed loop from the report's start, T = {scenario.horizon:g} s")
    receding = run_receding_horizon(
        RecedingHorizonMpc(settings), Plant(arm_model(ArmParameters.benchmark())), duration=6.0
    )
    record["receding_horizon"] = {
        "horizon_s": scenario.horizon,
        "entered_time_s": receding.entered_time,
        "stays_inside": receding.stays_inside,
        "value_decreasing": receding.value_decreasing,
        "worst_margin": receding.worst_margin,
        "worst_relative_margin": receding.worst_relative_margin,
        "failures": receding.failures,
        "terminal_error": (receding.x_final - np.asarray(REPORT_TARGET)).tolist(),
    }
    save_figure(
        plot_receding_horizon(receding, title=f"Receding-horizon NMPC, T = {scenario.horizon:g} s"),
        _before(before_write, figures / "stability_receding_horizon.png"),
    )
    progress(f"region of attraction on a {scenario.region_grid}x{scenario.region_grid} grid")
    q1 = ingredients.x_target[0] + np.linspace(-12.0, 12.0, scenario.region_grid)
    q2 = ingredients.x_target[1] + np.linspace(-12.0, 12.0, scenario.region_grid)
    region = region_of_attraction(settings, q1, q2)
    record["region_of_attraction"] = {
        "feasible": region.count,
        "points": region.size,
        "wall_time_s": region.wall_time_s,
    }
    save_figure(
        plot_region_of_attraction(region, x_target=tuple(ingredients.x_target), start=REPORT_START),
        _before(before_write, figures / "stability_region_of_attraction.png"),
    )
    return record, receding


def _before(before_write: Callable[[Path], object] | None, path: Path) -> Path:
    if before_write is not None:
        before_write(path)
    return path


def write_animations(out: Path, *, before_write: Callable[[Path], object] | None = None) -> list[Path]:
    """GIFs of the stored trajectories (``data/trajectories.json``) into ``out/animations``;
    ``before_write(path)`` is called before each file is written."""
    from robotmpc.reports.animation import animate_arm

    path = out / "data" / "trajectories.json"
    if not path.exists():
        return []
    stored = json.loads(path.read_text(encoding="utf-8"))
    written = []
    for name, record in stored.items():
        written.append(
            animate_arm(
                record["t"],
                record["x"],
                _before(before_write, out / "animations" / f"{name}.gif"),
                title=record["label"],
                target=REPORT_TARGET,
            )
        )
    return written
