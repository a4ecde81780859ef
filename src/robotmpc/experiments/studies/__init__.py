"""Studies: Monte Carlo runs, parameter sweeps and multi-start search, parallel or on Dask.

- ``config``: the study definition (TOML, validated), its configurations and seeds;
- ``execution``: executors (local process pool, Dask) and ``run_study``;
- ``storage``: the study directory (Parquet chunks, manifest), incremental and atomic;
- ``statistics``: per-configuration statistics; ``plots``: box plots and histograms;
- ``multistart``: diverse initial guesses for the open-loop problem, distinct local optima;
- ``shipped``: the study files shipped with robotmpc (``figure12``, ``mismatch``), by name.

Typical use (in a script, under ``if __name__ == "__main__":``: the workers are spawned)::

    from robotmpc.experiments.studies import LocalExecutor, load_study, run_study, study_statistics

    study = load_study("figure12")             # a shipped study by name, or a path to a file
    with LocalExecutor(workers=2) as executor:
        run_study(study, "out/figure12", executor=executor, limit=16)   # 16 of its 1600 runs
    print(study_statistics("out/figure12").format_table())
"""

from robotmpc.experiments.studies.config import Configuration, RunSpec, Study, load_study, parse_study
from robotmpc.experiments.studies.execution import (
    DaskExecutor,
    Executor,
    LocalExecutor,
    StudyProgress,
    StudyRun,
    run_study,
)
from robotmpc.experiments.studies.multistart import LocalOptimum, MultistartResult, multistart
from robotmpc.experiments.studies.shipped import shipped_studies, shipped_study
from robotmpc.experiments.studies.statistics import StudyStatistics, study_statistics
from robotmpc.experiments.studies.storage import StudyStore

__all__ = [
    "Configuration",
    "DaskExecutor",
    "Executor",
    "LocalExecutor",
    "LocalOptimum",
    "MultistartResult",
    "RunSpec",
    "Study",
    "StudyProgress",
    "StudyRun",
    "StudyStatistics",
    "StudyStore",
    "load_study",
    "multistart",
    "parse_study",
    "run_study",
    "shipped_studies",
    "shipped_study",
    "study_statistics",
]
