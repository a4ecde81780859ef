"""An exclusive lock on a study folder: one session writes a study folder at a time.

The lock is the file ``DIR/study.lock``, created atomically (``O_CREAT | O_EXCL``) and holding
the holder's pid, host, start time and a random token as JSON. A second session finds it and
refuses with one line naming the folder and the holder's pid. A lock whose process is gone
(the pid is dead on this host, a zombie, or a new process with the same pid; a kill -9 leaves
such a lock) is stale: the next session takes it over and logs so. A lock held on another
host cannot be checked from here and counts as live (remove the file by hand when its
session is gone). Released on exit, also on exceptions and Ctrl-C (``release`` in a
``finally``, or the context manager).
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import secrets
import socket
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from robotmpc.errors import ConfigError

__all__ = ["LOCK_NAME", "LOCK_NAMES", "StudyLock", "process_alive"]

logger = logging.getLogger(__name__)

LOCK_NAME = "study.lock"
_GUARD_NAME = LOCK_NAME + ".takeover"
LOCK_NAMES = (LOCK_NAME, _GUARD_NAME)
"""Files of the lock in a study folder (not part of the study)."""
_UNREADABLE_GRACE_S = 2.0  # a lock still unreadable after this is garbage, not one being written
_GUARD_STALE_S = 30.0  # a takeover guard older than this was left by a killed session


def _host() -> str:
    return socket.gethostname()


def _process_stat(pid: int) -> tuple[str | None, int | None]:
    """(state, start time in clock ticks since boot) of a process from /proc, or (None, None)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None, None
    fields = text.rpartition(")")[2].split()  # after the command name, which may hold spaces
    try:
        return fields[0], int(fields[19])
    except (IndexError, ValueError):
        return None, None


def process_alive(pid: int, start: int | None = None) -> bool:
    """Whether process ``pid`` of this host runs (not a zombie; the same process when ``start``,
    its start time in clock ticks, is known)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process: it exists
        return True
    state, started = _process_stat(pid)
    if state == "Z":
        return False
    return not (start is not None and started is not None and started != start)


class StudyLock:
    """The lock file of the study folder ``directory`` (which must exist)."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOCK_NAME
        self._token: str | None = None

    @property
    def held(self) -> bool:
        return self._token is not None

    def acquire(self) -> None:
        """Take the lock, or raise ``ConfigError`` naming the folder and the holder's pid."""
        if self._token is not None:
            return
        token = secrets.token_hex(8)
        record = {
            "pid": os.getpid(),
            "host": _host(),
            "token": token,
            "process_start": _process_stat(os.getpid())[1],
            "started": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "command": " ".join(sys.argv)[:500],
        }
        # The record is written whole to a private file first, then linked to the lock's name:
        # os.link fails if the lock exists, and a lock file is never seen half-written.
        draft = self.path.with_name(f".{self.path.name}.{token}")
        try:
            draft.write_text(json.dumps(record) + "\n", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot create its lock file: {exc.strerror}") from None
        try:
            for _ in range(50):
                try:
                    os.link(draft, self.path)
                except FileExistsError:
                    self._handle_existing()
                    continue
                except OSError as exc:
                    raise ConfigError(
                        f"{self.directory}: cannot create its lock file: {exc.strerror}"
                    ) from None
                self._token = token
                return
        finally:
            draft.unlink(missing_ok=True)
        raise ConfigError(
            f"{self.directory}: could not take its lock {self.path} (other sessions keep taking it)"
        )

    def release(self) -> None:
        """Remove the lock if this object holds it (and nobody took it over)."""
        token, self._token = self._token, None
        if token is None:
            return
        raw = self._read_raw()
        holder = _parse(raw) if raw is not None else None
        if holder is not None and holder.get("token") == token:
            try:
                self.path.unlink()
            except OSError as exc:
                logger.warning("%s: cannot remove the lock file: %s", self.path, exc.strerror)

    def __enter__(self) -> StudyLock:
        self.acquire()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, value: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()

    # -- an existing lock ---------------------------------------------------------------------

    def _read_raw(self) -> bytes | None:
        try:
            return self.path.read_bytes()
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot read its lock file: {exc.strerror}") from None

    def _handle_existing(self) -> None:
        """Raise when the existing lock is live; take it over when it is stale."""
        deadline = time.monotonic() + _UNREADABLE_GRACE_S
        while True:
            raw = self._read_raw()
            if raw is None:
                return  # released meanwhile: try again
            holder = _parse(raw)
            if holder is not None or time.monotonic() > deadline:
                break
            time.sleep(0.05)  # being written by its holder (between create and write)
        if holder is None:
            reason = "it is not a lock file that robotmpc wrote, or was left half-written"
        else:
            host, pid = holder.get("host"), holder.get("pid")
            if host != _host() or not isinstance(pid, int):
                raise self._in_use(holder)
            start = holder.get("process_start")
            if process_alive(pid, start if isinstance(start, int) else None):
                raise self._in_use(holder)
            reason = f"its holder, pid {pid} on {host}, is no longer running"
        self._take_over(raw, reason)

    def _in_use(self, holder: dict[str, Any]) -> ConfigError:
        pid, host = holder.get("pid"), holder.get("host")
        since = f" since {holder['started']}" if holder.get("started") else ""
        return ConfigError(
            f"{self.directory} is in use by another robotmpc session (pid {pid} on {host}{since}); "
            f"wait for it to end, or remove {self.path} if that process is gone"
        )

    def _take_over(self, raw: bytes, reason: str) -> None:
        """Remove the stale lock ``raw`` (unless it changed meanwhile), under a guard file so that
        two sessions taking over at once cannot remove each other's new lock."""
        guard = self.directory / _GUARD_NAME
        try:
            fd = os.open(guard, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:
            try:
                if time.time() - guard.stat().st_mtime > _GUARD_STALE_S:
                    guard.unlink(missing_ok=True)
            except OSError:
                pass
            time.sleep(0.05)
            return
        except OSError as exc:
            raise ConfigError(f"{self.directory}: cannot create {guard}: {exc.strerror}") from None
        try:
            if self._read_raw() == raw:
                logger.warning("%s: taking over a stale lock: %s", self.path, reason)
                self.path.unlink(missing_ok=True)
        finally:
            os.close(fd)
            guard.unlink(missing_ok=True)


def _parse(raw: bytes) -> dict[str, Any] | None:
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) and "token" in data else None
