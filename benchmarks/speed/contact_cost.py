"""Cost of whole-body ground contact: `python -m benchmarks.speed.contact_cost [--repeats 3]`.

The native backend's CPU time per control frame on the Mantis (one core) with the trials'
physics (TrialConfig.simulator: the Webots sets, whole-body contact with every URDF collision
primitive, dynamics.collision.contact_points) against the same with foot-only contact, on the
tripod and on 16 random genomes of the trial loop (which drop the body or drag a leg now and
then). The two are timed alternately in one process and the best of the repeats
kept; the ratio is the figure (the target: within 1.5x).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from dynamics import PatternGenerator, tripod_gait
from evolution.trial.controller import GaitController
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.protocols import get_protocol
from evolution.optimizers.ssga import SSGA
from evolution.trial.run import TrialConfig

FRAMES = 470


def tripod_targets(robot) -> np.ndarray:
    sim, cpg = TrialConfig().simulator(robot=robot), PatternGenerator(robot)
    gait = torch.as_tensor(tripod_gait(robot)[None])
    out = []
    for _ in range(FRAMES):
        out.append(np.asarray(cpg(gait, sim.time, sim.joint_positions())))
        sim.step(out[-1])
    return np.array(out)


def replay(robot, whole_body: bool, targets: np.ndarray) -> float:
    """CPU seconds per robot-frame replaying targets (FRAMES, B, n_joints)."""
    config = TrialConfig.of(contact="" if whole_body else "whole_body=false")
    sim = config.simulator(targets.shape[1], robot=robot)
    start = time.process_time()
    for frame in targets:
        sim.step(frame, check=False)
    return (time.process_time() - start) / targets.shape[0] / targets.shape[1]


def genome_targets(robot, n: int = 16) -> np.ndarray:
    preset = get_protocol("reference")
    controller = GaitController(robot, "scope-6x9", preset, n)
    genomes = SSGA(controller.policy.genome_size, n, seeds=range(n), batch=n).ask()
    sim = TrialConfig().simulator(n, robot=robot)
    out = []
    for frame in range(FRAMES):
        out.append(np.asarray(controller.control(sim, frame, genomes), dtype=float))
        sim.step(out[-1])
    return np.array(out)


def main(argv=None) -> int:
    parser = Parser(prog="python -m benchmarks.speed.contact_cost", description=summary(__doc__))
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats; the fastest counts")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    robot = TrialConfig().load_robot()
    for name, targets in (("tripod", tripod_targets(robot)), ("16 random genomes", genome_targets(robot))):
        best = {True: np.inf, False: np.inf}
        for _ in range(args.repeats):
            for whole_body in (False, True):
                best[whole_body] = min(best[whole_body], replay(robot, whole_body, targets))
        print(f"{name}: feet only {best[False] * 1e6:.1f} us/frame, whole body {best[True] * 1e6:.1f} us/frame, "
              f"ratio {best[True] / best[False]:.3f}")
    return 0


if __name__ == "__main__":
    run_main(main)
