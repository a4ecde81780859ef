"""Limits that protect the machine from inputs that would not finish or not fit in memory.

Each limit has a documented default and can be raised on purpose through an environment
variable ``ROBOTMPC_MAX_<NAME>`` (for example ``ROBOTMPC_MAX_INTERVALS=20000``). A value
beyond its limit is refused before any work starts, with one line that names the field, the
limit and the variable that raises it.

| name | default | what it bounds |
|---|---|---|
| intervals | 5,000 | shooting intervals of one problem (N; tf / h of a horizon) |
| steps | 100,000 | sampling steps of one closed loop (tf / delta, duration / delta) |
| starts | 10,000 | starts of one multi-start search |
| runs | 100,000 | runs of one study (configurations x seeds) |
| samples | 10,000,000 | points of the terminal region's sampling check |
| grid | 10,000 | points of a region-of-attraction map |
"""

from __future__ import annotations

import os
from types import MappingProxyType

from robotmpc.errors import ConfigError

__all__ = ["DEFAULT_LIMITS", "check_limit", "limit"]

DEFAULT_LIMITS = MappingProxyType(
    {
        "intervals": 5_000,
        "steps": 100_000,
        "starts": 10_000,
        "runs": 100_000,
        "samples": 10_000_000,
        "grid": 10_000,
    }
)
"""The default of each limit (see the module docstring)."""


def _variable(name: str) -> str:
    return f"ROBOTMPC_MAX_{name.upper()}"


def limit(name: str) -> int:
    """The limit ``name``: ``ROBOTMPC_MAX_<NAME>`` when set (an integer >= 1), else the default."""
    if name not in DEFAULT_LIMITS:
        raise ValueError(f"unknown limit {name!r}")
    text = os.environ.get(_variable(name))
    if text is None or not text.strip():
        return DEFAULT_LIMITS[name]
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"{_variable(name)} must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise ConfigError(f"{_variable(name)} must be an integer >= 1, got {value}")
    return value


def check_limit(value: int | float, name: str, field: str) -> None:
    """Refuse ``value`` of ``field`` when it exceeds the limit ``name``: a ConfigError saying
    the limit and how to raise it."""
    top = limit(name)
    if value > top:
        shown = f"{value:g}" if isinstance(value, float) else str(value)
        raise ConfigError(
            f"`{field}` = {shown} exceeds the limit of {top:,} {name}; set {_variable(name)} to raise it"
        )
