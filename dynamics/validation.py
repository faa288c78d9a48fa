"""Tools that hold our physics against a peer library and against its own derivatives,
shared by the tests and the benchmarks.

- MuJoCo on the same URDF (`mujoco_spec`, and where our q, v sit in its qpos, qvel);
- gradients of the torch twin against central finite differences (`walk_positions`,
  `jacobian_against_differences`, `standing_start`, `SwitchCounter`).

MuJoCo is a test dependency only, so it is imported when first needed.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch

from .cpg import PatternGenerator
from .simulator import FRAME, Simulator
from .state import KEYS
from .urdf import read_urdf


# --- MuJoCo on the same URDF -----------------------------------------------------------------

def mujoco_spec(path):
    """MjSpec of a URDF on a free base, with no armature, damping or joint friction. Visuals and
    mesh collisions are dropped: the dynamics come from the <inertial> elements alone."""
    import mujoco

    root = read_urdf(Path(path))     # refuses any DTD or entity

    for link in root.iter("link"):
        for element in link.findall("visual") + [c for c in link.findall("collision")
                                                 if c.find("geometry/mesh") is not None]:
            link.remove(element)
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.worldbody.first_body().add_freejoint()
    for joint in spec.joints:
        joint.armature, joint.frictionloss = 0.0, 0.0
        joint.damping[:], joint.stiffness[:] = 0.0, 0.0     # arrays (polynomial) in MuJoCo 4
    return spec


def mujoco_address(robot, model) -> tuple[np.ndarray, np.ndarray]:
    """Where the robot's joints (in joint_names order) sit in MuJoCo's qpos and qvel."""
    joints = [model.joint(name) for name in robot.joint_names]
    return np.array([j.qposadr[0] for j in joints]), np.array([j.dofadr[0] for j in joints])


def mujoco_state(robot, model, q, v) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio (q, v) as MuJoCo (qpos, qvel). Pinocchio: quaternion xyzw and base linear
    velocity in the base frame; MuJoCo: quaternion wxyz and linear velocity in the world."""
    import mujoco

    qadr, vadr = mujoco_address(robot, model)
    qpos, qvel = np.zeros(model.nq), np.zeros(model.nv)
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, q[[6, 3, 4, 5]])
    qpos[:3], qpos[3:7], qpos[qadr] = q[:3], q[[6, 3, 4, 5]], q[robot.q_index]
    qvel[:3], qvel[3:6], qvel[vadr] = rotation.reshape(3, 3) @ v[:3], v[3:6], v[robot.v_index]
    return qpos, qvel


# --- gradients against finite differences -----------------------------------------------------

def walk_positions(robot, gait, seconds, start=None, record=None):
    """Base positions (P, 3) after `seconds` of the pattern generator driving gaits
    (P, n_joints, 3), from start = (state arrays, time) or from rest; record(state) is
    called after each frame with the simulator's State."""
    sim = Simulator(robot, backend="torch", batch=len(gait), substep=0.016)
    if start is not None:
        state, time = start
        sim.state = sim.physics.initial_state({k: x.expand(len(gait), *x.shape[1:]) for k, x in state.items()},
                                              time=time)
    cpg = PatternGenerator(robot)
    for _ in range(math.ceil(seconds / FRAME)):
        sim.step(cpg(gait, sim.time, sim.joint_positions()))
        if record is not None:
            record(sim.state)
    return sim.base_pose()[:, :3]


def jacobian_against_differences(run, x0, steps):
    """Autograd's Jacobian of run: (P, *x0.shape) -> (P, k) at x0 against central
    differences of each step size, every perturbation in one batched call (float64)."""
    x = x0.clone().requires_grad_(True)
    y = run(x[None])[0]
    jac = torch.stack([torch.autograd.grad(y[i], x, retain_graph=True)[0].flatten() for i in range(len(y))])
    n, rows = x0.numel(), []
    for eps in steps:
        step = torch.eye(n, dtype=x0.dtype).reshape(n, *x0.shape) * eps
        with torch.no_grad():
            y = run(torch.cat([x0 + step, x0 - step]))
        fd = ((y[:n] - y[n:]) / (2 * eps)).T
        rows.append({"eps": eps, "relative_error": float((jac - fd).norm() / fd.norm()),
                     "cosine": float((jac * fd).sum() / (jac.norm() * fd.norm())),
                     "jacobian_norm": float(jac.norm()), "fd_norm": float(fd.norm())})
    return rows


class SwitchCounter:
    """A `record` for walk_positions: foot touch-downs and lift-offs of the first robot."""

    def __init__(self):
        self.switches, self.touching = 0, None

    def __call__(self, state):
        if self.touching is not None:
            self.switches += int((state.touching[0] != self.touching).sum())
        self.touching = state.touching[0].clone()


def standing_start(robot):
    """1 s standing at mid-range, and a gait that bobs the body without lifting a foot."""
    sim = Simulator(robot, backend="torch", substep=0.016)
    for _ in range(math.ceil(1.0 / FRAME)):
        sim.step(torch.as_tensor(robot.middle_configuration())[None])
    gait = torch.zeros(robot.n_joints, 3, dtype=torch.float64)
    gait[:, 2] = torch.as_tensor(robot.middle_configuration())
    gait[1::3, 1] = 0.03
    return ({k: getattr(sim.state, k).detach().clone() for k in KEYS}, sim.time), gait
