"""Studies shipped as package data: found by name, loaded as from their file in ``studies/``.

The repository's ``studies/*.toml`` are the files robotmpc installs; a bare name that is no
file here names one (``load_study("figure12")``, ``robotmpc study figure12``), a file of that
name wins, and a folder of that name (an output folder, say) does not hide the study.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

import robotmpc
from robotmpc.errors import ConfigError
from robotmpc.experiments.studies import load_study, shipped_studies, shipped_study
from robotmpc.experiments.studies.shipped import shipped_name

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = Path(robotmpc.__file__).resolve().parent
REPOSITORY_STUDIES = sorted((ROOT / "studies").glob("*.toml"))

TINY = """
[study]
name = "local"
seed = 1
seeds = 1

[base]
tf = 1.0
h = 0.1
delta = 0.5
"""


def test_every_repository_study_is_shipped_under_its_name():
    assert {path.stem for path in REPOSITORY_STUDIES} >= {"figure12", "mismatch"}
    shipped = shipped_studies()
    assert set(shipped) == {path.stem for path in REPOSITORY_STUDIES}
    for path in REPOSITORY_STUDIES:
        section = tomllib.loads(path.read_text(encoding="utf-8"))["study"]
        assert section["name"] == path.stem  # a study's name is its file's stem
        assert shipped[path.stem] == section["description"]
        # the installed file is the repository's file, byte for byte
        assert shipped_study(path.stem).read_bytes() == path.read_bytes()
        assert shipped_study(path.stem).is_relative_to(PACKAGE)  # inside the installed package


@pytest.mark.parametrize("name", ["figure12", "mismatch"])
def test_a_shipped_study_loads_by_name_as_from_its_file(name):
    by_name = load_study(name)
    by_path = load_study(ROOT / "studies" / f"{name}.toml")
    assert by_name.fingerprint() == by_path.fingerprint()
    assert by_name.resolved() == by_path.resolved()
    assert by_name.n_runs == by_path.n_runs and by_name.replicate_seeds == by_path.replicate_seeds
    assert [c.settings for c in by_name.configurations] == [c.settings for c in by_path.configurations]
    assert by_name.source == name  # messages and manifests say how to run it again
    assert load_study(Path(name)).fingerprint() == by_path.fingerprint()  # as the command line passes it


def test_a_file_wins_over_a_name_and_a_folder_does_not_hide_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "figure12").mkdir()  # e.g. `--out figure12` of an earlier run
    assert load_study("figure12").name == "figure12"
    (tmp_path / "mismatch").write_text(TINY)
    assert load_study("mismatch").name == "local"
    (tmp_path / "other").mkdir()
    with pytest.raises(ConfigError, match="is a folder, not a study file"):
        load_study("other")


def test_an_unknown_name_lists_the_shipped_studies(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"`figur12`: no such study file.*figure12, mismatch.*`figure12`\?"):
        load_study("figur12")
    with pytest.raises(ConfigError, match=r"no such study file"):
        load_study("missing.toml")  # a path, as before
    with pytest.raises(ConfigError, match="must be a shipped study's name"):
        shipped_study(Path("figure12"))  # type: ignore[arg-type]


def test_only_a_bare_name_can_name_a_shipped_study(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shipped_name("figure12") == "figure12" and shipped_name(Path("mismatch")) == "mismatch"
    assert shipped_name("unknown") == "unknown"  # nothing of that name here: reported as unknown
    for path in ("figure12.toml", "studies/figure12", "./figure12", ".", ""):
        assert shipped_name(path) is None, path
