"""A study directory that loses nothing: Parquet chunks and a JSON manifest, written atomically.

Layout of ``DIR``::

    manifest.json                         the resolved study, seeds, versions, git revision, sessions
    runs/chunk-<first>-<last>.parquet     per-run summary rows of one finished chunk
    trajectories/chunk-<first>-<last>.parquet
                                          per-run trajectories of the same chunk (long format)

    study.lock                            while a session writes the folder (``locking``)
    quarantine/runs/, quarantine/trajectories/
                                          chunks that were moved aside (corrupted, foreign,
                                          or superseded by a repair)

Every file is written to a hidden temporary name in the same folder and moved into place
with ``os.replace``, so a reader (or a kill -9) only ever sees whole files; files get the
mode that the umask gives a new file (e.g. 0644 with umask 022). A chunk's
trajectory file is written before its summary file; the summary file is what marks the
runs done, and trajectory files without a summary are removed when the directory is
opened again. Resuming reads the run ids of the summary files and runs only the others.

Each chunk carries the fingerprint of its folder's manifest in its Parquet metadata
(``robotmpc.study``). When the store opens, every chunk is checked: readable (its footer,
and the whole summary), this study's columns and fingerprint, and run ids, configurations,
replicates and seeds that match the manifest. A chunk that fails is ``corrupted`` or
``foreign``: ``study-report`` refuses with one line, ``--resume`` moves it (with its
trajectory partner) to ``quarantine/`` and runs its runs again. A run stored in two chunks
(two sessions that wrote the folder at once, before the lock) is repaired by ``--repair``:
one copy is kept, the other chunk is rewritten without it (its original goes to
``quarantine/``).

Columns are named after the study model's states and inputs (``err_<state>``,
``tv_<input>``; trajectories ``<state>``, ``<input>``), which the manifest records under
``variables``; a manifest without them is a two-link study (``q1 .. dq2``, ``u1, u2``).
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import logging
import math
import os
import platform
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray

from robotmpc._files import atomic_write, atomic_write_text, fsync_directory
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import (
    RESULT_NEUTRAL_KEYS,
    Study,
    file_contents,
    results_definition,
)
from robotmpc.experiments.studies.locking import LOCK_NAMES, StudyLock
from robotmpc.models.base import Variables
from robotmpc.models.two_link import ArmParameters, arm_model

__all__ = [
    "LEGACY_VARIABLES",
    "MANIFEST_NAME",
    "QUARANTINE_NAME",
    "TIMING_COLUMNS",
    "ChunkProblem",
    "RunRecord",
    "RunTrajectory",
    "StudyStore",
    "manifest_variables",
    "summary_schema",
    "trajectory_schema",
]

logger = logging.getLogger(__name__)

MANIFEST_NAME = "manifest.json"
FORMAT = "robotmpc-study/1"
LEGACY_VARIABLES = Variables.of(arm_model(ArmParameters.benchmark()))
"""The states and inputs of a study whose manifest does not name them: the two-link arm's."""
TIMING_COLUMNS = ("solve_time_total_s", "solve_time_median_s", "solve_time_max_s", "wall_time_s")
"""Columns that measure this machine, not the run: the only ones that differ between executors."""

QUARANTINE_NAME = "quarantine"
_TMP_PREFIX = ".tmp-"
_STAMP_KEY = b"robotmpc.study"


@dataclass(frozen=True)
class RunRecord:
    """The summary of one run.

    ``status`` is ``ok``, ``solver_failed`` (some step's solve failed; the loop kept the
    previous plan), ``plant_failed`` (the plant integration stopped) or ``error`` (the run
    raised; the numbers are NaN). ``error`` says what went wrong ("" when ok).
    ``terminal_error`` is x(tf) - x_target, signed, (nx,); ``input_variation`` the total
    variation of each input over the last second, (nu,); ``energy`` integral u'Ru dt;
    ``tip_error`` the distance of the arm's tip from where it is at the target, m (NaN for
    a model without a tip frame).
    """

    run_id: int
    config_id: int
    replicate: int
    seed: int
    status: str
    error: str
    terminal_error: tuple[float, ...]
    energy: float
    input_variation: tuple[float, ...]
    steps: int
    step_failures: int
    solve_time_total_s: float
    solve_time_max_s: float
    wall_time_s: float
    tip_error: float = math.nan
    solve_time_median_s: float = 0.0


@dataclass(frozen=True)
class RunTrajectory:
    """The true states (n+1, nx) and commanded inputs (n, nu) of one run on its grid t (n+1,)."""

    run_id: int
    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]


def _setting_type(values: Sequence[Any]) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def _setting_cell(value: Any, kind: pa.DataType) -> Any:
    if kind == pa.string() and not isinstance(value, str):
        return json.dumps(value)
    if kind == pa.float64():
        return float(value)
    return value


def summary_schema(study: Study) -> pa.Schema:
    """The columns of the per-run summary table, varied settings included."""
    return _summary_schema(study.axes, [c.settings for c in study.configurations], study.variables)


def _summary_schema(
    axes: Sequence[str], settings: Sequence[Mapping[str, Any]], variables: Variables
) -> pa.Schema:
    fields = [
        pa.field("run_id", pa.int64()),
        pa.field("config_id", pa.int64()),
        pa.field("replicate", pa.int64()),
        pa.field("seed", pa.int64()),
    ]
    for name in axes:
        fields.append(pa.field(name, _setting_type([item[name] for item in settings])))
    fields += [pa.field("status", pa.string()), pa.field("error", pa.string())]
    fields += [pa.field(f"err_{s}", pa.float64()) for s in variables.x_names]
    fields += [pa.field("energy", pa.float64())]
    if variables.tip:
        fields += [pa.field("tip_error", pa.float64())]
    fields += [pa.field(f"tv_{u}", pa.float64()) for u in variables.u_names]
    fields += [pa.field("steps", pa.int64()), pa.field("step_failures", pa.int64())]
    fields += [pa.field(name, pa.float64()) for name in TIMING_COLUMNS]
    return pa.schema(fields)


def trajectory_schema(variables: Variables) -> pa.Schema:
    """The columns of the trajectory table: run_id, k, t (``config.RESERVED_COLUMNS``), then
    every state and input."""
    return pa.schema(
        [pa.field("run_id", pa.int64()), pa.field("k", pa.int64()), pa.field("t", pa.float64())]
        + [pa.field(s, pa.float64()) for s in variables.x_names]
        + [pa.field(u, pa.float64()) for u in variables.u_names]
    )


def manifest_variables(manifest: Mapping[str, Any]) -> Variables:
    """The states and inputs a manifest records (``LEGACY_VARIABLES`` when it has none)."""
    data = manifest.get("variables")
    if data is None:
        return LEGACY_VARIABLES
    try:
        nq = data.get("nq")
        return Variables(
            tuple(str(v) for v in data["x_names"]),
            tuple(str(v) for v in data["x_units"]),
            tuple(str(v) for v in data["u_names"]),
            tuple(str(v) for v in data["u_units"]),
            None if nq is None else int(nq),
            bool(data.get("tip", False)),
        )
    except (AttributeError, KeyError, TypeError, ValueError):
        raise ConfigError(
            "the manifest's `variables` must name x_names, x_units, u_names and u_units"
        ) from None


def _variables_record(variables: Variables) -> dict[str, Any]:
    return {
        "x_names": list(variables.x_names),
        "x_units": list(variables.x_units),
        "u_names": list(variables.u_names),
        "u_units": list(variables.u_units),
        "nq": variables.nq,
        **({"tip": True} if variables.tip else {}),
    }


def _atomic_write(path: Path, write: Any) -> None:
    atomic_write(path, write, prefix=_TMP_PREFIX)


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write_text(path, text, prefix=_TMP_PREFIX)


@dataclass(frozen=True)
class ChunkProblem:
    """A chunk file that cannot be part of its study: ``corrupted`` (unreadable: truncated,
    empty, overwritten) or ``foreign`` (another study's columns, fingerprint, runs or seeds)."""

    path: Path
    kind: str
    reason: str

    def describe(self, directory: Path) -> str:
        return f"{_relative(self.path, directory)} is {self.kind}: {self.reason}"


@dataclass
class _Scan:
    """What the chunks of a study directory hold, after checking every one."""

    summaries: dict[str, pa.Table] = field(default_factory=dict)
    """Chunk name -> the summary table of every sound chunk."""
    trajectories: list[str] = field(default_factory=list)
    """Names of the sound trajectory chunks whose summary is sound."""
    problems: list[ChunkProblem] = field(default_factory=list)
    duplicates: dict[int, list[str]] = field(default_factory=dict)
    """Run id -> the chunks that store it, for runs stored more than once."""

    def run_ids(self) -> set[int]:
        return {i for table in self.summaries.values() for i in table.column("run_id").to_pylist()}


class StudyStore:
    """The files of one study directory."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.runs_dir = self.directory / "runs"
        self.trajectories_dir = self.directory / "trajectories"
        self.quarantine_dir = self.directory / QUARANTINE_NAME
        self.manifest_path = self.directory / MANIFEST_NAME
        self.lock = StudyLock(self.directory)
        self.stored_run_ids: set[int] = set()
        """Run ids stored when ``prepare`` returned."""
        self.repairs: list[str] = []
        """What ``prepare`` moved aside or rewrote."""
        self.changed: list[str] = []
        """Keys that do not change results (``RESULT_NEUTRAL_KEYS``) that a resume changed."""
        self._stamp: str | None = None

    # -- opening ---------------------------------------------------------------------------

    def exists(self) -> bool:
        return self.manifest_path.is_file()

    def check_location(self) -> None:
        """Refuse a directory that cannot be a study folder: a file, under a file, not writable."""
        directory = self.directory
        if directory.exists() or directory.is_symlink():
            if not directory.is_dir():
                raise ConfigError(f"{directory}: is a file, not a folder; choose another --out")
            if not os.access(directory, os.W_OK | os.X_OK):
                raise ConfigError(f"{directory}: the folder is not writable; choose another --out")
            return
        ancestor = directory.parent
        while not (ancestor.exists() or ancestor.is_symlink()) and ancestor.parent != ancestor:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise ConfigError(f"{directory}: cannot be made, `{ancestor}` is a file, not a folder")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise ConfigError(f"{directory}: cannot be made, the folder `{ancestor}` is not writable")

    def _has_other_files(self) -> bool:
        """Whether the directory holds anything but a lock (it is no new study folder then)."""
        try:
            return any(entry.name not in LOCK_NAMES for entry in self.directory.iterdir())
        except FileNotFoundError:
            return False
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot be read: {exc.strerror}") from None

    def prepare(self, study: Study, *, resume: bool, repair: bool = False) -> dict[str, Any]:
        """Create the directory for ``study``, or check it holds ``study`` when resuming, and
        take its lock (``release`` gives it back; prepare releases it when it raises).

        Returns the manifest (new, or the one on disk). Removes stale temporary files and
        trajectory chunks whose summary was never written (a kill between the two); when
        resuming, moves corrupted and foreign chunks to ``quarantine/`` (their runs are then
        missing and run again) and, with ``repair`` (which implies ``resume``), keeps one copy
        of every run stored twice. ``stored_run_ids``, ``repairs`` and ``changed`` say what
        it found.
        """
        resume = resume or repair
        self.check_location()
        if not self.exists() and self._has_other_files():
            raise ConfigError(f"{self.directory} exists and is not a study directory; choose another --out")
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot make the folder: {exc.strerror}") from None
        self.lock.acquire()
        try:
            return self._prepare_locked(study, resume=resume, repair=repair)
        except BaseException:
            self.lock.release()
            raise

    def release(self) -> None:
        """Give back the directory's lock (taken by ``prepare``)."""
        self.lock.release()

    def _prepare_locked(self, study: Study, *, resume: bool, repair: bool) -> dict[str, Any]:
        self.repairs, self.changed, self.stored_run_ids = [], [], set()
        existing = self.exists()
        if existing:
            manifest = self.read_manifest()
            if not resume:
                raise ConfigError(
                    f"{self.directory} already holds study `{manifest.get('name')}`; "
                    "pass --resume to continue it, or choose another --out"
                )
            self.changed = _check_same_study(self.directory, manifest, study)
        elif self._has_other_files():
            raise ConfigError(f"{self.directory} exists and is not a study directory; choose another --out")
        else:
            manifest = new_manifest(study)
        self._stamp = str(manifest.get("fingerprint"))
        try:
            self.runs_dir.mkdir(parents=True, exist_ok=True)
            self.trajectories_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot make its folders: {exc.strerror}") from None
        if existing:
            self._repair(manifest, duplicates=repair)
        self._clean()
        if not existing:
            self.write_manifest(manifest)
        return manifest

    def _clean(self) -> None:
        for folder in (self.directory, self.runs_dir, self.trajectories_dir):
            for stale in folder.glob(f"{_TMP_PREFIX}*"):
                stale.unlink(missing_ok=True)
        done = {path.name for path in self.runs_dir.glob("chunk-*.parquet")}
        for orphan in self.trajectories_dir.glob("chunk-*.parquet"):
            if orphan.name not in done:
                logger.info("removing %s: its chunk's summary was never written", orphan)
                orphan.unlink(missing_ok=True)

    # -- checking and repairing chunks ------------------------------------------------------

    def problems(self) -> list[ChunkProblem]:
        """The corrupted and foreign chunks of the directory (none when every chunk is sound)."""
        return self._scan(self.read_manifest()).problems

    def _scan(self, manifest: Mapping[str, Any]) -> _Scan:
        expected = _Expected.of(manifest)
        scan = _Scan()
        for path in self.chunk_files():
            table, problem = _inspect(path, expected.summary, expected.stamp, None)
            if problem is None and table is not None:
                problem = expected.check_runs(path, table)
            if problem is not None:
                scan.problems.append(problem)
            elif table is not None:
                scan.summaries[path.name] = table.replace_schema_metadata(None)
        for path in sorted(self.trajectories_dir.glob("chunk-*.parquet")):
            summary = scan.summaries.get(path.name)
            if summary is None:
                continue  # goes with its summary's problem, or an orphan (removed on resume)
            table, problem = _inspect(path, expected.trajectory, expected.stamp, ["run_id"])
            if problem is None and table is not None:
                extra = set(table.column("run_id").to_pylist()) - set(summary.column("run_id").to_pylist())
                if extra:
                    problem = ChunkProblem(
                        path, "foreign", f"it holds run {min(extra)}, which its summary chunk does not"
                    )
            if problem is not None:
                scan.problems.append(problem)
            else:
                scan.trajectories.append(path.name)
        bad = {problem.path.name for problem in scan.problems}
        owners: dict[int, list[str]] = {}
        for name, table in scan.summaries.items():
            if name not in bad:
                for run_id in table.column("run_id").to_pylist():
                    owners.setdefault(run_id, []).append(name)
        for name in bad:
            scan.summaries.pop(name, None)
        scan.trajectories = [name for name in scan.trajectories if name not in bad]
        scan.duplicates = {run_id: names for run_id, names in sorted(owners.items()) if len(names) > 1}
        return scan

    def _sound(self, manifest: Mapping[str, Any]) -> _Scan:
        """The scan of the directory; ``ConfigError`` (one line, saying how to repair) if a chunk
        is corrupted or foreign or a run is stored twice."""
        scan = self._scan(manifest)
        source = str(manifest.get("source") or "")
        source = source if source and not source.startswith("<") else "FILE.toml"
        more = len(scan.problems) + len(scan.duplicates) - 1
        others = f" (and {more} more problem{'s' if more > 1 else ''})" if more > 0 else ""
        if scan.problems:
            raise ConfigError(
                f"{self.directory}: {scan.problems[0].describe(self.directory)}{others}; "
                f"`robotmpc study {source} --out {self.directory} --resume` moves it to "
                f"{QUARANTINE_NAME}/ and runs its runs again"
            )
        if scan.duplicates:
            raise ConfigError(
                f"{self.directory}: {self._duplicate_text(scan)}{others}; "
                f"`robotmpc study {source} --out {self.directory} --repair` keeps one copy"
            )
        return scan

    @staticmethod
    def _duplicate_text(scan: _Scan) -> str:
        run_id, names = next(iter(scan.duplicates.items()))
        return f"run {run_id} is stored twice (in runs/{names[0]} and runs/{names[1]})"

    def _repair(self, manifest: Mapping[str, Any], *, duplicates: bool) -> None:
        scan = self._scan(manifest)
        for problem in scan.problems:
            moved = self._quarantine(problem.path.name)
            text = problem.describe(self.directory)
            logger.warning("%s; moved to %s, its runs run again", text, ", ".join(moved))
            self.repairs.append(f"{text}; moved to {QUARANTINE_NAME}/")
        if scan.duplicates:
            if not duplicates:
                raise ConfigError(
                    f"{self.directory}: {self._duplicate_text(scan)}; pass --repair to keep one copy "
                    "of every run stored twice"
                )
            self._deduplicate(scan)
            scan = self._scan(manifest)
        self.stored_run_ids = scan.run_ids()

    def _quarantine(self, name: str) -> list[str]:
        """Move chunk ``name`` (its summary and trajectories, where present) to quarantine/."""
        moved = []
        for folder in (self.runs_dir, self.trajectories_dir):
            path = folder / name
            if not path.exists():
                continue
            target_dir = self.quarantine_dir / folder.name
            target_dir.mkdir(parents=True, exist_ok=True)
            target = target_dir / name
            count = 1
            while target.exists():
                target = target_dir / f"{path.stem}.{count}{path.suffix}"
                count += 1
            os.replace(path, target)
            moved.append(_relative(target, self.directory))
        fsync_directory(self.runs_dir)
        return moved

    def _deduplicate(self, scan: _Scan) -> None:
        """Keep each run stored twice in its first chunk (by name); rewrite the others without it.

        Every chunk that loses runs goes to quarantine/ first, then what it keeps is written
        as a new chunk (named after its own first and last run, so it meets no other chunk).
        """
        removals: dict[str, set[int]] = {}
        for run_id, names in scan.duplicates.items():
            for name in names[1:]:
                removals.setdefault(name, set()).add(run_id)
        rewritten: list[tuple[str, pa.Table, pa.Table | None, str]] = []
        for name, ids in sorted(removals.items()):
            summary = scan.summaries[name]
            removed = pa.array(sorted(ids), pa.int64())
            rest = summary.filter(pc.invert(pc.is_in(summary.column("run_id"), value_set=removed)))
            text = f"runs/{name}: removed run(s) {', '.join(str(i) for i in sorted(ids))}, stored in another chunk too"
            trajectory: pa.Table | None = None
            if rest.num_rows and name in scan.trajectories:
                try:
                    trajectory = pq.read_table(self.trajectories_dir / name).replace_schema_metadata(None)
                    trajectory = trajectory.filter(
                        pc.is_in(trajectory.column("run_id"), value_set=rest.column("run_id"))
                    )
                except (pa.ArrowException, OSError):
                    rest = rest.slice(0, 0)  # its trajectories cannot be read after all: its runs run again
                    text += "; its trajectories cannot be read, so its other runs run again"
            rewritten.append((name, rest, trajectory, text))
        for name, _, _, _ in rewritten:
            self._quarantine(name)
        for _, rest, trajectory, text in rewritten:
            if rest.num_rows:
                new = _chunk_name(rest.column("run_id").to_pylist())
                if trajectory is not None and trajectory.num_rows:
                    self._write_table(self.trajectories_dir / new, trajectory)
                self._write_table(self.runs_dir / new, rest)
                text += f"; its other runs are in runs/{new}"
            logger.warning("%s (the original is in %s/)", text, QUARANTINE_NAME)
            self.repairs.append(text)

    # -- manifest --------------------------------------------------------------------------

    def read_manifest(self) -> dict[str, Any]:
        try:
            is_file = self.directory.exists() and not self.directory.is_dir()
        except OSError as exc:  # e.g. a name too long for the file system
            raise ConfigError(
                f"{str(self.directory)[:80]}: not a usable folder: {exc.strerror or exc}"
            ) from None
        if is_file:
            raise ConfigError(f"{self.directory}: not a study directory (a file, not a folder)")
        try:
            data = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{self.directory}: not a study directory (no {MANIFEST_NAME})") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{self.manifest_path}: not valid JSON: {exc}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{self.manifest_path}: not valid JSON (not UTF-8 text)") from None
        except OSError as exc:
            raise ConfigError(f"{self.manifest_path}: cannot be read: {exc.strerror or exc}") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"{self.manifest_path}: not a robotmpc study manifest ({FORMAT})")
        return data

    def write_manifest(self, manifest: Mapping[str, Any]) -> None:
        _atomic_write_text(self.manifest_path, json.dumps(manifest, indent=1) + "\n")

    # -- runs ------------------------------------------------------------------------------

    def chunk_files(self) -> list[Path]:
        return sorted(self.runs_dir.glob("chunk-*.parquet"))

    def done_run_ids(self) -> set[int]:
        """Run ids of every finished chunk (``ConfigError`` when a chunk is corrupted or foreign)."""
        return self._sound(self.read_manifest()).run_ids()

    def write_chunk(
        self,
        study: Study,
        records: Sequence[RunRecord],
        trajectories: Iterable[RunTrajectory] = (),
    ) -> Path:
        """Write one finished chunk: its trajectories, then its summary (which marks it done)."""
        if not records:
            raise ValueError("a chunk has at least one run")
        name = _chunk_name([r.run_id for r in records])
        trajectory_table = _trajectory_table(study.variables, trajectories)
        if self._stamp is None:
            self._stamp = study.fingerprint()
        if trajectory_table.num_rows:
            self._write_table(self.trajectories_dir / name, trajectory_table)
        path = self.runs_dir / name
        self._write_table(path, _summary_table(study, records))
        return path

    def _write_table(self, path: Path, table: pa.Table) -> None:
        stamped = table.replace_schema_metadata({_STAMP_KEY: (self._stamp or "").encode("utf-8")})
        _atomic_write(path, lambda temporary: pq.write_table(stamped, temporary))

    def read_summary(self) -> pa.Table:
        """Every finished run's summary row, sorted by run id (``ConfigError`` when a chunk is
        corrupted or foreign, or a run is stored twice)."""
        tables = list(self._sound(self.read_manifest()).summaries.values())
        if not tables:
            return pa.table({"run_id": pa.array([], pa.int64()), "config_id": pa.array([], pa.int64())})
        return pa.concat_tables(tables).sort_by("run_id")

    def variables(self) -> Variables:
        """The states and inputs of the stored study (from its manifest)."""
        return manifest_variables(self.read_manifest())

    def read_trajectories(self, run_ids: Iterable[int] | None = None) -> pa.Table:
        """Trajectories (columns run_id, k, t, then the states and inputs, e.g. q1, q2, dq1,
        dq2, u1, u2), sorted by run id and k."""
        manifest = self.read_manifest()
        names = self._sound(manifest).trajectories
        if not names:
            return trajectory_schema(manifest_variables(manifest)).empty_table()
        try:
            parts = [
                pq.read_table(self.trajectories_dir / name).replace_schema_metadata(None) for name in names
            ]
        except (pa.ArrowException, OSError) as exc:
            raise ConfigError(
                f"{self.directory}: a trajectory chunk cannot be read: {_one_line(exc)}"
            ) from None
        table = pa.concat_tables(parts)
        if run_ids is not None:
            wanted = pa.array(sorted(set(run_ids)), pa.int64())
            table = table.filter(pc.is_in(table.column("run_id"), value_set=wanted))
        return table.sort_by([("run_id", "ascending"), ("k", "ascending")])


def _relative(path: Path, directory: Path) -> str:
    try:
        return str(path.relative_to(directory))
    except ValueError:
        return str(path)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:200]


def _chunk_name(run_ids: Sequence[int]) -> str:
    return f"chunk-{min(run_ids):07d}-{max(run_ids):07d}.parquet"


def _inspect(
    path: Path, schema: pa.Schema | None, stamp: str | None, columns: list[str] | None
) -> tuple[pa.Table | None, ChunkProblem | None]:
    """Read a chunk (``columns`` of it; all when None) and check its columns and stamp."""
    try:
        if path.stat().st_size == 0:
            return None, ChunkProblem(path, "corrupted", "the file is empty")
        with pq.ParquetFile(path) as parquet:
            actual = parquet.schema_arrow
            written = (actual.metadata or {}).get(_STAMP_KEY)
            if written is not None and stamp is not None and written.decode("utf-8", "replace") != stamp:
                return None, ChunkProblem(
                    path,
                    "foreign",
                    f"another study wrote it (fingerprint {written.decode('utf-8', 'replace')[:12]}...)",
                )
            if schema is not None and not actual.remove_metadata().equals(schema):
                missing = [name for name in schema.names if name not in actual.names]
                extra = [name for name in actual.names if name not in schema.names]
                detail = (
                    f"no column `{missing[0]}`"
                    if missing
                    else f"a column `{extra[0]}` this study has not"
                    if extra
                    else "columns of other types or order"
                )
                return None, ChunkProblem(path, "foreign", f"not this study's columns ({detail})")
            return parquet.read(columns=columns), None
    except (pa.ArrowException, OSError) as exc:
        return None, ChunkProblem(path, "corrupted", f"not a readable Parquet file ({_one_line(exc)})")


@dataclass(frozen=True)
class _Expected:
    """What the chunks of a study must hold, from its manifest (None: not checked)."""

    summary: pa.Schema | None
    trajectory: pa.Schema | None
    stamp: str | None
    n_configurations: int | None
    replicates: tuple[int, ...] | None

    @classmethod
    def of(cls, manifest: Mapping[str, Any]) -> _Expected:
        variables = manifest_variables(manifest)
        summary: pa.Schema | None
        try:
            axes = [str(name) for name in manifest.get("axes", [])]
            settings = [dict(c["settings"]) for c in manifest["configurations"]]
            summary = _summary_schema(axes, settings, variables) if settings else None
            n_configurations: int | None = len(settings) or None
        except (KeyError, TypeError, ValueError):
            summary, n_configurations = None, None
        try:
            replicates: tuple[int, ...] | None = tuple(int(s) for s in manifest["seeds"]["replicates"])
        except (KeyError, TypeError, ValueError):
            replicates = None
        stamp = manifest.get("fingerprint")
        return cls(
            summary, trajectory_schema(variables), str(stamp) if stamp else None, n_configurations, replicates
        )

    def check_runs(self, path: Path, table: pa.Table) -> ChunkProblem | None:
        """Whether the runs of a summary chunk are runs of this study (ids, configurations, seeds)."""
        if table.num_rows == 0:
            return ChunkProblem(path, "corrupted", "it holds no run")
        columns = {
            name: table.column(name).to_pylist() for name in ("run_id", "config_id", "replicate", "seed")
        }
        ids = columns["run_id"]
        if len(set(ids)) != len(ids):
            return ChunkProblem(path, "foreign", "it holds a run twice")
        if self.n_configurations is None or self.replicates is None:
            return None
        n, seeds = self.n_configurations, self.replicates
        for run_id, config_id, replicate, seed in zip(*columns.values(), strict=True):
            if not isinstance(run_id, int) or not 0 <= run_id < n * len(seeds):
                return ChunkProblem(path, "foreign", f"run {run_id} is no run of this study")
            if (config_id, replicate) != (run_id % n, run_id // n):
                return ChunkProblem(
                    path,
                    "foreign",
                    f"run {run_id} is of configuration {config_id}, replicate {replicate}; "
                    f"this study's is of configuration {run_id % n}, replicate {run_id // n}",
                )
            if seed != seeds[replicate]:
                return ChunkProblem(
                    path,
                    "foreign",
                    f"run {run_id} has seed {seed}, this study's replicate {replicate} {seeds[replicate]}",
                )
        return None


# -- is the directory's study this study? -----------------------------------------------------


def _check_same_study(directory: Path, manifest: dict[str, Any], study: Study) -> list[str]:
    """Refuse a study whose results would differ from the stored ones: another resolved
    definition (keys that do not change results aside) or a file whose content changed.
    Returns the result-neutral keys that changed. A manifest from before files were recorded
    gets this study's ``files`` (with a warning: they could not be checked)."""
    stored = manifest.get("config")
    resolved = study.resolved()
    if isinstance(stored, dict):
        difference = _first_difference(results_definition(stored), results_definition(resolved))
        if difference is not None:
            raise ConfigError(
                f"{directory} holds another definition of the study ({difference}); run it into a new --out"
            )
        changed = [
            f"{table}.{key}"
            for table, key in RESULT_NEUTRAL_KEYS
            if (stored.get(table) or {}).get(key) != resolved.get(table, {}).get(key)
        ]
    elif manifest.get("fingerprint") != study.fingerprint():
        raise ConfigError(
            f"{directory} holds another definition of the study (its resolved config differs from "
            "this file's); run it into a new --out"
        )
    else:
        changed = []
    if changed:
        logger.info("%s: resuming with other %s (they do not change results)", directory, ", ".join(changed))
    current = json.loads(json.dumps(dict(study.files)))
    recorded = manifest.get("files")
    if not isinstance(recorded, dict):
        if current:
            logger.warning(
                "%s was made before studies recorded their files' content; cannot check that %s "
                "did not change since, records them now",
                directory,
                ", ".join(f"`{spec}`" for spec in current),
            )
            manifest["files"] = current
        return changed
    before, now = file_contents(recorded), file_contents(current)
    for spec in sorted(set(before) | set(now)):
        if before.get(spec) == now.get(spec):
            continue
        record = current.get(spec) or recorded.get(spec) or {}
        where = f"{record.get('path', spec)}, {', '.join(record.get('keys', []))}".rstrip(", ")
        raise ConfigError(
            f"{directory}: `{spec}` ({where}) has changed since the study was started "
            f"({_file_change(before.get(spec), now.get(spec))}); restore it, or run the study into a new --out"
        )
    return changed


def _file_change(before: Mapping[str, Any] | None, now: Mapping[str, Any] | None) -> str:
    if before is None:
        return "the study did not read it then"
    if now is None:
        return "the study does not read it now"
    if before.get("kind") != now.get("kind"):
        return f"it was {before.get('kind')}, is {now.get('kind')}"
    old, new = before.get("values"), now.get("values")
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key):
                return f"{key} = {_shown(new.get(key))} now, {_shown(old.get(key))} then"
    if before.get("sha256") != now.get("sha256"):
        return "its SHA-256 differs"
    return "its content differs"


def _shown(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _first_difference(stored: Any, current: Any, path: str = "") -> str | None:
    """Where two resolved studies first differ, as ``base.h is 0.5 there, 1.0 here``."""
    if isinstance(stored, dict) and isinstance(current, dict):
        for key in sorted(set(stored) | set(current), key=str):
            inner = f"{path}.{key}" if path else str(key)
            if key not in stored:
                return f"`{inner}` is new"
            if key not in current:
                return f"`{inner}` is gone"
            found = _first_difference(stored[key], current[key], inner)
            if found is not None:
                return found
        return None
    if isinstance(stored, list) and isinstance(current, list) and len(stored) == len(current):
        for index, (a, b) in enumerate(zip(stored, current, strict=True)):
            found = _first_difference(a, b, f"{path}[{index}]")
            if found is not None:
                return found
        return None
    if _same_value(stored, current):
        return None
    return f"`{path}` is {_short(stored)} in the directory, {_short(current)} in this file"


def _same_value(a: Any, b: Any) -> bool:
    """Equal JSON values; 1 and 1.0 are one number (not true and 1)."""
    numbers = (int, float)
    if (
        isinstance(a, numbers)
        and isinstance(b, numbers)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        return bool(a == b)
    return type(a) is type(b) and bool(a == b)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _summary_table(study: Study, records: Sequence[RunRecord]) -> pa.Table:
    schema = summary_schema(study)
    variables = study.variables
    settings = {c.config_id: c.settings for c in study.configurations}
    columns: dict[str, list[Any]] = {name: [] for name in schema.names}
    for r in records:
        columns["run_id"].append(r.run_id)
        columns["config_id"].append(r.config_id)
        columns["replicate"].append(r.replicate)
        columns["seed"].append(r.seed)
        for name in study.axes:
            columns[name].append(_setting_cell(settings[r.config_id][name], schema.field(name).type))
        columns["status"].append(r.status)
        columns["error"].append(r.error)
        for i, state in enumerate(variables.x_names):
            columns[f"err_{state}"].append(float(r.terminal_error[i]))
        columns["energy"].append(float(r.energy))
        if "tip_error" in columns:
            columns["tip_error"].append(float(r.tip_error))
        for i, name in enumerate(variables.u_names):
            columns[f"tv_{name}"].append(float(r.input_variation[i]))
        columns["steps"].append(r.steps)
        columns["step_failures"].append(r.step_failures)
        columns["solve_time_total_s"].append(r.solve_time_total_s)
        columns["solve_time_median_s"].append(r.solve_time_median_s)
        columns["solve_time_max_s"].append(r.solve_time_max_s)
        columns["wall_time_s"].append(r.wall_time_s)
    return pa.table(columns, schema=schema)


def _trajectory_table(variables: Variables, trajectories: Iterable[RunTrajectory]) -> pa.Table:
    parts: list[pa.Table] = []
    schema = trajectory_schema(variables)
    for trajectory in trajectories:
        n = len(trajectory.t)
        u = np.full((n, variables.nu), np.nan)
        u[: len(trajectory.u)] = trajectory.u
        data: dict[str, Any] = {
            "run_id": np.full(n, trajectory.run_id, dtype=np.int64),
            "k": np.arange(n, dtype=np.int64),
            "t": np.asarray(trajectory.t, dtype=float),
        }
        for i, state in enumerate(variables.x_names):
            data[state] = np.asarray(trajectory.x[:, i], dtype=float)
        for i, name in enumerate(variables.u_names):
            data[name] = u[:, i]
        parts.append(pa.table(data, schema=schema))
    return pa.concat_tables(parts) if parts else schema.empty_table()


# -- the manifest ---------------------------------------------------------------------------

_VERSIONED = ("robotmpc", "casadi", "numpy", "scipy", "pyarrow", "pydantic", "dask", "distributed")


def package_versions() -> dict[str, str | None]:
    """Versions of the packages a study's numbers depend on, and Python's."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def git_revision() -> dict[str, Any] | None:
    """The git revision of the robotmpc source tree (and whether it has local changes), if any."""
    here = Path(__file__).resolve().parent
    try:
        revision = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if revision.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {"revision": revision.stdout.strip(), "dirty": bool(status.stdout.strip())}


def new_manifest(study: Study) -> dict[str, Any]:
    """The manifest of a new study directory."""
    return {
        "format": FORMAT,
        "name": study.name,
        "source": study.source,
        "fingerprint": study.fingerprint(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "config": study.resolved(),
        "files": json.loads(json.dumps(dict(study.files))),
        "variables": _variables_record(study.variables),
        "axes": list(study.axes),
        "configurations": [
            {"config_id": c.config_id, "label": c.label(), "settings": dict(c.settings)}
            for c in study.configurations
        ],
        "n_runs": study.n_runs,
        "seeds": {
            "study_seed": study.spec.study.seed,
            "scheme": "numpy SeedSequence(study_seed).spawn(seeds); replicate j of every "
            "configuration uses replicates[j]; run_id = replicate * n_configurations + config_id",
            "replicates": list(study.replicate_seeds),
        },
        "versions": package_versions(),
        "git": git_revision(),
        "sessions": [],
    }
