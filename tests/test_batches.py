"""Trials in lockstep batches: the torch backend's batch equals its batch-1 runs, a study killed
in the middle of a batch ends identical, the default batch size, the twin in float64 and float32
against the native backend (the figures benchmarks.speed.gpu_check holds a GPU to)."""
from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks.analysis.tables import TIMING_COLUMNS

from benchmarks.harness.execute import default_batch
from evolution.trial.controller import GaitController
from evolution.trial.protocols import get_protocol
from evolution.trial.run import TrialConfig

ROOT = Path(__file__).resolve().parents[1]


def _torch_frames(genomes: torch.Tensor, frames: int, backend: str = "torch", dtype=torch.float64) -> torch.Tensor:
    """q after `frames` frames of the trial loop's controller and a backend, on a trial's physics."""
    config = TrialConfig.of(backend=backend)
    robot = config.load_robot()
    sim = config.simulator(len(genomes), dtype=dtype, robot=robot)
    ctrl = GaitController(robot, config.arm, get_protocol(config.protocol.name), len(genomes), arrays=sim.arrays)
    for k in range(frames):
        sim.step(ctrl.control(sim, k, genomes), check=False)
    return torch.as_tensor(sim.state.q).double()


def test_torch_batch_of_eight_equals_its_batch_one_runs():
    torch.set_num_threads(1)
    genomes = torch.rand(8, 108, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 2 - 1
    frames = 30   # a sub-episode start, its held frame and CPG frames
    batched = _torch_frames(genomes, frames)
    for k in (0, 3, 7):
        alone = _torch_frames(genomes[k:k + 1], frames)
        # Batched reductions round in another order, the batch's Newton loop runs until every
        # robot has converged (a robot alone may stop a step earlier, within the solve's
        # tolerance), and contact events grow both, so whole 470-frame evaluations part and the
        # comparison stops after 30 frames: 4.0e-12 there, measured for these robots on the
        # trials' physics at solver revision 4 (1.1e-13 at revision 3, before speculative
        # contact added contact events). A robot mixed up with its neighbours would be off by
        # whole radians.
        torch.testing.assert_close(batched[k:k + 1], alone, rtol=0, atol=2e-11)


STUDY = """\
trials = 3
arms = ["scope-6x9", "sum"]
[settings]
generations = 30
population = 6
checkpoint_every = 1
"""


def _study(study: Path, out: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    return subprocess.Popen([sys.executable, "-m", "benchmarks.ablate", "--config", str(study), "--out", str(out),
                             "--workers", "2", "--batch", "3", "--no-report"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _outputs(out: Path) -> dict:
    with (out / "results.csv").open(newline="") as f:
        rows = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]
    files = {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.glob("trials/*/trial-*/log.csv"))}
    files |= {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.glob("trials/*/trial-*/best.npz"))}
    return {"results": rows, "stats": (out / "stats.csv").read_bytes(), "files": files}


@pytest.mark.slow
def test_study_killed_in_the_middle_of_a_batch_reruns_identical(tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    whole = tmp_path / "whole"
    proc = _study(tmp_path / "study.toml", whole)
    assert proc.wait(timeout=300) == 0, proc.stderr.read()[-2000:]
    killed = tmp_path / "killed"
    proc = _study(tmp_path / "study.toml", killed)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(killed.glob("trials/*/trial-*/checkpoint.pt"))) < 3:
        time.sleep(0.05)
    time.sleep(np.random.default_rng().uniform(0.0, 1.0))   # some moment inside the batches
    proc.send_signal(signal.SIGKILL)   # the main process alone
    proc.wait()
    trials = list(killed.glob("trials/*/trial-*"))
    assert not all((d / "result.json").exists() for d in trials), "the study finished before it could be killed"
    time.sleep(1.0)   # the workers die with their parent (evolution.io.files.die_with_parent)
    proc = _study(tmp_path / "study.toml", killed)
    assert proc.wait(timeout=300) == 0, proc.stderr.read()[-2000:]
    assert _outputs(killed) == _outputs(whole)
    assert not list(killed.glob("trials/*/trial-*/checkpoint.pt"))


def test_default_batch_follows_the_cost_model():
    # Seven groups of three on two cores: whole groups keep both cores busy at the cheapest cost.
    assert default_batch([(3, 22)] * 7, 2) == 3
    # As many cores as trials: one trial per core beats any batch (a batch's wall is its chain x B).
    assert default_batch([(8, 10)], 8) == 1
    # A thousand trials on two cores: batches of at least the measured point of cheapest cost
    # below it (batch 1 costs about twice as much per evaluation).
    assert default_batch([(500, 10100)] * 2, 2) >= 8


def test_the_twin_in_float64_and_float32_follows_the_native_backend_over_ten_frames():
    torch.set_num_threads(1)
    genomes = torch.rand(4, 108, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 2 - 1
    native = _torch_frames(genomes, 10, backend="native")
    # Measured on the CPU after these 10 frames (a sub-episode start, its held frame, CPG
    # frames): float64 6.6e-14, float32 8.8e-5 (its rounding, grown by the contact events).
    err64 = (_torch_frames(genomes, 10) - native).abs().max().item()
    err32 = (_torch_frames(genomes, 10, dtype=torch.float32) - native).abs().max().item()
    assert err64 <= 1e-12
    assert 1e-6 < err32 <= 2e-4     # float32 really ran: its rounding shows
