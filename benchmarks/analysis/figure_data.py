"""What a study's report shows, computed from its trials and kept as data files in OUT/data/,
so that the report (benchmarks.analysis.report) only reads and draws:

- curves.npz: each finished trial's best-so-far distance per SSGA generation of budget
  (`evolution.trial.logs.best_so_far_by_budget`: the SSGA's own generations, and the same budget for
  the other optimizers), with an index (JSON) of its setting, arm and directory;
- plausibility.json: the evaluations that went farther than the authors' farthest Webots run;
- steps.json: the last row of each trial's steps log (steps.csv: MAP-Elites' archive coverage
  and QD score), with its setting, arm and directory; empty where no trial has one;
- best.npz: the study's best plausible trial, its best genome replayed from a fresh start for
  long enough to fill the pose history (base pose, joints, ground forces and the history
  matrix, as evolution.replay records them), and what it is (JSON);
- dct.npz: alike, for the best plausible trial of a SCOPE arm (the best trial's, where that
  is one), with the block its arm keeps; absent where the study has no SCOPE arm, whose
  policies see no DCT;
- replay-ARM.npz: each arm's best plausible trial replayed alike for one evaluation.

`compute` writes them (atomically, each file whole or absent); `read` gives them back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.analysis import authors
from evolution.trial import directory, logs
from evolution.io.files import read_npz, write_json, write_npz

__all__ = ["FigureData", "compute", "read"]

FOLDER = "data"
RECORDED = ("times", "base_pose", "joint_positions", "contact_forces", "history")


@dataclass(frozen=True)
class FigureData:
    curves: dict            # setting -> arm -> [best-so-far per SSGA generation of budget, one per trial]
    far: list               # [{"dir", "evaluation", "distance", "final_best"}] past the authors' farthest
    farthest: float         # the authors' farthest final best (m)
    evaluations: int        # evaluations in all the trials
    best: dict              # the best plausible trial's replay: RECORDED arrays + "meta"
    replays: list           # per arm, alike
    dct: dict | None        # the best plausible SCOPE trial's replay, alike ("meta" with "keep"); None: no SCOPE arm
    redone: list = ()       # frames the runaway guard redid, one count per trial (result.json's refined_frames)
    steps: list = ()        # [{"setting", "arm", "dir", "Generation", "Coverage", "QDScore", ...}]: final steps rows


def _replayed(task, row: dict, seconds: float) -> dict:
    from evolution.replay.walk import replay

    recording = replay(task.config, read_npz(task.out / "best.npz")["genome"], seconds)
    meta = {key: row[key] for key in ("dir", "arm", "trial", "setting")} | {
        "final_best": float(row["final_best"]), "distance": recording["distance"]}
    return {key: recording[key] for key in RECORDED} | {"meta": meta}


def _write_recording(path: Path, recording: dict, **meta) -> None:
    write_npz(path, compress=True, meta=np.array(json.dumps(recording["meta"] | meta)),
              **{key: recording[key] for key in RECORDED})


def compute(out: Path, tasks: list, table: list) -> None:
    """Write OUT/data/ from the finished trials (`table`: results rows; `tasks`: the study's)."""
    from dynamics import FRAME
    from evolution.trial.controller import HISTORY_LENGTH

    folder = out / FOLDER
    folder.mkdir(exist_ok=True)
    task_of = {t.out: t for t in tasks}
    trial_logs = {row["dir"]: logs.read_log(out / row["dir"] / "log.csv") for row in table}
    index = [{key: row[key] for key in ("setting", "arm", "dir")} for row in table]
    # on the SSGA's generations of budget, so that optimizers whose own steps differ share one axis
    write_npz(folder / "curves.npz", compress=True, index=np.array(json.dumps(index)),
              **{f"curve_{i}": logs.best_so_far_by_budget(trial_logs[row["dir"]],
                                                          task_of[out / row["dir"]].config.ga.population)
                 for i, row in enumerate(table)})

    farthest = float(authors.read_summary(authors.SUMMARY)["final_best"].max())
    far, evaluations = [], 0
    for row in table:
        distance = trial_logs[row["dir"]]["DistanceDifference"]
        far += [{"dir": row["dir"], "evaluation": int(i) + 1, "distance": float(distance[i]),
                 "final_best": float(row["final_best"])} for i in np.flatnonzero(distance > farthest)]
        evaluations += int(distance.size)
    # frames the runaway guard redid at finer substeps: a trial whose physics gains energy shows it
    redone = [int(json.loads((out / row["dir"] / "result.json").read_text()).get("refined_frames", 0)) for row in table]
    write_json(folder / "plausibility.json", {"farthest": farthest, "evaluations": evaluations, "far": far,
                                              "redone": redone})

    final_steps = []
    for row in table:
        path = out / row["dir"] / directory.STEPS
        if path.is_file():
            last = logs.read_steps(path)[-1]
            final_steps.append({key: row[key] for key in ("setting", "arm", "dir")}
                               | {name: last[name].item() for name in last.dtype.names})
    write_json(folder / "steps.json", final_steps)

    # the figures show gaits: a trial whose best is a simulator failure is left out of them
    shown = [r for r in table if float(r["final_best"]) <= farthest] or table

    def filled(row: dict) -> dict:   # replayed for an evaluation, and long enough to fill the history
        preset = task_of[out / row["dir"]].config.protocol.rules()
        fill = HISTORY_LENGTH * (1 if preset.push_every_frame else preset.subepisode_frames)
        return _replayed(task_of[out / row["dir"]], row, max(preset.evaluation_frames, fill) * FRAME)

    best = max(shown, key=lambda r: float(r["final_best"]))
    recording = filled(best)
    evaluation = task_of[out / best["dir"]].config.protocol.rules().evaluation_frames * FRAME
    _write_recording(folder / "best.npz", recording, evaluation_seconds=evaluation)
    scope_rows = [r for r in shown if r["kind"] == "scope"]
    if scope_rows:
        row = max(scope_rows, key=lambda r: float(r["final_best"]))
        _write_recording(folder / "dct.npz", recording if row is best else filled(row),
                         keep=[int(k) for k in row["keep"].split("x")])
    else:
        (folder / "dct.npz").unlink(missing_ok=True)

    for old in folder.glob("replay-*.npz"):
        old.unlink()
    for arm in dict.fromkeys(r["arm"] for r in shown):
        row = max((r for r in shown if r["arm"] == arm), key=lambda r: float(r["final_best"]))
        task = task_of[out / row["dir"]]
        seconds = task.config.protocol.rules().evaluation_frames * FRAME
        _write_recording(folder / f"replay-{arm}.npz", _replayed(task, row, seconds), evaluation_seconds=seconds)


def _recording(path: Path) -> dict:
    saved = read_npz(path)
    return {key: saved[key] for key in RECORDED} | {"meta": json.loads(str(saved["meta"]))}


def read(out: Path) -> FigureData:
    """The data files `compute` wrote in OUT/data/ (ValueError naming a missing or bad one)."""
    folder = out / FOLDER
    try:
        saved = read_npz(folder / "curves.npz")
        index, curves = json.loads(str(saved["index"])), {}
        for i, entry in enumerate(index):
            curves.setdefault(entry["setting"], {}).setdefault(entry["arm"], []).append(saved[f"curve_{i}"])
        plausibility = json.loads((folder / "plausibility.json").read_text())
        steps = json.loads((folder / "steps.json").read_text()) if (folder / "steps.json").is_file() else []
        best = _recording(folder / "best.npz")
        dct = _recording(folder / "dct.npz") if (folder / "dct.npz").is_file() else None
        replays = [_recording(folder / f"replay-{arm}.npz")
                   for arm in dict.fromkeys(entry["arm"] for entry in index)
                   if (folder / f"replay-{arm}.npz").is_file()]
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{folder}: the report's data files are missing or damaged ({err}); "
                         "rerun the study's command to compute them") from None
    return FigureData(curves, plausibility["far"], plausibility["farthest"], plausibility["evaluations"],
                      best, replays, dct, plausibility.get("redone", []), steps)
