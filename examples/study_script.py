"""A Monte Carlo study from a script: the report's figure-12 study, its first runs only.

A process pool spawns its workers, which import this file again: the work must sit under
``if __name__ == "__main__":``. ``limit`` keeps the run short (here 16 of the 1600 runs,
one or more of every configuration); drop it for the whole study.

Run: python examples/study_script.py [OUT_DIR]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from robotmpc.experiments.studies import LocalExecutor, load_study, run_study, study_statistics

STUDY = Path(__file__).resolve().parents[1] / "studies" / "figure12.toml"


def main(out: Path) -> None:
    study = load_study(STUDY)  # validated; ConfigError naming the key
    with LocalExecutor(workers=2) as executor:  # or DaskExecutor.local(2), DaskExecutor("tcp://...")
        run = run_study(study, out / "figure12", executor=executor, limit=16)
    print(f"{run.completed} runs stored, {run.failed} failed, {run.runs_per_minute:.0f} runs/min")
    print(study_statistics(out / "figure12").format_table())


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="robotmpc-study-")))
