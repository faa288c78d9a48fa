"""The torch backend: the physics of pinocchio_backend, batched over B robots in tensors.

Same model (read from the `Robot`'s pinocchio model), contact, servo and integrator, step for
step: per substep kinematics, M and nle, stacked foot Jacobians, penalty contact, servos and
joint stops with implicit damping, torque limits and friction cones as active sets (all
ACTIVE_SET_PASSES solves always done), semi-implicit Euler.
Differentiable end to end (contact, slip and limit switches are piecewise: gradients are those
of the branch taken); no host synchronisation and fixed shapes inside a frame, so `frame` can
be compiled (fullgraph) or captured in a CUDA graph. On a CPU one torch thread per process is
as fast as two for these small tensors (benchmarks/torch_throughput.py): use processes.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from . import torch_rigid_body as rb
from .contact import ContactParams
from .pinocchio_backend import ACTIVE_SET_PASSES
from .robot import Robot
from .servo import ServoParams
from .torch_contact import (contact_forces, end_forces, limit_friction, limit_torques, release_pulling,
                            released_forces, servo_torques, stop_torques)


class PhysicsState(NamedTuple):
    q: torch.Tensor           # (B, nq)
    v: torch.Tensor           # (B, nv)
    anchor: torch.Tensor      # (B, F, 2)
    touching: torch.Tensor    # (B, F) bool
    last_force: torch.Tensor  # (B, F, 3)


_KEYS = ("q", "v", "anchor", "touching", "base_force", "last_force")


class TorchBackend:
    """B robots' state as tensors on one device and dtype (default float64); `frame` is the
    pure step function, `step_frame` applies it to the held state."""

    def __init__(self, robot: Robot, batch: int, contact: ContactParams, servo: ServoParams,
                 substep: float, device=None, dtype=None):
        self.robot, self.batch, self.contact, self.servo, self.h = robot, batch, contact, servo, substep
        self.dtype = dtype or torch.float64
        self.device = torch.device(device or "cpu")
        self.tree = rb.RigidBodyTree(robot.model, robot.foot_frames, self.device, self.dtype)
        tensor = lambda x: torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)
        self.q_index = torch.as_tensor(robot.q_index, device=self.device)
        self.v_index = torch.as_tensor(robot.v_index, device=self.device)
        self.joint_to_dof = tensor(np.eye(robot.model.nv)[robot.v_index])   # (n_joints, nv)
        self.effort, self.lower, self.upper = tensor(robot.effort), tensor(robot.lower), tensor(robot.upper)
        self.foot_radius = tensor(robot.foot_radius)
        # The state comes from set_state: Simulator.reset is the one place that builds it.

    # --- state -------------------------------------------------------------------------
    def state(self) -> dict[str, torch.Tensor]:
        return {key: getattr(self, key).detach().clone() for key in _KEYS}

    def set_state(self, state: dict) -> None:
        for key in _KEYS:
            dtype = torch.bool if key == "touching" else self.dtype
            setattr(self, key, torch.as_tensor(state[key], dtype=dtype, device=self.device).clone())

    # --- physics -------------------------------------------------------------------------
    def step_frame(self, targets, substeps: int) -> None:
        if not isinstance(targets, torch.Tensor):
            targets = np.array(targets)     # the facade passes read-only broadcast views
        targets = torch.as_tensor(targets, dtype=self.dtype, device=self.device)
        # a copy, so that later in-place writes to base_force cannot corrupt saved gradients
        state = self.frame(PhysicsState(self.q, self.v, self.anchor, self.touching, self.last_force),
                           targets, self.base_force.clone(), substeps)
        self.q, self.v, self.anchor, self.touching, self.last_force = state

    def frame(self, state: PhysicsState, targets: torch.Tensor, base_force: torch.Tensor,
              substeps: int) -> PhysicsState:
        """A pure function of its inputs: `substeps` substeps with the targets held."""
        for _ in range(substeps):
            state = self.substep(state, targets, base_force)
        return state

    def substep(self, state: PhysicsState, target: torch.Tensor, base_force: torch.Tensor) -> PhysicsState:
        h, tree, contact = self.h, self.tree, self.contact
        q, v = state.q, state.v
        kin = rb.kinematics(tree, q, v)
        M, nle = rb.mass_matrix_and_bias(tree, kin)
        pos, vel, jac = rb.foot_kinematics(tree, kin)
        force, gain, fn, anchor, touching = contact_forces(contact, h, pos, vel, self.foot_radius,
                                                           state.anchor, state.touching)
        jac = jac.flatten(1, 2)                                              # (B, 3F, nv)
        jac_t = jac.transpose(1, 2)
        joints, qd = q.index_select(1, self.q_index), v.index_select(1, self.v_index)
        tau, servo_gain = servo_torques(self.servo, h, target, joints, qd)
        stop, stop_gain = stop_torques(self.servo, h, joints, qd, self.lower, self.upper)
        base_R = kin.placement[:, 0, :3, :3]
        # world force at the base origin, in the base frame, on the base's linear dofs
        pushed = torch.cat([(base_R.transpose(1, 2) @ base_force[..., None])[..., 0],
                            torch.zeros_like(v[:, 3:])], -1)
        rhs0 = pushed - nle + stop @ self.joint_to_dof
        lhs0 = M + torch.diag_embed(h * stop_gain @ self.joint_to_dof)

        # Torque limits, friction cones and the unilateral normal force as active sets. The
        # reference stops once the sets repeat; from a repeated set every further pass repeats
        # the same solve, so always doing all passes gives its answer without a data-dependent
        # branch. Then, as there, the feet that the last solve still pulls on are released, one
        # release pass per foot (a pass with nothing to release repeats the solve).
        limited, sign = torch.zeros_like(tau, dtype=torch.bool), torch.zeros_like(tau)
        slipping, direction = torch.zeros_like(fn, dtype=torch.bool), torch.zeros_like(pos[..., :2])
        released = torch.zeros_like(fn, dtype=torch.bool)

        def solve(f_eff, g_eff, limited, sign):
            lhs = lhs0 + h * jac_t @ (g_eff.flatten(1)[..., None] * jac) \
                + torch.diag_embed(h * torch.where(limited, 0.0, servo_gain) @ self.joint_to_dof)
            rhs = rhs0 + (jac_t @ f_eff.flatten(1)[..., None])[..., 0] \
                + torch.where(limited, sign * self.effort, tau) @ self.joint_to_dof
            v_next = v + h * rb.cholesky_solve(lhs, rhs)
            return v_next, (jac @ v_next[..., None]).unflatten(1, vel.shape[1:])[..., 0]

        f_eff, g_eff = force, gain
        for _ in range(ACTIVE_SET_PASSES):
            v_next, vel_next = solve(f_eff, g_eff, limited, sign)
            used = f_eff, g_eff, slipping, limited, sign
            limited, sign = limit_torques(tau, servo_gain, qd, v_next.index_select(1, self.v_index),
                                          self.effort, limited, sign)
            slipping, direction, f_next, g_next = limit_friction(contact, force, gain, vel, vel_next, fn,
                                                                 slipping, direction)
            released = release_pulling(force, gain, vel, vel_next)
            f_eff, g_eff = released_forces(f_next, g_next, released)
        f_eff, g_eff, slipping, limited, sign = used
        for _ in range(fn.shape[-1]):
            pulling = release_pulling(f_eff, g_eff, vel, vel_next)
            f_eff, g_eff = released_forces(f_eff, g_eff, pulling)
            v_next, vel_next = solve(f_eff, g_eff, limited, sign)
        last_force, anchor = end_forces(contact, pos, f_eff, g_eff, vel, vel_next, slipping, anchor)
        return PhysicsState(rb.integrate(q, h * v_next), v_next, anchor, touching, last_force)

    def foot_positions_all(self) -> torch.Tensor:
        return rb.foot_kinematics(self.tree, rb.kinematics(self.tree, self.q, self.v))[0]

    def accelerations(self, q, v, tau) -> torch.Tensor:
        """Free dynamics (no contact, no servo), tau over all dofs: (B, nv)."""
        as_tensor = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        return rb.accelerations(self.tree, as_tensor(q), as_tensor(v), as_tensor(tau))
