"""The native physics' fingerprint, to hold a change that must keep every bit:
`python -m benchmarks.speed.fingerprint [--frames 400]`.

Seeded random sinusoidal gaits (dynamics.RandomSinusoids: no pattern generator, no rate limit, so
the legs swing as fast as the motors turn them, slipping, hitting the torque limits and the ground
with the body) drive a trial's physics on the Mantis and on example-robot-data's solo12 and go1, at
batch 8 and batch 1. Per robot and batch it prints a sha256 over every frame's state arrays, the
frames the runaway guard redid and the solver's counts: run it before and after a change to
dynamics/native/physics.cpp and compare the lines (the seconds vary, the rest must not).
"""
from __future__ import annotations

import hashlib
import time

import numpy as np
import torch

from dynamics import RandomSinusoids
from dynamics.state import KEYS
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.run import TrialConfig

ROBOTS = {"mantis": None,
          "solo12": "package://example-robot-data/robots/solo_description/robots/solo12.urdf",
          "go1": "package://example-robot-data/robots/go1_description/urdf/go1.urdf"}
BATCHES = ((8, 1), (1, 2))      # (robots, the gaits' seed)


def fingerprint(robot: str | None, batch: int, seed: int, frames: int) -> dict:
    """The sha256 of every frame's state of `batch` random gaits on the robot (None: the Mantis)."""
    sim = (TrialConfig.of(robot=robot) if robot else TrialConfig()).simulator(batch)
    gaits = RandomSinusoids(sim.robot, batch, seed)
    digest = hashlib.sha256()
    sim.physics.solver_counts()     # from here on
    start = time.perf_counter()
    for _ in range(frames):
        sim.step(gaits.targets(sim.time))
        for key in KEYS:
            digest.update(np.ascontiguousarray(np.asarray(getattr(sim.state, key))).tobytes())
    return {"sha256": digest.hexdigest(), "redone": int(sim.refined_frames.sum()),
            "counts": sim.physics.solver_counts(), "seconds": time.perf_counter() - start}


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.speed.fingerprint", description=summary(__doc__))
    p.add_argument("--frames", type=int, default=400, help="control frames of 32 ms per robot and batch")
    args = p.parse_args(argv)
    if args.frames < 1:
        p.error(f"--frames {args.frames}: need at least 1")
    torch.set_num_threads(1)
    for name, robot in ROBOTS.items():
        for batch, seed in BATCHES:
            r = fingerprint(robot, batch, seed, args.frames)
            counts = " ".join(f"{k} {v}" for k, v in r["counts"].items())
            print(f"{name:<7} batch {batch}: {r['sha256'][:32]} redone {r['redone']} {counts} ({r['seconds']:.2f} s)",
                  flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
