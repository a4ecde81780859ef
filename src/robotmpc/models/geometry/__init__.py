"""Geometry for collision avoidance: obstacles, the arm's link shapes, signed distances.

- ``shapes``: ``Sphere``, ``Capsule``, ``Box``, ``HalfSpace`` (fixed, or moving by a
  ``Motion``);
- ``obstacles``: ``Obstacles`` (named) and ``read_obstacles`` (a TOML file of
  ``[[obstacles]]`` tables);
- ``distances``: signed distances between placed primitives as CasADi expressions;
- ``links``: ``ArmCollisionModel`` (the arm's links as spheres and capsules, the pairs to
  check) and ``distance_function`` ((q, t) -> d, one row per pair).

See ``docs/obstacles.md``.
"""

from robotmpc.models.geometry.links import (
    DEFAULT_RADIUS,
    ArmCollisionModel,
    Distances,
    LinkShape,
    Pair,
    distance_function,
)
from robotmpc.models.geometry.obstacles import Obstacles, obstacle_from_table, read_obstacles
from robotmpc.models.geometry.shapes import Box, Capsule, HalfSpace, Motion, Obstacle, Sphere

__all__ = [
    "DEFAULT_RADIUS",
    "ArmCollisionModel",
    "Box",
    "Capsule",
    "Distances",
    "HalfSpace",
    "LinkShape",
    "Motion",
    "Obstacle",
    "Obstacles",
    "Pair",
    "Sphere",
    "distance_function",
    "obstacle_from_table",
    "read_obstacles",
]
