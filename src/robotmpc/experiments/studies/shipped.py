"""Studies shipped with robotmpc as package data, found by name.

The study files of the repository's ``studies/`` folder (``figure12``: the report's figure 12
as statistics; ``mismatch``: the model-mismatch sweep of section 3c) are installed with the
package in ``robotmpc/experiments/studies/data/``, so that an installed robotmpc runs them
without the repository::

    from robotmpc.experiments.studies import load_study, shipped_studies

    shipped_studies()          # {"figure12": "report section 3d, ...", "mismatch": "..."}
    study = load_study("figure12")

A study's name is its file's stem (which is also its ``[study] name``).
``load_study`` and ``robotmpc study`` take a name wherever they take a path: a bare name
(no folder, no suffix) that is no regular file names a shipped study.
"""

from __future__ import annotations

import difflib
import os
import tomllib
from pathlib import Path

from robotmpc.errors import ConfigError

__all__ = ["SHIPPED_FOLDER", "shipped_name", "shipped_studies", "shipped_study"]

SHIPPED_FOLDER = Path(__file__).with_name("data")
"""Where the shipped study files are installed."""


def _shipped_files() -> dict[str, Path]:
    return {path.stem: path for path in sorted(SHIPPED_FOLDER.glob("*.toml"))}


def shipped_studies() -> dict[str, str]:
    """Every shipped study's name and its ``[study] description`` (empty when it has none),
    sorted by name."""
    studies = {}
    for name, path in _shipped_files().items():
        section = tomllib.loads(path.read_text(encoding="utf-8")).get("study", {})
        description = section.get("description", "") if isinstance(section, dict) else ""
        studies[name] = str(description)
    return studies


def shipped_study(name: str) -> Path:
    """The file of the shipped study ``name`` (e.g. ``"figure12"``); ``ConfigError`` naming the
    shipped studies when there is none of that name."""
    if not isinstance(name, str):
        raise ConfigError(f"`name` must be a shipped study's name (str), got {type(name).__name__}")
    files = _shipped_files()
    if name in files:
        return files[name]
    close = difflib.get_close_matches(name, list(files), n=1)
    hint = f"; did you mean `{close[0]}`?" if close else ""
    raise ConfigError(
        f"`{name}`: no such study file, and no study of that name is shipped "
        f"(shipped: {', '.join(files) or 'none'}){hint}"
    )


def shipped_name(spec: str | os.PathLike[str]) -> str | None:
    """The shipped study that ``spec`` names, or None when ``spec`` is a path to read.

    ``spec`` names a shipped study when it is a bare name (no folder part, no suffix) that is
    no regular file here, and either a shipped study has that name or nothing of that name
    exists (then ``load_study`` reports the shipped names). A file always wins over a name,
    and a folder named like a shipped study (an output folder ``figure12``, say) does not
    hide the study.
    """
    if not isinstance(spec, (str, os.PathLike)) or isinstance(spec, bytes):
        return None
    text = os.fspath(spec)
    if not isinstance(text, str) or "\0" in text:
        return None
    path = Path(text)
    if len(path.parts) != 1 or path.name != text or path.suffix or text in (".", ".."):
        return None
    try:
        if path.is_file():
            return None
        exists = path.exists()
    except OSError:
        return None
    return text if text in _shipped_files() or not exists else None
