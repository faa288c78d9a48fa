"""The torch backend: the physics of the native backend, batched over B robots in tensors.

Same model (read from the `Robot`'s pinocchio model), contact, servo and integrator, step for
step: per substep kinematics, M and nle, stacked foot Jacobians, penalty contact, servos and
joint stops with implicit damping, the bounded forces solved as a convex minimisation (Newton
steps, each to the minimum along it: all NEWTON_ITERATIONS on a GPU or compiled, on a CPU until
they stop changing anything), semi-implicit Euler;
the runaway guard of state.py (one host sync per frame in `step`).
Differentiable end to end (contact, slip and limit switches are piecewise: gradients are those
of the branch taken); no host synchronisation and fixed shapes inside a frame, so `frame` can
be compiled (fullgraph) or captured in a CUDA graph. On a CPU one torch thread per process is
as fast as two for these small tensors (benchmarks/speed/torch_throughput.py): use processes.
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
from .state import KEYS, LINE_SEARCH, NEWTON_ITERATIONS, NEWTON_TOLERANCE, SECANT_SLACK, State
from .torch_contact import contact_forces, dragged_anchors, end_contact
from .torch_servo import end_torques, servo_torques, stop_torques, torque_pieces, torques_on_pieces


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
        self.refine, self.suspect_speed, self.suspect_depth = contract.REFINE, contract.SUSPECT_SPEED, contract.SUSPECT_DEPTH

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
        pos = rb.point_kinematics(self.tree, rb.kinematics(self.tree, state.q, state.v))[0]
        end = (self.point_radius - pos[..., 2]).amax(-1)
        return state._replace(depth=end if deepest is None else torch.maximum(deepest, end),
                              feet=pos[:, :self.points.n_feet])

    def substep(self, state: PhysicsState, target: torch.Tensor, base_force: torch.Tensor,
                h: float | None = None) -> PhysicsState:
        h, tree, contact = h or self.h, self.tree, self.contact
        q, v = state.q, state.v
        kin = rb.kinematics(tree, q, v)
        M, nle = rb.mass_matrix_and_bias(tree, kin)
        pos, vel, jac = rb.point_kinematics(tree, kin)
        force, gain, fn, anchor, touching = contact_forces(contact, h, pos, vel, self.point_radius,
                                                           state.anchor, state.touching)
        tau, servo_gain, rhs0, lhs0 = self.joint_terms(kin, M, nle, q, v, target, base_force, h)
        guess = state.torque_pieces if state.torque_pieces is not None else torch.zeros_like(tau, dtype=torch.int8)
        x, du, dqd = self.solve(h, lhs0, rhs0, jac, force, gain, fn, tau, servo_gain, guess)
        last_force, _, slipping = end_contact(contact, force, gain, fn, du, stiffness=False)
        anchor = dragged_anchors(contact, pos, last_force, slipping, anchor)
        v_next = v + x
        min_normal = last_force[:, :self.points.n_feet, 2].amin(-1)
        if state.min_normal is not None:
            min_normal = torch.minimum(state.min_normal, min_normal)
        q_next, v_next = rb.advance(q, v, v_next, h)
        return PhysicsState(q_next, v_next, anchor, touching, last_force, min_normal,
                            (self.point_radius - pos[..., 2]).amax(-1),
                            torque_pieces(tau, servo_gain, self.effort, dqd))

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
        """The substep's solve over every sphere (jac (B, F, 3, nv) and its start-of-substep law
        force, gain, fn), the first step continuing each servo torque from its piece `guess`:
        (x, du, dqd), the velocity change and its points' and joints' parts."""
        # The end-of-substep forces and torques are minus the gradients of convex potentials
        # (torch_contact.end_contact, torch_servo.end_torques), so the velocity change x = v_next - v
        # minimises phi(x) = x' lhs0 x / 2h - rhs0' x + the potentials: Newton's method, each step
        # to the minimum along it (_line_search), the first built on each servo torque's piece at
        # the last substep's end (within the limit at a frame's start: with the servos' high gains
        # the pieces at x = 0 are mostly wrong). On a GPU or compiled, every iteration, so no
        # data-dependent branch or host sync.
        S, contact = self.joint_to_dof, self.contact
        x = torch.zeros_like(rhs0)
        du, dqd = torch.zeros_like(force), torch.zeros_like(tau)
        for iteration in range(NEWTON_ITERATIONS):
            f, stiffness, _ = end_contact(contact, force, gain, fn, du)
            true_t, curvature = end_torques(tau, servo_gain, self.effort, dqd)
            t, guessed = true_t, None
            if iteration == 0:
                t, curvature = torques_on_pieces(tau, servo_gain, self.effort, dqd, guess)
                guessed = guess != torque_pieces(tau, servo_gain, self.effort, dqd)
            lx = (lhs0 @ x[..., None])[..., 0]
            grad = lx / h - rhs0 - (jac.flatten(1, 2).mT @ f.flatten(1)[..., None])[..., 0] - t @ S
            lhs = lhs0 + h * jac.flatten(1, 2).mT @ (stiffness @ jac).flatten(1, 2) + torch.diag_embed(h * curvature @ S)
            d = -h * rb.cholesky_solve(lhs, grad)
            du_d, dqd_d = (jac @ d[:, None, :, None])[..., 0], d @ S.mT
            ld = (lhs0 @ d[..., None])[..., 0]

            def slope_along(alphas):   # phi's slope along d at steps alphas (B, K)
                f, _, _ = end_contact(contact, force[:, None], gain[:, None], fn[:, None],
                                      du[:, None] + alphas[..., None, None] * du_d[:, None], stiffness=False)
                t, _ = end_torques(tau[:, None], servo_gain[:, None], self.effort,
                                   dqd[:, None] + alphas[..., None] * dqd_d[:, None])
                return ((lx * d).sum(-1, keepdim=True) + alphas * (ld * d).sum(-1, keepdim=True)) / h \
                    - (rhs0 * d).sum(-1, keepdim=True) - (f * du_d[:, None]).sum((-1, -2)) - (t * dqd_d[:, None]).sum(-1)

            # phi's own slope at 0 (the model's gradient differs where a torque was continued)
            slope0 = ((grad + (t - true_t) @ S) * d).sum(-1)
            alpha = _line_search(slope0, slope_along)
            x = x + alpha[:, None] * d
            du, dqd = du + alpha[:, None, None] * du_d, dqd + alpha[:, None] * dqd_d
            # On a CPU, eager, a host sync is cheap: stop once every robot's step is below
            # rounding, as the native backend does (the further steps would change nothing).
            if (x.device.type == "cpu" and not torch.compiler.is_compiling()
                    and bool(((alpha[:, None] * d).abs().amax(1) < NEWTON_TOLERANCE).all())
                    and (guessed is None or not bool(guessed.any()))):
                break
        return x, du, dqd

    def foot_positions(self, state: State) -> torch.Tensor:
        """(B, n_feet, 3): the frame's own, where the state came from a frame (not a copy: read only)."""
        if state.feet is not None:
            return state.feet
        return rb.foot_kinematics(self.tree, rb.kinematics(self.tree, state.q, state.v))[0]

    def accelerations(self, q, v, tau) -> torch.Tensor:
        """Free dynamics (no contact, no servo), tau over all dofs: (B, nv)."""
        as_tensor = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)
        return rb.accelerations(self.tree, as_tensor(q), as_tensor(v), as_tensor(tau))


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
        below, above = searching & ~found & (st < 0.0), searching & ~found & (st > 0.0)
        alpha = torch.where(found, t, alpha)
        s_hi = torch.where(below & (side < 0), 0.5 * s_hi, s_hi)    # Illinois: the same end moved twice
        s_lo = torch.where(above & (side > 0), 0.5 * s_lo, s_lo)
        lo, s_lo = torch.where(below, t, lo), torch.where(below, st, s_lo)
        hi, s_hi = torch.where(above, t, hi), torch.where(above, st, s_hi)
        side = torch.where(below, -one, torch.where(above, one, side))
        searching = searching & ~found
        if t.device.type == "cpu" and not torch.compiler.is_compiling() and not bool(searching.any()):
            break
    return torch.where(searching, lo, alpha)
