"""A study directory that loses nothing: Parquet chunks and a JSON manifest, written atomically.

Layout of ``DIR``::

    manifest.json                         the resolved study, seeds, versions, git revision, sessions
    runs/chunk-<first>-<last>.parquet     per-run summary rows of one finished chunk
    trajectories/chunk-<first>-<last>.parquet
                                          per-run trajectories of the same chunk (long format)

Every file is written to a hidden temporary name in the same folder and moved into place
with ``os.replace``, so a reader (or a kill -9) only ever sees whole files. A chunk's
trajectory file is written before its summary file; the summary file is what marks the
runs done, and trajectory files without a summary are removed when the directory is
opened again. Resuming reads the run ids of the summary files and runs only the others.

Columns are named after the study model's states and inputs (``err_<state>``,
``tv_<input>``; trajectories ``<state>``, ``<input>``), which the manifest records under
``variables``; a manifest without them is a two-link study (``q1 .. dq2``, ``u1, u2``).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import importlib.metadata
import json
import logging
import os
import platform
import subprocess
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray

from robotmpc.errors import ConfigError
from robotmpc.experiments.studies.config import Study
from robotmpc.models.base import Variables
from robotmpc.models.two_link import ArmParameters, arm_model

__all__ = [
    "LEGACY_VARIABLES",
    "MANIFEST_NAME",
    "TIMING_COLUMNS",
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
TIMING_COLUMNS = ("solve_time_total_s", "solve_time_max_s", "wall_time_s")
"""Columns that measure this machine, not the run: the only ones that differ between executors."""

_TMP_PREFIX = ".tmp-"


@dataclass(frozen=True)
class RunRecord:
    """The summary of one run.

    ``status`` is ``ok``, ``solver_failed`` (some step's solve failed; the loop kept the
    previous plan), ``plant_failed`` (the plant integration stopped) or ``error`` (the run
    raised; the numbers are NaN). ``error`` says what went wrong ("" when ok).
    ``terminal_error`` is x(tf) - x_target, signed, (nx,); ``input_variation`` the total
    variation of each input over the last second, (nu,); ``energy`` integral u'Ru dt.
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
    fields = [
        pa.field("run_id", pa.int64()),
        pa.field("config_id", pa.int64()),
        pa.field("replicate", pa.int64()),
        pa.field("seed", pa.int64()),
    ]
    for name in study.axes:
        values = [c.settings[name] for c in study.configurations]
        fields.append(pa.field(name, _setting_type(values)))
    variables = study.variables
    fields += [pa.field("status", pa.string()), pa.field("error", pa.string())]
    fields += [pa.field(f"err_{s}", pa.float64()) for s in variables.x_names]
    fields += [pa.field("energy", pa.float64())]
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
    }


def _fsync_directory(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _atomic_write(path: Path, write: Any) -> None:
    """Call ``write(temporary_path)``, then move the finished file to ``path``."""
    fd, name = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=path.parent)
    os.close(fd)
    temporary = Path(name)
    try:
        write(temporary)
        with open(temporary, "rb+") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_directory(path.parent)


def _atomic_write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda temporary: temporary.write_text(text, encoding="utf-8"))


class StudyStore:
    """The files of one study directory."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.runs_dir = self.directory / "runs"
        self.trajectories_dir = self.directory / "trajectories"
        self.manifest_path = self.directory / MANIFEST_NAME

    # -- opening ---------------------------------------------------------------------------

    def exists(self) -> bool:
        return self.manifest_path.is_file()

    def prepare(self, study: Study, *, resume: bool) -> dict[str, Any]:
        """Create the directory for ``study``, or check it holds ``study`` when resuming.

        Returns the manifest (new, or the one on disk). Removes stale temporary files and
        trajectory chunks whose summary was never written (a kill between the two).
        """
        if self.exists():
            manifest = self.read_manifest()
            if not resume:
                raise ConfigError(
                    f"{self.directory} already holds study `{manifest.get('name')}`; "
                    "pass --resume to continue it, or choose another --out"
                )
            if manifest.get("fingerprint") != study.fingerprint():
                raise ConfigError(
                    f"{self.directory} holds another definition of the study (its resolved config "
                    "differs from this file's); run it into a new --out"
                )
        elif self.directory.exists() and any(self.directory.iterdir()):
            raise ConfigError(f"{self.directory} exists and is not a study directory; choose another --out")
        else:
            manifest = new_manifest(study)
        self.runs_dir.mkdir(parents=True, exist_ok=True)
        self.trajectories_dir.mkdir(parents=True, exist_ok=True)
        self._clean()
        if not self.exists():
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

    # -- manifest --------------------------------------------------------------------------

    def read_manifest(self) -> dict[str, Any]:
        try:
            data = json.loads(self.manifest_path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{self.directory}: not a study directory (no {MANIFEST_NAME})") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{self.manifest_path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ConfigError(f"{self.manifest_path}: not a robotmpc study manifest ({FORMAT})")
        return data

    def write_manifest(self, manifest: Mapping[str, Any]) -> None:
        _atomic_write_text(self.manifest_path, json.dumps(manifest, indent=1) + "\n")

    # -- runs ------------------------------------------------------------------------------

    def chunk_files(self) -> list[Path]:
        return sorted(self.runs_dir.glob("chunk-*.parquet"))

    def done_run_ids(self) -> set[int]:
        """Run ids of every finished chunk."""
        done: set[int] = set()
        for path in self.chunk_files():
            done.update(pq.read_table(path, columns=["run_id"]).column("run_id").to_pylist())
        return done

    def write_chunk(
        self,
        study: Study,
        records: Sequence[RunRecord],
        trajectories: Iterable[RunTrajectory] = (),
    ) -> Path:
        """Write one finished chunk: its trajectories, then its summary (which marks it done)."""
        if not records:
            raise ValueError("a chunk has at least one run")
        ids = [r.run_id for r in records]
        name = f"chunk-{min(ids):07d}-{max(ids):07d}.parquet"
        trajectory_table = _trajectory_table(study.variables, trajectories)
        if trajectory_table.num_rows:
            _atomic_write(
                self.trajectories_dir / name,
                lambda temporary: pq.write_table(trajectory_table, temporary),
            )
        summary = _summary_table(study, records)
        path = self.runs_dir / name
        _atomic_write(path, lambda temporary: pq.write_table(summary, temporary))
        return path

    def read_summary(self) -> pa.Table:
        """Every finished run's summary row, sorted by run id."""
        files = self.chunk_files()
        if not files:
            return pa.table({"run_id": pa.array([], pa.int64()), "config_id": pa.array([], pa.int64())})
        table = pa.concat_tables([pq.read_table(path) for path in files])
        table = table.sort_by("run_id")
        ids = np.asarray(table.column("run_id"))
        if len(ids) > 1 and np.any(ids[1:] == ids[:-1]):
            duplicate = int(ids[1:][ids[1:] == ids[:-1]][0])
            raise ConfigError(f"{self.directory}: run {duplicate} is stored twice")
        return table

    def variables(self) -> Variables:
        """The states and inputs of the stored study (from its manifest)."""
        return manifest_variables(self.read_manifest())

    def read_trajectories(self, run_ids: Iterable[int] | None = None) -> pa.Table:
        """Trajectories (columns run_id, k, t, then the states and inputs, e.g. q1, q2, dq1,
        dq2, u1, u2), sorted by run id and k."""
        files = sorted(self.trajectories_dir.glob("chunk-*.parquet"))
        if not files:
            return trajectory_schema(self.variables()).empty_table()
        table = pa.concat_tables([pq.read_table(path) for path in files])
        if run_ids is not None:
            wanted = pa.array(sorted(set(run_ids)), pa.int64())
            table = table.filter(pc.is_in(table.column("run_id"), value_set=wanted))
        return table.sort_by([("run_id", "ascending"), ("k", "ascending")])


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
        for i, name in enumerate(variables.u_names):
            columns[f"tv_{name}"].append(float(r.input_variation[i]))
        columns["steps"].append(r.steps)
        columns["step_failures"].append(r.step_failures)
        columns["solve_time_total_s"].append(r.solve_time_total_s)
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
