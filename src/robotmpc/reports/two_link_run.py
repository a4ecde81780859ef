"""``robotmpc run`` on a two-link arm of the user's: its parameters, start and target.

A scenario without ``model`` whose arm or task is not the report's (``params`` other than
``benchmark``, or a ``[task]`` or ``[loop]`` table) is a problem of its own: the report's
reproduction (its guesses, guiding constraints and sweeps are made for the report's motion,
its Table 3 for the report's arms) does not apply, and none of the report's values are
compared. It runs, for that arm and task:

- ``open_loop``: the fixed-end-time problem min integral u'Ru dt from the start to the target
  and, unless switched off, the minimum-time problem, with the task's bounds;
- ``closed_loop``: one shrinking-horizon NMPC run to the same end time on the simulated arm
  (``[loop]``, as for a real arm: ``robotmpc.reports.arm_run.ArmLoop``);
- ``stability``: the terminal cost and region after Chen and Allgower at its target, the
  receding-horizon loop from its start and the region-of-attraction map;
- ``animations``: GIFs of the motions in the arm's plane with its link lengths (nominal 1 m
  links when its parameters do not fix them).

TOML form (every key optional; the defaults are the report's task)::

    params = "myarm.toml"     # a [physical] table or the eight parameters
    [task]
    start = [-1.0, 0.5]       # joint angles at rest, rad (default the report's -5, -4)
    target = [1.2, 0.3]       # (default the report's pi/2, 0)
    tf = 3.0                  # s
    N = 30
    R = 10.0                  # one value or one per joint
    u_max = 1000.0            # N m, one value or one per joint
    dq_max = 4.71238898       # rad/s, one value or one per joint
    [loop]
    delta = 0.2

A physical arm (a ``[physical]`` table) takes obstacles in its plane, as an arm does
(``obstacles = "FILE.toml"``; ``robotmpc.reports.arm_obstacles``); the eight parameters do
not fix the links' lengths and are refused with them.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field

from robotmpc.errors import ConfigError
from robotmpc.models.bounds import Bounds
from robotmpc.models.two_link import REPORT_BOUNDS, ArmParameters, TwoLinkArm, arm_model
from robotmpc.ocp.obstacles import ObstacleConstraint
from robotmpc.reports.arm_obstacles import RunObstacles
from robotmpc.reports.arm_run import ArmLoop, ArmTask, RestToRestRun

__all__ = ["TwoLinkRun", "TwoLinkTask", "problem_record", "report_problem", "two_link_description"]


class TwoLinkTask(ArmTask):
    """The ``[task]`` of a two-link scenario: an arm task whose defaults are the report's
    (tf = 3 s, N = 30, R = 10, |u| <= 1000 N m, |dq| <= 3 pi / 2 rad/s, start and target the
    report's), with the bounds ``u_max`` (N m) and ``dq_max`` (rad/s), one value or one per joint."""

    tf: float = Field(default=3.0, gt=0, le=1000, description="end time in s")
    N: int = Field(default=30, ge=1, le=2000, description="intervals")
    R: float | tuple[float, ...] = Field(default=10.0, description="diagonal of the input weight")
    u_max: float | tuple[float, ...] | None = Field(default=None, description="|u_i| bound, N m")
    dq_max: float | tuple[float, ...] | None = Field(default=None, description="|dq_i| bound, rad/s")


def _angles(
    value: tuple[float, ...] | None, default: tuple[float, ...], nq: int, key: str
) -> tuple[float, ...]:
    """A rest state (nx,) from joint angles ``value`` (nq,), or ``default`` (nx,)."""
    if value is None:
        return tuple(float(v) for v in default)
    if len(value) != nq:
        raise ConfigError(f"task.{key}: needs one angle per joint ({nq}, rad), got {len(value)}")
    for q in value:
        if not math.isfinite(q) or abs(q) > 1e3:
            raise ConfigError(
                f"task.{key}: angles must be finite and at most 1000 rad in magnitude, got {q!r}"
            )
    return tuple(float(q) for q in value) + (0.0,) * nq


def _physical_table(spec: str) -> dict[str, float] | None:
    """The ``[physical]`` table of a parameter file (None for a named set or the eight parameters)."""
    if not spec.endswith(".toml"):
        return None
    try:
        data = tomllib.loads(Path(spec).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None  # ArmParameters.named has said what is wrong, or read it already
    table = data.get("physical")
    return {str(k): float(v) for k, v in table.items()} if isinstance(table, dict) else None


@dataclass(frozen=True)
class TwoLinkRun(RestToRestRun):
    """A two-link scenario resolved: the arm of ``params``, the task's start and target
    states (nx,) and bounds, the loop; built (and so checked) before any work."""

    spec: str
    arm: TwoLinkArm
    task: TwoLinkTask
    loop: ArmLoop
    x0: tuple[float, ...]
    x_target: tuple[float, ...]
    task_bounds: Bounds
    physical: dict[str, float] | None = None
    obstacles: RunObstacles | None = None
    constraints: tuple[ObstacleConstraint, ...] = ()

    @classmethod
    def of(
        cls, spec: str, task: ArmTask | None, loop: ArmLoop | None, obstacles: RunObstacles | None = None
    ) -> TwoLinkRun:
        try:
            params = ArmParameters.named(spec)
        except OSError as exc:
            raise ConfigError(f"params: cannot read `{spec}`: {exc.strerror or exc}") from None
        except ConfigError as exc:
            raise ConfigError(f"params: {exc}") from None
        arm = arm_model(params)
        resolved = (
            task if isinstance(task, TwoLinkTask) else TwoLinkTask(**(task.model_dump() if task else {}))
        )
        loop = loop or ArmLoop()
        nq = arm.nq
        try:
            bounds = REPORT_BOUNDS.with_limits(u_max=resolved.u_max, dq_max=resolved.dq_max, nq=nq)
        except ConfigError as exc:
            raise ConfigError(f"task: {exc}") from None
        start = _angles(resolved.start, arm.default_start or (), nq, "start")
        target = _angles(resolved.target, arm.default_target or (), nq, "target")
        physical = _physical_table(spec)
        if loop.plant_payload_kg > 0 and physical is None:
            raise ConfigError(
                "loop.plant_payload_kg: a payload needs the arm's masses and lengths (a parameter file "
                f"with a [physical] table); `{spec}` gives the eight parameters only"
            )
        constraints = () if obstacles is None else (obstacles.constraint(arm),)
        run = cls(spec, arm, resolved, loop, start, target, bounds, physical, obstacles, constraints)
        run.check()
        return run

    @property
    def bounds(self) -> Bounds:
        """The task's bounds: |u_i| <= u_max, |dq_i| <= dq_max, angles free."""
        return self.task_bounds

    def plant_model(self) -> TwoLinkArm:
        """The arm, with ``loop.plant_payload_kg`` added to its tip mass m3 when that is > 0."""
        payload = self.loop.plant_payload_kg
        if payload <= 0 or self.physical is None:
            return self.arm
        table = {**self.physical, "m3": self.physical.get("m3", 0.0) + payload}
        return arm_model(ArmParameters.from_physical(**table, name=f"{self.arm.name}+{payload:g}kg"))


def _finite_or_none(values: Any) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


def problem_record(
    arm: TwoLinkArm,
    *,
    spec: str,
    x0: Any,
    x_target: Any,
    tf: float,
    N: int,
    R: Any,
    bounds: Bounds,
    terminal: str = "hard",
    weight: float | None = None,
    physical: dict[str, float] | None = None,
) -> dict[str, Any]:
    """A two-link problem as a JSON-ready record (what a page states): the arm's parameters
    (the eight of the model, the ``[physical]`` table when known, link lengths in m or None),
    names and units, start and target states (nx,), tf (s), N, h (s), R (nu,), the bounds
    (None for no bound), the terminal condition, and the tip at the start and the target (m,
    drawn with nominal 1 m links when the lengths are not known)."""
    params = arm.params
    nu = arm.nu
    weights = [float(R)] * nu if isinstance(R, (int, float)) else [float(v) for v in R]
    return {
        "params": {
            "name": params.name,
            "spec": spec,
            "values": params.as_dict(),
            "physical": physical,
            "lengths": list(params.lengths) if params.lengths is not None else None,
            "passive": params.is_passive,
            "rigid_body": params.is_rigid_body,
        },
        "x_names": list(arm.x_names),
        "x_units": list(arm.x_units),
        "u_names": list(arm.u_names),
        "u_units": list(arm.u_units),
        "start": [float(v) for v in x0],
        "target": [float(v) for v in x_target],
        "start_tip": arm.link_points(x0)[-1].tolist(),
        "target_tip": arm.link_points(x_target)[-1].tolist(),
        "tf": float(tf),
        "N": int(N),
        "h": float(tf) / int(N),
        "R": weights,
        "terminal": terminal,
        "weight": weight,
        "bounds": {
            "u_min": _finite_or_none(bounds.u_min),
            "u_max": _finite_or_none(bounds.u_max),
            "x_min": _finite_or_none(bounds.x_min),
            "x_max": _finite_or_none(bounds.x_max),
        },
    }


def two_link_description(run: TwoLinkRun) -> dict[str, Any]:
    """The arm and its task as a JSON-ready record (``problem_record`` with the task and the
    loop as the scenario set them)."""
    task = run.task
    record = problem_record(
        run.arm,
        spec=run.spec,
        x0=run.x0,
        x_target=run.x_target,
        tf=task.tf,
        N=task.N,
        R=task.R,
        bounds=run.bounds,
        terminal=task.terminal,
        weight=task.weight if task.terminal == "soft" else None,
        physical=run.physical,
    )
    record["task"] = task.model_dump(mode="json")
    record["loop"] = run.loop.model_dump(mode="json")
    return record


def report_problem(params: str) -> dict[str, Any]:
    """The report's fixed-end-time problem with the parameters ``params`` as a record
    (``problem_record``), and the mismatched controller model of
    its section 3 (``mismatched``: the eight parameters)."""
    from robotmpc.ocp.problems import FixedTimeProblem

    model = arm_model(ArmParameters.named(params))
    problem = FixedTimeProblem(model=model)
    record = problem_record(
        model,
        spec=params,
        x0=problem.x0,
        x_target=problem.x_target,
        tf=problem.tf,
        N=problem.N,
        R=problem.R,
        bounds=problem.bounds,
        physical=_physical_table(params),
    )
    record["mismatched"] = ArmParameters.mismatched().as_dict()
    return record
