"""Does a robot swapped in for the Mantis learn to walk? A fixed small study per robot.

    python -m benchmarks.validation.swapin ROBOT.urdf [ROBOT.urdf ...]

Each robot runs the same study: TRIALS trials of its default SCOPE arm (scope-LEGSx(3 x joints
per leg)), POPULATION genomes and GENERATIONS generations each (POPULATION + 2 x GENERATIONS
evaluations of 15 s), the reference protocol, the gait space `auto` (the authors' raw mapping on
the Mantis, the stance space elsewhere), a fallen robot righted in place after its evaluation
(on_fall `right`) and a fall scoring 0 (fall_scores_zero), the trials of a robot in one
lockstep batch on one core. Per robot it prints: the legs found; the stance's margin to the
joint limits (the smallest over the joints, as a share of the joint's range); the share of
fallen evaluations in the first generation (the random genomes) and over the whole study;
the median final best distance in body lengths per evaluation (dynamics.body); and the cost
(CPU seconds per evaluation, with the CPU model). The targets it is meant to meet: at most
5 % fallen over the study, and at least 1 body length per evaluation.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from benchmarks.harness.machine import cpu_model
from dynamics.body import body_length
from evolution.trial import logs
from evolution.io.cli import Parser, nonempty_path, robot_name, run_main
from evolution.trial.config import TrialConfig
from evolution.trial.run import run_trials
from scope.arms import default_arm

TRIALS, POPULATION, GENERATIONS = 5, 20, 100
TARGET_FALLEN, TARGET_LENGTHS = 0.05, 1.0
SETTINGS = {"protocol": "reference", "on_fall": "right", "fall_scores_zero": True, "gait_space": "auto",
            "checkpoint_every": 1000}
TOURNAMENT = 5   # the SSGA's (method section 6), or the whole population where it is smaller


def stance_margin(robot) -> tuple[float, str]:
    """(smallest distance of a stance angle to its nearer limit over the joint's range, that joint)."""
    lower, upper, stance = (np.asarray(a, float) for a in (robot.lower, robot.upper, robot.stance))
    share = np.minimum(stance - lower, upper - stance) / (upper - lower)
    k = int(np.argmin(share))
    return float(share[k]), robot.joint_names[k]


def study(urdf: Path, out: Path, trials: int, population: int, generations: int) -> dict:
    """Run the robot's study into `out` and return what the benchmark prints of it."""
    probe = TrialConfig.of(robot=str(urdf))
    robot = probe.load_robot()
    arm = default_arm(robot.n_legs, robot.joints_per_leg)
    configs = [TrialConfig.of(robot=str(urdf), arm=arm, seed=0, trial=k, population=population,
                              generations=generations, tournament=min(TOURNAMENT, max(population, 2)), **SETTINGS) for k in range(trials)]
    dirs = [out / robot.name / f"trial-{k}" for k in range(trials)]
    results = run_trials(configs, dirs)
    log = [logs.read_log(d / "log.csv") for d in dirs]
    length = body_length(robot)
    margin, joint = stance_margin(robot)
    return {"robot": robot.name, "legs": f"{robot.n_legs} x {robot.joints_per_leg} ({', '.join(robot.leg_names)})",
            "margin": margin, "margin_joint": joint, "arm": arm,
            "gait": configs[0].gait_space(robot).describe(configs[0].protocol.rules().frequency),
            "first": float(np.mean([l["Fell"][:population].mean() for l in log])),
            "fallen": float(np.mean(np.concatenate([l["Fell"] for l in log]))),
            "body_length": length, "best": float(np.median([r["final_best"] for r in results])) / length,
            "cpu": float(np.mean([r["cpu_seconds_per_evaluation"] for r in results]))}


def report(row: dict) -> str:
    ok = row["fallen"] <= TARGET_FALLEN and row["best"] >= TARGET_LENGTHS
    return "\n".join([
        f"{row['robot']}: {'meets' if ok else 'misses'} the targets",
        f"  legs found          {row['legs']}",
        f"  stance margin       {100 * row['margin']:.1f} % of the range from the nearer limit (joint {row['margin_joint']})",
        f"  arm, gait space     {row['arm']}; {row['gait']}",
        f"  fallen evaluations  {100 * row['first']:.1f} % in generation 0, {100 * row['fallen']:.1f} % over the study "
        f"(target <= {100 * TARGET_FALLEN:g} %)",
        f"  median final best   {row['best']:.2f} body lengths per 15 s evaluation (body length "
        f"{row['body_length']:.3f} m; target >= {TARGET_LENGTHS:g})",
        f"  cost                {row['cpu'] * 1e3:.0f} ms of CPU per evaluation"])


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.validation.swapin", description=(
        f"Run a fixed small study on each robot ({TRIALS} trials x ({POPULATION} + 2 x {GENERATIONS}) "
        "evaluations of its default SCOPE arm, fallen robots righted, falls scoring 0; a few minutes per "
        "robot on one core at 50-100 ms per evaluation) and print, per robot, the legs found, the stance's "
        "margin to the limits, the fallen share of the first generation and of the study, the median final "
        "best in body lengths per evaluation and the cost."))
    p.add_argument("robots", nargs="+", type=robot_name, help="URDF files of legged robots (or package://NAME/PATH)")
    p.add_argument("--trials", type=int, default=TRIALS, help=f"trials per robot (default {TRIALS})")
    p.add_argument("--population", type=int, default=POPULATION, help=f"the GA's population (default {POPULATION})")
    p.add_argument("--generations", type=int, default=GENERATIONS, help=f"generations per trial (default {GENERATIONS})")
    p.add_argument("--out", type=nonempty_path, help="keep the trials here (default: a temporary directory)")
    args = p.parse_args(argv)
    for flag, value, least in (("--trials", args.trials, 1), ("--population", args.population, 2)):
        if value < least:
            p.error(f"{flag} must be >= {least}, got {value}")
    if args.generations < 0:
        p.error(f"--generations must be >= 0, got {args.generations}")
    print(f"CPU: {cpu_model()}; {args.trials} trials x ({args.population} + 2 x {args.generations}) evaluations per robot")
    with tempfile.TemporaryDirectory() as scratch:
        out = args.out or Path(scratch)
        for urdf in args.robots:
            try:
                row = study(urdf, out, args.trials, args.population, args.generations)
            except (ValueError, OSError) as err:
                p.error(f"{urdf}: {err}")
            print(report(row), flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
