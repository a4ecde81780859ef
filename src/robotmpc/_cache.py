"""Per-worker caches of expensive objects (controllers, solvers), keyed and bounded.

A study's or a search's tasks run in worker processes (a process pool, Dask) that receive
many tasks of the same configuration; building a configuration's solvers costs several
runs' time, so each worker keeps the last few it built. ``worker_cache(name, maxsize)``
gives the process's cache of that name (created on first use); the registry behind it is
the only module-level mutable state of the caches. Each cache keeps one LRU store per
thread: CasADi solvers are not re-entrant, and a Dask worker may run tasks on several
threads.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, Generic, TypeVar

from robotmpc.errors import ConfigError

__all__ = ["WorkerCache", "worker_cache"]

V = TypeVar("V")


class WorkerCache(Generic[V]):
    """A keyed LRU cache of at most ``maxsize`` values per thread.

    ``get(key, build)`` returns ``(value, built)``: the cached value of ``key``, or
    ``build()`` stored under it (``built`` is then True). Keys must be hashable (frozen
    settings and problem records are).
    """

    def __init__(self, maxsize: int) -> None:
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 1:
            raise ConfigError(f"`maxsize` must be an integer >= 1, got {maxsize!r}")
        self.maxsize = maxsize
        self._local = threading.local()

    def _store(self) -> OrderedDict[Hashable, V]:
        store: OrderedDict[Hashable, V] | None = getattr(self._local, "store", None)
        if store is None:
            store = self._local.store = OrderedDict()
        return store

    def get(self, key: Hashable, build: Callable[[], V]) -> tuple[V, bool]:
        store = self._store()
        if key in store:
            store.move_to_end(key)
            return store[key], False
        value = build()
        store[key] = value
        while len(store) > self.maxsize:
            store.popitem(last=False)
        return value, True

    def discard(self, key: Hashable) -> None:
        """Forget this thread's value of ``key`` (if any)."""
        self._store().pop(key, None)

    def clear(self) -> None:
        """Forget this thread's values."""
        self._store().clear()

    def __len__(self) -> int:
        return len(self._store())

    def __contains__(self, key: Hashable) -> bool:
        return key in self._store()


_REGISTRY: dict[str, WorkerCache[Any]] = {}
_REGISTRY_LOCK = threading.Lock()


def worker_cache(name: str, maxsize: int) -> WorkerCache[Any]:
    """This process's cache called ``name`` (created with ``maxsize`` on first use)."""
    with _REGISTRY_LOCK:
        cache = _REGISTRY.get(name)
        if cache is None:
            cache = _REGISTRY[name] = WorkerCache(maxsize)
        elif cache.maxsize != maxsize:
            raise ConfigError(f"worker cache `{name}` exists with maxsize {cache.maxsize}, not {maxsize}")
        return cache
