"""Trials run by CMA-ES and MAP-Elites (`--optimizer`): a batch killed mid-generation resumes to
the bytes of an uninterrupted one, a log generation is the optimizer's own step, MAP-Elites'
steps log holds its archive's coverage and QD score per step, and a trial directory of one
optimizer does not resume under another."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ribs.archives import GridArchive

from benchmarks.harness import records
from evolution.trial import logs
from evolution.trial.config import TrialConfig
from evolution.io.files import read_npz, read_torch, write_torch
from evolution.trial.loop import LoopObserver
from evolution.optimizers.map_elites import CELLS
from evolution.trial.run import TrialError, run_trials

TIMING = ("wall_seconds", "seconds_per_evaluation", "cpu_seconds_per_evaluation")
# 40 evaluations: CMA-ES's lambda is 18 on SCOPE's 108 genes, so two generations and a third
# begun; MAP-Elites tells its 4 initial genomes, then 36 of its first batch of 64.
SMALL = dict(population=4, tournament=2, generations=18, checkpoint_every=1, seed=2)
KILLED_AT = 23   # evaluations begun; the last checkpoint is after the 22nd (mid-generation)


class Kill(LoopObserver):
    """Stops the loop (as a kill would) when evaluation n ends, before the optimizer hears of it."""

    def __init__(self, n: int):
        self.n = n

    def evaluation_done(self, improved, distance, genomes, where):
        self.n -= 1
        if self.n == 0:
            raise KeyboardInterrupt


def _outputs(d: Path) -> dict:
    result = json.loads((d / "result.json").read_text())
    steps = d / "steps.csv"
    return {"log": (d / "log.csv").read_bytes(), "result": {k: v for k, v in result.items() if k not in TIMING},
            "best": {k: v.tobytes() for k, v in read_npz(d / "best.npz").items()},
            "steps": steps.read_bytes() if steps.exists() else None}


def _check_steps(d: Path) -> np.ndarray:
    """d's steps log, checked against pyribs' own archive given the log's evaluations step by
    step (stability ratio the descriptor, fitness the objective): a row per finished step, its
    coverage and QD score those of the archive at the step's end, neither ever falling."""
    log, steps = logs.read_log(d / "log.csv"), logs.read_steps(d / "steps.csv")
    archive = GridArchive(solution_dim=1, dims=(CELLS,), ranges=[(0.0, 1.0)])
    expected = []
    for generation in range(log["Generation"][-1] + 1):
        rows = log[log["Generation"] == generation]
        archive.add(np.zeros((len(rows), 1)), rows["Fitness"], rows["StabilityRatio"][:, None])
        expected.append((generation, archive.stats.coverage, archive.stats.qd_score))
    # the last step's row is written only once the step is finished
    assert len(steps) in (len(expected), len(expected) - 1)
    assert steps.tolist() == expected[:len(steps)]
    assert ((0 <= steps["Coverage"]) & (steps["Coverage"] <= 1)).all()
    assert (np.diff(steps["Coverage"]) >= 0).all() and (np.diff(steps["QDScore"]) >= 0).all()
    return steps


def test_a_map_elites_trial_logs_coverage_and_qd_score_per_step(tmp_path):
    # 5 evaluations: the initial genomes (MAP-Elites' step 0, then a checkpoint), 2 of step 1
    config = TrialConfig.of(optimizer="map-elites", population=3, tournament=2, generations=1, checkpoint_every=1,
                         seed=5)
    d = tmp_path / "trial"
    with pytest.raises(KeyboardInterrupt):
        run_trials([config], [d], observer=Kill(4))
    # a resume checks the steps log against the checkpoint as it checks the log
    steps = (d / "steps.csv").read_bytes()
    for damaged, reason in ((None, "missing"), (steps[:-1], "lost rows"), (steps[:-2] + b"9\n", "is not the one")):
        (d / "steps.csv").unlink(missing_ok=True)
        if damaged is not None:
            (d / "steps.csv").write_bytes(damaged)
        with pytest.raises(TrialError, match=f"steps.csv.*{reason}"):
            run_trials([config], [d])
    (d / "steps.csv").write_bytes(steps)
    saved = (d / "checkpoint.pt").read_bytes()   # a checkpoint of before steps.csv does not resume
    write_torch(d / "checkpoint.pt", {k: v for k, v in read_torch(d / "checkpoint.pt").items()
                                      if k not in ("steps_bytes", "steps_tail")})
    with pytest.raises(TrialError, match="counts no bytes of steps.csv"):
        run_trials([config], [d])
    (d / "checkpoint.pt").write_bytes(saved)
    run_trials([config], [d])
    assert (d / "steps.csv").read_text().splitlines()[0] == "Generation,Coverage,QDScore"
    steps = _check_steps(d)
    assert len(steps) == 1 and steps["Coverage"][0] > 0
    assert json.loads((d / "result.json").read_text())["step_name"] == "iteration"
    # a study's record of the trial keeps its steps log, and a damaged one is a damaged trial
    records.record(d, tmp_path / "record")
    records.restore(tmp_path / "record", tmp_path / "restored")
    assert (tmp_path / "restored" / "steps.csv").read_bytes() == (d / "steps.csv").read_bytes()
    records.check(tmp_path / "record", config)
    (tmp_path / "record" / "steps.csv").write_text("Generation,Coverage,QDScore\n0,0.5\n")
    with pytest.raises(TrialError, match="steps log"):
        records.check(tmp_path / "record", config)


@pytest.mark.slow
@pytest.mark.parametrize("optimizer, steps, settings, killed_at", [
    ("cmaes", [0] * 18 + [1] * 18 + [2] * 4, {}, KILLED_AT),
    # step 1 (a batch of 64) ends with evaluation 68, after the checkpoint at 64 (every 6), and
    # the kill before 69 leaves its steps row beyond what that checkpoint counts
    ("map-elites", [0] * 4 + [1] * 64 + [2] * 4, {"generations": 34, "checkpoint_every": 3}, 69)])
def test_a_killed_batch_resumes_to_the_bytes_of_an_uninterrupted_one(optimizer, steps, settings, killed_at, tmp_path):
    settings = SMALL | settings
    configs = [TrialConfig.of(trial=k, optimizer=optimizer, **settings) for k in range(2)]
    whole = [tmp_path / f"whole{k}" for k in range(2)]
    run_trials(configs, whole)
    killed = [tmp_path / f"killed{k}" for k in range(2)]
    with pytest.raises(KeyboardInterrupt):
        run_trials(configs, killed, observer=Kill(killed_at))
    assert all((d / "checkpoint.pt").exists() and not (d / "result.json").exists() for d in killed)
    if optimizer == "map-elites":   # two steps' rows written, one counted by the checkpoint
        for d in killed:
            header, first, _ = (d / "steps.csv").read_bytes().splitlines(keepends=True)
            assert int(read_torch(d / "checkpoint.pt")["steps_bytes"]) == len(header + first)
    shutil.copytree(killed[0], tmp_path / "other")
    run_trials(configs, killed)
    for a, b in zip(whole, killed):
        assert _outputs(a) == _outputs(b)
        rows = (a / "log.csv").read_text().splitlines()[1:]
        assert [int(r.split(",")[0]) for r in rows] == steps   # the optimizer's own step
        assert _outputs(a)["steps"] is None if optimizer == "cmaes" else len(_check_steps(a)) == 2
    assert _outputs(whole[0])["log"] != _outputs(whole[1])["log"]
    # the killed trial resumed under another optimizer is refused in one line
    other = "map-elites" if optimizer == "cmaes" else "cmaes"
    proc = subprocess.run([sys.executable, "-m", "evolution.trial", "--optimizer", other, "--trial", "0",
                           "--population", "4", "--tournament", "2", "--generations", str(settings["generations"]),
                           "--checkpoint-every", str(settings["checkpoint_every"]), "--seed", "2",
                           "--out", str(tmp_path / "other"), "--resume"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "optimizer" in proc.stderr, proc.stderr
    assert not (tmp_path / "other" / "result.json").exists()
