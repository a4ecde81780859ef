"""Reproductions of the report's experiments, side by side with its numbers."""

from robotmpc.reproduction.open_loop import OpenLoopReproduction, reproduce_open_loop
from robotmpc.reproduction.table import ComparisonRow, format_table

__all__ = ["ComparisonRow", "OpenLoopReproduction", "format_table", "reproduce_open_loop"]
