"""The torch backend: the physics of the native backend, batched over B robots in tensors.

Same model (read from the `Robot`'s pinocchio model), contact, servo and integrator, step for
step: per substep kinematics, M and nle, stacked foot Jacobians, penalty contact, servos and
joint stops with implicit damping, torque limits and friction cones as active sets (all
ACTIVE_SET_PASSES solves always done, then one release solve per foot), semi-implicit Euler;
the runaway guard of state.py (one host sync per frame in `step`).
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
from . import state as contract
from .collision import contact_points
from .contact import ContactParams
from .robot import Robot
from .servo import ServoParams
from .state import ACTIVE_SET_PASSES, KEYS, REENGAGE_PASSES, State
from .torch_contact import contact_forces, end_forces, limit_friction, release_pulling, released_forces
from .torch_servo import limit_torques, servo_torques, stop_torques


class PhysicsState(NamedTuple):
    q: torch.Tensor           # (B, nq)
    v: torch.Tensor           # (B, nv)
    anchor: torch.Tensor      # (B, F, 2)
    touching: torch.Tensor    # (B, F) bool
    last_force: torch.Tensor  # (B, F, 3)
    min_normal: torch.Tensor | None = None  # (B,) smallest end-of-substep foot normal force so far


class TorchBackend:
    """Immutable: the robot's tree as constant tensors on one device and dtype (default
    float64) and the laws' parameters. `frame` and `substep` are the pure step functions."""

    takes_tensors = True

    def __init__(self, robot: Robot, batch: int, contact: ContactParams, servo: ServoParams,
                 substep: float, device=None, dtype=None, threads: int = 1):
        self.robot, self.batch, self.contact, self.servo, self.h = robot, batch, contact, servo, substep
        self.dtype = dtype or torch.float64
        self.device = torch.device(device or "cpu")
        self.points = contact_points(robot, contact.whole_body)
        self.tree = rb.RigidBodyTree(robot.model, robot.foot_frames, self.device, self.dtype, self.points)
        tensor = lambda x: torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)
        self.q_index = torch.as_tensor(robot.q_index, device=self.device)
        self.v_index = torch.as_tensor(robot.v_index, device=self.device)
        self.joint_to_dof = tensor(np.eye(robot.model.nv)[robot.v_index])   # (n_joints, nv)
        self.effort, self.lower, self.upper = tensor(robot.effort), tensor(robot.lower), tensor(robot.upper)
        self.point_radius = tensor(self.points.radius)
        self.refine, self.suspect_speed = contract.REFINE, contract.SUSPECT_SPEED   # the guard, as built

    # --- state -------------------------------------------------------------------------
    def initial_state(self, arrays: dict, time: float = 0.0, refined=None) -> State:
        """A State of this backend's tensors (copies) from arrays or tensors."""
        out = {k: torch.as_tensor(np.asarray(arrays[k]) if not isinstance(arrays[k], torch.Tensor) else arrays[k],
                                  dtype=torch.bool if k == "touching" else self.dtype, device=self.device).clone()
               for k in KEYS}
        refined = np.zeros(self.batch, np.int64) if refined is None else np.array(refined, np.int64)
        return State(**out, time=float(time), refined=refined)

    def with_base_force(self, state: State, force) -> State:
        return state.replace(base_force=torch.as_tensor(np.asarray(force), dtype=self.dtype, device=self.device))

    # --- physics -------------------------------------------------------------------------
    def step(self, state: State, targets, substeps: int) -> State:
        """One control frame. Robots whose frame runs away (state.py) redo it from its start
        with REFINE times finer substeps; that test is the frame's one host sync."""
        if not isinstance(targets, torch.Tensor):
            targets = np.array(targets)     # the facade passes read-only broadcast views
        targets = torch.as_tensor(targets, dtype=self.dtype, device=self.device)
        start = PhysicsState(state.q, state.v, state.anchor, state.touching, state.last_force,
                             torch.full_like(state.v[:, 0], torch.inf))
        # a copy, so that later in-place writes to base_force cannot corrupt saved gradients
        base_force = state.base_force.clone()
        new = self.frame(start, targets, base_force, substeps)
        runaway = ~(torch.isfinite(new.q).all(1) & (new.v.abs() < self.suspect_speed).all(1))
        refined = np.zeros(self.batch, np.int64)
        if bool(runaway.any()):
            fine = self.frame(start, targets, base_force, substeps * self.refine, self.h / self.refine)
            new = PhysicsState(*(torch.where(runaway.view(-1, *[1] * (a.dim() - 1)), b, a)
                                 for a, b in zip(new, fine)))
            refined = runaway.cpu().numpy().astype(np.int64)
        return State(new.q, new.v, new.anchor, new.touching, state.base_force, new.last_force,
                     time=state.time + substeps * self.h, refined=state.refined + refined,
                     min_normal=new.min_normal)

    def frame(self, state: PhysicsState, targets: torch.Tensor, base_force: torch.Tensor,
              substeps: int, h: float | None = None) -> PhysicsState:
        """A pure function of its inputs: `substeps` substeps of h (default: the model's)
        with the targets held."""
        for _ in range(substeps):
            state = self.substep(state, targets, base_force, h)
        return state

    def substep(self, state: PhysicsState, target: torch.Tensor, base_force: torch.Tensor,
                h: float | None = None) -> PhysicsState:
        h, tree, contact = h or self.h, self.tree, self.contact
        q, v = state.q, state.v
        kin = rb.kinematics(tree, q, v)
        M, nle = rb.mass_matrix_and_bias(tree, kin)
        pos, vel, jac = rb.point_kinematics(tree, kin)
        force, gain, fn, anchor, touching = contact_forces(contact, h, pos, vel, self.point_radius,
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
        released, stopped = torch.zeros_like(fn, dtype=torch.bool), torch.zeros_like(fn, dtype=torch.bool)

        def solve(f_eff, g_eff, limited, sign):
            lhs = lhs0 + h * jac_t @ (g_eff.flatten(1)[..., None] * jac) \
                + torch.diag_embed(h * torch.where(limited, 0.0, servo_gain) @ self.joint_to_dof)
            rhs = rhs0 + (jac_t @ f_eff.flatten(1)[..., None])[..., 0] \
                + torch.where(limited, sign * self.effort, tau) @ self.joint_to_dof
            v_next = v + h * rb.cholesky_solve(lhs, rhs)
            return v_next, (jac @ v_next[..., None]).unflatten(1, vel.shape[1:])[..., 0]

        f_eff, g_eff = force, gain
        for done in range(ACTIVE_SET_PASSES):
            v_next, vel_next = solve(f_eff, g_eff, limited, sign)
            used = f_eff, g_eff, slipping, limited, sign
            new_limited, new_sign = limit_torques(tau, servo_gain, qd, v_next.index_select(1, self.v_index),
                                                  self.effort, limited, sign)
            slipping, direction, f_next, g_next, stopped = limit_friction(contact, force, gain, vel, vel_next, fn,
                                                                          slipping, direction, stopped)
            new_released = release_pulling(force, gain, vel, vel_next)
            if done >= REENGAGE_PASSES:     # then release only grows, so the set settles
                new_released = new_released | released
            # Contact first: while the released set moves, the torque limits wait (updating
            # both at once can cycle between a held joint on a released foot and a free joint
            # on a pushing one).
            moved = (new_released != released).any(-1, keepdim=True)
            limited, sign = torch.where(moved, limited, new_limited), torch.where(moved, sign, new_sign)
            released = new_released
            f_eff, g_eff = released_forces(f_next, g_next, released)
        f_eff, g_eff, slipping, limited, sign = used
        for done in range(fn.shape[-1]):
            pulling = release_pulling(f_eff, g_eff, vel, vel_next)
            # one pass per foot always (no host sync); beyond them, with whole-body contact,
            # only while a point is still pulled (one sync per extra pass); compiled, all of
            # them (a pass with nothing to release repeats the solve)
            if done >= self.points.n_feet and not torch.compiler.is_compiling() and not bool(pulling.any()):
                break
            f_eff, g_eff = released_forces(f_eff, g_eff, pulling)
            v_next, vel_next = solve(f_eff, g_eff, limited, sign)
        last_force, anchor = end_forces(contact, pos, f_eff, g_eff, vel, vel_next, slipping, anchor)
        min_normal = last_force[..., 2].amin(-1)
        if state.min_normal is not None:
            min_normal = torch.minimum(state.min_normal, min_normal)
        q_next, v_next = rb.advance(q, v, v_next, h)
        return PhysicsState(q_next, v_next, anchor, touching, last_force, min_normal)

    def foot_positions(self, state: State) -> torch.Tensor:
        return rb.foot_kinematics(self.tree, rb.kinematics(self.tree, state.q, state.v))[0]

    def accelerations(self, q, v, tau) -> torch.Tensor:
        """Free dynamics (no contact, no servo), tau over all dofs: (B, nv)."""
        as_tensor = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        return rb.accelerations(self.tree, as_tensor(q), as_tensor(v), as_tensor(tau))
