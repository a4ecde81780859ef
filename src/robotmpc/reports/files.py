"""Where robotmpc writes results: output folders checked before any work, and the results
folder of ``robotmpc run``, which robotmpc owns file by file.

A results folder holds one run. A run writes into a new or empty folder; the folder of an
earlier run, which its manifest marks (``"written_by": "robotmpc run"``, the run's ``parts``
and the ``files`` it wrote), is refused unless the run is told what to do with it
(``RunFolder.prepare``'s ``mode``):

- ``"force"`` (``robotmpc run --force``) removes the earlier run's files first, and only
  those: files robotmpc did not write stay, so the folder never mixes two runs;
- ``"resume"`` (``--resume``) continues the earlier run of the same scenario (the manifests'
  ``scenario_fingerprint`` are equal; another scenario is refused): the parts it finished
  are kept, up to the first part that must run now; everything else it wrote is removed.

Each file is recorded in the manifest *before* it is written, so an interrupted run leaves
no file that the next one does not know, and a finished part records the files it wrote
(``part_outputs``), so that a resume knows what to keep. A file that robotmpc did not write
is never overwritten: a run that would need its place is refused before any work.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path, PurePosixPath
from typing import Any, Literal

from robotmpc._files import atomic_write_text
from robotmpc.errors import ConfigError

__all__ = [
    "MANIFEST",
    "OWN_ENTRIES",
    "RUN_MODES",
    "WRITTEN_BY",
    "RunFolder",
    "RunMode",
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
RunMode = Literal["new", "force", "resume"]
RUN_MODES: tuple[str, ...] = ("new", "force", "resume")
"""What a run does with the folder of an earlier run: refuse it, replace it, or continue it."""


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
    """The results folder of one run: checked (and cleared of an earlier run, or resumed)
    before any work, each file recorded in the manifest before it is written (``claim``),
    each finished part's files recorded with it (``finish_part``).

    ``kept``: the parts of an earlier run that a resume keeps (in the order given), empty
    otherwise."""

    def __init__(self, out: Path, manifest: dict[str, Any]) -> None:
        self.out = out
        self.manifest = manifest
        self.kept: tuple[str, ...] = ()
        manifest["written_by"] = WRITTEN_BY
        manifest.setdefault("files", [])
        self._mark = len(manifest["files"])

    @classmethod
    def prepare(
        cls,
        out: str | Path,
        manifest: dict[str, Any],
        *,
        option: str = "--out",
        mode: RunMode = "new",
        order: Sequence[str] = (),
    ) -> RunFolder:
        """Check ``out`` (a folder that can be written: new, empty, or, with ``mode`` force or
        resume, an earlier run's), clear or resume the earlier run, make the folder and write
        ``manifest`` into it.

        ``manifest`` has the run's ``parts`` and, for a resume, its ``scenario_fingerprint``;
        ``order`` is the order in which parts run (a resume keeps the earlier run's finished
        parts that come before the first part that must run now)."""
        if mode not in RUN_MODES:
            raise ConfigError(f"`mode` must be one of {', '.join(RUN_MODES)}, got {mode!r}")
        out = Path(out)
        check_output_folder(out, option)
        earlier = _earlier_run(out, option)
        kept: tuple[str, ...] = ()
        if earlier is not None:
            if mode == "new":
                raise ConfigError(_refusal(out, earlier, option))
            _refuse_foreign(out, earlier, option)
            if mode == "resume":
                kept = _resume(out, earlier, manifest, order, option)
            else:
                _clear(out, earlier)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{option}: cannot make the folder `{out}`: {os_reason(exc)}") from None
        folder = cls(out, manifest)
        folder.kept = kept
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

    def begin_parts(self) -> None:
        """The files claimed so far (a run's description of its problem) belong to no part;
        those claimed from now on to the next part that finishes."""
        self._mark = len(self.manifest["files"])

    def finish_part(self, part: str, **record: Any) -> None:
        """Mark ``part`` done: the files claimed since the previous part finished are its
        files (``part_outputs[part]["files"]``), with ``record`` (say, the trajectories it
        stored) beside them; the manifest is saved."""
        files: list[str] = self.manifest["files"]
        outputs = self.manifest.setdefault("part_outputs", {})
        outputs[part] = {"files": files[self._mark :], **record}
        self._mark = len(files)
        self.manifest.setdefault("parts_done", []).append(part)
        self.save_manifest()

    def save_manifest(self) -> None:
        try:
            write_json_atomic(self.out / MANIFEST, self.manifest)
        except OSError as exc:
            raise ConfigError(f"cannot write `{self.out / MANIFEST}`: {os_reason(exc)}") from None


def _earlier_run(out: Path, option: str) -> dict[str, Any] | None:
    """The manifest of the run in ``out`` (adopted from an earlier robotmpc's), None when the
    folder is new or empty; ConfigError for a non-empty folder that no run of robotmpc wrote."""
    try:
        used = out.is_dir() and any(out.iterdir())
    except OSError as exc:
        raise ConfigError(f"{option}: `{out}` cannot be read: {os_reason(exc)}") from None
    if not used:
        return None
    earlier = _adopted(out, read_manifest(out) if (out / MANIFEST).is_file() else None)
    if not _written_by_robotmpc(earlier):
        raise ConfigError(
            f"{option}: `{out}` is not empty and was not written by `robotmpc run`; "
            "robotmpc writes only into an empty folder or an earlier run's: choose another folder"
        )
    assert earlier is not None
    return earlier


def _refusal(out: Path, earlier: dict[str, Any], option: str) -> str:
    """Why a run does not write into the folder of an earlier run without being told to."""
    done = [str(part) for part in earlier.get("parts_done") or [] if isinstance(part, str)]
    what = f"finished: {', '.join(done)}" if done else "no part finished"
    return (
        f"{option}: `{out}` holds an earlier run ({what}); a results folder holds one run: "
        "give --force to replace it (only the files robotmpc wrote are removed), --resume to "
        "continue it (the same scenario), or choose another folder"
    )


def _refuse_foreign(out: Path, earlier: dict[str, Any], option: str) -> None:
    """Refuse a folder with files at robotmpc's names that the earlier run did not write."""
    written = {*_recorded(earlier), MANIFEST}
    foreign = [
        name for name in _foreign_files(out) if name not in written and _temporary_of(name) not in written
    ]
    if foreign:
        raise ConfigError(
            f"{option}: `{out}` holds `{foreign[0]}`, which the earlier run did not write; "
            "robotmpc does not overwrite it: move it or choose another folder"
        )


def _difference(earlier: Any, now: Any, where: str = "") -> str:
    """The first key in which two scenario records differ, as ``seeds`` (20 there, 5 here)."""
    if isinstance(earlier, dict) and isinstance(now, dict):
        for key in sorted({*earlier, *now} - {"parts"}):
            if earlier.get(key) != now.get(key):
                return _difference(earlier.get(key), now.get(key), f"{where}.{key}" if where else str(key))
        return ""
    return f"`{where}` ({json.dumps(earlier)} there, {json.dumps(now)} here)" if where else ""


def _resume(
    out: Path, earlier: dict[str, Any], manifest: dict[str, Any], order: Sequence[str], option: str
) -> tuple[str, ...]:
    """Continue the earlier run in ``out`` with ``manifest`` (the same scenario): keep its
    finished parts before the first part that must run now, remove every other file it
    wrote, and carry the kept parts' records into ``manifest``; returns the kept parts."""
    fingerprint = earlier.get("scenario_fingerprint")
    if fingerprint is None or "part_outputs" not in earlier:
        raise ConfigError(
            f"{option}: `{out}` holds a run that records no scenario fingerprint (an earlier robotmpc "
            "wrote it); --resume cannot tell whether it is the same scenario: give --force to replace it"
        )
    if fingerprint != manifest.get("scenario_fingerprint"):
        differs = _difference(earlier.get("scenario"), manifest.get("scenario"))
        detail = f", which differs in {differs}" if differs else " (a file it reads has changed)"
        raise ConfigError(
            f"{option}: `{out}` holds a run of another scenario{detail}; --resume continues the same "
            "scenario only: give --force to replace it, or choose another folder"
        )
    outputs = earlier["part_outputs"] if isinstance(earlier["part_outputs"], dict) else {}
    finished = earlier.get("parts_done")
    done = [
        p
        for p in (finished if isinstance(finished, list) else [])
        if p in order and isinstance(outputs.get(p), dict)
    ]
    requested = [p for p in manifest.get("parts", []) if p in order]
    to_run = [order.index(p) for p in requested if p not in done]
    first = min(to_run, default=len(order))
    kept = tuple(p for p in order if p in done and order.index(p) < first)
    keep = {name for p in kept for name in _recorded({"files": outputs[p].get("files")})}
    _clear(out, {"files": [name for name in _recorded(earlier) if name not in keep]}, manifest_too=False)
    manifest["files"] = [name for name in _recorded(earlier) if name in keep]
    manifest["part_outputs"] = {p: outputs[p] for p in kept}
    manifest["parts_done"] = list(kept)
    manifest["parts"] = [p for p in order if p in kept or p in requested]
    walls = earlier.get("wall_times_s")
    walls = walls if isinstance(walls, dict) else {}
    manifest.setdefault("wall_times_s", {}).update({p: walls[p] for p in kept if p in walls})
    if earlier.get("started"):
        resumed = earlier.get("resumed")
        manifest["resumed"] = [*(resumed if isinstance(resumed, list) else []), manifest.get("started")]
        manifest["started"] = earlier["started"]
    return kept


def _remove_empty_folders(entry: Path) -> None:
    """Remove ``entry`` and the folders below it that are empty, bottom up; a folder that holds
    anything else (a file, a link, a folder of the user's with content) stays."""
    if not entry.is_dir() or entry.is_symlink():
        return
    for child in entry.iterdir():
        _remove_empty_folders(child)
    with contextlib.suppress(OSError):  # not empty: something of the user's is in it
        entry.rmdir()


def _clear(out: Path, manifest: dict[str, Any], *, manifest_too: bool = True) -> None:
    """Remove the files of the earlier run recorded in ``manifest``, then (with
    ``manifest_too``) the manifest, and the run's folders left empty."""
    try:
        for name in _recorded(manifest):
            path = out / name
            for leftover in (path, *_temporaries(path)):
                if leftover.is_file() or leftover.is_symlink():
                    leftover.unlink()
        if manifest_too:
            for leftover in _temporaries(out / MANIFEST):
                if leftover.is_file():
                    leftover.unlink()
            (out / MANIFEST).unlink(missing_ok=True)
        for name in OWN_ENTRIES:
            _remove_empty_folders(out / name)
    except OSError as exc:
        raise ConfigError(f"cannot clear the earlier run in `{out}`: {os_reason(exc)}") from None
