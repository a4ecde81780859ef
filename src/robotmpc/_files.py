"""Atomic file writes: a finished file appears at once, with the mode the umask gives.

``atomic_write(path, write)`` lets ``write`` fill a new hidden file beside ``path`` (created
with mode 0666 masked by the umask, not ``mkstemp``'s 0600), syncs it, and moves it into
place with ``os.replace``; readers never see half a file, and a failed write leaves nothing.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["atomic_write", "atomic_write_text", "fsync_directory", "new_temporary"]


def fsync_directory(path: Path) -> None:
    """Flush a folder's entries to disk (where the platform allows)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def new_temporary(folder: Path, prefix: str, suffix: str = "") -> Path:
    """A new, empty file ``folder/<prefix><random><suffix>`` with the mode the umask gives."""
    for _ in range(100):
        candidate = folder / f"{prefix}{secrets.token_hex(8)}{suffix}"
        try:
            fd = os.open(candidate, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return candidate
    raise FileExistsError(f"no free temporary name in {folder}")


def atomic_write(
    path: Path, write: Callable[[Path], Any], *, prefix: str = ".tmp-", suffix: str = ""
) -> None:
    """Call ``write(temporary_path)``, sync it, then move the finished file to ``path``."""
    temporary = new_temporary(path.parent, prefix, suffix)
    try:
        write(temporary)
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)


def atomic_write_text(path: Path, text: str, *, prefix: str = ".tmp-", suffix: str = "") -> None:
    """``atomic_write`` of UTF-8 text."""
    atomic_write(
        path, lambda temporary: temporary.write_text(text, encoding="utf-8"), prefix=prefix, suffix=suffix
    )
