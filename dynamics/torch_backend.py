"""The torch backend: the physics of the native backend, batched over B robots in tensors.

Same model (read from the `Robot`'s pinocchio model), contact, servo and integrator, step for
step: per substep kinematics, M and nle, the Jacobians of the spheres in or near the ground (a
fixed number per robot, GATHER), penalty contact, servos and joint stops with implicit damping,
the bounded forces solved as a convex minimisation (Newton steps, each to the minimum along it:
all NEWTON_ITERATIONS on a GPU or compiled, on a CPU each robot until its steps stop changing
anything), semi-implicit Euler; the runaway guard of state.py (one host sync per frame in `step`).
Differentiable end to end (contact, slip and limit switches are piecewise: gradients are those
of the branch taken), the solve by the implicit function theorem at its answer (ConvexSolve).
Eager, a substep reads back whether every robot's spheres fit its gather (one host sync);
compiled (fullgraph) or captured in a CUDA graph, a frame has no host synchronisation and fixed
shapes, every sphere in the solve. On a CPU one torch thread per process is as fast as two for
these small tensors (benchmarks/speed/torch_throughput.py): use processes.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from . import torch_rigid_body as rb
from . import state as contract
from .collision import contact_points
from .contact import ContactParams
from .damage import out_of_reach
from .robot import Robot
from .servo import ServoParams
from .state import KEYS, LINE_SEARCH, NEWTON_ITERATIONS, NEWTON_TOLERANCE, SECANT_SLACK, State
from .torch_contact import contact_forces, dragged_anchors, end_contact, end_contact_power, end_contact_rows
from .torch_servo import end_torques, held_torques, servo_torques, stop_torques, torque_pieces, torques_on_pieces


# Spheres per robot in a substep's solve (a fixed shape): those of largest reach (in or
# nearest the ground, by depth and by depth less h times the sinking speed). A walking Mantis
# has its feet there (6 of its 158 spheres); robots with more (a body on the ground) solve again
# wider (TorchBackend.contact_solve). 8, not 16: 936 against 721 robot-frames per CPU second
# (batch 256, float64, one thread, the tripod walk of benchmarks.speed.torch_throughput, on a
# 2-core x86-64 machine (AMD EPYC) under other load).
GATHER = 8


class PhysicsState(NamedTuple):
    q: torch.Tensor           # (B, nq)
    v: torch.Tensor           # (B, nv)
    anchor: torch.Tensor      # (B, F, 2)
    touching: torch.Tensor    # (B, F) bool
    last_force: torch.Tensor  # (B, F, 3)
    min_normal: torch.Tensor | None = None  # (B,) smallest end-of-substep foot normal force so far
    depth: torch.Tensor | None = None       # (B,) deepest a sphere reached at a substep's start so far
    # (B, n_joints) int8: each servo torque's piece at the last substep's end (none at a frame's start)
    torque_pieces: torch.Tensor | None = None
    feet: torch.Tensor | None = None        # (B, n_feet, 3) foot centres at the frame's end


class TorchBackend:
    """Immutable: the robot's tree as constant tensors on one device and dtype (default
    float64) and the laws' parameters. `frame` and `substep` are the pure step functions."""

    takes_tensors = True

    def __init__(self, robot: Robot, batch: int, contact: ContactParams, servo: ServoParams,
                 substep: float, device=None, dtype=None, threads: int = 1, gather: int = GATHER, lost=None):
        """lost: (P,) bool, the contact spheres a damage took from the ground (dynamics.damage)."""
        self.robot, self.batch, self.contact, self.servo, self.h = robot, batch, contact, servo, substep
        self.dtype = dtype or torch.float64
        self.device = torch.device(device or "cpu")
        self.points = out_of_reach(contact_points(robot, contact.whole_body), lost)
        self.tree = rb.RigidBodyTree(robot.model, robot.foot_frames, self.device, self.dtype, self.points)
        tensor = lambda x: torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)
        self.q_index = torch.as_tensor(robot.q_index, device=self.device)
        self.v_index = torch.as_tensor(robot.v_index, device=self.device)
        self.joint_to_dof = tensor(np.eye(robot.model.nv)[robot.v_index])   # (n_joints, nv)
        self.effort, self.lower, self.upper = tensor(robot.effort), tensor(robot.lower), tensor(robot.upper)
        self.point_radius = tensor(self.points.radius)
        self.refine, self.suspect_speed, self.suspect_depth = contract.REFINE, contract.SUSPECT_SPEED, contract.SUSPECT_DEPTH
        self.gather = min(gather, len(self.points.radius))   # spheres per robot in the first solve
        self.tolerance = newton_tolerance(self.dtype)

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
        runaway = ~(torch.isfinite(new.q).all(1) & (new.v.abs() < self.suspect_speed).all(1)
                    & ~(new.depth > self.suspect_depth))
        refined = np.zeros(self.batch, np.int64)
        if bool(runaway.any()):
            fine = self.frame(start, targets, base_force, substeps * self.refine, self.h / self.refine)
            new = PhysicsState(*(torch.where(runaway.view(-1, *[1] * (a.dim() - 1)), b, a)
                                 for a, b in zip(new, fine)))
            refined = runaway.cpu().numpy().astype(np.int64)
        return State(new.q, new.v, new.anchor, new.touching, state.base_force, new.last_force,
                     time=state.time + substeps * self.h, refined=state.refined + refined,
                     min_normal=new.min_normal, feet=new.feet)

    def frame(self, state: PhysicsState, targets: torch.Tensor, base_force: torch.Tensor,
              substeps: int, h: float | None = None) -> PhysicsState:
        """A pure function of its inputs: `substeps` substeps of h (default: the model's)
        with the targets held."""
        deepest = None
        for k in range(substeps):
            state = self.substep(state, targets, base_force, h)
            if k > 0:   # the frame's start was the last frame's end, checked then
                deepest = state.depth if deepest is None else torch.maximum(deepest, state.depth)
        placement = rb.placements(self.tree, state.q)
        end = (self.point_radius - rb.point_heights(self.tree, placement)).amax(-1)
        return state._replace(depth=end if deepest is None else torch.maximum(deepest, end),
                              feet=rb.point_positions(self.tree, placement, self.points.n_feet))

    def substep(self, state: PhysicsState, target: torch.Tensor, base_force: torch.Tensor,
                h: float | None = None) -> PhysicsState:
        h, tree = h or self.h, self.tree
        q, v = state.q, state.v
        kin = rb.kinematics(tree, q, v)
        M, nle = rb.mass_matrix_and_bias(tree, kin)
        tau, servo_gain, rhs0, lhs0 = self.joint_terms(kin, M, nle, q, v, target, base_force, h)
        guess = state.torque_pieces if state.torque_pieces is not None else torch.zeros_like(tau, dtype=torch.int8)
        depth = self.point_radius - rb.point_heights(tree, kin.placement)
        x, dqd, last_force, anchor, touching = self.contact_solve(
            h, kin, v, depth, state.anchor, state.touching, lhs0, rhs0, tau, servo_gain, guess)
        min_normal = last_force[:, :self.points.n_feet, 2].amin(-1)
        if state.min_normal is not None:
            min_normal = torch.minimum(state.min_normal, min_normal)
        q_next, v_next = rb.advance(q, v, v + x, h)
        return PhysicsState(q_next, v_next, anchor, touching, last_force, min_normal, depth.amax(-1),
                            torque_pieces(tau, servo_gain, self.effort, dqd))

    def contact_solve(self, h: float, kin: rb.Kinematics, v: torch.Tensor, depth: torch.Tensor, anchor: torch.Tensor,
                      touching: torch.Tensor, lhs0: torch.Tensor, rhs0: torch.Tensor, tau: torch.Tensor,
                      servo_gain: torch.Tensor, guess: torch.Tensor) -> tuple:
        """The substep's solve over the spheres in or near the ground: (x, dqd, last_force,
        anchor, touching), the last three over every sphere (B, P, ...). Each robot solves over
        a fixed number self.gather of its spheres (a fixed shape), those most likely to touch;
        a sphere left out has no force at the solution unless it is in the ground at the start
        or the solved velocity carries it in (its normal force is then max(0, (k + c/h) d_end),
        d_end = d - h u_z). Where a robot's spheres by the native broadphase's rule do not fit,
        or one left out would end in the ground, that robot solves again over twice as many
        (at last over all of them), as the native backend admits them: the answer is the
        minimum over every sphere either way. Where the step cannot synchronise with the host
        (compiled, or captured in a CUDA graph) every sphere is in the solve."""
        P = depth.shape[1]
        width = P if self.gather >= P or not _may_sync(depth) else self.gather
        vz = rb.point_vertical_velocities(self.tree, kin)
        reach = torch.maximum(depth, depth - h * vz)     # > 0: in the native broadphase
        terms = (lhs0, rhs0, tau, servo_gain, guess)
        out = self.gathered_solve(h, kin, v, depth, reach, anchor, touching, *terms, width)
        if width == P:
            return out[:-1]
        left_out = out[-1] | ((reach > 0).sum(1) > width)
        rows = left_out.nonzero()[:, 0]
        while len(rows):
            # rank the spheres the first answer carries into the ground first
            ahead = depth[rows] - h * rb.point_vertical_velocities(
                self.tree, rb.Kinematics(kin.stack[rows], kin.placement[rows]), v[rows] + out[0][rows])
            reach = reach.index_copy(0, rows, torch.maximum(reach[rows], ahead))
            width = min(P, max(2 * width, int((reach[rows] > 0).sum(1).max())))
            sub = self.gathered_solve(h, rb.Kinematics(kin.stack[rows], kin.placement[rows]), v[rows], depth[rows],
                                      reach[rows], anchor[rows], touching[rows], *(t[rows] for t in terms), width)
            out = tuple(a.index_copy(0, rows, b) for a, b in zip(out, sub))
            rows = rows[sub[-1]] if width < P else rows[:0]
        return out[:-1]

    def gathered_solve(self, h: float, kin: rb.Kinematics, v: torch.Tensor, depth: torch.Tensor, reach: torch.Tensor,
                       anchor: torch.Tensor, touching: torch.Tensor, lhs0: torch.Tensor, rhs0: torch.Tensor,
                       tau: torch.Tensor, servo_gain: torch.Tensor, guess: torch.Tensor, width: int) -> tuple:
        """The solve over each robot's `width` spheres of largest reach (in index order, as the
        native backend enters them): (x, dqd, last_force, anchor, touching, left_out), the
        spheres' parts scattered over every sphere; left_out (B,) bool: a sphere not in the solve
        would end the substep in the ground."""
        contact, P = self.contact, depth.shape[1]
        index = reach.topk(width, 1, sorted=False).indices.sort(1).values if width < P else \
            torch.arange(P, device=depth.device).expand(len(depth), P)
        pick = lambda t: t.gather(1, index.view(*index.shape, *[1] * (t.dim() - 2)).expand(*index.shape, *t.shape[2:]))
        put = lambda full, part: full.scatter(1, index.view(*index.shape, *[1] * (full.dim() - 2))
                                              .expand(*index.shape, *full.shape[2:]), part)
        pos, vel, jac = rb.point_kinematics(self.tree, kin, index if width < P else None)
        force, gain, fn, anchor_in, touching_in = contact_forces(contact, h, pos, vel, self.point_radius[index],
                                                                 pick(anchor), pick(touching))
        x, du, dqd = self.solve(h, lhs0, rhs0, jac, force, gain, fn, tau, servo_gain, guess)
        last_force, _, slipping = end_contact(contact, force, gain, fn, du, stiffness=False)
        anchor_in = dragged_anchors(contact, pos, last_force, slipping, anchor_in)
        last_force = put(torch.zeros(*depth.shape, 3, dtype=depth.dtype, device=depth.device), last_force)
        touching = put(torch.zeros_like(touching), touching_in)
        if width == P:
            left_out = torch.zeros_like(touching[:, 0])
        else:
            outside = put(torch.ones_like(touching), torch.zeros_like(touching_in))
            ahead = depth - h * rb.point_vertical_velocities(self.tree, kin, v + x.detach())
            left_out = (outside & (ahead > 0.0)).any(1)
        return x, dqd, last_force, put(anchor, anchor_in), touching, left_out

    def joint_terms(self, kin: rb.Kinematics, M: torch.Tensor, nle: torch.Tensor, q: torch.Tensor, v: torch.Tensor,
                    target: torch.Tensor, base_force: torch.Tensor, h: float) -> tuple:
        """The servos' and stops' laws and the solve's terms without contact (phi's gradient at 0
        is -rhs0, its Hessian lhs0 / h): (tau, servo_gain, rhs0, lhs0), as the native stage
        joint_terms."""
        joints, qd = q.index_select(1, self.q_index), v.index_select(1, self.v_index)
        tau, servo_gain = servo_torques(self.servo, h, target, joints, qd)
        stop, stop_gain = stop_torques(self.servo, h, joints, qd, self.lower, self.upper)
        base_R = kin.placement[:, 0, :3, :3]
        # world force at the base origin, in the base frame, on the base's linear dofs
        pushed = torch.cat([(base_R.transpose(1, 2) @ base_force[..., None])[..., 0],
                            torch.zeros_like(v[:, 3:])], -1)
        rhs0 = pushed - nle + stop @ self.joint_to_dof
        lhs0 = M + torch.diag_embed(h * stop_gain @ self.joint_to_dof)
        return tau, servo_gain, rhs0, lhs0

    def solve(self, h: float, lhs0: torch.Tensor, rhs0: torch.Tensor, jac: torch.Tensor, force: torch.Tensor,
              gain: torch.Tensor, fn: torch.Tensor, tau: torch.Tensor, servo_gain: torch.Tensor,
              guess: torch.Tensor) -> tuple:
        """The substep's solve over the spheres given (jac (B, F, 3, nv) and their start-of-substep
        law force, gain, fn), the first step continuing each servo torque from its piece `guess`:
        (x, du, dqd), the velocity change and its points' and joints' parts. Differentiable by
        the implicit function theorem at the answer (ConvexSolve), not through the iterations."""
        return ConvexSolve.apply(self, h, guess, lhs0, rhs0, jac, force, gain, fn, tau, servo_gain)

    def gradient(self, h: float, x: torch.Tensor, lhs0, rhs0, jac, force, gain, fn, tau, servo_gain) -> tuple:
        """phi's gradient at x (B, nv) and its Hessian there times h (the Newton step's lhs)."""
        S = self.joint_to_dof
        du, dqd = (jac @ x[:, None, :, None])[..., 0], x @ S.mT
        f, stiff_jac, _, _ = end_contact_rows(self.contact, force, gain, fn, du, jac)
        t, curvature = end_torques(tau, servo_gain, self.effort, dqd)
        grad = (lhs0 @ x[..., None])[..., 0] / h - rhs0 - (jac.flatten(1, 2).mT @ f.flatten(1)[..., None])[..., 0] - t @ S
        lhs = lhs0 + h * jac.flatten(1, 2).mT @ stiff_jac.flatten(1, 2) + torch.diag_embed(h * curvature @ S)
        return grad, lhs

    def newton(self, h: float, lhs0: torch.Tensor, rhs0: torch.Tensor, jac: torch.Tensor, force: torch.Tensor,
               gain: torch.Tensor, fn: torch.Tensor, tau: torch.Tensor, servo_gain: torch.Tensor,
               guess: torch.Tensor) -> tuple:
        """solve's answer by Newton's method: (x, du, dqd). A robot's solve ends, as the native
        backend's, where a step is below self.tolerance (not taken; the first step's torque
        pieces were its own), or where a full step landed on the pieces it was built on with no
        curved slip (the objective there is the quadratic that step minimised: x solves it). On
        a CPU, eager, the iterations go on over the robots left only; elsewhere every robot does
        all NEWTON_ITERATIONS, those done with steps of 0 (no data-dependent shape or host sync)."""
        S, contact = self.joint_to_dof, self.contact
        compact = _may_sync(rhs0) and rhs0.device.type == "cpu"
        x = torch.zeros_like(rhs0)
        du, dqd = torch.zeros_like(force), torch.zeros_like(tau)
        terms = [lhs0, rhs0, jac, force, gain, fn, tau, servo_gain]
        out, live = [x.clone(), du.clone(), dqd.clone()], torch.arange(len(x), device=x.device)
        done = torch.zeros_like(x[:, 0], dtype=torch.bool)
        built = None     # where the last step was full and met no curved slip: the pieces it was built on

        def keep(rows):  # compact: the robots left, rows of the current ones
            nonlocal terms, x, du, dqd, live, done
            for a, b in zip(out, (x, du, dqd)):
                a.index_copy_(0, live[~rows], b[~rows])
            terms, live, done = [t[rows] for t in terms], live[rows], done[rows]
            x, du, dqd = x[rows], du[rows], dqd[rows]

        for iteration in range(NEWTON_ITERATIONS):
            lhs0, rhs0, jac, force, gain, fn, tau, servo_gain = terms
            f, stiff_jac, pieces, curved = end_contact_rows(contact, force, gain, fn, du, jac)
            true_t, curvature = end_torques(tau, servo_gain, self.effort, dqd)
            own = torque_pieces(tau, servo_gain, self.effort, dqd)
            if built is not None:
                full, contact_pieces, joint_pieces = built
                done = done | (full & (pieces == contact_pieces).all(1) & (own == joint_pieces).all(1))
                if compact and bool(done.any()):
                    rows = ~done
                    f, stiff_jac, pieces, curved, true_t, curvature, own = (
                        t[rows] for t in (f, stiff_jac, pieces, curved, true_t, curvature, own))
                    keep(rows)
                    if not len(x):
                        break
                    lhs0, rhs0, jac, force, gain, fn, tau, servo_gain = terms
            t, guessed = true_t, None
            if iteration == 0:
                t, curvature = torques_on_pieces(tau, servo_gain, self.effort, dqd, guess)
                guessed = (guess != own).any(1)
            lx = (lhs0 @ x[..., None])[..., 0]
            # J' [K J | f] in one product
            both = jac.flatten(1, 2).mT @ torch.cat([stiff_jac.flatten(1, 2), f.flatten(1)[..., None]], -1)
            grad = lx / h - rhs0 - both[..., -1] - t @ S
            lhs = lhs0 + h * both[..., :-1] + torch.diag_embed(h * curvature @ S)
            d = -h * rb.cholesky_solve(lhs, grad)
            small = d.abs().amax(1) < self.tolerance
            done = done | (small if guessed is None else small & ~guessed)
            if compact and bool(done.any()):
                rows = ~done
                f, t, true_t, pieces, curved, d, lx, grad = (t_[rows] for t_ in (f, t, true_t, pieces, curved, d, lx, grad))
                own = (guess[live[rows]] if iteration == 0 else own[rows])
                keep(rows)
                if not len(x):
                    break
                lhs0, rhs0, jac, force, gain, fn, tau, servo_gain = terms
            elif iteration == 0:
                own = guess
            alpha, du_d, dqd_d = self._step_length(h, terms, d, lx, grad, t, true_t, du, dqd, done)
            x = x + alpha[:, None] * d
            du, dqd = du + alpha[:, None, None] * du_d, dqd + alpha[:, None] * dqd_d
            built = ((alpha == 1.0) & ~curved.any(1), pieces, own)
        if not compact:
            return x, du, dqd
        for a, b in zip(out, (x, du, dqd)):
            a.index_copy_(0, live, b)
        return tuple(out)

    def _step_length(self, h: float, terms: list, d, lx, grad, t, true_t, du, dqd, done) -> tuple:
        """(alpha (B,), du_d, dqd_d): the Newton step d's length by the line search along it (0
        where a robot's solve is done), and the step's points' and joints' parts. terms: the
        solve's terms (lhs0, rhs0, jac, force, gain, fn, tau, servo_gain) of the robots left; lx
        = lhs0 x; t, true_t: the torques the step was built on and the laws' own at x."""
        S, contact = self.joint_to_dof, self.contact
        lhs0, rhs0, jac, force, gain, fn, tau, servo_gain = terms
        du_d, dqd_d = (jac @ d[:, None, :, None])[..., 0], d @ S.mT
        ld = (lhs0 @ d[..., None])[..., 0]

        # what phi's slope along d takes from x, d and the laws' constant parts, once per step
        xd, dd, rd = ((a * d).sum(-1, keepdim=True) for a in (lx, ld, rhs0))
        along = (force[:, None], gain[:, None], fn[:, None], du[:, None], du_d[:, None])
        joint_along = (tau[:, None], servo_gain[:, None], dqd[:, None], dqd_d[:, None])

        def slope_along(alphas, along=along, joint_along=joint_along, xd=xd, dd=dd, rd=rd):
            """phi's slope along d at steps alphas (B, K)."""
            force, gain, fn, du, du_d = along
            tau, servo_gain, dqd, dqd_d = joint_along
            power = end_contact_power(contact, force, gain, fn, du + alphas[..., None, None] * du_d, du_d)
            t = held_torques(tau, servo_gain, self.effort, dqd + alphas[..., None] * dqd_d)
            return (xd + alphas * dd) / h - rd - power - (t * dqd_d).sum(-1)

        # phi's own slope at 0 (the model's gradient differs where a torque was continued)
        slope0 = ((grad + (t - true_t) @ S) * d).sum(-1)
        return torch.where(done, 0.0, _line_search(slope0, slope_along)), du_d, dqd_d

    def foot_positions(self, state: State) -> torch.Tensor:
        """(B, n_feet, 3): the frame's own, where the state came from a frame (not a copy: read only)."""
        if state.feet is not None:
            return state.feet
        return rb.foot_kinematics(self.tree, rb.kinematics(self.tree, state.q, state.v))[0]

    def accelerations(self, q, v, tau) -> torch.Tensor:
        """Free dynamics (no contact, no servo), tau over all dofs: (B, nv)."""
        as_tensor = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        return rb.accelerations(self.tree, as_tensor(q), as_tensor(v), as_tensor(tau))


class ConvexSolve(torch.autograd.Function):
    """TorchBackend.solve: its forward is TorchBackend.newton; its backward differentiates the
    answer x*, where phi's gradient g(x*, inputs) is 0, by the implicit function theorem:
    dx* = -H^-1 dg with H = lhs / h, phi's Hessian at x* (the branches taken there), so a
    gradient w.r.t. x* costs one more solve, however many Newton steps found it. du = jac x*
    and dqd = S x* add their own terms (jac is an input too)."""

    @staticmethod
    def forward(ctx, backend, h, guess, *inputs):
        x, du, dqd = backend.newton(h, *inputs, guess)
        ctx.backend, ctx.h = backend, h
        ctx.save_for_backward(x, *inputs)
        return x, du, dqd

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_x, grad_du, grad_dqd):
        backend, h, (x, *inputs) = ctx.backend, ctx.h, ctx.saved_tensors
        jac, S = inputs[2], backend.joint_to_dof
        grad_x = torch.zeros_like(x) if grad_x is None else grad_x
        if grad_du is not None:
            grad_x = grad_x + (jac.flatten(1, 2).mT @ grad_du.flatten(1)[..., None])[..., 0]
        if grad_dqd is not None:
            grad_x = grad_x + grad_dqd @ S
        with torch.enable_grad():
            leaves = [t.detach().requires_grad_(t.dtype.is_floating_point) for t in inputs]
            g, lhs = backend.gradient(h, x, *leaves)
            w = h * rb.cholesky_solve(lhs.detach(), grad_x)     # H^-1 grad_x
            total = -(g * w).sum()
            if grad_du is not None:     # du = jac x* through jac
                total = total + (grad_du * (leaves[2] @ x[:, None, :, None])[..., 0]).sum()
            needed = [t for t, n in zip(leaves, ctx.needs_input_grad[3:]) if n]
            grads = iter(torch.autograd.grad(total, needed, allow_unused=True))
        return (None, None, None) + tuple(next(grads) if n else None for n in ctx.needs_input_grad[3:])


def newton_tolerance(dtype: torch.dtype) -> float:
    """The Newton step (m/s, rad/s) below which a robot's solve ends: NEWTON_TOLERANCE in
    float64, as the native backend's, and no less than 32 units of roundoff of 1 m/s in the
    dtype, where smaller steps are rounding (float32: 3.8e-6). From the random states of
    tests/test_law_parity.py in float32 every robot's steps reach 1e-6, not all reach 1e-7
    (tests/test_torch_backend.py holds that none runs all NEWTON_ITERATIONS)."""
    return max(NEWTON_TOLERANCE, 32 * torch.finfo(dtype).eps)


def _may_sync(t: torch.Tensor) -> bool:
    """Whether a step on t's device may read a value back to the host: not where compiled or
    captured in a CUDA graph."""
    if torch.compiler.is_compiling():
        return False
    return not (t.device.type == "cuda" and torch.cuda.is_current_stream_capturing())


def _line_search(slope0, slope_along):
    """(B,) the step along d: 1 where phi's slope there is <= 0 (to rounding); else the root of the slope
    (monotone: phi is convex) in (0, 1) by false position with the Illinois rule, to within
    SECANT_SLACK of the slope's rise over (0, 1), or after LINE_SEARCH tries the last point below
    it; 0 where the slope slope0 (B,) at 0 is not negative (d does not descend, by rounding).
    slope_along(alphas (B, K)) gives phi's slopes (B, K). As the native backend, step for step."""
    one, zero = torch.ones_like(slope0), torch.zeros_like(slope0)
    slope1 = slope_along(one[:, None])[:, 0]
    close = SECANT_SLACK * (slope1 - slope0).abs()
    alpha = torch.where(slope1 <= close, one, zero)
    searching = (slope1 > close) & (slope0 < 0.0)
    lo, s_lo, hi, s_hi, side = zero, slope0, one, slope1, zero
    for _ in range(LINE_SEARCH):
        t = lo + (hi - lo) * (-s_lo) / torch.where(searching, s_hi - s_lo, one)
        st = slope_along(t[:, None])[:, 0]
        found = searching & (st.abs() <= close)
        searching = searching & ~found
        below, above = searching & (st < 0.0), searching & (st > 0.0)
        alpha = torch.where(found, t, alpha)
        s_hi = torch.where(below & (side < 0), 0.5 * s_hi, s_hi)    # Illinois: the same end moved twice
        s_lo = torch.where(above & (side > 0), 0.5 * s_lo, s_lo)
        lo, s_lo = torch.where(below, t, lo), torch.where(below, st, s_lo)
        hi, s_hi = torch.where(above, t, hi), torch.where(above, st, s_hi)
        side = torch.where(below, -one, torch.where(above, one, side))
        if t.device.type == "cpu" and not torch.compiler.is_compiling() and not bool(searching.any()):
            break
    return torch.where(searching, lo, alpha)
