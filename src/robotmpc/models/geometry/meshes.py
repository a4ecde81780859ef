"""The vertices of a collision mesh, to size a link's capsule (``radius="mesh"``).

Reads STL (binary or ASCII) and Wavefront OBJ vertex lines with numpy only; any other
format, or a file that cannot be found or read, gives None (the caller then uses the default
radius). A URDF names a mesh by a path relative to the URDF, an absolute path, a
``file://`` URI or a ``package://<package>/<path>`` URI; a package URI is resolved by looking
for ``<path>`` (or ``<package>/<path>``) in the folders above the URDF file, the way
example-robot-data lays its files out.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["mesh_file", "mesh_vertices"]

_STL_RECORD = np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)), ("attribute", "<u2")])


def mesh_file(name: str, urdf: str | Path) -> Path | None:
    """The file that ``name`` (as a URDF writes it) refers to, or None when none exists."""
    if not name:
        return None
    base = Path(urdf).resolve().parent
    if name.startswith("file://"):
        path = Path(name[len("file://") :])
        return path if path.is_file() else None
    if name.startswith("package://"):
        package, _, rest = name[len("package://") :].partition("/")
        for folder in (base, *base.parents):
            for candidate in (folder / rest, folder / package / rest):
                if candidate.is_file():
                    return candidate
        return None
    path = Path(name) if Path(name).is_absolute() else base / name
    return path if path.is_file() else None


def mesh_vertices(path: Path) -> NDArray[np.float64] | None:
    """The vertices (n, 3) of an STL or OBJ file, in its own units, or None."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    suffix = path.suffix.lower()
    if suffix == ".stl":
        vertices = _binary_stl(data)
        return vertices if vertices is not None else _text_vertices(data, "vertex")
    if suffix == ".obj":
        return _text_vertices(data, "v")
    return None


def _binary_stl(data: bytes) -> NDArray[np.float64] | None:
    if len(data) < 84:
        return None
    (count,) = struct.unpack("<I", data[80:84])
    if count == 0 or 84 + _STL_RECORD.itemsize * count != len(data):
        return None
    records = np.frombuffer(data, dtype=_STL_RECORD, count=count, offset=84)
    return _finite(records["vertices"].reshape(-1, 3).astype(float))


def _text_vertices(data: bytes, keyword: str) -> NDArray[np.float64] | None:
    rows = []
    for line in data.decode("utf-8", errors="replace").splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0] == keyword:
            try:
                rows.append([float(v) for v in parts[1:4]])
            except ValueError:
                return None
    return _finite(np.array(rows, dtype=float)) if rows else None


def _finite(vertices: NDArray[np.float64]) -> NDArray[np.float64] | None:
    return vertices if len(vertices) and bool(np.all(np.isfinite(vertices))) else None
