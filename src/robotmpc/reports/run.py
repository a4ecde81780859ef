"""The main job: the whole report reproduced in one run, its data written to a results folder.

``run_main_job(scenario, out)`` solves the report's section-2 experiments, the closed-loop
Table 3, the figure-10 check, a figure-12 study over seeds and, where available, the
stability ingredients; it writes tables (JSON), figures (PNG), animations (GIF) and a
manifest, then the HTML report. Every part is written as soon as it is done, so an
interrupted run keeps what it finished; ``robotmpc report DIR`` rebuilds the page from the
stored data without solving again.

The scenario and the folder are checked before any work. A results folder holds one run
(``robotmpc.reports.files.RunFolder``): a run writes into a new or empty folder; the folder
of an earlier run is refused unless ``mode`` is ``"force"`` (its files, and only robotmpc's,
are removed first) or ``"resume"`` (the same scenario, ``scenario_fingerprint``: the parts it
finished are kept, the others run). robotmpc never overwrites a file that it did not write.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import subprocess
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from robotmpc.errors import ConfigError
from robotmpc.limits import check_limit
from robotmpc.models.two_link import ArmParameters, arm_model
from robotmpc.ocp.obstacles import DEFAULT_MARGIN, DEFAULT_POINTS, DEFAULT_RADIUS
from robotmpc.ocp.problems import REPORT_TARGET
from robotmpc.reports.arm_obstacles import RunObstacles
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
from robotmpc.reports.files import (
    WRITTEN_BY,
    RunFolder,
    RunMode,
    os_reason,
    read_json_object,
    write_json_atomic,
)
from robotmpc.reports.two_link_run import TwoLinkRun, TwoLinkTask, report_problem, two_link_description

__all__ = [
    "MainJobResult",
    "MainScenario",
    "check_scenario",
    "load_scenario",
    "rebuild_report",
    "run_main_job",
    "scenario_fingerprint",
    "scenario_with",
    "write_json_atomic",
]

logger = logging.getLogger(__name__)

PARTS = ("open_loop", "closed_loop", "stability", "animations")


class MainScenario(BaseModel):
    """What ``robotmpc run`` does; the defaults are the built-in scenario.

    TOML form: top-level keys ``parts``, ``seeds``, ``n_sweep``, ``min_time_n``, ``params``,
    ``horizon``, ``region_grid``, ``reference``, ``obstacles``, ``obstacle_margin``,
    ``obstacle_points``, ``link_radius``; tables ``[task]`` and ``[loop]``. Three kinds
    of run:

    - the report's reproduction (``is_report``): ``params = "benchmark"`` (the default) and no
      ``[task]`` or ``[loop]``, or a scenario that declares ``reference = "report"`` (its
      parameters then replace the benchmark's in section 2); every number is compared with
      the report's;
    - a two-link problem of the user's (``is_two_link``): other ``params`` or a ``[task]`` /
      ``[loop]`` (``robotmpc.reports.two_link_run``): its arm and task, no comparison;
    - an arm (``is_arm``): with ``model`` (a catalogue name, a URDF or MJCF file, an arm
      TOML), its task ``[task]`` and closed loop ``[loop]`` (``robotmpc.reports.arm_run``).

    ``seeds``, ``n_sweep`` and ``min_time_n`` apply to the report's reproduction only;
    ``horizon`` and ``region_grid`` to the stability part of a two-link run. ``obstacles``
    (a file relative to the scenario), ``obstacle_margin``, ``obstacle_points`` and
    ``link_radius`` to an arm or a physical two-link arm (``robotmpc.reports.arm_obstacles``);
    unset, they are left out of the record.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    parts: tuple[str, ...] = Field(default=PARTS, description="which parts to run")
    seeds: int = Field(default=20, ge=1, le=10_000, description="seeds per noisy closed-loop case")
    n_sweep: tuple[int, ...] = Field(default=(10, 20, 30, 60, 100, 200), min_length=1)
    min_time_n: tuple[int, ...] = Field(default=(30, 60, 120, 240), min_length=1)
    params: str = Field(default="benchmark", description="benchmark, mismatched or FILE.toml")
    horizon: float = Field(default=3.0, gt=0, le=20, description="receding-horizon T in s (stability part)")
    region_grid: int = Field(default=7, ge=2, le=101, description="region-of-attraction grid points per axis")
    reference: Literal["report"] | None = Field(
        default=None, description="`report`: compare with the report's values (the report's task only)"
    )
    model: str | None = Field(default=None, min_length=1, description="an arm: the run is about it")
    task: ArmTask | None = Field(default=None, description="the task (an arm's or a two-link problem's)")
    loop: ArmLoop | None = Field(
        default=None, description="the closed loop (an arm's or a two-link problem's)"
    )
    obstacles: str | None = Field(
        default=None,
        min_length=1,
        max_length=4096,
        description="[[obstacles]] file, relative to the scenario",
    )
    obstacle_margin: float | None = Field(
        default=None, ge=0, le=10, description=f"m (default {DEFAULT_MARGIN})"
    )
    obstacle_points: int | None = Field(default=None, ge=0, le=20, description=f"default {DEFAULT_POINTS}")
    link_radius: float | None = Field(default=None, gt=0, le=10, description=f"m (default {DEFAULT_RADIUS})")

    @model_validator(mode="before")
    @classmethod
    def _two_link_task(cls, data: Any) -> Any:
        """A ``[task]`` without ``model`` is a two-link task (the report's defaults)."""
        if isinstance(data, dict) and data.get("model") is None and isinstance(data.get("task"), dict):
            data = {**data, "task": TwoLinkTask.model_validate(data["task"])}
        return data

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
    def is_report(self) -> bool:
        """True for the report's reproduction: compared with the report's values."""
        if self.is_arm or self.task is not None or self.loop is not None:
            return False
        return self.params == "benchmark" or self.reference == "report"

    @property
    def is_two_link(self) -> bool:
        """True for a two-link problem of the user's (not the report's, not an arm)."""
        return not self.is_arm and not self.is_report

    @property
    def run_parts(self) -> tuple[str, ...]:
        """The parts that run: ``parts``, without those that do not apply to an arm."""
        if not self.is_arm:
            return self.parts
        return tuple(part for part in self.parts if part in ARM_PARTS)

    def record(self) -> dict[str, Any]:
        """The scenario as the manifest stores it: the benchmark's keys for the report's
        reproduction (as before arms existed), the keys that apply for the others."""
        data = self.model_dump(mode="json")
        if self.obstacles is None or self.is_report:
            data = {key: value for key, value in data.items() if key not in OBSTACLE_KEYS}
        if self.is_arm:
            drop: tuple[str, ...] = (*BENCHMARK_KEYS, "reference")
            data["task"] = (self.task or ArmTask()).model_dump(mode="json")
            data["loop"] = (self.loop or ArmLoop()).model_dump(mode="json")
        elif self.is_two_link:
            drop = ("seeds", "n_sweep", "min_time_n", "model", "reference")
            data["task"] = (self.task or TwoLinkTask()).model_dump(mode="json")
            data["loop"] = (self.loop or ArmLoop()).model_dump(mode="json")
        else:
            drop = ARM_KEYS if self.reference else (*ARM_KEYS, "reference")
        return {key: value for key, value in data.items() if key not in drop}


BENCHMARK_KEYS = ("seeds", "n_sweep", "min_time_n", "params", "horizon", "region_grid")
"""The keys of a scenario that only the report's benchmark uses."""
REPRODUCTION_KEYS = ("seeds", "n_sweep", "min_time_n")
"""The keys that only the report's reproduction uses (not a two-link problem of the user's)."""
ARM_KEYS = ("model", "task", "loop")
"""The keys of a scenario that only an arm's run uses."""
OBSTACLE_KEYS = ("obstacles", "obstacle_margin", "obstacle_points", "link_radius")
"""The keys of a scenario's obstacles (an arm's or a physical two-link arm's run); unset, the
record (and the fingerprint) is as before they existed."""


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
    if isinstance(data.get("params"), str) and data["params"].endswith(".toml"):
        data["params"] = resolve_model_path(data["params"], path.parent)
    if (
        isinstance(data.get("obstacles"), str)
        and data["obstacles"]
        and not Path(data["obstacles"]).is_absolute()
    ):
        data["obstacles"] = str(path.parent / data["obstacles"])
    return _validated(data, str(path))


def scenario_with(scenario: MainScenario, source: str, **updates: Any) -> MainScenario:
    """``scenario`` with ``updates`` (say command-line options), validated as a file's values
    are (``model_copy(update=...)`` would not validate); errors start with ``source``."""
    return _validated({**scenario.model_dump(), **updates}, source)


def check_scenario(scenario: MainScenario) -> ArmRun | TwoLinkRun | None:
    """What the scenario's fields do not check alone, before a run writes anything: the
    arm parameters can be read, the region map's grid is within its limit; for an arm, the
    arm loads, the benchmark's keys keep their defaults and the task and loop can be posed
    (the resolved ``ArmRun`` is returned); for a two-link problem of the user's, the
    reproduction's keys keep their defaults and its task and loop can be posed (the
    resolved ``TwoLinkRun``). None for the report's reproduction."""
    obstacles = _scenario_obstacles(scenario)
    if scenario.is_arm:
        if scenario.reference is not None:
            raise ConfigError(
                "reference: the report is the reference of its two-link benchmark, not of an arm"
            )
        return _check_arm_scenario(scenario, obstacles)
    if scenario.reference is not None and (scenario.task is not None or scenario.loop is not None):
        raise ConfigError(
            "reference: the report's reproduction poses the report's task; a scenario with "
            "[task] or [loop] is a problem of its own (remove `reference` or those tables)"
        )
    if "stability" in scenario.parts:
        check_limit(scenario.region_grid**2, "grid", "region_grid x region_grid")
    if scenario.is_two_link:
        return _check_two_link_scenario(scenario, obstacles)
    try:
        ArmParameters.named(scenario.params)
    except OSError as exc:
        raise ConfigError(f"params: cannot read `{scenario.params}`: {os_reason(exc)}") from None
    except ConfigError as exc:
        raise ConfigError(f"params: {exc}") from None
    return None


def _first_changed(scenario: MainScenario, keys: Iterable[str]) -> str | None:
    """The first of ``keys`` whose value in ``scenario`` is not the default one (None if none)."""
    defaults = MainScenario()
    return next((key for key in keys if getattr(scenario, key) != getattr(defaults, key)), None)


def _scenario_obstacles(scenario: MainScenario) -> RunObstacles | None:
    """The scenario's obstacles, read (None without ``obstacles``); its options refused
    without the file, the file refused for the report's reproduction and beside the
    stability part (whose terminal region is designed without obstacles)."""
    if scenario.obstacles is None:
        given = next((key for key in OBSTACLE_KEYS if getattr(scenario, key) is not None), None)
        if given is not None:
            raise ConfigError(f'{given}: goes with `obstacles = "FILE.toml"` (the obstacles it applies to)')
        return None
    if scenario.is_report:
        raise ConfigError(
            "obstacles: the report's reproduction poses the report's benchmark arm, whose eight parameters "
            "have no link lengths; give a physical arm (params with a [physical] table, and a [task]) or a model"
        )
    if "stability" in scenario.run_parts:
        raise ConfigError(
            "parts: `stability` does not take obstacles (its terminal region and region-of-attraction map "
            f"are designed without them); with `obstacles` give parts from {', '.join(ARM_PARTS)}"
        )
    return RunObstacles.read(
        scenario.obstacles,
        margin=scenario.obstacle_margin,
        points=scenario.obstacle_points,
        radius=scenario.link_radius,
    )


def _check_two_link_scenario(scenario: MainScenario, obstacles: RunObstacles | None) -> TwoLinkRun:
    key = _first_changed(scenario, REPRODUCTION_KEYS)
    if key is not None:
        raise ConfigError(
            f"{key}: applies to the report's reproduction, not to a two-link problem of your own "
            f"(params = {scenario.params!r}{', with [task] or [loop]' if scenario.task or scenario.loop else ''}); "
            'its task is [task], its closed loop [loop] (or declare reference = "report" '
            "without them to reproduce the report with these parameters)"
        )
    return TwoLinkRun.of(scenario.params, scenario.task, scenario.loop, obstacles)


def _check_arm_scenario(scenario: MainScenario, obstacles: RunObstacles | None) -> ArmRun:
    key = _first_changed(scenario, BENCHMARK_KEYS)
    if key is not None:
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
    return ArmRun.of(scenario.model, scenario.task or ArmTask(), scenario.loop or ArmLoop(), obstacles)


def scenario_fingerprint(scenario: MainScenario) -> str:
    """SHA-256 of what the scenario computes: its record (``MainScenario.record``) without
    ``parts`` (a resume may add parts), and the bytes of the files that ``params``, ``model``
    and ``obstacles`` name (a changed file is another scenario). Two runs with one
    fingerprint are one run's parts."""
    record = {key: value for key, value in scenario.record().items() if key != "parts"}
    files = {}
    for key in ("params", "model", "obstacles"):
        spec = getattr(scenario, key)
        try:
            if isinstance(spec, str) and Path(spec).is_file():
                files[key] = hashlib.sha256(Path(spec).read_bytes()).hexdigest()
        except OSError as exc:
            raise ConfigError(f"{key}: cannot read `{spec}`: {os_reason(exc)}") from None
    text = json.dumps({"scenario": record, "files": files}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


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
    """Where the run wrote its report, how long each part took (s; a kept part: in the run
    that made it), and the parts a resume kept from the earlier run."""

    out: Path
    report: Path
    wall_times_s: dict[str, float]
    kept: tuple[str, ...] = ()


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
    mode: RunMode = "new",
    workers: int | None = None,
) -> MainJobResult:
    """Run the scenario and write everything into ``out``; returns where the report is.

    Everything is checked before any work: the scenario (``check_scenario``) and ``out``
    (``RunFolder.prepare``: a new or empty folder; an earlier run's only with ``mode``
    ``"force"``, which removes its files first, or ``"resume"``, which keeps the parts it
    finished of the same scenario; never a file that robotmpc did not write).
    ``progress`` gets one message as each part starts (or is kept) and indented ones for
    its steps; ``workers``: processes of the region-of-attraction map (default all cores).
    """
    say = progress or (lambda message: logger.info("%s", message))
    task_run = check_scenario(scenario)
    out = Path(out)
    data = out / "data"
    wall: dict[str, float] = {}
    manifest: dict[str, Any] = {
        "written_by": WRITTEN_BY,
        "parts": [part for part in PARTS if part in scenario.run_parts],
        "files": [],
        "scenario": scenario.record(),
        "scenario_fingerprint": scenario_fingerprint(scenario),
        "versions": _versions(),
        "git_revision": _git_revision(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "wall_times_s": wall,
        "parts_done": [],
    }

    trajectories: dict[str, dict[str, Any]] = {}
    stored: set[str] = set()

    def finish(part: str, started: float) -> None:
        wall[part] = time.perf_counter() - started
        folder.finish_part(part, trajectories=[key for key in trajectories if key not in stored])
        stored.update(trajectories)

    folder = RunFolder.prepare(out, manifest, mode=mode, order=PARTS)
    claim = folder.claim

    def store(path: Path, value: Any) -> None:
        write_json_atomic(claim(path), value)

    if folder.kept:
        _resume_trajectories(folder, trajectories, store)
        stored.update(trajectories)
        manifest["scenario"]["parts"] = list(manifest["parts"])
        for part in folder.kept:
            say(f"{part}: kept from the earlier run")
        scenario = scenario.model_copy(
            update={"parts": tuple(part for part in scenario.parts if part not in folder.kept)}
        )

    if task_run is not None and task_run.obstacles is not None:
        store(data / "obstacles.json", task_run.obstacles.record())
    if isinstance(task_run, ArmRun):
        manifest["arm"] = {"name": task_run.arm.name, "spec": task_run.spec}
        manifest["skipped_parts"] = {
            part: SKIPPED_FOR_ARMS[part] for part in scenario.parts if part in SKIPPED_FOR_ARMS
        }
        store(data / "arm.json", arm_description(task_run))
    elif isinstance(task_run, TwoLinkRun):
        manifest["two_link"] = {"name": task_run.arm.name, "params": task_run.spec}
        store(data / "two_link.json", two_link_description(task_run))
    else:
        if scenario.parts:  # a run of no part writes its page only
            store(data / "problem.json", report_problem(scenario.params))
        folder.begin_parts()
        _run_report_parts(scenario, out, store, claim, trajectories, say, finish, workers)
        return _write_report(out, claim, folder, wall)
    folder.begin_parts()
    _run_task_parts(task_run, scenario, out, claim, trajectories, say, finish, workers)
    return _write_report(out, claim, folder, wall)


def _resume_trajectories(
    folder: RunFolder, trajectories: dict[str, dict[str, Any]], store: Callable[[Path, Any], None]
) -> None:
    """The stored trajectories of the parts a resume keeps, into ``trajectories`` (and the
    file rewritten with only those, so that no dropped part's trajectory stays)."""
    path = folder.out / "data" / "trajectories.json"
    stored = read_json_object(path, "the run's trajectories") or {}
    outputs = folder.manifest.get("part_outputs", {})
    keys = {key for part in folder.kept for key in outputs.get(part, {}).get("trajectories", [])}
    trajectories.update({key: value for key, value in stored.items() if key in keys})
    if path.exists():
        store(path, trajectories)


def _run_report_parts(
    scenario: MainScenario,
    out: Path,
    store: Callable[[Path, Any], None],
    claim: Callable[[Path], Path],
    trajectories: dict[str, dict[str, Any]],
    say: Callable[[str], None],
    finish: Callable[[str, float], None],
    workers: int | None = None,
) -> None:
    """The report's reproduction: sections 2 and 3, stability and animations, each finished
    (and stored) as it is done."""
    from robotmpc.experiments.reproduction import reproduce_closed_loop, reproduce_open_loop
    from robotmpc.reports.reproduction_figures import write_closed_loop_figures, write_open_loop_figures

    data = out / "data"
    figures = out / "figures"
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
            scenario,
            figures,
            progress=lambda message: say(f"  {message}"),
            before_write=claim,
            workers=workers,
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
        write_animations(out, before_write=claim, model=arm_model(ArmParameters.named(scenario.params)))
        finish("animations", started)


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
    return MainJobResult(out=out, report=report, wall_times_s=dict(wall), kept=folder.kept)


def _run_task_parts(
    run: ArmRun | TwoLinkRun,
    scenario: MainScenario,
    out: Path,
    claim: Callable[[Path], Path],
    trajectories: dict[str, dict[str, Any]],
    say: Callable[[str], None],
    finish: Callable[[str, float], None],
    workers: int | None = None,
) -> None:
    """The parts of an arm run (``robotmpc.reports.arm_run``) or a two-link problem's
    (``robotmpc.reports.two_link_run``), each finished as it is done."""
    name = run.arm.name
    planar = isinstance(run, TwoLinkRun)
    steps: dict[str, tuple[str, Callable[[], object]]] = {
        "open_loop": (
            f"{name}: open-loop optimal control" + (" and minimum time" if run.task.minimum_time else ""),
            lambda: run_open_loop(run, out, claim, trajectories, say),
        ),
        "closed_loop": (
            f"{name}: closed-loop NMPC",
            lambda: run_closed_loop(run, out, claim, trajectories, say),
        ),
        "stability": (
            f"{name}: terminal cost and region after Chen and Allgower, receding-horizon NMPC",
            lambda: _two_link_stability(run, scenario, out, claim, trajectories, say, workers),
        ),
        "animations": (
            f"{name}: animations" + ("" if planar else " in 3D"),
            lambda: write_arm_animations(run, trajectories, out, claim),
        ),
    }
    for part in PARTS:
        if part in scenario.run_parts:
            started = time.perf_counter()
            message, step = steps[part]
            say(message)
            step()
            finish(part, started)


def _two_link_stability(
    run: ArmRun | TwoLinkRun,
    scenario: MainScenario,
    out: Path,
    claim: Callable[[Path], Path],
    trajectories: dict[str, dict[str, Any]],
    say: Callable[[str], None],
    workers: int | None = None,
) -> None:
    """The stability part at a two-link problem's target; a design that cannot be made
    (say, the target's holding torque beyond the bounds) is recorded as ``error``."""
    assert isinstance(run, TwoLinkRun)  # check_scenario keeps this part from an arm
    try:
        record, receding = stability_part(
            scenario,
            out / "figures",
            progress=lambda m: say(f"  {m}"),
            before_write=claim,
            run=run,
            workers=workers,
        )
    except ConfigError as exc:
        write_json_atomic(claim(out / "data" / "stability.json"), {"error": str(exc)})
        return
    write_json_atomic(claim(out / "data" / "stability.json"), record)
    trajectories["receding_horizon"] = _trajectory_record(
        receding.t, receding.x, receding.u, f"{run.arm.name}, receding horizon T = {scenario.horizon:g} s"
    )
    write_json_atomic(claim(out / "data" / "trajectories.json"), trajectories)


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
    run: TwoLinkRun | None = None,
    workers: int | None = None,
) -> tuple[dict[str, Any], Any]:
    """Terminal ingredients, their sampling check, a receding-horizon loop and a region map:
    for the report's benchmark (its target, start and bounds), or for the two-link problem
    ``run`` (its arm, target, start, bounds and plant); ``workers``: processes of the map
    (default all cores, 1 in this process)."""
    import numpy as np

    from robotmpc.control.plant import Plant
    from robotmpc.control.receding import (
        RecedingHorizonMpc,
        RecedingHorizonSettings,
        region_of_attraction,
        run_receding_horizon,
    )
    from robotmpc.control.terminal import TerminalDesign, design_terminal, sample_check
    from robotmpc.ocp.problems import REPORT_START
    from robotmpc.reports.figures import plot_receding_horizon, plot_region_of_attraction, save_figure

    progress("terminal cost, region and sampling check")
    start: tuple[float, ...]
    if run is None:
        ingredients = design_terminal()
        plant, start, start_label = (
            Plant(arm_model(ArmParameters.benchmark())),
            REPORT_START,
            "report's start",
        )
    else:
        ingredients = design_terminal(TerminalDesign(model=run.arm, x_target=run.x_target, bounds=run.bounds))
        plant, start, start_label = Plant(run.plant_model()), run.x0, "start"
    check = sample_check(ingredients, 20_000, rng=0)
    record: dict[str, Any] = ingredients.to_dict()
    record["sample_check"] = check.to_dict()
    h, delta = 0.1, 0.2
    settings = RecedingHorizonSettings(ingredients, horizon=scenario.horizon, h=h, delta=delta)
    progress(f"receding-horizon closed loop from the {start_label}, T = {scenario.horizon:g} s")
    duration = 6.0
    receding = run_receding_horizon(RecedingHorizonMpc(settings), plant, x0=start, duration=duration)
    record["receding_horizon"] = {
        "horizon_s": scenario.horizon,
        "h_s": h,
        "delta_s": delta,
        "duration_s": duration,
        "start": [float(v) for v in start],
        "entered_time_s": receding.entered_time,
        "stays_inside": receding.stays_inside,
        "value_decreasing": receding.value_decreasing,
        "worst_margin": receding.worst_margin,
        "worst_relative_margin": receding.worst_relative_margin,
        "failures": receding.failures,
        "terminal_error": (receding.x_final - np.asarray(ingredients.x_target)).tolist(),
    }
    save_figure(
        plot_receding_horizon(receding, title=f"Receding-horizon NMPC, T = {scenario.horizon:g} s"),
        _before(before_write, figures / "stability_receding_horizon.png"),
    )
    progress(f"region of attraction on a {scenario.region_grid}x{scenario.region_grid} grid")
    span = 12.0
    q1 = ingredients.x_target[0] + np.linspace(-span, span, scenario.region_grid)
    q2 = ingredients.x_target[1] + np.linspace(-span, span, scenario.region_grid)
    region = region_of_attraction(settings, q1, q2, workers=workers)
    record["region_of_attraction"] = {
        "feasible": region.count,
        "points": region.size,
        "span_rad": span,
        "wall_time_s": region.wall_time_s,
    }
    save_figure(
        plot_region_of_attraction(
            region, x_target=tuple(ingredients.x_target), start=start, start_label=start_label
        ),
        _before(before_write, figures / "stability_region_of_attraction.png"),
    )
    return record, receding


def _before(before_write: Callable[[Path], object] | None, path: Path) -> Path:
    if before_write is not None:
        before_write(path)
    return path


def write_animations(
    out: Path,
    *,
    before_write: Callable[[Path], object] | None = None,
    model: Any = None,
    target: Any = REPORT_TARGET,
) -> list[Path]:
    """GIFs of the stored trajectories (``data/trajectories.json``) into ``out/animations``,
    of ``model`` (default the benchmark arm, drawn with nominal 1 m links) moving to
    ``target``; ``before_write(path)`` is called before each file is written."""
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
                target=target,
                model=model,
            )
        )
    return written
