"""Reproductions of the report's experiments, side by side with its numbers."""

from robotmpc.experiments.reproduction.closed_loop import ClosedLoopReproduction, reproduce_closed_loop
from robotmpc.experiments.reproduction.open_loop import OpenLoopReproduction, reproduce_open_loop
from robotmpc.experiments.reproduction.table import ComparisonRow, format_table

__all__ = [
    "ClosedLoopReproduction",
    "ComparisonRow",
    "OpenLoopReproduction",
    "format_table",
    "reproduce_closed_loop",
    "reproduce_open_loop",
]
