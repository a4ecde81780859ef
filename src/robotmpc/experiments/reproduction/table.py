"""Comparison rows: the report's value beside robotmpc's, with the difference."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from robotmpc._format import error_text, number, readable, relative_percent

__all__ = ["ComparisonRow", "format_table", "is_error_quantity", "row_cells"]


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


def is_error_quantity(quantity: str) -> bool:
    """A quantity that reads as an error (``exact``, ``below 1e-12``) and has no relative
    difference: its reference may be a few thousandths, or zero."""
    return "error" in quantity or "deviation" in quantity


def row_cells(row: ComparisonRow) -> tuple[str, str, str, str]:
    """The row's report, robotmpc, difference and relative difference as text for reading,
    as the report page states them."""
    value = error_text if is_error_quantity(row.quantity) else number
    relative = "-" if is_error_quantity(row.quantity) else relative_percent(row.robotmpc, row.report)
    return value(row.report), value(row.robotmpc), number(row.difference), relative


def format_table(rows: Sequence[ComparisonRow]) -> str:
    """A plain-text table: experiment, quantity, report, robotmpc, difference, relative
    difference, note; numbers in the formats of ``robotmpc._format`` (``to_dict`` keeps them
    in full precision)."""
    header = ("experiment", "quantity", "report", "robotmpc", "difference", "rel.", "note")
    body = [
        (
            readable(row.experiment),
            f"{row.quantity} [{row.unit}]" if row.unit else row.quantity,
            *row_cells(row),
            readable(row.note),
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
