"""Result records as short text and as tables in files, for a user's own tools.

The result classes (``OcpResult``, ``ClosedLoopResult``, ``RecedingHorizonResult``) hand this
module named columns; it knows nothing of models or solvers.

Text: ``number`` formats a figure for reading, ``error_number`` an error (``exact`` for 0,
``below 1e-12`` for round-off): the formats of ``robotmpc._format`` (``error_number`` is its
``error_text``), so summaries read as the terminal tables and the pages do. ``record_repr``
is the one line of a ``repr``, ``text_table`` an aligned table.

Files: one row per time sample, one ``Column`` each; a column's header is its name with the
unit in brackets (``q1 [rad]``, ``t [s]``, ``status``). ``write_csv`` writes them as CSV
(floats in full precision, ``nan`` where a value does not exist, an empty cell where a
sample-only value such as a solve status does not); ``write_parquet`` as Parquet with the
same column names, each field's metadata holding ``name``, ``unit`` and ``description``, and
the schema's metadata ``robotmpc`` a JSON object of the record's scalars (NaN as null).
Both write atomically (``robotmpc._files``): a finished file appears at once or not at all.
A path that cannot be a file of that kind (a folder, the wrong suffix, under a file) is a
``ConfigError`` (``check_output_file`` checks one before any work); a failed write an
``OutputError``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from robotmpc._files import atomic_write, atomic_write_text
from robotmpc._format import BELOW_TINY, EXACT, TINY, number
from robotmpc._format import error_text as error_number
from robotmpc.errors import ConfigError, OutputError

__all__ = [
    "CSV_SUFFIXES",
    "PARQUET_SUFFIXES",
    "TINY",
    "Column",
    "check_output_file",
    "error_number",
    "number",
    "output_file",
    "padded",
    "record_repr",
    "sample_rows",
    "shape",
    "text_table",
    "unique_headers",
    "write_csv",
    "write_parquet",
]

CSV_SUFFIXES = (".csv",)
PARQUET_SUFFIXES = (".parquet", ".pq")

Kind = Literal["float", "int", "bool", "str"]


# -- text --------------------------------------------------------------------------------------


def shape(array: Any) -> str:
    """An array's shape as ``(31, 4)``."""
    return str(tuple(int(n) for n in np.shape(array)))


def record_repr(type_name: str, items: Sequence[str]) -> str:
    """``Type(item, item, ...)``: the one line of a result's ``repr``."""
    return f"{type_name}({', '.join(items)})"


def text_table(header: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "  ") -> str:
    """An aligned plain-text table: text columns left-aligned, every other one right-aligned."""
    cells = [list(header), *(list(row) for row in rows)]
    widths = [max(len(row[j]) for row in cells) for j in range(len(header))]
    numeric = [
        all(_looks_numeric(row[j]) for row in cells[1:]) and len(cells) > 1 for j in range(len(header))
    ]
    lines = []
    for row in cells:
        parts = [
            cell.rjust(width) if is_number else cell.ljust(width)
            for cell, width, is_number in zip(row, widths, numeric, strict=True)
        ]
        lines.append(indent + "  ".join(parts).rstrip())
    return "\n".join(lines)


def _looks_numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return text in ("-", "", EXACT, BELOW_TINY)
    return True


# -- columns -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Column:
    """One column of a table: ``values`` has one entry per row (NaN, or None for a non-float
    kind, where the row has no value); ``unit`` may be empty (dimensionless or unknown)."""

    name: str
    unit: str
    values: Sequence[Any] | NDArray[Any]
    kind: Kind = "float"
    description: str = ""

    @property
    def header(self) -> str:
        """``name [unit]``, or ``name`` without a unit."""
        return f"{self.name} [{self.unit}]" if self.unit else self.name


def padded(values: NDArray[Any], rows: int) -> NDArray[np.float64]:
    """A 1-D float array of ``rows`` entries: ``values``, then NaN (cut when longer)."""
    out = np.full(rows, math.nan)
    data = np.asarray(values, dtype=float).ravel()[:rows]
    out[: data.shape[0]] = data
    return out


def sample_rows(
    t_samples: NDArray[np.float64], h: float, rows: int, values: Sequence[Any], kind: Kind = "float"
) -> list[Any] | NDArray[np.float64]:
    """Per-sample values spread on the grid of step ``h``: sample k at row round(t_k / h), NaN
    (None for a non-float kind) on every other row; samples beyond the grid are dropped."""
    placed: list[Any] = [None] * rows
    for t_k, value in zip(np.asarray(t_samples, dtype=float), values, strict=False):
        row = round(float(t_k) / h)
        if 0 <= row < rows:
            placed[row] = value
    if kind == "float":
        return np.array([math.nan if v is None else float(v) for v in placed])
    return placed


def unique_headers(columns: Sequence[Column]) -> list[str]:
    """The columns' headers, a repeated one made unique by a suffix ``_2``, ``_3``, ..."""
    seen: set[str] = set()
    headers = []
    for column in columns:
        header, count = column.header, 1
        while header in seen:
            count += 1
            header = f"{column.header}_{count}"
        seen.add(header)
        headers.append(header)
    return headers


# -- files -------------------------------------------------------------------------------------


def check_output_file(path: str | os.PathLike[str], suffixes: Sequence[str], what: str) -> Path:
    """``path`` as a file to write ``what`` into, checked without touching the disk beyond
    looking: ``ConfigError`` when it cannot be one (not a path, a NUL byte, not ending in one
    of ``suffixes``, an existing folder, under a file). For a command line to refuse a bad
    ``--csv FILE`` before any solve."""
    if not isinstance(path, (str, os.PathLike)) or isinstance(path, bytes):
        raise ConfigError(f"`path` must be a file name (str or Path), got {type(path).__name__}")
    target = Path(path)
    allowed = " or ".join(suffixes)
    if "\0" in str(target) or not target.name:
        raise ConfigError(f"`path` {str(target)!r} is not a valid file name")
    if target.suffix.lower() not in suffixes:
        raise ConfigError(f"`path` for {what} must end in {allowed}, got {str(target)!r}")
    try:
        if target.is_dir():
            raise ConfigError(f"`path` {str(target)!r} is a folder; give a file name ending in {allowed}")
        existing = target.parent
        while not existing.exists() and existing != existing.parent:
            existing = existing.parent
        if not existing.is_dir():
            raise ConfigError(f"`path` {str(target)!r} lies under `{existing}`, which is a file")
    except OSError as exc:  # a name too long, a symlink loop
        raise ConfigError(f"`path` {str(target)!r}: {exc.strerror or exc}") from None
    return target


def output_file(path: str | os.PathLike[str], suffixes: Sequence[str], what: str) -> Path:
    """``check_output_file``, then its folder made (``OutputError`` when that fails)."""
    target = check_output_file(path, suffixes, what)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot write {what} to {str(target)!r}: {exc.strerror or exc}") from None
    return target


def _cell(value: Any, kind: Kind) -> str:
    if value is None:
        return "" if kind != "float" else "nan"
    if kind == "float":
        return repr(float(value))
    if kind == "int":
        return str(int(value))
    if kind == "bool":
        return str(bool(value))
    return str(value)


def _rows(columns: Sequence[Column]) -> int:
    lengths = {len(column.values) for column in columns}
    if len(lengths) > 1:
        raise ValueError(f"columns of different lengths: {sorted(lengths)}")
    return lengths.pop() if lengths else 0


def write_csv(path: str | os.PathLike[str], columns: Sequence[Column], what: str = "the table") -> Path:
    """Write ``columns`` as CSV (a header row, then one row per entry) atomically; return the path."""
    target = output_file(path, CSV_SUFFIXES, what)
    rows = _rows(columns)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(unique_headers(columns))
    for i in range(rows):
        writer.writerow([_cell(column.values[i], column.kind) for column in columns])
    try:
        atomic_write_text(target, buffer.getvalue(), prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise OutputError(f"cannot write {what} to {str(target)!r}: {exc.strerror or exc}") from None
    return target


def _arrow_array(column: Column) -> Any:
    import pyarrow as pa

    types = {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(), "str": pa.string()}
    values = column.values
    if column.kind == "float":
        return pa.array(np.asarray(values, dtype=float), type=types["float"])
    return pa.array(list(values), type=types[column.kind])


def write_parquet(
    path: str | os.PathLike[str],
    columns: Sequence[Column],
    metadata: Mapping[str, Any],
    what: str = "the table",
) -> Path:
    """Write ``columns`` as one Parquet table atomically; return the path.

    Field names are the CSV headers; each field's metadata has ``name``, ``unit`` and
    ``description``; the schema's metadata ``robotmpc`` holds ``metadata`` as JSON.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    target = output_file(path, PARQUET_SUFFIXES, what)
    _rows(columns)
    fields = [
        pa.field(
            header,
            _arrow_array(column).type,
            metadata={"name": column.name, "unit": column.unit, "description": column.description},
        )
        for header, column in zip(unique_headers(columns), columns, strict=True)
    ]
    schema = pa.schema(fields, metadata={"robotmpc": json.dumps(_plain(metadata), allow_nan=False)})
    table = pa.Table.from_arrays([_arrow_array(column) for column in columns], schema=schema)
    try:
        atomic_write(
            target,
            lambda temporary: pq.write_table(table, temporary),
            prefix=f".{target.name}.",
            suffix=".tmp",
        )
    except OSError as exc:
        raise OutputError(f"cannot write {what} to {str(target)!r}: {exc.strerror or exc}") from None
    return target


def _plain(value: Any) -> Any:
    """Strict JSON data: numpy values as Python ones, NaN and infinities as None, tuples as lists."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)
