"""Frames the runaway guard redoes on random sinusoidal gaits: `python -m benchmarks.speed.redo`.

Seeded random sinusoidal targets (dynamics.RandomSinusoids) go straight to the Simulator of a
trial's physics (TrialConfig.simulator), with no pattern generator and no rate limit, so the
motors swing the legs as fast as they can. Each substep (16 ms, and as --substep asks) prints the frames redone
per 1,000 by guard (depth: a contact sphere ends a substep deeper than state.SUSPECT_DEPTH in
the ground; speed: a speed past state.SUSPECT_SPEED or a non-finite state) and by the kind of
the deepest sphere (foot or body), and why that sphere went deep: where it was at the start of
the substep that it ended deep (above the ground; in it with its start-of-substep law pushing;
in it with the law not pushing, the point leaving). The redone frames are replayed from their
start, unguarded, on the torch twin, substep by substep, to tell these apart.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
import torch

from benchmarks.harness.machine import cpu_model
from dynamics import RandomSinusoids
from dynamics import state as contract
from dynamics import torch_rigid_body as rb
from dynamics.state import KEYS
from dynamics.torch_backend import PhysicsState
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.run import TrialConfig

GUARDS = ("depth", "speed")
KINDS = ("foot", "body")
WHY = ("from above", "in, pushing", "in, leaving")


def run(substep: float, gaits: int, seconds: float, seed: int, robot=None) -> dict:
    """Drive `gaits` random gaits for `seconds` on a trial's physics at `substep`: the frames, the
    frames redone and the redone frames' starts (state arrays, targets) for the diagnosis."""
    sim = TrialConfig.of(substep=substep).simulator(gaits, robot=robot)
    params = RandomSinusoids(sim.robot, gaits, seed)
    frames = int(round(seconds / sim.frame))
    counts = getattr(sim.physics, "solver_counts", dict)
    counts()   # from here on
    starts, start = [], time.perf_counter()
    for _ in range(frames):
        before = {k: np.array(getattr(sim.state, k)) for k in KEYS}
        targets = params.targets(sim.time)
        refined = sim.refined_frames.copy()
        sim.step(targets)
        for b in np.flatnonzero(sim.refined_frames > refined):
            starts.append(({k: before[k][b] for k in KEYS}, targets[b]))
    return {"sim": sim, "frames": frames * gaits, "redone": int(sim.refined_frames.sum()), "starts": starts,
            "seconds": time.perf_counter() - start, "counts": counts()}


def diagnose(sim, starts: list, chunk: int = 64) -> Counter:
    """Replay each redone frame from its start on the torch twin, unguarded, substep by substep:
    per frame the guards it trips and, for the depth guard, the kind of the deepest sphere at the
    first substep end past SUSPECT_DEPTH and where that sphere was at that substep's start."""
    twin = TrialConfig.of(backend="torch", substep=sim.substep).simulator(min(chunk, len(starts)), robot=sim.robot).physics
    c, n_feet, radius = twin.contact, twin.points.n_feet, twin.point_radius
    out = Counter()
    for begin in range(0, len(starts), chunk):
        part = starts[begin:begin + chunk]
        arrays = {k: torch.as_tensor(np.stack([s[0][k] for s in part])) for k in KEYS}
        targets = torch.as_tensor(np.stack([s[1] for s in part]))
        state = PhysicsState(arrays["q"], arrays["v"], arrays["anchor"], arrays["touching"], arrays["last_force"])
        pos, vel, _ = rb.point_kinematics(twin.tree, rb.kinematics(twin.tree, state.q, state.v))
        found = torch.zeros(len(part), dtype=torch.bool)
        for _ in range(sim.substeps):
            state = twin.substep(state, targets, arrays["base_force"])
            end, _, _ = rb.point_kinematics(twin.tree, rb.kinematics(twin.tree, state.q, state.v))
            depth = radius - end[..., 2]
            deepest = depth.argmax(-1)
            for b in np.flatnonzero((depth.amax(-1) > contract.SUSPECT_DEPTH) & ~found):
                i = int(deepest[b])
                d0, vz = float(radius[i] - pos[b, i, 2]), float(vel[b, i, 2])
                why = WHY[0] if d0 <= 0 else WHY[1] if c.stiffness * d0 > c.damping * vz else WHY[2]
                out[("depth", KINDS[i >= n_feet], why)] += 1
                found[b] = True
            pos, vel = end, rb.point_kinematics(twin.tree, rb.kinematics(twin.tree, state.q, state.v))[1]
        fast = ~(torch.isfinite(state.q).all(1) & (state.v.abs() < contract.SUSPECT_SPEED).all(1))
        for b in range(len(part)):
            if bool(fast[b]):
                out[("speed",)] += 1
            if not bool(found[b]) and not bool(fast[b]):
                out[("neither",)] += 1   # the replay's rounding differs from the native run's
    return out


def main(argv=None) -> int:
    parser = Parser(prog="python -m benchmarks.speed.redo", description=summary(__doc__))
    parser.add_argument("--substep", type=float, nargs="+", default=[0.016, 0.008, 0.032],
                        help="substeps (s) to measure, each dividing the 32 ms frame")
    parser.add_argument("--gaits", type=int, default=20, help="random gaits, stepped as one batch")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per gait")
    parser.add_argument("--seed", type=int, default=0, help="seed of the gaits")
    parser.add_argument("--no-diagnosis", action="store_true",
                        help="count the frames redone only (no replay on the torch twin)")
    args = parser.parse_args(argv)
    if not 1 <= args.gaits <= 1000:
        parser.error(f"--gaits must be in [1, 1000], got {args.gaits}")
    if not (np.isfinite(args.seconds) and 0.032 <= args.seconds <= 3600):
        parser.error(f"--seconds must be in [0.032, 3600], got {args.seconds}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    for h in args.substep:
        try:
            TrialConfig.of(substep=h)   # a trial's substep: > 0 and dividing the control frame
        except ValueError as err:
            parser.error(f"--substep {h!r}: {err}")
    torch.set_num_threads(1)
    print(f"CPU: {cpu_model()}; {args.gaits} random sinusoidal gaits x {args.seconds:g} s, seed {args.seed}, "
          f"a trial's physics (TrialConfig.simulator), guards: depth > {contract.SUSPECT_DEPTH} m, "
          f"speed > {contract.SUSPECT_SPEED} m/s or rad/s")
    robot = TrialConfig().load_robot()
    for h in args.substep:
        result = run(h, args.gaits, args.seconds, args.seed, robot)
        frames, redone = result["frames"], result["redone"]
        line = (f"{h * 1e3:g} ms: {redone} of {frames} frames redone, {1e3 * redone / frames:.1f} per 1,000 "
                f"({result['seconds']:.1f} s)")
        counts = result["counts"]
        if counts.get("substeps"):
            line += (f"; {counts['solves'] / counts['substeps']:.2f} Newton solves a substep"
                     + (f", {1e3 * counts['entered'] / counts['substeps']:.2f} spheres entering after a solve "
                        "per 1,000 substeps" if "entered" in counts else ""))
        if not args.no_diagnosis and redone:
            why = diagnose(result["sim"], result["starts"])
            per = lambda n: f"{1e3 * n / frames:.1f}"
            depth = sum(n for k, n in why.items() if k[0] == "depth")
            line += f"\n  by guard (per 1,000): depth {per(depth)}, speed {per(why[('speed',)])}"
            line += "\n  by kind (per 1,000): " + ", ".join(
                f"{kind} {per(sum(n for k, n in why.items() if k[0] == 'depth' and k[1] == kind))}" for kind in KINDS)
            line += "\n  why (per 1,000): " + ", ".join(
                f"{kind} {w} {per(why[('depth', kind, w)])}" for kind in KINDS for w in WHY)
            if why[("neither",)]:
                line += f"\n  {why[('neither',)]} redone frames trip neither guard on the twin's replay (rounding)"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
