"""A study in the experiment trackers (evolution.trial.tracking): a run for the study, with its seed
and settings as parameters and, once the report is written, its tables, figures and report as
artifacts; and a run per trial, its figures per generation, logged from the trial's files as
the trial finishes.

The driver logs, from the files it writes: a trial run by a local worker or on a Ray node
(whose files the driver receives, benchmarks.harness.cluster) is logged alike, and a study
resumed or restored from records logs each trial's generations once. TensorBoard's runs are
under OUT/tensorboard (the study's as `study`, each trial's at its path below OUT); MLflow's
are in the experiment named after the study, the trials' nested in the study's, their ids kept
in OUT/tracking.json and each trial directory's tracking.json.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from evolution.trial.tracking import Destination, log_trial_files, open_run

__all__ = ["StudyTracker"]


class StudyTracker:
    """The study's runs and its trials'; close() (or the with block) ends the study's runs."""

    def __init__(self, out: Path, study, dest: Destination):
        self.out, self.dest = Path(out), dataclasses.replace(dest, experiment=study.name)
        d = study.to_dict()
        params = {"seed": d["seed"], "trials": d["trials"], "arms": d["arms"],
                  **{f"settings.{k}": v for k, v in d["settings"].items()}}
        self.root = Path(self.dest.tensorboard) if self.dest.tensorboard else self.out / "tensorboard"
        self.runs = {t: open_run(t, self.out, self.dest, f"study {study.name}", params, self.root / "study")
                     for t in self.dest.trackers}
        self.parent = {t: run.run_id for t, run in self.runs.items() if hasattr(run, "run_id")}
        self.status = "FAILED"

    def __enter__(self):
        return self

    def __exit__(self, kind, error, tb):
        self.close(self.status if kind is None else "FAILED")

    def trial_finished(self, task) -> None:
        """Log a finished trial's generations that its runs lack."""
        where = task.out.relative_to(self.out)
        log_trial_files(task.out, task.config.to_dict(), self.dest, where.as_posix(), self.root / where, self.parent)

    def finished(self, files) -> None:
        """The study's tables, figures and report (those of `files` that exist) as artifacts."""
        for path in files:
            if Path(path).is_file():
                for run in self.runs.values():
                    run.artifact(Path(path))
        self.status = "FINISHED"

    def close(self, status: str) -> None:
        for run in self.runs.values():
            run.close(status)
        self.runs = {}
