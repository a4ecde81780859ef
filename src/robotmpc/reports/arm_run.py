"""``robotmpc run`` on a real arm: the scenario's arm and task solved, stored and described.

A scenario with ``model`` (a catalogue arm, a URDF or MJCF file, or an arm TOML) runs, for
that arm, the parts that make sense for any arm:

- ``open_loop``: the fixed-end-time rest-to-rest problem (min integral u'Ru dt from the
  start to the target, the file's limits as bounds) and, unless switched off, the
  minimum-time problem with the same bounds;
- ``closed_loop``: one shrinking-horizon NMPC run to the same end time on the simulated arm
  (optionally carrying a payload the controller does not know), with noisy measurements
  and an extended Kalman filter (or the settings of ``[loop]``);
- ``animations``: 3D GIFs of the stored motions (``robotmpc.reports.animation``).

The report's stability part (its terminal region is designed for the two-link benchmark)
does not run for an arm; the page says so. Everything is written as in the benchmark's run
(``data/``, ``figures/``, ``animations/``), and ``robotmpc.reports.arm_page`` builds the
page from it.

TOML form (all keys of ``[task]`` and ``[loop]`` optional)::

    model = "twodofs"            # or "path/to/arm.urdf" (relative to the scenario file)
    parts = ["open_loop", "closed_loop", "animations"]
    [task]
    start = [0.0, 0.0]           # joint positions at rest, rad or m (default the arm's home)
    target = [0.8, -0.6]         # (default the arm's target)
    tf = 2.0                     # s
    N = 20
    R = 1.0                      # one value or one per joint
    [loop]
    delta = 0.2                  # s, a multiple of tf / N
    noise_std = 0.001            # rad and rad/s

With ``obstacles = "FILE.toml"`` (and ``obstacle_margin``, ``obstacle_points``, ``link_radius``;
``robotmpc.reports.arm_obstacles``) every problem keeps the links off the obstacles: the
fixed-time plan (solved again from the optimum without them when the straight-line guess
fails), the minimum-time one (from the fixed-time plan, which keeps them) and every solve of
the closed loop (its first step prepared past them, ``prepare_past_obstacles``); the figures
get the clearance panel, the animations the obstacles, and each motion MuJoCo's replay.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from robotmpc.errors import ConfigError
from robotmpc.models.arms.catalogue import ARMS
from robotmpc.models.arms.loading import ARM_FILE_SUFFIXES
from robotmpc.models.arms.model import RobotArm
from robotmpc.ocp.obstacles import ObstacleConstraint
from robotmpc.reports.arm_obstacles import RunObstacles, loop_obstacles, plan_obstacles
from robotmpc.reports.files import write_json_atomic

__all__ = [
    "ARM_PARTS",
    "ArmLoop",
    "ArmRun",
    "ArmTask",
    "RestToRestRun",
    "arm_description",
    "load_scenario_arm",
    "resolve_model_path",
]

ARM_PARTS = ("open_loop", "closed_loop", "animations")
"""The parts that run for an arm (the stability part is the two-link benchmark's)."""

SKIPPED_FOR_ARMS = {
    "stability": "the terminal cost and region are designed for the two-link benchmark only",
}
"""Parts a scenario may name that do not run for an arm, and why."""


class ArmTask(BaseModel):
    """The rest-to-rest task of an arm scenario (``[task]``); positions in rad or m."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    start: tuple[float, ...] | None = Field(default=None, description="joint positions at rest")
    target: tuple[float, ...] | None = Field(default=None, description="joint positions at rest")
    tf: float = Field(default=2.0, gt=0, le=1000, description="end time in s")
    N: int = Field(default=20, ge=1, le=2000, description="intervals")
    R: float | tuple[float, ...] = Field(default=1.0, description="diagonal of the input weight")
    terminal: Literal["hard", "soft"] = "hard"
    weight: float = Field(default=1e7, ge=0, le=1e15, description="soft terminal weight")
    minimum_time: bool = Field(default=True, description="also solve the minimum-time problem")
    minimum_time_R: float = Field(default=0.0, ge=0, le=1e6, description="its input weight")


class ArmLoop(BaseModel):
    """The closed loop of an arm scenario (``[loop]``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    delta: float = Field(default=0.2, gt=0, le=1000, description="control interval in s")
    estimator: Literal["ekf", "noisy", "exact"] = "ekf"
    noise_std: float = Field(default=1e-3, ge=0, le=1e3, description="sensor noise, rad and rad/s")
    ekf_process_std: float = Field(default=0.05, ge=0, le=1e6)
    seed: int = Field(default=0, ge=0, le=2**63 - 1)
    plant_integrator: Literal["rk45", "compiled-rk4"] = "rk45"
    plant_payload_kg: float = Field(default=0.0, ge=0, le=1e4, description="unknown payload at the tip")


def resolve_model_path(model: Any, folder: Path) -> Any:
    """A relative arm file (``.urdf``, ``.xml``, ``.toml``) of a scenario file, as a path from
    the scenario's ``folder`` when it is there; anything else as it is."""
    if not isinstance(model, str) or model in ARMS:
        return model
    if not model.lower().endswith((*ARM_FILE_SUFFIXES, ".toml")) or Path(model).is_absolute():
        return model
    beside = folder / model
    try:
        found = beside.exists()
    except (OSError, ValueError):  # a name too long, a NUL byte: the loader says what is wrong
        found = False
    return str(beside) if found else model


def load_scenario_arm(spec: str) -> RobotArm:
    """The arm a scenario's ``model`` names; ConfigError ``model: ...`` otherwise."""
    from robotmpc.models.arms.loading import is_arm_spec, is_arm_toml, load_arm

    is_arm = is_arm_spec(spec) or (spec.lower().endswith(".toml") and is_arm_toml(Path(spec)))
    if not is_arm:
        raise ConfigError(
            f"model: must be an arm: a catalogue name ({', '.join(ARMS)}), a .urdf or .xml (MJCF) "
            f"file or a .toml with an [arm] table, got {spec!r} (the report's two-link benchmark "
            "is the run without `model`; its parameters are `params`)"
        )
    try:
        return load_arm(spec)
    except ConfigError as exc:
        raise ConfigError(f"model: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"model: cannot read `{spec}`: {exc.strerror or exc}") from None
    except ValueError as exc:  # a NUL byte in the name
        raise ConfigError(f"model: {spec!r} is not a valid file name: {exc}") from None


def _pose(
    value: tuple[float, ...] | None, default: tuple[float, ...] | None, arm: RobotArm, key: str
) -> tuple[float, ...]:
    """A rest pose of ``arm`` (one finite value per joint within its limits)."""
    if value is None:
        if default is None:
            raise ConfigError(
                f"{key}: the arm `{arm.name}` has no default; give one value per joint ({arm.nq})"
            )
        value = default
    if len(value) != arm.nq:
        raise ConfigError(f"{key}: needs one value per joint ({arm.nq}), got {len(value)}")
    for joint, q in zip(arm.chain.joints, value, strict=True):
        if not math.isfinite(q) or not joint.lower <= q <= joint.upper:
            raise ConfigError(
                f"{key}: joint `{joint.name}` at {q!r} {joint.unit} lies outside its limits "
                f"[{joint.lower:g}, {joint.upper:g}]"
            )
    return tuple(float(q) for q in value)


class RestToRestRun:
    """The problems of a rest-to-rest scenario, posed from its fields (``ArmRun``,
    ``robotmpc.reports.two_link_run.TwoLinkRun``): ``arm`` (the model), ``task``, ``loop``,
    the start and target states ``x0``, ``x_target`` (nx,), ``bounds``, the plant, and the
    ``obstacles`` with their path constraint (``constraints``, () without)."""

    spec: str
    arm: Any
    task: ArmTask
    loop: ArmLoop
    x0: tuple[float, ...]
    x_target: tuple[float, ...]
    obstacles: RunObstacles | None
    constraints: tuple[ObstacleConstraint, ...]

    @property
    def bounds(self) -> Any:
        """The bounds of every problem (``robotmpc.models.bounds.Bounds``)."""
        raise NotImplementedError

    def plant_model(self) -> Any:
        """The model the closed loop's plant simulates."""
        raise NotImplementedError

    @property
    def h(self) -> float:
        """The OCP interval tf / N, s."""
        return self.task.tf / self.task.N

    def _terminal(self) -> Any:
        from robotmpc.ocp.problems import ExactTerminal, SoftTerminal

        return ExactTerminal() if self.task.terminal == "hard" else SoftTerminal(self.task.weight)

    def check(self) -> None:
        """Pose every problem once (each raises ConfigError ``task: ...`` or ``loop: ...``)."""
        self.fixed_time_problem()
        self.minimum_time_problem()
        self.closed_loop_scenario()

    def fixed_time_problem(self) -> Any:
        from robotmpc.ocp.problems import FixedTimeProblem

        try:
            return FixedTimeProblem(
                model=self.arm,
                x0=self.x0,
                x_target=self.x_target,
                tf=self.task.tf,
                N=self.task.N,
                R=self.task.R,
                terminal=self._terminal(),
                bounds=self.bounds,
                constraints=self.constraints,
            )
        except ConfigError as exc:
            raise ConfigError(f"task: {exc}") from None

    def minimum_time_problem(self) -> Any:
        from robotmpc.ocp.problems import MinimumTimeProblem

        try:
            return MinimumTimeProblem(
                model=self.arm,
                x0=self.x0,
                x_target=self.x_target,
                N=self.task.N,
                R=self.task.minimum_time_R,
                bounds=self.bounds,
                tf_guess=min(max(self.task.tf, 0.1), 20.0),
                constraints=self.constraints,
            )
        except ConfigError as exc:
            raise ConfigError(f"task: {exc}") from None

    def closed_loop_scenario(self) -> Any:
        from robotmpc.control.settings import ShrinkingHorizonSettings
        from robotmpc.experiments.scenarios import ClosedLoopScenario, EstimatorKind, PlantIntegrator
        from robotmpc.ocp.problems import ExactTerminal

        terminal = self._terminal()
        loop = self.loop
        try:
            settings = ShrinkingHorizonSettings(
                model=self.arm,
                x_target=self.x_target,
                tf=self.task.tf,
                h=self.h,
                delta=loop.delta,
                R=self.task.R,
                terminal=terminal,
                fallback_weight=1e10 if isinstance(terminal, ExactTerminal) else None,
                bounds=self.bounds,
                constraints=self.constraints,
            )
            return ClosedLoopScenario(
                settings=settings,
                plant_model=self.plant_model(),
                x0=self.x0,
                estimator=EstimatorKind(loop.estimator),
                noise_std=loop.noise_std,
                ekf_process_std=loop.ekf_process_std,
                seed=loop.seed,
                plant_integrator=PlantIntegrator(loop.plant_integrator),
            )
        except ConfigError as exc:
            raise ConfigError(f"loop: {exc}") from None


@dataclass(frozen=True)
class ArmRun(RestToRestRun):
    """An arm scenario resolved: the arm, its start and target states (nx,), the problems'
    records; built (and so checked) before any work."""

    spec: str
    arm: RobotArm
    task: ArmTask
    loop: ArmLoop
    x0: tuple[float, ...]
    x_target: tuple[float, ...]
    obstacles: RunObstacles | None = None
    constraints: tuple[ObstacleConstraint, ...] = ()

    @classmethod
    def of(cls, spec: str, task: ArmTask, loop: ArmLoop, obstacles: RunObstacles | None = None) -> ArmRun:
        arm = load_scenario_arm(spec)
        start = _pose(task.start, arm.home, arm, "task.start")
        target = _pose(task.target, arm.target, arm, "task.target")
        rest = (0.0,) * arm.nq
        constraints = () if obstacles is None else (obstacles.constraint(arm),)
        run = cls(spec, arm, task, loop, start + rest, target + rest, obstacles, constraints)
        run.check()
        return run

    @property
    def bounds(self) -> Any:
        """The arm file's limits."""
        return self.arm.bounds

    def plant_model(self) -> Any:
        """The arm, carrying ``loop.plant_payload_kg`` at its tip when that is > 0."""
        payload = self.loop.plant_payload_kg
        return self.arm.with_payload(payload) if payload > 0 else self.arm


def arm_description(run: ArmRun) -> dict[str, Any]:
    """The arm and its task as a JSON-ready record (what the page describes)."""
    arm = run.arm
    chain = arm.chain
    catalogue = ARMS.get(run.spec)
    bounds = arm.bounds
    return {
        "name": arm.name,
        "spec": run.spec,
        "description": catalogue.description if catalogue is not None else "",
        "source": chain.source,
        "tip": arm.tip,
        "dof": arm.nq,
        "gravity": list(chain.gravity),
        "damping": arm.damping,
        "joints": [
            {
                "name": j.name,
                "kind": j.kind,
                "unit": j.unit,
                "effort_unit": j.effort_unit,
                "lower": _finite_or_none(j.lower),
                "upper": _finite_or_none(j.upper),
                "velocity": _finite_or_none(j.velocity),
                "effort": _finite_or_none(j.effort),
                "damping": j.damping,
            }
            for j in chain.joints
        ],
        "x_names": list(arm.x_names),
        "u_names": list(arm.u_names),
        "start": list(run.x0[: arm.nq]),
        "target": list(run.x_target[: arm.nq]),
        "start_tip": arm.frame_position(run.x0[: arm.nq]).tolist(),
        "target_tip": arm.frame_position(run.x_target[: arm.nq]).tolist(),
        "bounds": {
            "u_min": [_finite_or_none(v) for v in bounds.u_min],
            "u_max": [_finite_or_none(v) for v in bounds.u_max],
            "x_min": [_finite_or_none(v) for v in bounds.x_min],
            "x_max": [_finite_or_none(v) for v in bounds.x_max],
        },
        "task": run.task.model_dump(mode="json"),
        "loop": run.loop.model_dump(mode="json"),
        "h": run.h,
    }


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _ocp_summary(result: Any) -> dict[str, Any]:
    return {
        "status": result.status.value,
        "message": result.message,
        "success": result.success,
        "cost": result.cost,
        "tf": result.tf,
        "iterations": result.iterations,
        "solve_time_s": result.solve_time_s,
        "terminal_error": result.terminal_error.tolist(),
        "max_abs_terminal_error": float(abs(result.terminal_error).max()),
    }


def _loop_summary(result: Any, build_time_s: float) -> dict[str, Any]:
    record = result.to_dict()
    keep = ("terminal_error", "x_final", "energy", "steps", "failures", "plant_ok", "solve_time_s")
    summary = {key: record[key] for key in keep}
    summary["max_abs_terminal_error"] = float(abs(result.terminal_error).max())
    summary["plant_message"] = result.plant_message
    summary["build_time_s"] = build_time_s
    return summary


def _record(t: Any, x: Any, u: Any, label: str) -> dict[str, Any]:
    return {
        "label": label,
        "t": [float(v) for v in t],
        "x": [[float(v) for v in row] for row in x],
        "u": [[float(v) for v in row] for row in u],
    }


Claim = Callable[[Path], object]


def _save(figure: Any, path: Path, claim: Claim) -> None:
    from robotmpc.reports.figures import save_figure

    claim(path)
    save_figure(figure, path)


def _plan_summary(run: RestToRestRun, result: Any, figure: Path, claim: Claim) -> dict[str, Any]:
    """A plan's record; with obstacles their ``obstacles`` record (MuJoCo's replay into ``figure``)."""
    summary = _ocp_summary(result)
    if run.obstacles is not None:
        summary["obstacles"] = plan_obstacles(
            run.arm, run.obstacles, run.constraints[0], result, figure, claim
        )
    return summary


def _retry(say: Callable[[str], None]) -> Callable[[Any], None]:
    """What ``solve_past_obstacles`` says when the solve from the default guess fails."""

    def retry(failed: Any) -> None:
        say(f"    ended {failed.status.value}: solving again from the optimum without the obstacles")

    return retry


def _solve(problem: Any, say: Callable[[str], None], plan: Any = None) -> Any:
    """The problem solved from ``plan`` (a converged solution of the same transfer; default
    the straight line); with obstacles from the optimum without them when that fails
    (``solve_from_plan``, ``solve_past_obstacles``)."""
    from robotmpc.ocp.obstacles import solve_from_plan
    from robotmpc.ocp.solver import OcpSolver

    return solve_from_plan(OcpSolver(problem), plan, on_retry=_retry(say))


def run_open_loop(
    run: RestToRestRun, out: Path, claim: Claim, trajectories: dict[str, Any], say: Callable[[str], None]
) -> None:
    """Solve the fixed-time (and minimum-time) problems; store their records, figures and
    trajectories (``trajectories`` is updated and written)."""
    from robotmpc.reports.figures import plot_trajectories

    task, name = run.task, run.arm.name
    problem = run.fixed_time_problem()
    say(f"  fixed end time tf = {task.tf:g} s, N = {task.N}")
    optimum = _solve(problem, say)
    figures = out / "figures"
    records: dict[str, Any] = {
        "fixed_time": _plan_summary(run, optimum, figures / "arm_open_loop_mujoco.png", claim)
    }
    title = f"{name}: rest to rest in tf = {task.tf:g} s, N = {task.N}, min ∫u'Ru dt"
    figure = plot_trajectories(
        [optimum], bounds=problem.bounds, x_target=problem.x_target, title=title, constraints=run.constraints
    )
    _save(figure, figures / "arm_open_loop.png", claim)
    trajectories["open_loop_optimum"] = _record(
        optimum.t, optimum.x, optimum.u, f"{name}, open-loop optimum, tf = {task.tf:g} s"
    )
    if task.minimum_time:
        records["minimum_time"] = _minimum_time(run, optimum, out, claim, trajectories, say)
    write_json_atomic(_claimed(out / "data" / "arm_open_loop.json", claim), records)
    write_json_atomic(_claimed(out / "data" / "trajectories.json", claim), trajectories)


def _minimum_time(
    run: RestToRestRun,
    optimum: Any,
    out: Path,
    claim: Claim,
    trajectories: dict[str, Any],
    say: Callable[[str], None],
) -> dict[str, Any]:
    """The minimum-time problem (with obstacles from the fixed-time ``optimum``, which keeps
    them: from the straight line or the free optimum IPOPT finds far slower local optima);
    its record, figure and trajectory."""
    from robotmpc.reports.figures import plot_trajectories

    task, name = run.task, run.arm.name
    problem = run.minimum_time_problem()
    say(f"  minimum time, N = {task.N}" + (" (from the fixed-time plan)" if run.constraints else ""))
    fastest = _solve(problem, say, optimum if run.constraints else None)
    figure = plot_trajectories(
        [fastest],
        bounds=problem.bounds,
        x_target=problem.x_target,
        title=f"{name}: minimum time {fastest.tf:.3f} s, N = {task.N}",
        constraints=run.constraints,
    )
    _save(figure, out / "figures" / "arm_minimum_time.png", claim)
    trajectories["minimum_time"] = _record(
        fastest.t, fastest.x, fastest.u, f"{name}, minimum time, tf = {fastest.tf:.3f} s"
    )
    return _plan_summary(run, fastest, out / "figures" / "arm_minimum_time_mujoco.png", claim)


def run_closed_loop(
    run: RestToRestRun, out: Path, claim: Claim, trajectories: dict[str, Any], say: Callable[[str], None]
) -> None:
    """One shrinking-horizon closed loop; its record, figure and trajectory."""
    from robotmpc.control.shrinking import ShrinkingHorizonMpc
    from robotmpc.experiments.scenarios import run_scenario
    from robotmpc.reports.figures import plot_closed_loop

    scenario = run.closed_loop_scenario()
    loop, name = run.loop, run.arm.name
    controller = ShrinkingHorizonMpc(scenario.settings)
    controller.prebuild()
    if run.constraints:  # the first step from a plan around the obstacles, not the straight line
        say("  its first step prepared past the obstacles")
        controller.prepare_past_obstacles(scenario.x0, on_retry=_retry(say))
    say(f"  shrinking-horizon NMPC, delta = {loop.delta:g} s, estimator {loop.estimator}")
    result = run_scenario(scenario, controller)
    summary = _loop_summary(result, controller.build_time_s)
    if run.obstacles is not None:
        figure = out / "figures" / "arm_closed_loop_mujoco.png"
        summary["obstacles"] = loop_obstacles(run.arm, run.obstacles, result, figure, claim)
    write_json_atomic(_claimed(out / "data" / "arm_closed_loop.json", claim), summary)
    payload = f", plant +{loop.plant_payload_kg:g} kg at the tip" if loop.plant_payload_kg > 0 else ""
    _save(
        plot_closed_loop(
            result, title=f"{name}: closed loop, delta = {loop.delta:g} s, {loop.estimator}{payload}"
        ),
        out / "figures" / "arm_closed_loop.png",
        claim,
    )
    trajectories["closed_loop"] = _record(
        result.t_dense, result.x_dense, result.u, f"{name}, closed loop, delta = {loop.delta:g} s"
    )
    write_json_atomic(_claimed(out / "data" / "trajectories.json", claim), trajectories)


def write_arm_animations(
    run: RestToRestRun, trajectories: dict[str, Any], out: Path, claim: Claim
) -> list[Path]:
    """GIFs of the stored motions into ``out/animations``: a real arm in 3D, a planar arm
    (the two-link arm of a scenario's parameters) in its plane with its own link lengths;
    the run's obstacles drawn in each."""
    from robotmpc.reports.animation import animate_arm, animate_arm_3d

    obstacles = None if run.obstacles is None else run.obstacles.obstacles
    written = []
    for key, record in trajectories.items():
        path = out / "animations" / f"{key}.gif"
        claim(path)
        t, x, label = record["t"], record["x"], record["label"]
        if isinstance(run.arm, RobotArm):
            animate_arm_3d(t, x, path, arm=run.arm, title=label, target=run.x_target, obstacles=obstacles)
        else:
            animate_arm(t, x, path, model=run.arm, title=label, target=run.x_target, obstacles=obstacles)
        written.append(path)
    return written


def _claimed(path: Path, claim: Claim) -> Path:
    claim(path)
    return path
