"""Where a trial's time goes: evaluations per second per core, and the share of a control
frame's wall time in physics, in SCOPE and the policy, and in the pattern generator and
bookkeeping. `python -m benchmarks.speed.trial_speed [--arms scope-6x9 sum] [--batches 1 8 32] [--evaluations N]`.

Beside them, MuJoCo's physics-only evaluation rate from the same run (benchmarks.speed.throughput:
its real-time factor on the tripod at its chosen step, on one core, divided by an evaluation's
simulated seconds) and each row's evaluations per CPU second against it (the target: 5x)."""
from __future__ import annotations

import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

from benchmarks.harness.machine import cpu_model
from benchmarks.speed.throughput import mujoco_sweep, why_chosen
from dynamics import FRAME
from dynamics.simulator import substeps_per_frame
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.protocols import get_protocol
from evolution.trial.loop import LoopObserver
from evolution.trial.run import TrialConfig, run_trials

# The smallest trial: a population of the default tournament size (5), no generation.
MIN_EVALUATIONS = TrialConfig().ga.tournament


class _Timed:
    """A callable that adds its wall time to a bucket."""

    def __init__(self, fn, bucket: str, totals: dict):
        self.fn, self.bucket, self.totals = fn, bucket, totals

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.totals[self.bucket] += time.perf_counter() - start


class StageTimer(LoopObserver):
    """Adds each stage's wall time to a bucket, and keeps the frame loop's own wall and CPU time."""

    def __init__(self, time_stages: bool):
        self.time_stages = time_stages
        self.totals: dict = defaultdict(float)
        self.wall = self.cpu = 0.0

    def timed(self, stage: str, fn):
        return _Timed(fn, stage, self.totals) if self.time_stages else fn

    def loop_done(self, wall: float, cpu: float) -> None:
        self.wall += wall
        self.cpu += cpu


def measure(arm: str, evaluations: int, protocol: str = "reference", batch: int = 1,
            backend: str = "native") -> dict:
    """One batch of `batch` trials of `evaluations` evaluations each, on one core: the frame
    loop's speed (its setup, a second or so per batch, left out: a study's trials are hours)."""
    if evaluations < MIN_EVALUATIONS:
        raise ValueError(f"evaluations={evaluations}: need at least {MIN_EVALUATIONS}")
    population = max(MIN_EVALUATIONS, evaluations - 2 * ((evaluations - MIN_EVALUATIONS) // 2))
    generations = (evaluations - population) // 2
    configs = [TrialConfig.of(arm=arm, protocol=protocol, population=population, generations=generations,
                           checkpoint_every=10**6, trial=k, backend=backend) for k in range(batch)]

    def run(time_stages: bool) -> StageTimer:
        observer = StageTimer(time_stages)
        with tempfile.TemporaryDirectory() as out:
            run_trials(configs, [Path(out) / f"t{k}" for k in range(batch)], observer=observer)
        return observer

    plain = run(False)    # the speed, without the timers' own overhead
    timed = run(True)     # the shares of a frame
    n = (population + 2 * generations) * batch
    frames = (population + 2 * generations) * get_protocol(protocol).evaluation_frames
    shares = {k: v / timed.wall for k, v in timed.totals.items()}
    shares["bookkeeping"] = 1 - sum(shares.values())
    substeps = substeps_per_frame(configs[0].physics.substep)
    return {"us_per_robot_substep": 1e6 * plain.wall * shares["physics"] / (frames * batch * substeps),
            "arm": arm, "batch": batch, "evaluations": n, "wall": plain.wall, "evaluations_per_s": n / plain.wall,
            "evaluations_per_cpu_s": n / plain.cpu, "us_per_frame": 1e6 * plain.wall / frames, "shares": shares}


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.speed.trial_speed", description=summary(__doc__))
    p.add_argument("--arms", nargs="+", default=["scope-6x9", "sum"], help="arms to time")
    p.add_argument("--batches", nargs="+", type=int, default=[1, 8, 32], help="trials per lockstep batch")
    p.add_argument("--evaluations", type=int, default=10,
                   help=f"evaluations per trial, at least {MIN_EVALUATIONS} (a population of the tournament size)")
    p.add_argument("--protocol", default="reference", help="the trials' protocol (method section 8)")
    p.add_argument("--backend", default="native", choices=("native", "torch"), help="physics backend")
    args = p.parse_args(argv)
    if args.evaluations < MIN_EVALUATIONS:
        p.error(f"--evaluations {args.evaluations}: need at least {MIN_EVALUATIONS} (a trial's first "
                f"evaluations are a population of at least the tournament size, {MIN_EVALUATIONS})")
    torch.set_num_threads(1)  # one core, as the study's workers run
    seconds = get_protocol(args.protocol).evaluation_frames * FRAME
    mj_rows, mj = mujoco_sweep(TrialConfig().load_robot())
    mujoco_rate = mj["physics"] / seconds
    print(f"CPU: {cpu_model()}")
    print(f"MuJoCo physics only: {mj['physics']:.1f} x RT at {mj['step']:g} s ({why_chosen(mj_rows, mj)}), "
          f"{mujoco_rate:.2f} evaluations of {seconds:.2f} s per CPU second, "
          f"{1e6 * mj['step'] / mj['physics']:.1f} us per step")
    print(f"one core, {args.backend} backend, protocol {args.protocol}, {args.evaluations} evaluations of "
          f"{get_protocol(args.protocol).evaluation_frames} frames per trial; us/frame is per batch frame")
    print("eval/s: evaluations per second of wall time (per CPU second in brackets); shares of a frame's "
          "wall time from a second, timed run; x MuJoCo: eval/s per CPU second over MuJoCo's; "
          "us/substep: the physics share's time per robot-substep")
    print(f"{'arm':<12} {'batch':>5} {'eval/s':>7} {'(cpu)':>7} {'us/frame':>9} {'physics':>8} {'policy':>7} "
          f"{'cpg':>6} {'stability':>9} {'other':>6} {'x MuJoCo':>8} {'us/substep':>10}")
    measure(args.arms[0], 5, args.protocol, 1, args.backend)   # warm-up: the process's first trial pays one-off costs
    for arm in args.arms:
        for batch in args.batches:
            r = measure(arm, args.evaluations, args.protocol, batch, args.backend)
            s = r["shares"]
            print(f"{arm:<12} {batch:5d} {r['evaluations_per_s']:7.2f} {r['evaluations_per_cpu_s']:7.2f} "
                  f"{r['us_per_frame']:9.0f} "
                  f"{s['physics']:8.1%} {s['policy']:7.1%} {s['cpg']:6.1%} {s['stability']:9.1%} "
                  f"{s['bookkeeping']:6.1%} {r['evaluations_per_cpu_s'] / mujoco_rate:8.2f} "
                  f"{r['us_per_robot_substep']:10.1f}", flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
