"""The study loop on a GPU, checked in a few minutes: `python -m benchmarks.speed.gpu_check`.

1. The trial loop's first frames on the torch backend on the device, in float64 and float32,
   against the native backend's float64 run on the CPU (held to float64 and float32 rounding
   as the contact events grow it); then a few whole evaluations of trials (reported).
2. Throughput of the frame loop (controller, physics, support-polygon inputs) at large batches:
   robot-frames/s and evaluations/s, with the device synchronised before the clock is read.
3. A small study end to end (benchmarks.ablate --backend torch --device DEVICE).

`--device cpu --batches 8` runs every part at toy sizes on a machine without a GPU.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from evolution.trial.logs import read_log
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.controller import GaitController
from evolution.trial.protocols import get_protocol
from evolution.trial.run import TrialConfig, run_trials

# Trials of three evaluations (population 3, no generation); tournament 2 fits.
CHECK = dict(backend="torch", population=3, generations=0, tournament=2, checkpoint_every=1)
FRAMES = 10   # frames compared state by state (a sub-episode start, its held frame, CPG frames)
# Largest |q| difference after FRAMES frames of a trial's physics (TrialConfig.simulator: the
# Webots sets on the Mantis) against the native backend in float64. Measured on the CPU
# (tests/test_batches.py holds the same frames): torch float64 6.6e-14, torch float32 8.8e-5 (float32
# rounding, 5.3e-8 after one frame, grown by the contact events). float64 is held looser, as a
# GPU's reductions round in other orders. Later the trajectories part (contact makes them
# chaotic), so whole evaluations are reported, not held.
FLOAT64_ATOL, FLOAT32_ATOL = 1e-9, 2e-4


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _trajectory(backend: str, device, dtype, batch: int = 4, frames: int = FRAMES) -> np.ndarray:
    preset, config = get_protocol("reference"), TrialConfig.of(backend=backend)
    robot = config.load_robot()
    sim = config.simulator(batch, device or "cpu", dtype or torch.float64, robot=robot)
    ctrl = GaitController(robot, config.arm, preset, batch, arrays=sim.arrays)
    genomes = torch.rand(batch, ctrl.policy.genome_size, dtype=torch.float64,
                         generator=torch.Generator().manual_seed(1)) * 2 - 1
    genomes = genomes.to(sim.arrays.device)
    for k in range(frames):
        sim.step(ctrl.control(sim, k, genomes), check=False)
    return np.asarray(torch.as_tensor(sim.state.q).detach().cpu().double())


def _distances(out: Path, device: str, dtype, trials: int) -> np.ndarray:
    dirs = [out / f"t{k}" for k in range(trials)]
    run_trials([TrialConfig.of(trial=k, **CHECK) for k in range(trials)], dirs, resume=False,
               device=device, dtype=dtype)
    return np.array([read_log(d / "log.csv")["DistanceDifference"] for d in dirs])


def check_equal(device: str, trials: int = 2) -> bool:
    native = _trajectory("native", None, None)
    err64 = float(np.abs(_trajectory("torch", device, torch.float64) - native).max())
    err32 = float(np.abs(_trajectory("torch", device, torch.float32) - native).max())
    ok = err64 <= FLOAT64_ATOL and err32 <= FLOAT32_ATOL
    print(f"frames: after {FRAMES} frames of 4 robots, max |q - q_native(cpu, float64)|: {device} float64 "
          f"{err64:.1e} (<= {FLOAT64_ATOL:g}), {device} float32 {err32:.1e} (<= {FLOAT32_ATOL:g}) -> "
          f"{'ok' if ok else 'FAILED'}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cpu = _distances(tmp / "cpu", "cpu", torch.float64, trials)
        on64 = _distances(tmp / "dev64", device, torch.float64, trials)
        on32 = _distances(tmp / "dev32", device, torch.float32, trials)
    print(f"evaluations: {trials} trials x {cpu.shape[1]} evaluations (distance, m), cpu float64 "
          f"{np.round(cpu, 4).tolist()}; {device} float64 {np.round(on64, 4).tolist()}; {device} float32 "
          f"{np.round(on32, 4).tolist()} (reported: chaotic over 470 frames)", flush=True)
    return ok


def throughput(device: str, batch: int, frames: int, arm: str = "scope-6x9", dtype=torch.float32) -> dict:
    """The frame loop of evolution.trial at one batch size: robot-frames/s after a warm-up."""
    preset = get_protocol("reference")
    config = TrialConfig.of(arm=arm, backend="torch")
    robot = config.load_robot()
    sim = config.simulator(batch, device, dtype, robot=robot)
    ctrl = GaitController(robot, arm, preset, batch, arrays=sim.arrays)
    genomes = torch.rand(batch, ctrl.policy.genome_size, dtype=torch.float64, device=sim.device) * 2 - 1
    F = len(robot.foot_frames)
    feet = torch.zeros(frames, batch, F, 2, device=sim.device, dtype=dtype)

    def run(n, start):
        for k in range(n):
            sim.step(ctrl.control(sim, start + k, genomes), check=False)
            feet[k % frames] = sim.foot_positions()[:, :F, :2]

    run(2, 0)   # warm-up: kernels, caches
    _sync(sim.device)
    started = time.perf_counter()
    run(frames, 2)
    _sync(sim.device)
    wall = time.perf_counter() - started
    rate = batch * frames / wall
    return {"batch": batch, "robot_frames_per_s": rate, "evaluations_per_s": rate / preset.evaluation_frames}


def small_study(device: str) -> bool:
    from benchmarks import ablate

    with tempfile.TemporaryDirectory() as tmp:
        code = ablate.main(["--preset", "quick", "--arms", "scope-6x9,sum", "--trials", "2", "--generations", "1",
                            "--population", "5", "--backend", "torch", "--device", device, "--workers", "1",
                            "--out", str(Path(tmp) / "study"), "--no-report"])
        rows = (Path(tmp) / "study" / "results.csv").read_text().splitlines() if code == 0 else []
    ok = code == 0 and len(rows) == 1 + 4
    print(f"small study on {device}: exit {code}, {max(len(rows) - 1, 0)} trials in results.csv -> "
          f"{'ok' if ok else 'FAILED'}", flush=True)
    return ok


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.speed.gpu_check", description=summary(__doc__))
    p.add_argument("--device", default="cuda", help="torch device to check")
    p.add_argument("--batches", nargs="+", type=int, default=[1024, 4096, 16384], help="batch sizes to time")
    p.add_argument("--frames", type=int, default=20, help="timed frames per batch size")
    args = p.parse_args(argv)
    try:
        device = torch.device(args.device)
    except RuntimeError:
        p.error(f"--device {args.device!r}: not a torch device")
    if device.type == "cuda" and not torch.cuda.is_available():
        p.error(f"--device {args.device}: no CUDA device is available here")
    if min(args.batches) < 1 or args.frames < 1:
        p.error("--batches and --frames must be positive")
    torch.set_num_threads(1)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU, one thread"
    print(f"device {args.device} ({name}), torch {torch.__version__}", flush=True)
    started = time.perf_counter()
    ok = check_equal(args.device)
    for batch in args.batches:
        r = throughput(args.device, batch, args.frames)
        print(f"throughput float32 batch {batch:6d}: {r['robot_frames_per_s']:12,.0f} robot-frames/s = "
              f"{r['evaluations_per_s']:10,.1f} evaluations/s", flush=True)
    ok = small_study(args.device) and ok
    print(f"gpu_check {'passed' if ok else 'FAILED'} in {time.perf_counter() - started:.0f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    run_main(main)
