"""Running a study: chunks of runs on an executor, each finished chunk stored at once.

Executors are strategies with one method, ``map_unordered(fn, tasks)``:

- ``LocalExecutor(workers)``: a process pool on this machine (``workers=1`` runs in this
  process);
- ``DaskExecutor(scheduler)``: a Dask distributed cluster at ``tcp://HOST:PORT`` (its
  workers need robotmpc installed), or ``DaskExecutor.local(workers)``: a LocalCluster on
  the loopback interface.

Results do not depend on the executor or the number of workers: every run's seed comes
from the study seed (``SeedSequence``), every run is computed by the same code path, and
the table is sorted by run id.

No process is left behind: the local pool's workers ignore Ctrl-C (the parent handles it)
and watch their parent (a daemon thread compares ``os.getppid()`` with the parent's pid
every ``PARENT_POLL_S`` and ends the worker when the parent is gone, e.g. after a kill -9);
when the parent stops early (an exception, Ctrl-C, or SIGTERM, which ``run_study`` and
``multistart`` turn into ``KeyboardInterrupt``) the pool is shut down and its workers are
terminated. ``run_study`` holds the study folder's lock (``locking``) while it writes it.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, TypeVar

import numpy as np

from robotmpc._cache import worker_cache
from robotmpc.control.loop import ClosedLoopResult
from robotmpc.control.settings import ShrinkingHorizonSettings
from robotmpc.control.shrinking import ShrinkingHorizonMpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.scenarios import ClosedLoopScenario, run_scenario
from robotmpc.experiments.studies.config import RunSpec, Study
from robotmpc.experiments.studies.storage import (
    RunRecord,
    RunTrajectory,
    StudyStore,
    git_revision,
    package_versions,
)

__all__ = [
    "ChunkResult",
    "ChunkTask",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "StudyProgress",
    "StudyRun",
    "check_interrupted",
    "default_workers",
    "interrupt_on_sigterm",
    "plan_chunks",
    "run_chunk",
    "run_study",
]

logger = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


class Executor(Protocol):
    """Runs ``fn`` on every task; yields (task index, result or the exception it raised)."""

    description: str

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Sequence[T]
    ) -> Iterator[tuple[int, R | BaseException]]: ...

    def close(self) -> None: ...


PARENT_POLL_S = 0.25
"""How often a pool worker checks that its parent still runs (s)."""


def _alive(process: Any) -> bool:
    """True while a worker process runs (False for one that cannot be asked)."""
    try:
        return bool(process.is_alive())
    except Exception:
        return False


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(PARENT_POLL_S)
        if os.getppid() != parent_pid:  # reparented: the parent died (kill -9); so does this worker
            os._exit(1)


def _init_worker(parent_pid: int) -> None:
    """Process-pool initializer: warnings go to the run records, Ctrl-C to the parent (which
    ends the pool), and the worker ends when its parent dies."""
    logging.getLogger("robotmpc").addHandler(logging.NullHandler())
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() != parent_pid:  # the parent died while this worker started
        os._exit(1)
    threading.Thread(
        target=_watch_parent, args=(parent_pid,), name="robotmpc-parent-watch", daemon=True
    ).start()


_interrupted: list[int] = []
"""The signals that ``interrupt_on_sigterm``'s handler has received (empty: none)."""


def check_interrupted() -> None:
    """Raise ``KeyboardInterrupt`` when Ctrl-C or SIGTERM came within ``interrupt_on_sigterm``:
    the solver may have swallowed the first one (CasADi turns it into a failed solve)."""
    if _interrupted:
        raise KeyboardInterrupt(f"signal {_interrupted[0]}")


@contextlib.contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` like Ctrl-C (so that ``finally``
    blocks end the pool and release the study folder), and both are remembered for
    ``check_interrupted`` (a solve that runs in this process may swallow the exception and
    report a failed solve instead; that run must not be stored). Only in the main thread, and
    only for signals with their default handler (an application's own handler is kept)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: Any) -> None:
        _interrupted.append(signum)
        raise KeyboardInterrupt(f"signal {signum}")

    defaults: dict[signal.Signals, Any] = {
        signal.SIGTERM: signal.SIG_DFL,
        signal.SIGINT: signal.default_int_handler,
    }
    installed: dict[signal.Signals, Any] = {}
    for signum, default in defaults.items():
        if signal.getsignal(signum) is default:
            installed[signum] = signal.signal(signum, interrupt)
    outermost = bool(installed)
    if outermost:
        _interrupted.clear()
    try:
        yield
    finally:
        for number, previous in installed.items():
            signal.signal(number, previous)
        if outermost:
            _interrupted.clear()


class LocalExecutor:
    """A process pool on this machine; ``workers=1`` runs every task in this process."""

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise ConfigError(f"`workers` must be an integer >= 1, got {workers!r}")
        self.workers = workers or default_workers()
        self.description = (
            "serial (this process)" if self.workers == 1 else f"process pool, {self.workers} workers"
        )
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Sequence[T]
    ) -> Iterator[tuple[int, R | BaseException]]:
        if self.workers == 1:
            for index, task in enumerate(tasks):
                try:
                    yield index, fn(task)
                except Exception as exc:  # a task that raises is data
                    yield index, exc
            return
        if self._pool is None:
            # spawn: no fork of a parent that may run threads (progress bars, clients)
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker,
                initargs=(os.getpid(),),
            )
        futures = {self._pool.submit(fn, task): index for index, task in enumerate(tasks)}
        finished = False
        try:
            for future in concurrent.futures.as_completed(futures):
                error = future.exception()
                if isinstance(error, concurrent.futures.process.BrokenProcessPool):
                    raise error
                yield futures[future], error if error is not None else future.result()
            finished = True
        finally:
            for future in futures:
                future.cancel()
            if not finished:  # stopped early (an error, Ctrl-C, SIGTERM, the caller left): end the workers
                self.terminate()

    def terminate(self) -> None:
        """Shut the pool down now: cancel what waits, terminate the workers (running tasks are lost)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            with contextlib.suppress(Exception):
                process.terminate()
        # A worker that is still starting may miss SIGTERM: poll, then SIGKILL what is left.
        deadline = time.monotonic() + 2.0
        while any(_alive(p) for p in processes) and time.monotonic() < deadline:
            time.sleep(0.02)
        for process in processes:
            if _alive(process):
                with contextlib.suppress(Exception):
                    process.kill()
        deadline = time.monotonic() + 5.0
        while any(_alive(p) for p in processes) and time.monotonic() < deadline:
            time.sleep(0.02)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class DaskExecutor:
    """Tasks on a Dask distributed cluster.

    ``DaskExecutor("tcp://HOST:PORT")`` connects to a running scheduler;
    ``DaskExecutor.local(workers)`` starts a LocalCluster on 127.0.0.1 (one thread per worker
    process) and closes it with the executor.
    """

    def __init__(self, scheduler: str, *, timeout_s: float = 30.0) -> None:
        from dask.distributed import Client

        self._cluster: Any = None
        try:
            self.client = Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Dask scheduler at {scheduler}: {exc}") from None
        self.description = f"dask scheduler {scheduler}"

    @classmethod
    def local(cls, workers: int = 2, *, processes: bool = True) -> DaskExecutor:
        """A LocalCluster on loopback with ``workers`` single-threaded workers."""
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=processes,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        self = cls.__new__(cls)
        try:
            self.client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
        self._cluster = cluster
        self.description = f"dask LocalCluster, {workers} workers"
        return self

    def map_unordered(
        self, fn: Callable[[T], R], tasks: Sequence[T]
    ) -> Iterator[tuple[int, R | BaseException]]:
        from dask.distributed import as_completed

        futures = [self.client.submit(fn, task, pure=False) for task in tasks]
        index = {future.key: i for i, future in enumerate(futures)}
        try:
            for future in as_completed(futures):
                try:
                    yield index[future.key], future.result()
                except Exception as exc:  # a task that raises (or whose worker died) is data
                    yield index[future.key], exc
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
                self._cluster = None

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


# -- one chunk of runs ---------------------------------------------------------------------


@dataclass(frozen=True)
class ChunkTask:
    """Several runs of one configuration: the unit of work sent to a worker."""

    config_id: int
    scenario: ClosedLoopScenario
    runs: tuple[RunSpec, ...]
    trajectories: bool = True


@dataclass(frozen=True)
class ChunkResult:
    """What a worker sends back: one record (and trajectory) per run."""

    config_id: int
    records: tuple[RunRecord, ...]
    trajectories: tuple[RunTrajectory, ...]
    build_time_s: float


CONTROLLER_CACHE = "study-controllers"
CONTROLLER_CACHE_SIZE = 8


def _controller(settings: ShrinkingHorizonSettings) -> tuple[ShrinkingHorizonMpc, float]:
    """The controller of ``settings``, built once per worker process and thread.

    A per-process cache (``robotmpc._cache``; per thread because an OcpSolver is not
    re-entrant): building the solvers of one configuration costs several runs' time, and a
    worker gets many chunks of the same configuration. Keeps the last few configurations.
    Returns (controller, build s; 0 when it was cached).
    """

    def build() -> ShrinkingHorizonMpc:
        controller = ShrinkingHorizonMpc(settings)
        controller.prebuild()
        return controller

    controller, built = worker_cache(CONTROLLER_CACHE, CONTROLLER_CACHE_SIZE).get(settings, build)
    return controller, controller.build_time_s if built else 0.0


def _record(run: RunSpec, result: ClosedLoopResult, wall: float) -> RunRecord:
    times = result.solve_times
    failed = [step for step in result.steps if step.failed]
    if not result.plant_ok:
        status, error = "plant_failed", f"plant integration failed: {result.plant_message}"
    elif failed:
        first = failed[0]
        status = "solver_failed"
        error = (
            f"{len(failed)} of {len(result.steps)} solves failed, first at t={first.t:.3g} s "
            f"({first.solver_status})"
        )
    else:
        status, error = "ok", ""
    e = np.asarray(result.terminal_error, dtype=float)
    v = np.asarray(result.input_variation(1.0), dtype=float)
    return RunRecord(
        run_id=run.run_id,
        config_id=run.config_id,
        replicate=run.replicate,
        seed=run.seed,
        status=status,
        error=error,
        terminal_error=tuple(float(value) for value in e),
        energy=float(result.energy),
        input_variation=tuple(float(value) for value in v),
        steps=len(result.steps),
        step_failures=len(failed),
        solve_time_total_s=float(np.sum(times)) if len(times) else 0.0,
        solve_time_max_s=float(np.max(times)) if len(times) else 0.0,
        wall_time_s=wall,
        tip_error=_tip_error(result),
        solve_time_median_s=float(np.median(times)) if len(times) else 0.0,
    )


def _tip_error(result: ClosedLoopResult) -> float:
    """How far the arm's tip ended from where it is at the target, m (NaN without a tip)."""
    model = result.settings.model
    arm = getattr(model, "tip_arm", None)
    if arm is None or model.nq is None:
        return float("nan")
    nq = model.nq
    return float(arm.tip_error(result.x[-1][:nq], np.asarray(result.settings.x_target)[:nq]))


def _error_record(run: RunSpec, message: str, scenario: ClosedLoopScenario, wall: float = 0.0) -> RunRecord:
    """The record of a run that raised: NaN for every number (nx errors, nu variations)."""
    nan = float("nan")
    model = scenario.settings.model
    return RunRecord(
        run_id=run.run_id,
        config_id=run.config_id,
        replicate=run.replicate,
        seed=run.seed,
        status="error",
        error=message,
        terminal_error=(nan,) * model.nx,
        energy=nan,
        input_variation=(nan,) * model.nu,
        steps=0,
        step_failures=0,
        solve_time_total_s=0.0,
        solve_time_max_s=0.0,
        wall_time_s=wall,
    )


def _describe(exc: BaseException) -> str:
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0] if lines else ''}".rstrip(": ")


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run every run of a chunk; a run that raises becomes an ``error`` record."""
    build = 0.0
    try:
        controller, build = _controller(task.scenario.settings)
    except Exception as exc:
        message = f"controller could not be built: {_describe(exc)}"
        return ChunkResult(
            task.config_id, tuple(_error_record(r, message, task.scenario) for r in task.runs), (), 0.0
        )
    records: list[RunRecord] = []
    trajectories: list[RunTrajectory] = []
    for run in task.runs:
        check_interrupted()  # in this process (serial): stop between runs, store nothing half-made
        started = time.perf_counter()
        try:
            result = run_scenario(dataclasses.replace(task.scenario, seed=run.seed), controller)
        except Exception as exc:  # recorded, and the study goes on
            records.append(_error_record(run, _describe(exc), task.scenario, time.perf_counter() - started))
            continue
        records.append(_record(run, result, time.perf_counter() - started))
        if task.trajectories:
            trajectories.append(RunTrajectory(run.run_id, result.t, result.x, result.u))
    return ChunkResult(task.config_id, tuple(records), tuple(trajectories), build)


def plan_chunks(study: Study, runs: Sequence[RunSpec]) -> list[ChunkTask]:
    """Group runs by configuration into chunks of ``[study] chunk`` runs.

    Chunks are ordered by their first replicate, then configuration, so that the first
    results cover every configuration.
    """
    size = study.spec.study.chunk
    by_config: dict[int, list[RunSpec]] = {}
    for run in sorted(runs, key=lambda r: r.run_id):
        by_config.setdefault(run.config_id, []).append(run)
    tasks: list[ChunkTask] = []
    for config_id, config_runs in by_config.items():
        scenario = study.configurations[config_id].scenario
        for start in range(0, len(config_runs), size):
            tasks.append(
                ChunkTask(
                    config_id,
                    scenario,
                    tuple(config_runs[start : start + size]),
                    study.spec.study.trajectories,
                )
            )
    tasks.sort(key=lambda task: (task.runs[0].replicate, task.config_id))
    return tasks


# -- a whole study ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StudyProgress:
    """Progress of one session: runs done (of ``total`` scheduled), failed, seconds so far."""

    done: int
    total: int
    failed: int
    elapsed_s: float


@dataclass(frozen=True)
class StudyRun:
    """What one session of ``run_study`` did.

    ``skipped`` runs were already stored; ``scheduled`` were to be run this session
    (after ``--limit``); ``completed`` of them were stored, ``failed`` of those did not
    end ``ok``.
    """

    directory: Path
    total: int
    skipped: int
    scheduled: int
    completed: int
    failed: int
    wall_time_s: float
    executor: str

    @property
    def runs_per_minute(self) -> float:
        return 60.0 * self.completed / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        record = dataclasses.asdict(self)
        record["directory"] = str(self.directory)
        record["runs_per_minute"] = self.runs_per_minute
        return record


def run_study(
    study: Study,
    out: str | Path,
    *,
    executor: Executor | None = None,
    resume: bool = False,
    limit: int | None = None,
    on_progress: Callable[[StudyProgress], None] | None = None,
    repair: bool = False,
) -> StudyRun:
    """Run the study into the directory ``out``; with ``resume`` only the runs not stored yet.

    Parameters
    ----------
    study: a validated study (``load_study``).
    out: the study directory (created; must be new unless ``resume``).
    executor: where the chunks run (default ``LocalExecutor()``, all cores). Not closed here.
    resume: continue a directory of the same study (same resolved definition and file
        contents; ``description`` and ``chunk`` may differ); corrupted or foreign chunks are
        moved to ``quarantine/`` and their runs run again.
    limit: run only the first ``limit`` runs by run id (stored ones count).
    on_progress: called once before the first chunk (done = 0) and after every finished chunk.
    repair: resume, and also keep one copy of every run stored twice.

    The directory is locked while the study runs (a second session refuses); SIGTERM stops
    the study like Ctrl-C (``KeyboardInterrupt``), after which it can be resumed.
    """
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ConfigError(f"`limit` must be an integer >= 1, got {limit!r}")
    with interrupt_on_sigterm():
        store = StudyStore(out)
        manifest = store.prepare(study, resume=resume or repair, repair=repair)
        try:
            return _run_prepared(study, store, manifest, executor, resume or repair, limit, on_progress)
        finally:
            store.release()


def _run_prepared(
    study: Study,
    store: StudyStore,
    manifest: dict[str, Any],
    executor: Executor | None,
    resume: bool,
    limit: int | None,
    on_progress: Callable[[StudyProgress], None] | None,
) -> StudyRun:
    out = store.directory
    runs = study.runs()
    if limit is not None:
        runs = runs[:limit]
    done = store.stored_run_ids
    pending = [run for run in runs if run.run_id not in done]
    tasks = plan_chunks(study, pending)
    own_executor = executor is None
    executor = executor or LocalExecutor()
    session: dict[str, Any] = {
        "started": _now(),
        "executor": executor.description,
        "resume": resume,
        "limit": limit,
        "skipped": len(runs) - len(pending),
        "scheduled": len(pending),
        "git": git_revision(),
        "versions": package_versions(),
    }
    if store.changed:
        session["changed"] = list(store.changed)
    if store.repairs:
        session["repairs"] = list(store.repairs)
    if (
        pending
        and done
        and (session["git"], session["versions"]) != (manifest.get("git"), manifest.get("versions"))
    ):
        logger.warning(
            "%s was started with other code or package versions than this session's; "
            "the sessions in its manifest say which runs came from which",
            out,
        )
    manifest.setdefault("sessions", []).append(session)
    store.write_manifest(manifest)
    started = time.perf_counter()
    completed = failed = 0
    if on_progress is not None:
        on_progress(StudyProgress(0, len(pending), 0, 0.0))
    outcomes = executor.map_unordered(run_chunk, tasks)
    try:
        for index, outcome in outcomes:
            check_interrupted()  # a chunk during which Ctrl-C or SIGTERM came is not stored
            if isinstance(outcome, BaseException):
                message = f"task failed: {_describe(outcome)}"
                logger.warning("chunk of configuration %d: %s", tasks[index].config_id, message)
                outcome = ChunkResult(
                    tasks[index].config_id,
                    tuple(_error_record(r, message, tasks[index].scenario) for r in tasks[index].runs),
                    (),
                    0.0,
                )
            store.write_chunk(study, outcome.records, outcome.trajectories)
            completed += len(outcome.records)
            failed += sum(record.status != "ok" for record in outcome.records)
            if on_progress is not None:
                on_progress(StudyProgress(completed, len(pending), failed, time.perf_counter() - started))
    finally:
        wall = time.perf_counter() - started
        _close(outcomes)  # a pool stopped early ends its workers now, not when garbage is collected
        session.update(finished=_now(), completed=completed, failed=failed, wall_time_s=round(wall, 3))
        store.write_manifest(manifest)
        if own_executor:
            executor.close()
    return StudyRun(
        directory=Path(out),
        total=study.n_runs,
        skipped=len(runs) - len(pending),
        scheduled=len(pending),
        completed=completed,
        failed=failed,
        wall_time_s=wall,
        executor=executor.description,
    )


def _close(iterator: Iterator[Any]) -> None:
    close = getattr(iterator, "close", None)
    if close is not None:
        close()


def _now() -> str:
    import datetime as _dt

    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
