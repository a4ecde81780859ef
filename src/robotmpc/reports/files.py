"""Where robotmpc writes results: output folders checked before any work, and the results
folder of ``robotmpc run``, which robotmpc owns file by file.

A run writes only into an empty (or new) folder or into the folder of an earlier run, which
its manifest marks (``"written_by": "robotmpc run"``, the run's ``parts`` and the ``files`` it
wrote). Each file is recorded in the manifest *before* it is written, so an interrupted run
leaves no file that the next one does not know. A re-run into the folder of an earlier run
first removes the earlier run's files (and only those: other files stay), so the folder
never mixes two runs; a file that robotmpc did not write is never overwritten: a run that
would need its place is refused before any work.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
from typing import Any

from robotmpc._files import atomic_write_text
from robotmpc.errors import ConfigError

__all__ = [
    "MANIFEST",
    "OWN_ENTRIES",
    "WRITTEN_BY",
    "RunFolder",
    "check_output_folder",
    "os_reason",
    "read_json_object",
    "read_manifest",
    "unwritable_folder",
    "write_json_atomic",
]

WRITTEN_BY = "robotmpc run"
"""The marker of a run's manifest: the folder is robotmpc's."""
MANIFEST = "manifest.json"
OWN_ENTRIES = (MANIFEST, "report.html", "data", "figures", "animations")
"""The only names that a run writes at the top of its folder (files, or folders of files)."""


def os_reason(exc: OSError) -> str:
    """An OSError's reason without its file name (which the caller's message already gives)."""
    return exc.strerror or type(exc).__name__


def unwritable_folder(folder: Path) -> str | None:
    """Why files cannot be created in the existing directory ``folder``, or None when they can.

    Tries it (a temporary file, removed at once): permission bits do not stop root, but an
    immutable folder or a read-only file system does.
    """
    if not folder.is_dir():
        return f"`{folder}` is not a directory"
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        return f"cannot write in `{folder}`: {os_reason(exc)}"
    return None


def check_output_folder(folder: Path, option: str) -> None:
    """Refuse, before any work, an output folder that is a file, lies under a file, or cannot
    be written (the folder or, when it does not exist yet, its nearest existing parent)."""
    try:
        if "\0" in str(folder):
            raise ConfigError(f"{option}: `{folder!s}` is not a valid folder name")
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"{option}: `{folder}` is a file, not a folder")
        existing = folder
        while not existing.exists() and existing != existing.parent:
            existing = existing.parent
        if not existing.is_dir():
            raise ConfigError(f"{option}: `{folder}` lies under `{existing}`, which is a file")
        reason = unwritable_folder(existing)
    except OSError as exc:  # a name too long, a symlink loop
        raise ConfigError(f"{option}: `{folder}`: {os_reason(exc)}") from None
    if reason is not None:
        raise ConfigError(f"{option}: {reason}")


def write_json_atomic(path: Path, data: Any) -> Path:
    """Write JSON through a temporary file and an atomic rename: readers never see half a file.

    The temporary file (``.NAME.*.tmp`` beside ``path``) is removed when writing fails.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(data, indent=1), prefix=f".{path.name}.", suffix=".tmp")
    return path


def read_json_object(path: Path, what: str = "a JSON object") -> dict[str, Any] | None:
    """The JSON object stored in ``path`` (None when the file is missing); ConfigError when it
    cannot be read or is not ``what`` (a JSON object)."""
    try:
        if not path.exists():
            return None
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        reason = os_reason(exc) if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError(f"`{path}` cannot be read: {reason}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"`{path}` is not valid JSON ({exc}); it is not {what}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"`{path}` is not {what} (a JSON object)")
    return data


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest of the run in ``folder`` (None when there is none); ConfigError when it
    cannot be read or is not a JSON object."""
    return read_json_object(folder / MANIFEST, "a run's manifest")


def _written_by_robotmpc(manifest: dict[str, Any] | None) -> bool:
    return manifest is not None and manifest.get("written_by") == WRITTEN_BY


LEGACY_KEYS = ("scenario", "versions", "parts_done")
"""The keys of the manifest that ``robotmpc run`` wrote before it marked its folders."""


def _adopted(out: Path, manifest: dict[str, Any] | None) -> dict[str, Any] | None:
    """``manifest``, or, for a folder of an earlier robotmpc (its manifest has ``LEGACY_KEYS``
    and no marker), the manifest with the marker and the files it holds in robotmpc's own
    places (``data/``, ``figures/``, ``animations/``, ``report.html``) as the run's files."""
    if manifest is None or "written_by" in manifest or not all(key in manifest for key in LEGACY_KEYS):
        return manifest
    files = [
        path.relative_to(out).as_posix()
        for name in OWN_ENTRIES
        if name != MANIFEST
        for path in ([out / name] if (out / name).is_file() else sorted((out / name).rglob("*")))
        if path.is_file() and not path.is_symlink()
    ]
    return {**manifest, "written_by": WRITTEN_BY, "files": files}


def _recorded(manifest: dict[str, Any]) -> list[str]:
    """The manifest's ``files``: relative POSIX paths inside the folder (others are ignored)."""
    files = manifest.get("files")
    if not isinstance(files, list):
        return []
    safe = []
    for name in files:
        if not isinstance(name, str) or not name or "\0" in name:
            continue
        pure = PurePosixPath(name)
        if pure.is_absolute() or ".." in pure.parts or pure.parts[0] not in OWN_ENTRIES:
            continue
        safe.append(pure.as_posix())
    return safe


def _temporaries(path: Path) -> Iterable[Path]:
    """The temporary files that writing ``path`` may leave after a hard kill."""
    yield path.with_name(path.name + ".tmp")
    if path.parent.is_dir():
        yield from path.parent.glob(f".{path.name}.*.tmp")


def _temporary_of(name: str) -> str | None:
    """The file whose temporary ``name`` is (``_temporaries``), else None."""
    pure = PurePosixPath(name)
    if not pure.name.endswith(".tmp"):
        return None
    stem = pure.name.removesuffix(".tmp")
    if pure.name.startswith("."):
        stem = stem[1:].rpartition(".")[0]
    return (pure.parent / stem).as_posix() if stem else None


def _foreign_files(out: Path) -> list[str]:
    """Files at the names a run writes (``OWN_ENTRIES``) that no earlier run recorded."""
    found = []
    for name in OWN_ENTRIES:
        entry = out / name
        if entry.is_dir() and not entry.is_symlink():
            found += [p.relative_to(out).as_posix() for p in sorted(entry.rglob("*")) if not p.is_dir()]
        elif entry.exists() or entry.is_symlink():
            found.append(name)
    return found


class RunFolder:
    """The results folder of one run: checked and cleared of an earlier run before any work,
    each file recorded in the manifest before it is written (``claim``)."""

    def __init__(self, out: Path, manifest: dict[str, Any]) -> None:
        self.out = out
        self.manifest = manifest
        manifest["written_by"] = WRITTEN_BY
        manifest.setdefault("files", [])

    @classmethod
    def prepare(cls, out: str | Path, manifest: dict[str, Any], *, option: str = "--out") -> RunFolder:
        """Check ``out`` (a folder that can be written: new, empty, or an earlier run's),
        remove the earlier run's files, make the folder and write ``manifest`` into it."""
        out = Path(out)
        check_output_folder(out, option)
        try:
            used = out.is_dir() and any(out.iterdir())
        except OSError as exc:
            raise ConfigError(f"{option}: `{out}` cannot be read: {os_reason(exc)}") from None
        if used:
            earlier = _adopted(out, read_manifest(out) if (out / MANIFEST).is_file() else None)
            if not _written_by_robotmpc(earlier):
                raise ConfigError(
                    f"{option}: `{out}` is not empty and was not written by `robotmpc run`; "
                    "robotmpc writes only into an empty folder or an earlier run's: choose another folder"
                )
            assert earlier is not None
            written = {*_recorded(earlier), MANIFEST}
            foreign = [
                name
                for name in _foreign_files(out)
                if name not in written and _temporary_of(name) not in written
            ]
            if foreign:
                raise ConfigError(
                    f"{option}: `{out}` holds `{foreign[0]}`, which the earlier run did not write; "
                    "robotmpc does not overwrite it: move it or choose another folder"
                )
            _clear(out, earlier)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{option}: cannot make the folder `{out}`: {os_reason(exc)}") from None
        folder = cls(out, manifest)
        folder.save_manifest()
        return folder

    @classmethod
    def existing(cls, out: str | Path) -> RunFolder:
        """The folder of an earlier run (for ``robotmpc report``); ConfigError when ``out``
        holds no run that robotmpc wrote."""
        out = Path(out)
        try:
            manifest = _adopted(out, read_manifest(out)) if out.is_dir() else None
        except OSError as exc:  # a name too long, a symlink loop
            raise ConfigError(f"`{out}`: {os_reason(exc)}") from None
        if manifest is None:
            raise ConfigError(f"`{out}` holds no run (no manifest.json); run `robotmpc run --out DIR` first")
        if not _written_by_robotmpc(manifest):
            raise ConfigError(
                f"`{out}/{MANIFEST}` was not written by `robotmpc run` (no `written_by` marker); "
                "robotmpc does not write into this folder"
            )
        return cls(out, manifest)

    def relative(self, path: Path) -> str:
        try:
            return Path(path).relative_to(self.out).as_posix()
        except ValueError:
            raise ConfigError(f"`{path}` lies outside the run's folder `{self.out}`") from None

    def claim(self, path: Path) -> Path:
        """Record ``path`` in the manifest before it is written; refuse a file that exists and
        that robotmpc did not write."""
        name = self.relative(path)
        files: list[str] = self.manifest["files"]
        if name not in files:
            if path.exists() or path.is_symlink():
                raise ConfigError(f"`{path}` exists and was not written by `robotmpc run`; not overwritten")
            files.append(name)
            self.save_manifest()
        return path

    def save_manifest(self) -> None:
        try:
            write_json_atomic(self.out / MANIFEST, self.manifest)
        except OSError as exc:
            raise ConfigError(f"cannot write `{self.out / MANIFEST}`: {os_reason(exc)}") from None


def _remove_empty_folders(entry: Path) -> None:
    """Remove ``entry`` and the folders below it that are empty, bottom up; a folder that holds
    anything else (a file, a link, a folder of the user's with content) stays."""
    if not entry.is_dir() or entry.is_symlink():
        return
    for child in entry.iterdir():
        _remove_empty_folders(child)
    with contextlib.suppress(OSError):  # not empty: something of the user's is in it
        entry.rmdir()


def _clear(out: Path, manifest: dict[str, Any]) -> None:
    """Remove the files of the earlier run recorded in ``manifest``, then the manifest and the
    run's folders left empty."""
    try:
        for name in _recorded(manifest):
            path = out / name
            for leftover in (path, *_temporaries(path)):
                if leftover.is_file() or leftover.is_symlink():
                    leftover.unlink()
        for leftover in _temporaries(out / MANIFEST):
            if leftover.is_file():
                leftover.unlink()
        (out / MANIFEST).unlink(missing_ok=True)
        for name in OWN_ENTRIES:
            _remove_empty_folders(out / name)
    except OSError as exc:
        raise ConfigError(f"cannot clear the earlier run in `{out}`: {os_reason(exc)}") from None
