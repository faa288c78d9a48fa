"""Simulator speed against MuJoCo: `python -m benchmarks.speed.throughput [--torch-batches 1,16,256,4096]`.

Real-time factor (simulated seconds per CPU second) of the native backend on the Mantis on
one core, and of MuJoCo on the same URDF walking the same tripod. Like is compared with like:
each engine runs at the largest step whose 15 s tripod distance stays within 5 % of its own
smallest-step distance. "physics" replays a recorded target sequence (the same motion, no
pattern generator); "loop" is the closed loop with the pattern generator reading the joints.
Times are this process's CPU time, single-threaded: other load on the machine does not count,
and any extra thread would. Then the native backend's cost per robot of a substep and of a
frame, and its throughput at batch 1, 16 and 256 on one and on two threads (wall clock, as
threads share the CPU time; on a loaded machine the two-thread figure is a lower bound).
"""
from __future__ import annotations

import time
from contextlib import contextmanager

import mujoco
import numpy as np
import torch

from benchmarks.harness.machine import cpu_model
from dynamics import FRAME, ContactParams, PatternGenerator, ServoParams, SimulationDiverged, tripod_gait
from dynamics.validation import mujoco_address, mujoco_spec, mujoco_state
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.config import PhysicsConfig
from evolution.trial.run import TrialConfig

FRAMES = 470                                    # one evaluation, 15.04 s (method section 5)
NATIVE_STEPS = (0.002, 0.004, 0.008, 0.016, 0.032)
BATCHES = (1, 16, 256)
MUJOCO_STEPS = (0.001, 0.002, 0.004, 0.008, 0.016)
TOLERANCE = 0.05                                # distance off the smallest step's, relative


# --- MuJoCo on the same URDF ---------------------------------------------------------------------

class MujocoWalker:
    """The Mantis in MuJoCo, stepped like `dynamics.Simulator` (32 ms frames of held targets).

    The servo is a position actuator with the same gains and torque limits: kp = Kd Kp and
    kv = Kd equal the Webots-like servo as long as the commanded velocity Kp (target - q) stays
    under its limit, which the pattern generator's 5 deg clamp guarantees (0.87 < 10 rad/s).
    contact, servo: default the sets a trial of the robot runs (TrialConfig.physics), as the
    native rows do.
    """

    def __init__(self, robot, timestep: float, contact: ContactParams | None = None,
                 servo: ServoParams | None = None):
        trial = TrialConfig().physics.params(robot)
        contact, servo = contact or trial["contact"], servo or trial["servo"]
        spec = mujoco_spec(robot.path)
        spec.option.timestep = timestep
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST   # stiff servo damping
        # Pyramidal cones with friction 12 regularize the normal force by mu^2: feet sink through.
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spheres = 0
        for geom in spec.geoms:     # only the foot spheres touch the ground, as in pinocchio
            sphere = geom.type == mujoco.mjtGeom.mjGEOM_SPHERE
            spheres += sphere
            geom.contype, geom.conaffinity, geom.friction[0] = int(sphere), 0, contact.friction
        if spheres != robot.n_legs:
            raise RuntimeError(f"{robot.path}: MuJoCo imported {spheres} foot spheres for {robot.n_legs} legs")
        floor = spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1])
        floor.contype, floor.conaffinity, floor.friction[0] = 0, 1, contact.friction
        for name, effort in zip(robot.joint_names, robot.effort):
            actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            actuator.set_to_position(kp=servo.velocity_gain * servo.position_gain, kv=servo.velocity_gain)
            actuator.forcelimited, actuator.forcerange = True, [-effort, effort]
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.qadr, _ = mujoco_address(robot, self.model)
        self.substeps = round(FRAME / timestep)
        self.start = mujoco_state(robot, self.model, native(robot).standing_configuration(),
                                  np.zeros(robot.model.nv))
        self.reset()

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:], self.data.qvel[:] = self.start
        mujoco.mj_forward(self.model, self.data)
        self.time = 0.0

    def step(self, targets) -> None:
        self.data.ctrl[:] = np.asarray(targets).reshape(-1)
        mujoco.mj_step(self.model, self.data, self.substeps)
        self.time += FRAME
        if self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:   # MuJoCo resets silently
            raise RuntimeError(f"MuJoCo diverged at t = {self.time:.3f} s (timestep {self.model.opt.timestep})")

    def joint_positions(self) -> torch.Tensor:
        return torch.as_tensor(self.data.qpos[self.qadr])[None]

    def base_pose(self) -> torch.Tensor:
        """(1, 7) like Simulator.base_pose: position and quaternion xyzw."""
        return torch.as_tensor(self.data.qpos[[0, 1, 2, 4, 5, 6, 3]])[None]


# --- measuring -----------------------------------------------------------------------------------

def native(robot, substep: float = PhysicsConfig.substep, batch: int = 1, threads: int = 1):
    """The native backend with a trial's physics (TrialConfig.simulator) at `substep`."""
    return TrialConfig.of(substep=substep).simulator(batch, robot=robot, threads=threads)


@contextmanager
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def walk(engine, robot, frames: int = FRAMES):
    """The tripod in closed loop from a fresh start: (distance, targets (frames, n), CPU s)."""
    engine.reset()
    cpg, gait = PatternGenerator(robot), torch.as_tensor(tripod_gait(robot))[None]
    start = engine.base_pose()[0, :2].clone()
    targets = []
    began = time.process_time()
    for _ in range(frames):
        target = cpg(gait, engine.time, engine.joint_positions())
        engine.step(target)
        targets.append(target[0])
    cpu = time.process_time() - began
    return float((engine.base_pose()[0, :2] - start).norm()), torch.stack(targets).numpy(), cpu


def replay(engine, targets: np.ndarray, repeats: int) -> tuple[float, float]:
    """Best CPU time of `repeats` replays of the targets from a fresh start, and the distance."""
    best = np.inf
    for _ in range(repeats):
        engine.reset()
        start = engine.base_pose()[0, :2].clone()
        began = time.process_time()
        for target in targets:
            engine.step(target)
        best = min(best, time.process_time() - began)
    return best, float((engine.base_pose()[0, :2] - start).norm())


def measure(engine, robot, repeats: int = 3) -> dict:
    """Distance and real-time factors of one engine at one step."""
    with one_thread():
        distance, targets, loop_cpu = walk(engine, robot)
        physics_cpu, replayed = replay(engine, targets, repeats)
    if abs(replayed - distance) > 1e-6:     # else the timing would not be the walk's
        raise RuntimeError(f"the replay went {replayed} m, the walk {distance} m")
    seconds = len(targets) * FRAME
    return {"distance": distance, "physics": seconds / physics_cpu, "loop": seconds / loop_cpu}


def native_realtime_factor(substep: float, repeats: int = 3) -> float:
    """Physics-only real-time factor of the native backend, Mantis tripod, one core."""
    robot = TrialConfig().load_robot()
    return measure(native(robot, substep), robot, repeats)["physics"]


def batch_throughput(robot, substep: float, targets: np.ndarray, batch: int, threads: int,
                     seconds: float = 2.0) -> dict:
    """Robot-frames per wall second and per CPU second of the native backend replaying the
    walk's targets on `batch` robots through the public step (one call per frame)."""
    sim = native(robot, substep, batch, threads)
    sim.physics.solver_counts()
    frames, wall0, cpu0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - wall0 < seconds or frames < 5:
        if frames % len(targets) == 0:
            sim.reset()
        sim.step(np.broadcast_to(targets[frames % len(targets)], (batch, targets.shape[1])))
        frames += 1
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    counts = sim.physics.solver_counts()
    return {"batch": batch, "threads": threads, "per_wall_s": batch * frames / wall,
            "per_cpu_s": batch * frames / cpu, "solves": counts["solves"] / counts["substeps"],
            "slopes": counts["slopes"] / counts["substeps"]}


def sweep(make, steps, robot) -> tuple[list[dict], dict]:
    """Measure each step; choose the largest step such that it and every smaller one stay within
    TOLERANCE of the smallest step's distance (a diverging step counts as a failure)."""
    rows = []
    for step in steps:
        try:
            rows.append({"step": step, **measure(make(step), robot)})
        except (SimulationDiverged, RuntimeError) as err:
            rows.append({"step": step, "error": f"{type(err).__name__}: {err}"})
    if "error" in rows[0]:
        raise RuntimeError(f"the smallest step {steps[0]} s failed: {rows[0]['error']}")
    reference, chosen = rows[0]["distance"], rows[0]
    for row in rows:
        if "error" in row or abs(row["distance"] / reference - 1) > TOLERANCE:
            break
        chosen = row
    return rows, chosen


def mujoco_sweep(robot) -> tuple[list[dict], dict]:
    """MuJoCo's rows at MUJOCO_STEPS and its chosen step (sweep's rule)."""
    return sweep(lambda h: MujocoWalker(robot, h), MUJOCO_STEPS, robot)


def why_chosen(rows, chosen) -> str:
    """Why sweep chose `chosen`: the next step's distance off the smallest step's, or its error."""
    later = [row for row in rows if row["step"] > chosen["step"]]
    if not later:
        return f"the largest step tried, within {TOLERANCE:.0%} of the smallest step's 15 s distance"
    nxt, reference = later[0], rows[0]["distance"]
    off = nxt["error"] if "error" in nxt else f"its 15 s distance is off the {rows[0]['step']:g} s one by " \
        f"{nxt['distance'] / reference - 1:+.1%}"
    return f"the largest step within {TOLERANCE:.0%} of the smallest step's 15 s distance ({nxt['step']:g} s: {off})"


def print_sweep(title: str, rows, chosen) -> None:
    print(f"\n{title}\n  step s   15 s distance m   vs smallest   physics x RT   loop x RT")
    reference = rows[0]["distance"]
    for row in rows:
        if "error" in row:
            print(f"  {row['step']:<7g}  {row['error']}")
            continue
        mark = "  <- chosen" if row is chosen else ""
        print(f"  {row['step']:<7g}  {row['distance']:15.3f}   {row['distance'] / reference - 1:+10.2%}"
              f"   {row['physics']:12.1f}   {row['loop']:9.1f}{mark}")


def main(argv=None) -> None:
    parser = Parser(prog="python -m benchmarks.speed.throughput", description=summary(__doc__))
    parser.add_argument("--torch-batches", type=lambda s: tuple(int(b) for b in s.split(",")),
                        help="also time the torch backend at these batch sizes, e.g. 1,16,256,4096")
    parser.add_argument("--torch-device", default="cpu", help="device of the torch backend's rows")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    robot = TrialConfig().load_robot()
    print(f"CPU: {cpu_model()}")
    print(f"Mantis ({robot.path.name}), tripod for {FRAMES} frames ({FRAMES * FRAME:.2f} s), one core; "
          f"x RT = simulated seconds per CPU second")

    nat_rows, nat = sweep(lambda h: native(robot, h), NATIVE_STEPS, robot)
    print_sweep("native backend (C++ on Pinocchio; semi-implicit Euler, implicit damping)", nat_rows, nat)
    mj_rows, mj = mujoco_sweep(robot)
    print_sweep(f"MuJoCo {mujoco.__version__} (implicitfast, elliptic cones)", mj_rows, mj)
    print(f"  MuJoCo at {mj['step']:g} s: {why_chosen(mj_rows, mj)}")
    print(f"\nat the chosen steps (native {nat['step']:g} s, MuJoCo {mj['step']:g} s):\n"
          f"  physics: native {nat['physics']:.1f} x RT, MuJoCo {mj['physics']:.1f} x RT, "
          f"ratio {nat['physics'] / mj['physics']:.2f} (the target: at least 3)\n"
          f"  loop:    native {nat['loop']:.1f} x RT, MuJoCo {mj['loop']:.1f} x RT, "
          f"ratio {nat['loop'] / mj['loop']:.2f}")
    frame_us = FRAME / nat["physics"] * 1e6
    print(f"  native per robot, one core: {frame_us:.1f} us a frame, "
          f"{frame_us * nat['step'] / FRAME:.1f} us a substep of {nat['step']:g} s")

    _, targets, _ = walk(native(robot, nat["step"]), robot)
    print(f"\nnative backend at {nat['step']:g} s, batches through one step call per frame "
          "(robot-frames per second; a frame is 32 ms)")
    print("  batch  threads   per wall s   per CPU s   us per robot-frame (wall)   Newton solves (slopes) a substep")
    for batch in BATCHES:
        for threads in (1, 2):
            row = batch_throughput(robot, nat["step"], targets, batch, threads)
            print(f"  {batch:5d}  {threads:7d}   {row['per_wall_s']:10.0f}   {row['per_cpu_s']:9.0f}"
                  f"   {1e6 / row['per_wall_s']:8.1f}                    {row['solves']:5.2f} ({row['slopes']:.1f})")

    if args.torch_batches:
        try:
            from benchmarks.speed.torch_throughput import torch_rows
        except ModuleNotFoundError as err:
            if err.name != "benchmarks.speed.torch_throughput":
                raise
            print("\ntorch backend: benchmarks/speed/torch_throughput.py is not there yet")
            return
        print(f"\ntorch backend ({args.torch_device})")
        for row in torch_rows(robot, batches=args.torch_batches, device=args.torch_device):
            print("  " + "   ".join(f"{key} {value:.4g}" if isinstance(value, float) else f"{key} {value}"
                                    for key, value in row.items()))


if __name__ == "__main__":
    run_main(main)
