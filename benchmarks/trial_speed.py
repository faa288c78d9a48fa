"""Where a trial's time goes: evaluations per second per core, and the share of a control
frame's wall time in physics, in SCOPE and the policy, and in the pattern generator and
bookkeeping. `python -m benchmarks.trial_speed [--arms scope-6x9 sum] [--batches 1 8 32] [--evaluations N]`."""
from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch

from evolution import trial as trial_module
from evolution.presets import get_preset
from evolution.trial import TrialConfig


class _Timed:
    """Wraps a callable and adds its wall time to a bucket."""

    def __init__(self, fn, bucket: str, totals: dict):
        self.fn, self.bucket, self.totals = fn, bucket, totals

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.totals[self.bucket] += time.perf_counter() - start

    def __getattr__(self, name):
        return getattr(self.fn, name)


def measure(arm: str, evaluations: int, preset: str = "reference", batch: int = 1,
            backend: str = "native") -> dict:
    """One batch of `batch` trials of `evaluations` evaluations each, on one core: the frame
    loop's speed (its setup, a second or so per batch, left out: a study's trials are hours)."""
    totals: dict = defaultdict(float)
    original = trial_module._Batch.__init__

    def instrumented(self, *args, **kwargs):
        original(self, *args, **kwargs)
        self.sim.step = _Timed(self.sim.step, "physics", totals)
        self.controller.policy = _Timed(self.controller.policy, "policy", totals)
        self.controller.cpg = _Timed(self.controller.cpg, "cpg", totals)
        self.controller._cpg_numpy = _Timed(self.controller._cpg_numpy, "cpg", totals)
        self._record_support = _Timed(self._record_support, "stability", totals)
        self._stable_frames = _Timed(self._stable_frames, "stability", totals)

    population = max(5, evaluations - 2 * ((evaluations - 5) // 2))
    generations = (evaluations - population) // 2
    configs = [TrialConfig(arm=arm, preset=preset, population=population, generations=generations,
                           checkpoint_every=10**6, trial=k, backend=backend) for k in range(batch)]

    loop = trial_module._Batch.run
    clock = {}

    def timed_loop(self, *args, **kwargs):   # the frame loop only, not the batch's setup
        start, cpu = time.perf_counter(), time.process_time()
        try:
            return loop(self, *args, **kwargs)
        finally:
            clock["wall"], clock["cpu"] = time.perf_counter() - start, time.process_time() - cpu

    def run():
        trial_module._Batch.run = timed_loop
        try:
            with tempfile.TemporaryDirectory() as out:
                trial_module.run_trials(configs, [Path(out) / f"t{k}" for k in range(batch)])
        finally:
            trial_module._Batch.run = loop
        return clock["wall"], clock["cpu"]

    wall, cpu = run()   # the speed, without the timers' own overhead
    trial_module._Batch.__init__ = instrumented
    try:
        timed_wall, _ = run()   # the shares of a frame
    finally:
        trial_module._Batch.__init__ = original
    n = (population + 2 * generations) * batch
    frames = (population + 2 * generations) * get_preset(preset).evaluation_frames
    shares = {k: v / timed_wall for k, v in totals.items()}
    shares["bookkeeping"] = 1 - sum(shares.values())
    return {"arm": arm, "batch": batch, "evaluations": n, "wall": wall, "evaluations_per_s": n / wall,
            "evaluations_per_cpu_s": n / cpu, "us_per_frame": 1e6 * wall / frames, "shares": shares}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.trial_speed", description=__doc__.splitlines()[0])
    p.add_argument("--arms", nargs="+", default=["scope-6x9", "sum"])
    p.add_argument("--batches", nargs="+", type=int, default=[1, 8, 32])
    p.add_argument("--evaluations", type=int, default=10, help="per trial")
    p.add_argument("--preset", default="reference")
    p.add_argument("--backend", default="native", choices=("native", "torch"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # one core, as the study's workers run
    print(f"one core, {args.backend} backend, preset {args.preset}, {args.evaluations} evaluations of "
          f"{get_preset(args.preset).evaluation_frames} frames per trial; us/frame is per batch frame")
    print("eval/s: evaluations per second of wall time (per CPU second in brackets); shares of a frame's "
          "wall time from a second, timed run")
    print(f"{'arm':<12} {'batch':>5} {'eval/s':>7} {'(cpu)':>7} {'us/frame':>9} {'physics':>8} {'policy':>7} "
          f"{'cpg':>6} {'stability':>9} {'other':>6}")
    for arm in args.arms:
        for batch in args.batches:
            r = measure(arm, args.evaluations, args.preset, batch, args.backend)
            s = r["shares"]
            print(f"{arm:<12} {batch:5d} {r['evaluations_per_s']:7.2f} {r['evaluations_per_cpu_s']:7.2f} "
                  f"{r['us_per_frame']:9.0f} "
                  f"{s['physics']:8.1%} {s['policy']:7.1%} {s['cpg']:6.1%} {s['stability']:9.1%} "
                  f"{s['bookkeeping']:6.1%}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
