"""Comparison rows: the report's value beside robotmpc's, with the difference."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["ComparisonRow", "format_table"]


@dataclass(frozen=True)
class ComparisonRow:
    """One line of a reproduction table.

    ``report`` is None where the report gives no number (robotmpc goes beyond it).
    """

    experiment: str
    quantity: str
    robotmpc: float
    report: float | None = None
    unit: str = ""
    note: str = ""

    @property
    def difference(self) -> float | None:
        """robotmpc - report, in the row's unit."""
        return None if self.report is None else self.robotmpc - self.report

    @property
    def relative_difference(self) -> float | None:
        """(robotmpc - report) / |report|, or None."""
        if self.report is None or self.report == 0:
            return None
        return (self.robotmpc - self.report) / abs(self.report)

    def to_dict(self) -> dict[str, Any]:
        return {
            "experiment": self.experiment,
            "quantity": self.quantity,
            "unit": self.unit,
            "report": self.report,
            "robotmpc": self.robotmpc,
            "difference": self.difference,
            "relative_difference": self.relative_difference,
            "note": self.note,
        }


def _number(value: float | None) -> str:
    if value is None:
        return "-"
    if value == 0 or (math.isfinite(value) and 1e-3 <= abs(value) < 1e5):
        return f"{value:.5g}"
    return f"{value:.4e}"


def _relative(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:+.2f}%"


def format_table(rows: Sequence[ComparisonRow]) -> str:
    """A plain-text table: experiment, quantity, report, robotmpc, difference, note."""
    header = ("experiment", "quantity", "report", "robotmpc", "difference", "rel.", "note")
    body = [
        (
            row.experiment,
            f"{row.quantity} [{row.unit}]" if row.unit else row.quantity,
            _number(row.report),
            _number(row.robotmpc),
            _number(row.difference),
            _relative(row.relative_difference),
            row.note,
        )
        for row in rows
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header) - 1)]
    lines = []
    for line in [header, *body]:
        cells = [cell.ljust(width) for cell, width in zip(line[:-1], widths, strict=True)]
        lines.append("  ".join(cells) + "  " + line[-1])
        if line is header:
            lines.append("  ".join("-" * width for width in widths) + "  " + "-" * 4)
    return "\n".join(line.rstrip() for line in lines)
