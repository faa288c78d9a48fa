"""The torch backend: the physics of pinocchio_backend, batched over B robots in tensors.

Same model (read from the `Robot`'s pinocchio model), contact, servo and integrator, step for
step: per substep kinematics, M and nle, stacked foot Jacobians, penalty contact and servo
with implicit damping, the torque-limit active set (all TORQUE_LIMIT_PASSES solves always
done: once the set repeats each solve equals the last, which is where the reference stops),
semi-implicit Euler.
Differentiable end to end; no host synchronisation and fixed shapes inside a frame, so `frame`
can be compiled or captured in a CUDA graph.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin
import torch

from . import torch_rigid_body as rb
from .contact import ContactParams
from .pinocchio_backend import TORQUE_LIMIT_PASSES
from .robot import Robot
from .servo import ServoParams
from .torch_contact import contact_forces, limit_torques, servo_torques


class PhysicsState(NamedTuple):
    q: torch.Tensor           # (B, nq)
    v: torch.Tensor           # (B, nv)
    anchor: torch.Tensor      # (B, F, 2)
    touching: torch.Tensor    # (B, F) bool
    last_force: torch.Tensor  # (B, F, 3)


_KEYS = ("q", "v", "anchor", "touching", "base_force", "last_force")


class TorchBackend:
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
        self.effort = tensor(robot.effort)
        self.foot_radius = tensor(robot.foot_radius)
        nf, nv = len(robot.foot_frames), robot.model.nv
        self.set_state({"q": np.tile(pin.neutral(robot.model), (batch, 1)),
                        "v": np.zeros((batch, nv)), "anchor": np.zeros((batch, nf, 2)),
                        "touching": np.zeros((batch, nf), bool), "base_force": np.zeros((batch, 3)),
                        "last_force": np.zeros((batch, nf, 3))})

    # --- state -------------------------------------------------------------------------
    def state(self) -> dict[str, torch.Tensor]:
        return {key: getattr(self, key).detach().clone() for key in _KEYS}

    def set_state(self, state: dict) -> None:
        for key in _KEYS:
            dtype = torch.bool if key == "touching" else self.dtype
            setattr(self, key, torch.as_tensor(state[key], dtype=dtype, device=self.device).clone())

    # --- physics -------------------------------------------------------------------------
    def step_frame(self, targets, substeps: int) -> None:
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
        h, tree = self.h, self.tree
        q, v = state.q, state.v
        kin = rb.kinematics(tree, q, v)
        M, nle = rb.mass_matrix_and_bias(tree, kin)
        pos, vel, jac = rb.foot_kinematics(tree, kin)
        force, gain, anchor, touching = contact_forces(self.contact, h, pos, vel, self.foot_radius,
                                                       state.anchor, state.touching)
        jac = jac.flatten(1, 2)                                              # (B, 3F, nv)
        qd = v.index_select(1, self.v_index)
        tau, servo_gain = servo_torques(self.servo, h, target, q.index_select(1, self.q_index), qd)
        base_R = kin.rotation[:, 0]
        # world force at the base origin, in the base frame, on the base's linear dofs
        pushed = torch.cat([(base_R.transpose(1, 2) @ base_force[..., None])[..., 0],
                            torch.zeros_like(v[:, 3:])], -1)
        rhs0 = (jac.transpose(1, 2) @ force.flatten(1)[..., None])[..., 0] - nle + pushed
        lhs0 = M + h * jac.transpose(1, 2) @ (gain.flatten(1)[..., None] * jac)

        def solve(limited, sign):
            lhs = lhs0 + torch.diag_embed(h * torch.where(limited, 0.0, servo_gain) @ self.joint_to_dof)
            rhs = rhs0 + torch.where(limited, sign * self.effort, tau) @ self.joint_to_dof
            return rb.cholesky_solve(lhs, rhs)

        # The reference stops once the active set repeats; solving again from a repeated set
        # gives the same answer, so always doing every pass matches it without a branch.
        limited, sign = torch.zeros_like(tau, dtype=torch.bool), torch.zeros_like(tau)
        for _ in range(TORQUE_LIMIT_PASSES):
            a = solve(limited, sign)
            limited, sign = limit_torques(tau, servo_gain, qd, qd + h * a.index_select(1, self.v_index),
                                          self.effort, limited, sign)
        v = v + h * a
        return PhysicsState(rb.integrate(q, h * v), v, anchor, touching, force)

    def foot_positions_all(self) -> torch.Tensor:
        return rb.foot_kinematics(self.tree, rb.kinematics(self.tree, self.q, self.v))[0]

    def accelerations(self, q, v, tau) -> torch.Tensor:
        """Free dynamics (no contact, no servo), tau over all dofs: (B, nv)."""
        as_tensor = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        return rb.accelerations(self.tree, as_tensor(q), as_tensor(v), as_tensor(tau))
