"""Trials run by CMA-ES and MAP-Elites (`--optimizer`): a batch killed mid-generation resumes to
the bytes of an uninterrupted one, a log generation is the optimizer's own step, and a trial
directory of one optimizer does not resume under another."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from evolution.config import TrialConfig
from evolution.files import read_npz
from evolution.loop import LoopObserver
from evolution.trial import run_trials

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
    return {"log": (d / "log.csv").read_bytes(), "result": {k: v for k, v in result.items() if k not in TIMING},
            "best": {k: v.tobytes() for k, v in read_npz(d / "best.npz").items()}}


@pytest.mark.slow
@pytest.mark.parametrize("optimizer, steps", [("cmaes", [0] * 18 + [1] * 18 + [2] * 4),
                                              ("map-elites", [0] * 4 + [1] * 36)])
def test_a_killed_batch_resumes_to_the_bytes_of_an_uninterrupted_one(optimizer, steps, tmp_path):
    configs = [TrialConfig(trial=k, optimizer=optimizer, **SMALL) for k in range(2)]
    whole = [tmp_path / f"whole{k}" for k in range(2)]
    run_trials(configs, whole)
    killed = [tmp_path / f"killed{k}" for k in range(2)]
    with pytest.raises(KeyboardInterrupt):
        run_trials(configs, killed, observer=Kill(KILLED_AT))
    assert all((d / "checkpoint.pt").exists() and not (d / "result.json").exists() for d in killed)
    shutil.copytree(killed[0], tmp_path / "other")
    run_trials(configs, killed)
    for a, b in zip(whole, killed):
        assert _outputs(a) == _outputs(b)
        rows = (a / "log.csv").read_text().splitlines()[1:]
        assert [int(r.split(",")[0]) for r in rows] == steps   # the optimizer's own step
    assert _outputs(whole[0])["log"] != _outputs(whole[1])["log"]
    # the killed trial resumed under another optimizer is refused in one line
    other = "map-elites" if optimizer == "cmaes" else "cmaes"
    proc = subprocess.run([sys.executable, "-m", "evolution.trial", "--optimizer", other, "--trial", "0",
                           "--population", "4", "--tournament", "2", "--generations", "18", "--checkpoint-every",
                           "1", "--seed", "2", "--out", str(tmp_path / "other"), "--resume"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "optimizer" in proc.stderr, proc.stderr
    assert not (tmp_path / "other" / "result.json").exists()
