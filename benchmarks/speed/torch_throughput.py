"""Throughput of the torch backend beside the native backend, and how its gradients agree
with finite differences.

    python -m benchmarks.speed.torch_throughput [--device cpu|cuda] [--dtype float32|float64]
        [--batches 1,16,256,4096] [--seconds 3] [--threads N] [--graph] [--compile] [--gradients] [--solvers]

Every robot walks the tripod (pattern generator in the loop, Mantis, 16 ms substeps). Rows
give robot-frames (32 ms each) per wall-clock second and per CPU second of this process, and
the aggregate real-time factor (simulated robot-seconds per wall second). The native
backend steps its batch on one core; its row is on the same footing.
--graph (cuda only) replays each frame as a captured CUDA graph; --compile times
torch.compile of one frame and checks it against eager mode; --gradients compares autograd
with central differences of several step sizes, standing (no contact switch) and walking;
--solvers times the free dynamics by CRBA + Cholesky (used), CRBA + LU and batched ABA.
"""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import torch

from dynamics import FRAME, PatternGenerator, tripod_gait
from dynamics import torch_rigid_body as rb
from dynamics.torch_backend import PhysicsState
from dynamics.validation import SwitchCounter, jacobian_against_differences, standing_start, walk_positions
from evolution.io.cli import Parser, run_main, summary
from evolution.trial.run import TrialConfig


def _sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def _walker(robot, batch, backend="torch", device="cpu", dtype=torch.float64):
    """A simulator with a trial's physics (TrialConfig.simulator, 16 ms substeps) and the tripod's targets."""
    sim = TrialConfig.of(backend=backend).simulator(batch, device, dtype, robot=robot)
    dtype, device = sim.dtype, sim.device
    cpg = PatternGenerator(robot)
    gait = torch.as_tensor(tripod_gait(robot), dtype=dtype, device=device).expand(batch, -1, -1)
    return sim, lambda: cpg(gait, sim.time, sim.joint_positions())


def _graphed_step(sim):
    """One frame as a CUDA graph over static tensors: replay, then carry the state over."""
    backend, held = sim.physics, sim.state
    state = [t.clone() for t in (held.q, held.v, held.anchor, held.touching, held.last_force)]
    targets, force = held.q.index_select(1, backend.q_index).clone(), held.base_force.clone()
    run = lambda: backend.frame(PhysicsState(*state), targets, force, sim.substeps)
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(3):                       # warm up allocations outside the capture
            run()
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        out = run()

    def step(new_targets):
        targets.copy_(new_targets)
        graph.replay()
        for static, new in zip(state, out):
            static.copy_(new)
        q, v, anchor, touching, last_force = (t.clone() for t in state)
        sim.state = sim.state.replace(q=q, v=v, anchor=anchor, touching=touching, last_force=last_force,
                                      time=sim.time + FRAME)
    return step


def _time_frames(sim, targets, seconds, device, step=None):
    """(frames, wall s, cpu s) of stepping for about `seconds` after a short warm-up."""
    step = step or sim.step
    for _ in range(3):
        step(targets())
    _sync(device)
    frames, wall0, cpu0 = 0, time.perf_counter(), time.process_time()
    while time.perf_counter() - wall0 < seconds or frames < 3:
        step(targets())
        frames += 1
        if frames % 8 == 0:
            _sync(device)
    _sync(device)
    return frames, time.perf_counter() - wall0, time.process_time() - cpu0


def _row(batch, frames, wall, cpu):
    return {"batch": batch, "robot_frames_per_s": batch * frames / wall,
            "robot_frames_per_cpu_s": batch * frames / cpu,
            "realtime_factor_aggregate": batch * frames * FRAME / wall}


def torch_rows(robot, batches=(1, 16, 256, 4096), device="cpu", dtype=torch.float32, seconds=3.0,
               graph=False):
    """Throughput rows of the torch backend, one per batch size."""
    rows = []
    with torch.no_grad():
        for batch in batches:
            sim, targets = _walker(robot, batch, device=device, dtype=dtype)
            step = _graphed_step(sim) if graph else None
            rows.append(_row(batch, *_time_frames(sim, targets, seconds, device, step)))
    return rows


def native_row(robot, batch=4, seconds=3.0):
    """The native backend on the same walk, one core."""
    sim, targets = _walker(robot, batch, backend="native")
    return _row(batch, *_time_frames(sim, targets, seconds, "cpu"))


def compile_check(robot, batch=256, device="cpu", dtype=torch.float32, seconds=3.0):
    """Compile one frame (fullgraph: a graph break would mean a host sync or a data-dependent
    branch), time the compile, compare with eager and time both."""
    sim, targets = _walker(robot, batch, device=device, dtype=dtype)
    backend = sim.physics
    for _ in range(10):
        sim.step(targets())
    held = sim.state
    state = PhysicsState(held.q, held.v, held.anchor, held.touching, held.last_force)
    frame_targets, force = targets(), held.base_force
    compiled = torch.compile(backend.frame, fullgraph=True, dynamic=False)
    began = time.perf_counter()
    with torch.no_grad():
        out = compiled(state, frame_targets, force, sim.substeps)
        _sync(device)
        compile_s = time.perf_counter() - began
        eager = backend.frame(state, frame_targets, force, sim.substeps)
        # per state tensor, relative to its largest entry (forces are ~1e3 N, angles ~1 rad)
        difference = max(float((a.double() - b.double()).abs().max() / b.double().abs().max().clamp_min(1e-30))
                         for a, b in zip(out, eager))
        timings = {}
        for name, fn in (("eager", backend.frame), ("compiled", compiled)):
            frames, began = 0, time.perf_counter()
            while time.perf_counter() - began < seconds or frames < 3:
                fn(state, frame_targets, force, sim.substeps)
                frames += 1
            _sync(device)
            timings[name] = batch * frames / (time.perf_counter() - began)
    return {"compile_s": compile_s, "max_relative_difference": difference,
            "eager_robot_frames_per_s": timings["eager"], "compiled_robot_frames_per_s": timings["compiled"]}


# --- measured alternatives for the dynamics solve --------------------------------------------

def aba_accelerations(tree, q, v, tau):
    """Featherstone's articulated-body algorithm batched by level, on the same tree: the
    alternative to CRBA + Cholesky, kept here to be timed. Written on the accelerations
    relative to the zero-joint-acceleration motion that `kinematics` already carries."""
    nv, batch = tree.nv, len(q)
    kin = rb.kinematics(tree, q, v)
    products = tree.inertia @ kin.stack[..., nv:]                                # [I v | I a]
    force = rb.link_forces(kin.stack[..., nv], products[..., 0], products[..., 1])   # at zero joint acceleration
    sizes = [1] + [len(level.parent) for level in tree.levels]
    inertia = list(tree.inertia.expand(batch, -1, -1, -1).split(sizes, 1))
    bias = list(force.split(sizes, 1))
    transforms = [rb.affine_in_trig(level.to_child, torch.cos(a), torch.sin(a))
                  for level in tree.levels for a in [q.index_select(1, level.q_index)[..., None, None]]]
    saved = []
    for k in reversed(range(len(tree.levels))):
        level, X = tree.levels[k], transforms[k]
        S = level.motion[..., nv]
        U = (inertia[k + 1] @ S[..., None])[..., 0]
        D = (S * U).sum(-1) + tree.armature[level.v_index]
        u = tau.index_select(1, level.v_index) - (S * bias[k + 1]).sum(-1)
        articulated = inertia[k + 1] - U[..., :, None] * U[..., None, :] / D[..., None, None]
        child_bias = bias[k + 1] + U * (u / D)[..., None]
        inertia[k] = inertia[k].index_add(1, level.parent, X.transpose(-1, -2) @ articulated @ X)
        bias[k] = bias[k].index_add(1, level.parent, (X.transpose(-1, -2) @ child_bias[..., None])[..., 0])
        saved.append((U, D, u))
    base = torch.linalg.solve_ex(inertia[0][:, 0], tau[:, :6] - bias[0][:, 0])[0]
    qdd, relative = [base], base[:, None]
    for level, X, (U, D, u) in zip(tree.levels, transforms, reversed(saved)):
        moved = (X @ relative.index_select(1, level.parent)[..., None])[..., 0]
        joint = (u - (U * moved).sum(-1)) / D
        relative = moved + level.motion[..., nv] * joint[..., None]
        qdd.append(joint)
    order = torch.cat([torch.arange(6)] + [level.v_index.cpu() for level in tree.levels])
    return torch.cat(qdd, 1)[:, order.argsort()]


def _cpu_us_per_robot(call, batch, seconds):
    calls, began = 0, time.process_time()
    while time.process_time() - began < seconds or calls < 3:
        call()
        calls += 1
    return (time.process_time() - began) / calls / batch * 1e6


def solver_rows(robot, batches=(16, 256, 4096), seconds=1.0):
    """CPU time per robot of the free dynamics three ways, of the forward kinematics they
    share, and of one solve alone (a substep solves NEWTON_ITERATIONS times, each with a new
    left-hand side). Each comes with its error: against pinocchio.aba, or the residual."""
    model, data = robot.model, robot.model.createData()
    q = torch.as_tensor(np.stack([pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
                                  for _ in range(max(batches))]))
    v, tau = torch.randn(2, len(q), model.nv, dtype=torch.float64)
    checked = min(batches)
    reference = np.stack([pin.aba(model, data, *(x[b].numpy() for x in (q, v, tau))) for b in range(checked)])

    def crba_lu(tree, q, v, tau):
        M, nle = rb.mass_matrix_and_bias(tree, rb.kinematics(tree, q, v))
        return torch.linalg.solve_ex(M, tau - nle)[0]

    dynamics = {"CRBA + Cholesky (used)": rb.accelerations, "CRBA + LU": crba_lu, "ABA": aba_accelerations,
                "kinematics alone": lambda tree, q, v, tau: rb.kinematics(tree, q, v)}
    solves = {"one Cholesky solve": rb.cholesky_solve, "one LU solve": lambda M, b: torch.linalg.solve_ex(M, b)[0]}
    rows = []
    for dtype in (torch.float32, torch.float64):
        tree = rb.RigidBodyTree(model, robot.foot_frames, dtype=dtype)
        for batch in batches:
            args = [x[:batch].to(dtype) for x in (q, v, tau)]
            M = rb.mass_matrix_and_bias(tree, rb.kinematics(tree, *args[:2]))[0]
            for name, method in dynamics.items():
                ours = None if name == "kinematics alone" else method(tree, *args)[:checked].double().numpy()
                error = None if ours is None else float(np.abs(ours - reference).max() / np.abs(reference).max())
                rows.append({"method": name, "dtype": str(dtype)[6:], "batch": batch, "max_relative_error": error,
                             "us_per_robot": _cpu_us_per_robot(lambda: method(tree, *args), batch, seconds)})
            for name, solve in solves.items():
                residual = M @ solve(M, args[2])[..., None] - args[2][..., None]
                rows.append({"method": name, "dtype": str(dtype)[6:], "batch": batch,
                             "max_relative_error": float(residual.abs().max() / args[2].abs().max()),
                             "us_per_robot": _cpu_us_per_robot(lambda: solve(M, args[2]), batch, seconds)})
    return rows


# --- gradients against finite differences ---------------------------------------------------

def gradient_rows(robot, steps=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7)):
    """d(base position after T)/d(gait parameters): standing, and walking over several T."""
    start, bobbing = standing_start(robot)
    cases = [("standing, femurs bobbing", bobbing, start, (1.0,)),
             ("walking tripod from rest", torch.as_tensor(tripod_gait(robot)), None, (0.5, 1.0, 2.0, 5.0))]
    rows = []
    for case, gait, begin, horizons in cases:
        for seconds in horizons:
            counter = SwitchCounter()
            walk_positions(robot, gait[None], seconds, begin, counter)
            run = lambda g: walk_positions(robot, g, seconds, begin)
            rows += [{"case": case, "seconds": seconds, "switches": counter.switches, **r}
                     for r in jacobian_against_differences(run, gait, steps)]
    return rows


# --- command line -----------------------------------------------------------------------------

def _print_rows(title, rows):
    print(title)
    print(f"  {'batch':>6} {'robot-frames/s':>15} {'per CPU s':>12} {'x real time':>12}")
    for r in rows:
        print(f"  {r['batch']:>6} {r['robot_frames_per_s']:>15.0f} {r['robot_frames_per_cpu_s']:>12.0f}"
              f" {r['realtime_factor_aggregate']:>12.0f}")


def main(argv=None) -> None:
    parser = Parser(prog="python -m benchmarks.speed.torch_throughput", description=summary(__doc__))
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, ...")
    parser.add_argument("--dtype", default="float32", choices=("float32", "float64"), help="physics dtype")
    parser.add_argument("--batches", default="1,16,256,4096", type=lambda s: tuple(int(b) for b in s.split(",")),
                        help="comma-separated batch sizes")
    parser.add_argument("--seconds", type=float, default=3.0, help="timing per row (wall clock)")
    parser.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's own)")
    parser.add_argument("--graph", action="store_true", help="replay frames as CUDA graphs (cuda only)")
    parser.add_argument("--compile", action="store_true", help="also time torch.compile of one frame")
    parser.add_argument("--gradients", action="store_true", help="also compare gradients with finite differences")
    parser.add_argument("--solvers", action="store_true", help="also time ABA and LU against CRBA + Cholesky")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    robot, dtype = TrialConfig().load_robot(), getattr(torch, args.dtype)
    print(f"Mantis tripod, substep 16 ms; torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"device {args.device}, {args.dtype}")
    reference = native_row(robot, seconds=args.seconds)
    _print_rows("native backend (one core, float64)", [reference])
    rows = torch_rows(robot, args.batches, args.device, dtype, args.seconds, args.graph)
    _print_rows(f"torch backend{' (CUDA graphs)' if args.graph else ''}", rows)
    for r in rows:
        print(f"  batch {r['batch']}: {r['robot_frames_per_s'] / reference['robot_frames_per_cpu_s']:.2f}x "
              "the native backend's one-core figure (per CPU second)")
    if args.compile:
        result = compile_check(robot, 256, args.device, dtype, args.seconds)
        print("torch.compile of one frame, batch 256: " + ", ".join(f"{k} {v:.3g}" for k, v in result.items()))
    if args.solvers:
        print("free dynamics (accelerations), CPU time per robot:")
        for r in solver_rows(robot):
            error = r["max_relative_error"]
            check = "" if error is None else f"   (max relative error {error:.1e})"
            print(f"  {r['method']:<24} {r['dtype']:>8} batch {r['batch']:>5}: {r['us_per_robot']:8.2f} us{check}")
    if args.gradients:
        print("d(base position after T)/d(54 gait parameters), autograd against central differences")
        print(f"  {'case':<25} {'T s':>4} {'switches':>8} {'eps':>7} {'rel. error':>10} {'cosine':>8}"
              f" {'|autograd|':>10} {'|diff.|':>8}")
        for r in gradient_rows(robot):
            print(f"  {r['case']:<25} {r['seconds']:>4} {r['switches']:>8} {r['eps']:>7.0e}"
                  f" {r['relative_error']:>10.2e} {r['cosine']:>8.5f} {r['jacobian_norm']:>10.3g} {r['fd_norm']:>8.3g}")


if __name__ == "__main__":
    run_main(main)
