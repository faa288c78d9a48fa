"""Experiment trackers: each trial's figures per generation in TensorBoard or MLflow, its
configuration as parameters.

Per generation of a trial's log (evolution.trial.logs; the step is the log's Generation):
distance/best_so_far (the paper's statistic), the generation's fitness/mean, fitness/max,
fitness/min, fitness/std, distance/mean and distance/max, its falls, and the optimizer's step
figures from steps.csv (optimizer/coverage and optimizer/qd_score: MAP-Elites'). The same
figures come from the log as the loop writes it (TrialObserver, a LoopObserver) or from a
finished trial's files (log_trial_files, which a study's driver uses).

One run per trial, which a resume continues: TensorBoard's is the trial's event directory,
MLflow's the run whose id DIR/tracking.json keeps. Before it logs, each run asks its own store
for the last generation it holds and logs only later ones (TensorBoard also purges what a
killed writer left past it), so every generation is logged once.

The libraries are the optional extra `track`: pip install 'scope-hexapod[track]'.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import logs
from ..io.files import write_json
from .loop import LoopObserver

__all__ = ["TRACKERS", "STATE", "LAST", "TrackingError", "Destination", "check_trackers", "figures",
           "log_figures", "TrialTracker", "TrialObserver", "log_trial_files", "open_run"]

TRACKERS = {"tensorboard": "tensorboard", "mlflow": "mlflow"}   # name -> the package it needs
INSTALL = "pip install 'scope-hexapod[track]'"
STATE = "tracking.json"            # a directory's MLflow run ids, by tracking URI
LAST = "distance/best_so_far"      # logged last of each generation: where it is, the others are
MLFLOW_BATCH = 900                 # metrics per MLflow log_batch call (its limit is 1,000)


class TrackingError(ValueError):
    """A tracker that cannot be used as asked; the message names it and what to do."""


@dataclass(frozen=True)
class Destination:
    """Where the trackers log. trackers: names of TRACKERS; tracking_uri: MLflow's ("": the file
    store ./mlruns); tensorboard: the event root ("": each trial's DIR/tensorboard)."""
    trackers: tuple = ()
    tracking_uri: str = ""
    tensorboard: str = ""
    experiment: str = "trials"

    def mlflow_uri(self) -> str:
        return self.tracking_uri or Path("mlruns").resolve().as_uri()


def check_trackers(names) -> tuple:
    """The tracker names, checked: TrackingError for an unknown one or one whose library is missing."""
    names = tuple(dict.fromkeys(names))
    for name in names:
        if name not in TRACKERS:
            raise TrackingError(f"--log {name!r}: not a tracker; choose {', '.join(TRACKERS)}")
        if importlib.util.find_spec(TRACKERS[name]) is None:
            raise TrackingError(f"--log {name}: the {TRACKERS[name]} package is not installed ({INSTALL})")
    return names


# --- the figures ------------------------------------------------------------------------------
def figures(distance, fitness, fell, best_before: float, step: dict | None = None) -> dict:
    """One generation's figures from its evaluations' distances, fitnesses and falls (None: the
    log records none); best_before: the best distance of the generations before it."""
    distance, fitness = np.asarray(distance, dtype=float), np.asarray(fitness, dtype=float)
    out = {"fitness/mean": float(fitness.mean()), "fitness/max": float(fitness.max()),
           "fitness/min": float(fitness.min()), "fitness/std": float(fitness.std()),
           "distance/mean": float(distance.mean()), "distance/max": float(distance.max())}
    if fell is not None:
        out["falls"] = float(np.sum(fell))
    for name, value in (step or {}).items():
        out[f"optimizer/{name}"] = float(value)
    out[LAST] = float(max(best_before, distance.max()))
    return out


def log_figures(log: np.ndarray, steps: np.ndarray | None = None, before: int | None = None) -> list:
    """[(generation, figures)] of a log (evolution.trial.logs.read_log) and its steps log, for the
    generations below `before` (None: all)."""
    starts = np.flatnonzero(np.diff(log["Generation"], prepend=-1))
    ends = np.append(starts[1:], log.size)
    has_fell = logs.FELL in log.dtype.names
    step_names = {v: k for k, v in logs.STEP_COLUMNS.items()}
    by_step = {} if steps is None else {int(row["Generation"]): {step_names.get(n, n): float(row[n])
                                                                for n in steps.dtype.names if n != "Generation"}
                                        for row in steps}
    out, best = [], -math.inf
    for start, end in zip(starts, ends):
        g = int(log["Generation"][start])
        if before is not None and g >= before:
            break
        rows = log[start:end]
        figs = figures(rows["DistanceDifference"], rows["Fitness"], rows[logs.FELL] if has_fell else None,
                       best, by_step.get(g))
        best = figs[LAST]
        out.append((g, figs))
    return out


def _read(d: Path) -> tuple:
    steps = d / "steps.csv"
    return logs.read_log(d / "log.csv"), logs.read_steps(steps) if steps.exists() else None


# --- the runs ----------------------------------------------------------------------------------
class _TensorBoardRun:
    def __init__(self, logdir: Path, params: dict):
        from torch.utils.tensorboard import SummaryWriter

        self.logged = _tensorboard_last(logdir)
        # purge_step: readers drop what a killed writer logged past the last whole generation
        self.writer = SummaryWriter(str(logdir), purge_step=self.logged + 1 if self.logged >= 0 else None)
        if self.logged < 0:
            self.writer.add_text("config", "\n".join(f"    {k} = {json.dumps(v)}" for k, v in params.items()))

    def log(self, generation: int, figs: dict) -> None:
        for key, value in figs.items():
            self.writer.add_scalar(key, value, generation)

    def artifact(self, path: Path) -> None:
        if path.suffix == ".png":
            import matplotlib.image

            self.writer.add_image(path.name, matplotlib.image.imread(path)[..., :3], dataformats="HWC")
        elif path.suffix in (".md", ".csv", ".toml", ".json"):   # shown as written (an indented block)
            self.writer.add_text(path.name, "\n".join("    " + line for line in path.read_text().splitlines()))

    def close(self, status: str) -> None:
        self.writer.close()


def _tensorboard_last(logdir: Path) -> int:
    """The last generation whose figures logdir's event files hold (-1: none)."""
    if not logdir.is_dir():
        return -1
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(logdir), size_guidance={"scalars": 0})
    events.Reload()
    if LAST not in events.Tags()["scalars"]:
        return -1
    return max(e.step for e in events.Scalars(LAST))


class _MlflowRun:
    def __init__(self, state: Path, uri: str, experiment: str, name: str, params: dict, parent: str | None):
        if "://" not in uri or uri.startswith("file:"):
            # MLflow keeps its file store in maintenance mode behind this switch; it is the local default here
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        from mlflow.entities import Param
        from mlflow.tracking import MlflowClient

        self.client, self.pending = MlflowClient(tracking_uri=uri), []
        runs = _read_state(state)
        self.run_id = runs.get(uri)
        if self.run_id is not None and self._exists():
            self.client.update_run(self.run_id, status="RUNNING")
            history = self.client.get_metric_history(self.run_id, LAST)
            self.logged = max((m.step for m in history), default=-1)
            return
        found = self.client.get_experiment_by_name(experiment)
        experiment_id = found.experiment_id if found else self.client.create_experiment(experiment)
        tags = {"mlflow.parentRunId": parent} if parent else {}
        self.run_id = self.client.create_run(experiment_id, run_name=name, tags=tags).info.run_id
        write_json(state, {"mlflow": runs | {uri: self.run_id}})
        items = [Param(k, json.dumps(v) if not isinstance(v, str) else v) for k, v in params.items()]
        for k in range(0, len(items), 100):   # MLflow's limit of params per call
            self.client.log_batch(self.run_id, params=items[k:k + 100])
        self.logged = -1

    def _exists(self) -> bool:
        from mlflow.exceptions import MlflowException

        try:
            return self.client.get_run(self.run_id).info.lifecycle_stage == "active"
        except MlflowException:
            return False

    def log(self, generation: int, figs: dict) -> None:
        from mlflow.entities import Metric

        stamp = int(time.time() * 1000)
        self.pending += [Metric(key, value, stamp, generation) for key, value in figs.items()]
        if len(self.pending) >= MLFLOW_BATCH:
            self._flush()

    def _flush(self) -> None:
        for k in range(0, len(self.pending), MLFLOW_BATCH):
            self.client.log_batch(self.run_id, metrics=self.pending[k:k + MLFLOW_BATCH])
        self.pending = []

    def artifact(self, path: Path) -> None:
        self.client.log_artifact(self.run_id, str(path))

    def close(self, status: str) -> None:
        self._flush()
        self.client.set_terminated(self.run_id, status=status)


def _read_state(path: Path) -> dict:
    try:
        runs = json.loads(path.read_text()).get("mlflow", {})
    except (OSError, ValueError, AttributeError):
        return {}
    return runs if isinstance(runs, dict) else {}


def open_run(tracker: str, d: Path, dest: Destination, name: str, params: dict, tensorboard: Path,
             parent: str | None = None):
    """One tracker's run of directory d (its state file DIR/tracking.json), continued where d has one."""
    if tracker == "tensorboard":
        return _TensorBoardRun(tensorboard, params)
    return _MlflowRun(d / STATE, dest.mlflow_uri(), dest.experiment, name, params, parent)


class TrialTracker:
    """A trial's run in each tracker of a Destination; log() passes on what a run lacks."""

    def __init__(self, d: Path, config: dict, dest: Destination, name: str, tensorboard: Path | None = None,
                 parent: dict | None = None):
        tensorboard = tensorboard or (Path(dest.tensorboard) if dest.tensorboard else d / "tensorboard")
        self.runs = [open_run(t, d, dest, name, config, tensorboard, (parent or {}).get(t)) for t in dest.trackers]

    def log(self, generation: int, figs: dict) -> None:
        for run in self.runs:
            if generation > run.logged:
                run.log(generation, figs)
                run.logged = generation

    def close(self, status: str = "FINISHED") -> None:
        for run in self.runs:
            run.close(status)


def log_trial_files(d: Path, config: dict, dest: Destination, name: str, tensorboard: Path | None = None,
                    parent: dict | None = None) -> None:
    """Log a finished trial from its files (log.csv, steps.csv): each generation its runs lack."""
    tracker = TrialTracker(d, config, dest, name, tensorboard, parent)
    try:
        for generation, figs in log_figures(*_read(d)):
            tracker.log(generation, figs)
    finally:
        tracker.close()


class TrialObserver(LoopObserver):
    """Logs each generation of a batch's trials as the loop ends it; a resumed batch first logs
    what its logs hold and its runs lack. A context manager: its runs end with the block."""

    def __init__(self, dirs, configs, dest: Destination):
        self.dirs = [Path(d) for d in dirs]
        self.trackers = [TrialTracker(d, c.to_dict(), dest, f"{c.arm} trial {c.trial}") for d, c in zip(self.dirs, configs)]
        self.pending = [[] for _ in self.dirs]     # per trial: (distance, fitness, fell) of the generation in progress
        self.best = [-math.inf] * len(self.dirs)
        self.generation, self.has_fell = 0, [True] * len(self.dirs)

    def __enter__(self):
        return self

    def __exit__(self, kind, error, tb):
        for tracker in self.trackers:
            tracker.close("FAILED" if kind else "FINISHED")

    def run_started(self, generation: int, resumed: bool) -> None:
        self.generation = generation
        if not resumed:
            return
        for b, d in enumerate(self.dirs):
            log, steps = _read(d)
            self.has_fell[b] = logs.FELL in log.dtype.names
            for g, figs in log_figures(log, steps, before=generation):
                self.trackers[b].log(g, figs)
                self.best[b] = figs[LAST]
            rows = log[log["Generation"] == generation]
            fell = rows[logs.FELL] if self.has_fell[b] else [0] * rows.size
            self.pending[b] = list(zip(rows["DistanceDifference"], rows["Fitness"], fell))

    def evaluation_logged(self, generation: int, measures: dict, ended: bool, step: dict) -> None:
        for b, row in enumerate(zip(measures["distance"], measures["fitness"], measures["fell"])):
            self.pending[b].append(row)
        if ended:
            self._log(generation, step)
        self.generation = generation + 1 if ended else generation

    def loop_done(self, wall: float, cpu: float) -> None:
        if any(self.pending):   # the last generation, which the budget ended before the optimizer did
            self._log(self.generation, {})

    def _log(self, generation: int, step: dict) -> None:
        for b, rows in enumerate(self.pending):
            distance, fitness, fell = (np.array(column) for column in zip(*rows))
            figs = figures(distance, fitness, fell if self.has_fell[b] else None, self.best[b],
                           {name: values[b] for name, values in step.items()})
            self.trackers[b].log(generation, figs)
            self.best[b], self.pending[b] = figs[LAST], []
