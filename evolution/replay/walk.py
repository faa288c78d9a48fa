"""Replay a saved genome on a fresh robot and report how far it walks (the authors'
`test_final_individual`): `python -m evolution.replay GENOME.npz --seconds T`.

The source may also be a trial directory (its best.npz), a study's output directory (its best
trial, or the best trial of `--arm`), or a recording that `evolution.trial --record` kept
(best_evaluation.npz, or a trial directory with `--recorded`): that one is shown as it was run,
not replayed. `--html OUT.html` writes the walk as an interactive 3-D page (evolution.replay.viewer).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import torch

from dynamics.collision import contact_points
from dynamics.damage import resolve

from ..io.bounds import BOUNDS
from ..io.cli import Parser, nonempty_path, summary
from ..trial.controller import GaitController
from ..io.files import check_output_file, read_npz
from ..trial.injury import hold
from ..trial.recording import check as check_recording
from ..trial.run import TrialConfig


def replay(config: TrialConfig, genome: np.ndarray, seconds: float = 15.0, damaged: bool = False) -> dict:
    """Run one genome from a standing start, recording the trajectory frame by frame. damaged: on the
    robot as the trial's damage leaves it (dynamics.damage), in force from the start."""
    if not (np.isfinite(seconds) and 0 < seconds <= BOUNDS["seconds"]):
        raise ValueError(f"seconds must be in (0, {BOUNDS['seconds']:g}], got {seconds!r}")
    robot, protocol = config.load_robot(), config.protocol.rules()
    sim = config.simulator(robot=robot)
    controller = GaitController(robot, config.arm, protocol, 1, config.protocol.sensor_noise, [config.streams()[1]],
                                arrays=sim.arrays, gait_space=config.gait_space(robot))
    genome = torch.as_tensor(np.asarray(genome, dtype=np.float64)).reshape(1, -1)
    if genome.shape[1] != controller.policy.genome_size:
        raise ValueError(f"genome has {genome.shape[1]} genes, arm {config.arm!r} needs "
                         f"{controller.policy.genome_size}")
    frames = int(round(seconds / sim.frame))
    times, poses, joints, forces = [], [], [], []
    locked, held = np.zeros(0, dtype=int), None
    if damaged:
        if not config.damage:
            raise ValueError("--damaged: the trial has no damage")
        impairment = resolve(config.injury, robot, sim.contact_points())
        sim.impair(impairment.effort, impairment.lost)
        locked, held = np.flatnonzero(impairment.locked), sim.joint_positions().numpy().copy()

    def keep():
        times.append(sim.time)
        poses.append(sim.base_pose()[0].numpy().copy())
        joints.append(sim.joint_positions()[0].numpy().copy())
        forces.append(sim.contact_forces()[0].numpy().copy())

    keep()
    for n in range(frames):
        sim.step(hold(sim.arrays, controller.control(sim, n, genome), locked, held))
        keep()
    poses = np.array(poses)
    return {"distance": float(np.linalg.norm(poses[-1, :2] - poses[0, :2])), "times": np.array(times),
            "base_pose": poses, "joint_positions": np.array(joints), "contact_forces": np.array(forces),
            "history": controller.history.matrix()[0].numpy().copy()}


RECORDING = "best_evaluation.npz"   # what evolution.trial --record keeps


def best_trial(study: Path, arm: str | None = None) -> Path:
    """The directory of a study's trial with the largest final best distance (of `arm`, if given)."""
    try:
        with (study / "results.csv").open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if arm is None or r["arm"] == arm]
        best = study / max(rows, key=lambda r: float(r["final_best"]))["dir"] if rows else None
    except (csv.Error, KeyError, TypeError, ValueError, UnicodeDecodeError) as err:
        raise ValueError(f"{study}/results.csv is not a study's results table ({type(err).__name__}: {err})") from None
    if best is None:
        raise ValueError(f"{study}/results.csv has no finished trial" + (f" of arm {arm!r}" if arm else ""))
    if not best.resolve().is_relative_to(study.resolve()):
        raise ValueError(f"{study}/results.csv: its best trial's dir {str(best.relative_to(study))!r} is outside the study")
    return best


def load_source(source: Path, arm: str | None = None, recorded: bool = False) -> tuple[TrialConfig, dict]:
    """(config, saved arrays) of a genome file, a recording, a trial directory or a study output.

    ValueError, naming the path, for anything else, or for a source of another arm than `arm`.
    """
    if source.is_dir():
        if (source / "results.csv").is_file():
            source = best_trial(source, arm)
        source = source / (RECORDING if recorded else "best.npz")
    if not source.is_file():
        hint = " (the trial was not run with --record)" if recorded and source.name == RECORDING else ""
        raise ValueError(f"no such file: {source}{hint}")
    try:
        saved = read_npz(source)
        config = TrialConfig.from_dict(json.loads(str(saved["config"])))
    except (OSError, ValueError, KeyError, EOFError, TypeError) as err:
        raise ValueError(f"{source} is not a genome or recording written by evolution.trial ({err})") from None
    if "genome" not in saved:
        raise ValueError(f"{source} holds no genome")
    try:   # checked as a trial's is: its robot loads, its arm is one and fits it (the page shows them)
        config.validate()
    except ValueError as err:
        raise ValueError(f"{source}: its configuration is not one a trial runs: {err}") from None
    if arm is not None and config.arm != arm:
        raise ValueError(f"{source} is a genome of arm {config.arm!r}, not {arm!r}")
    return config, saved


def damaged_joints(config: TrialConfig, robot) -> tuple:
    """The joints a trial's damage strikes (the viewer colours the links below them); () for none."""
    if not config.damage:
        return ()
    return resolve(config.injury, robot, contact_points(robot, False)).joints


def main(argv=None) -> int:
    p = Parser(prog="python -m evolution.replay", description=summary(__doc__))
    p.add_argument("source", type=nonempty_path, help="best.npz, a recording, a trial directory or a study's output")
    p.add_argument("--seconds", type=float, default=15.0, help="how long to replay a genome (s)")
    p.add_argument("--html", type=nonempty_path, help="write the walk as a self-contained 3-D page here")
    p.add_argument("--arm", help="the arm of the genome (a study: the best trial of this arm)")
    p.add_argument("--damaged", action="store_true", help="replay the genome on the robot as the trial's damage "
                   "leaves it, in force from the start (the viewer marks the damaged leg either way)")
    p.add_argument("--recorded", action="store_true",
                   help=f"show the trial's recorded best evaluation ({RECORDING}, from --record) as it ran")
    args = p.parse_args(argv)
    try:
        if not (np.isfinite(args.seconds) and 0 < args.seconds <= BOUNDS["seconds"]):
            raise ValueError(f"--seconds must be in (0, {BOUNDS['seconds']:g}], got {args.seconds!r}")
        if args.html is not None:
            check_output_file(args.html)
        config, saved = load_source(args.source, args.arm, args.recorded)
        if "base_pose" in saved:   # a recording: shown as it was run
            check_recording(saved)
            recording = saved
            what = f"walked {float(saved['distance']):.3f} m in its recorded evaluation"
        else:
            recording = replay(config, saved["genome"], args.seconds, args.damaged)
            what = f"walked {recording['distance']:.3f} m in {args.seconds:g} s"
        if args.html is not None:
            from .viewer import write_html
            robot = config.load_robot()
            damage = config.damage and f", damage {config.damage}, " + ("in force" if args.damaged else "not in force")
            size = write_html(args.html, robot, recording, f"{config.arm} trial {config.trial} (seed {config.seed}"
                              f"{damage or ''})", damaged=damaged_joints(config, robot))
            what += f"; {args.html} ({size / 1e6:.1f} MB)"
    except (ValueError, OSError) as err:
        p.error(str(err))
    print(f"{config.arm}: {what}")
    return 0

