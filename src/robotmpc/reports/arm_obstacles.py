"""Obstacles in ``robotmpc run``: a scenario's obstacles as the path constraint of every problem
of an arm or two-link run, and what its report states about them.

Scenario keys (top level; the names and defaults of the study files and the command line)::

    obstacles = "obstacles.toml"   # [[obstacles]] tables, relative to the scenario file
    obstacle_margin = 0.01         # m, every link keeps it from every obstacle (DEFAULT_MARGIN)
    obstacle_points = 1            # points inside each interval checked too (DEFAULT_POINTS)
    link_radius = 0.05             # m, the links' capsules where the URDF has none (DEFAULT_RADIUS)

Every plan's record: the smallest distance at its nodes (``clearance``) and MuJoCo's along its
replay (``replay_plan``: MuJoCo steps the arm from each node under the plan's torque), with a
figure of the arm at that closest approach; the closed loop's: at the nodes of its plans'
applied parts, along the plant's dense motion, and MuJoCo's on that motion. Distances in m.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robotmpc.control.mujoco_replay import MujocoScene, mujoco_missing, replay_plan
from robotmpc.errors import ConfigError
from robotmpc.models.base import Model
from robotmpc.models.geometry import Obstacles, read_obstacles
from robotmpc.ocp.obstacles import (
    DEFAULT_MARGIN,
    DEFAULT_POINTS,
    DEFAULT_RADIUS,
    ObstacleConstraint,
    clearance,
    collision_model,
    obstacle_constraint,
)
from robotmpc.ocp.results import OcpResult

__all__ = ["MUJOCO_SAMPLES", "RunObstacles", "loop_obstacles", "plan_obstacles"]

MUJOCO_SAMPLES = 10
"""Samples per interval of a plan's MuJoCo replay."""

Claim = Callable[[Path], object]


@dataclass(frozen=True)
class RunObstacles:
    """A run's obstacles (read from ``path``) and how they become the problems' path
    constraint: ``margin`` m, ``points`` inside each interval, links' capsules of ``radius`` m."""

    path: str
    obstacles: Obstacles
    margin: float = DEFAULT_MARGIN
    points: int = DEFAULT_POINTS
    radius: float = DEFAULT_RADIUS

    @classmethod
    def read(
        cls, path: str, *, margin: float | None, points: int | None, radius: float | None
    ) -> RunObstacles:
        """The file's obstacles (ConfigError ``obstacles: ...`` when it cannot be read); None
        options take the defaults."""
        try:
            obstacles = read_obstacles(path)
        except ConfigError as exc:
            raise ConfigError(f"obstacles: {exc}") from None
        return cls(
            path,
            obstacles,
            DEFAULT_MARGIN if margin is None else margin,
            DEFAULT_POINTS if points is None else points,
            DEFAULT_RADIUS if radius is None else radius,
        )

    def constraint(self, model: Model) -> ObstacleConstraint:
        """The path constraint on ``model``'s links (ConfigError ``obstacles: ...`` for a model
        without geometry, or when no pair is left to check)."""
        try:
            return obstacle_constraint(
                model, self.obstacles, margin=self.margin, intermediate=self.points, radius=self.radius
            )
        except ConfigError as exc:
            raise ConfigError(f"obstacles: {exc}") from None

    def record(self) -> dict[str, Any]:
        """What the page states: the file, each obstacle's name and type, the options."""
        return {
            "file": Path(self.path).name,
            "obstacles": [
                {"name": name, "type": type(o).__name__.lower(), "moving": o.motion is not None}
                for name, o in zip(self.obstacles.names, self.obstacles, strict=True)
            ],
            "margin": self.margin,
            "points": self.points,
            "link_radius": self.radius,
        }


def _save(figure: Any, path: Path, claim: Claim) -> None:
    from robotmpc.reports.figures import save_figure

    claim(path)
    save_figure(figure, path)


def _snapshot(
    run_obstacles: RunObstacles,
    arm: Any,
    motion: tuple[Any, Any],
    nearest: tuple[Any, Any],
    at: float,
    title: str,
) -> Any:
    from robotmpc.reports.animation import obstacle_snapshot

    return obstacle_snapshot(
        *motion,
        arm,
        run_obstacles.obstacles,
        at=at,
        nearest=nearest,
        margin=run_obstacles.margin,
        title=title,
    )


def plan_obstacles(
    model: Model,
    run_obstacles: RunObstacles,
    constraint: ObstacleConstraint,
    result: OcpResult,
    figure: Path,
    claim: Claim,
) -> dict[str, Any]:
    """A plan's record: ``nodes`` the closest at its nodes; ``mujoco`` MuJoCo's replay from
    every node (``skipped`` without the package or a converged plan), whose closest approach
    is drawn into ``figure``."""
    record: dict[str, Any] = {"nodes": clearance(constraint, result.t, result.x).to_dict()}
    skipped = mujoco_missing() or (None if result.success else {"skipped": "the plan did not converge"})
    if skipped is not None:
        return {**record, "mujoco": skipped}
    collision = collision_model(model, radius=run_obstacles.radius)
    replay = replay_plan(
        model,
        collision,
        run_obstacles.obstacles,
        result.t,
        result.x,
        result.u,
        samples_per_interval=MUJOCO_SAMPLES,
    )
    near = replay.clearance
    title = f"closest {near.min_distance * 1e3:.1f} mm in MuJoCo's replay ({near.pair})"
    _save(
        _snapshot(
            run_obstacles, collision.arm, (result.t, result.x), (replay.t, replay.nearest), near.t, title
        ),
        figure,
        claim,
    )
    return {**record, "mujoco": replay.to_dict()}


def loop_obstacles(
    model: Model, run_obstacles: RunObstacles, result: Any, figure: Path, claim: Claim
) -> dict[str, Any]:
    """A closed loop's record: ``nodes`` the closest at its plans' applied nodes and ``motion``
    along the plant's dense motion (the clearance panel's series), ``mujoco`` MuJoCo's on that
    motion, drawn into ``figure``."""
    from robotmpc.reports.figures import loop_clearance

    settings = result.settings
    dense = (result.t_dense, result.x_dense)
    series = loop_clearance(settings.constraints, result.plans, settings.intervals_per_step, dense)
    motion = [s for s in series if s.dense]
    nodes = [s for s in series if not s.dense]
    record: dict[str, Any] = {
        "motion": motion[0].profile.closest().to_dict() if motion else None,
        "nodes": nodes[0].profile.closest().to_dict() if nodes else None,
    }
    missing = mujoco_missing()
    if missing is not None:
        return {**record, "mujoco": missing}
    collision = collision_model(model, radius=run_obstacles.radius)
    scene = MujocoScene(collision, run_obstacles.obstacles)
    near = scene.replay(*dense)
    nearest = np.min(scene.table(np.asarray(dense[0]), np.asarray(dense[1])), axis=1)
    title = f"closest {near.min_distance * 1e3:.1f} mm in MuJoCo, the plant's motion ({near.pair})"
    _save(_snapshot(run_obstacles, collision.arm, dense, (dense[0], nearest), near.t, title), figure, claim)
    return {**record, "mujoco": near.to_dict()}
