"""Replay a saved genome on a fresh robot and report how far it walks (the authors'
`test_final_individual`): `python -m evolution.replay GENOME.npz --seconds T`."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from dynamics import ContactParams, Simulator, load_robot

from .controller import GaitController
from .files import read_npz
from .presets import get_preset
from .trial import TrialConfig


def replay(config: TrialConfig, genome: np.ndarray, seconds: float = 15.0) -> dict:
    """Run one genome from a standing start, recording the trajectory frame by frame."""
    if not (np.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds must be > 0, got {seconds!r}")
    robot, preset = load_robot(config.robot), get_preset(config.preset)
    sim = Simulator(robot, backend=config.backend, substep=config.substep,
                    contact=ContactParams(friction=config.friction))
    controller = GaitController(robot, config.arm, preset, 1, config.sensor_noise, [config.streams()[1]])
    genome = torch.as_tensor(np.asarray(genome, dtype=np.float64)).reshape(1, -1)
    if genome.shape[1] != controller.policy.genome_size:
        raise ValueError(f"genome has {genome.shape[1]} genes, arm {config.arm!r} needs "
                         f"{controller.policy.genome_size}")
    frames = int(round(seconds / sim.frame))
    times, poses, joints = [sim.time], [sim.base_pose()[0].numpy().copy()], [sim.joint_positions()[0].numpy().copy()]
    for n in range(frames):
        sim.step(controller.control(sim, n, genome))
        times.append(sim.time)
        poses.append(sim.base_pose()[0].numpy().copy())
        joints.append(sim.joint_positions()[0].numpy().copy())
    poses = np.array(poses)
    return {"distance": float(np.linalg.norm(poses[-1, :2] - poses[0, :2])), "times": np.array(times),
            "base_pose": poses, "joint_positions": np.array(joints),
            "history": controller.history.matrix()[0].numpy().copy()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evolution.replay", description=__doc__.splitlines()[0])
    p.add_argument("genome", type=Path, help="best.npz written by a trial")
    p.add_argument("--seconds", type=float, default=15.0)
    args = p.parse_args(argv)
    if not args.genome.is_file():
        p.error(f"no such file: {args.genome}")
    saved = read_npz(args.genome)
    missing = {"genome", "config"} - set(saved)
    if missing:
        p.error(f"{args.genome} lacks {sorted(missing)}: not a genome written by evolution.trial")
    config = TrialConfig.from_dict(json.loads(str(saved["config"])))
    result = replay(config, saved["genome"], args.seconds)
    print(f"{config.arm}: walked {result['distance']:.3f} m in {args.seconds:g} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
