"""Batched rigid-body algorithms in torch for a Pinocchio free-flyer model of revolute joints.

The tree is read once from `pinocchio.Model` into constant tensors, grouped by depth: every
joint of a level has its parent in the level above, so one set of batched operations serves a
whole level (the Mantis: base, 6 coxae, 6 femurs, 6 tibiae) and the Python loop runs over the
tree's depth only. Quantities follow Pinocchio's conventions: spatial vectors are
[linear, angular], each link's expressed in its own joint frame (as in Pinocchio's RNEA and
CRBA, so nothing loses precision as the robot walks away from the origin).

Per link the forward pass carries one stack [J | v | a] of shape (6, nv + 2): the link's
Jacobian, its velocity and its bias acceleration (gravity included, zero joint acceleration).
Then M = sum_i J_i^T I_i J_i and nle = sum_i J_i^T (I_i a_i + v_i x* I_i v_i), both from one
batched matmul: the backward passes of CRBA and RNEA written as a sum over links.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import torch

_AXES = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}


def skew(x: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with skew(x) @ y = x cross y."""
    zero = torch.zeros_like(x[..., 0])
    return torch.stack([torch.stack([zero, -x[..., 2], x[..., 1]], -1),
                        torch.stack([x[..., 2], zero, -x[..., 0]], -1),
                        torch.stack([-x[..., 1], x[..., 0], zero], -1)], -2)


def _revolute_axis(joint) -> np.ndarray:
    kind = joint.shortname()
    if kind in _AXES:
        return np.array(_AXES[kind])
    if kind == "JointModelRevoluteUnaligned":
        return np.array(joint.extract().axis)
    raise ValueError(f"the torch backend handles revolute joints only, not {kind}")


def _trig_parts(matrix_of) -> np.ndarray:
    """Stack [F(0), F(c) - F(0), F(s) - F(0)] for a map F(c, s) affine in (cos, sin) of the
    joint angle, so that F(angle) = F0 + cos * Fc + sin * Fs with constant tensors."""
    zero = matrix_of(0.0, 0.0)
    return np.stack([zero, matrix_of(1.0, 0.0) - zero, matrix_of(0.0, 1.0) - zero])


def _revolute_transforms(placement: pin.SE3, axis: np.ndarray):
    """For a revolute joint: the 6x6 motion transform from the parent frame to the joint's
    (Pinocchio's actInv) and the 4x4 joint placement in the parent frame, each as F0, Fc, Fs."""
    K = pin.skew(axis)
    outer = np.outer(axis, axis)
    Rp, p = placement.rotation, placement.translation

    def rotation(c, s):         # Pinocchio's toRotationMatrix(axis, cos, sin): c I + s K + (1 - c) a a^T
        return outer + c * (np.eye(3) - outer) + s * K

    def motion_to_child(c, s):  # [[R^T, -R^T skew(p)], [0, R^T]] with R = Rp rotation
        Rt = rotation(c, s).T @ Rp.T
        return np.block([[Rt, -Rt @ pin.skew(p)], [np.zeros((3, 3)), Rt]])

    def placement_matrix(c, s):
        T = np.zeros((4, 4))
        T[:3, :3], T[:3, 3], T[3, 3] = Rp @ rotation(c, s), p, 1.0
        return T

    return _trig_parts(motion_to_child), _trig_parts(placement_matrix)


@dataclass
class _Level:
    """Constants of the joints at one depth of the tree."""
    parent: torch.Tensor      # (n,) index of each joint's parent in the level above
    q_index: torch.Tensor     # (n,) position in q
    v_index: torch.Tensor     # (n,) position in v
    axis: torch.Tensor        # (n, 3) joint axis in the joint frame
    motion: torch.Tensor      # (n, 6, nv + 1): S = [0; axis] in the joint's column of J and in v
    to_child: torch.Tensor    # (3, n, 6, 6): parent-to-joint motion transform as F0, Fc, Fs
    placement: torch.Tensor   # (3, n, 4, 4): joint placement in the parent frame as F0, Fc, Fs


class RigidBodyTree:
    """Constant tensors of a free-flyer `pinocchio.Model` (any revolute joints below the base)
    plus the foot points, on one device and dtype."""

    def __init__(self, model: pin.Model, foot_frames, device=None, dtype=torch.float64, points=None):
        if model.njoints < 2 or model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ValueError("the torch backend needs a free-flyer root joint (joint 1)")
        if any(model.parents[i] == 0 for i in range(2, model.njoints)):
            raise ValueError("the torch backend needs every joint below the free-flyer base")
        self.nq, self.nv = model.nq, model.nv
        self.device, self.dtype = torch.device(device or "cpu"), dtype
        t = lambda x: torch.as_tensor(np.asarray(x), dtype=dtype, device=self.device)
        index = lambda x: torch.as_tensor(np.asarray(x, dtype=np.int64), device=self.device)

        depth = [0, 0] + [None] * (model.njoints - 2)
        for i in range(2, model.njoints):
            depth[i] = depth[model.parents[i]] + 1
        by_depth = [[1]] + [[i for i in range(2, model.njoints) if depth[i] == d]
                            for d in range(1, max(depth) + 1)]
        self.link_order = [i for level in by_depth for i in level]   # joint ids, stacking order
        self.levels = []
        for above, joints in zip(by_depth, by_depth[1:]):
            axis = np.array([_revolute_axis(model.joints[i]) for i in joints])
            motion = np.zeros((len(joints), 6, self.nv + 1))
            for k, i in enumerate(joints):
                motion[k, 3:, model.joints[i].idx_v] = axis[k]   # its column of J
                motion[k, 3:, self.nv] = axis[k]                  # times qd, its velocity
            to_child, placement = zip(*(_revolute_transforms(model.jointPlacements[i], a)
                                        for i, a in zip(joints, axis)))
            self.levels.append(_Level(
                parent=index([above.index(model.parents[i]) for i in joints]),
                q_index=index([model.joints[i].idx_q for i in joints]),
                v_index=index([model.joints[i].idx_v for i in joints]),
                axis=t(axis), motion=t(motion),
                to_child=t(np.stack(to_child, 1)), placement=t(np.stack(placement, 1))))
        self.base_placement = t(model.jointPlacements[1].homogeneous)
        self.base_columns = t(np.eye(6, self.nv))
        self.inertia = t([model.inertias[i].matrix() for i in self.link_order])   # (N, 6, 6)
        self.armature = t(model.armature)
        self.minus_gravity = -t(model.gravity.vector)                            # a_0 of RNEA

        frames = [model.frames[f] for f in foot_frames]
        self.foot_link = index([self.link_order.index(f.parentJoint) for f in frames])
        self.foot_p = t(np.reshape([f.placement.translation for f in frames], (-1, 3)))
        self.foot_p_skew = skew(self.foot_p)
        # contact spheres (collision.ContactPoints): on a joint, at an offset in its frame
        joints = [f.parentJoint for f in frames] if points is None else points.joint
        offsets = self.foot_p.cpu().numpy() if points is None else points.offset
        self.point_link = index([self.link_order.index(int(j)) for j in joints])
        self.point_p = t(np.reshape(offsets, (-1, 3)))
        self.point_p_skew = skew(self.point_p)
        # (N 4, P): a link's 4-vector (r, s) times it is r . p + s at each of its spheres' offsets p
        lift = np.zeros((len(self.link_order), 4, len(self.point_p)))
        for i, (link, offset) in enumerate(zip(self.point_link.tolist(), np.reshape(offsets, (-1, 3)))):
            lift[link, :3, i], lift[link, 3, i] = offset, 1.0
        self.point_lift = t(lift.reshape(4 * len(self.link_order), len(self.point_p)))


@dataclass
class Kinematics:
    """Per link, in stacking order: stack (B, N, 6, nv + 2) = [J | v | a] in the link frame,
    and the link placement in the world (B, N, 4, 4)."""
    stack: torch.Tensor
    placement: torch.Tensor


def quaternion_matrix(quat: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw -> (..., 3, 3), Eigen's formula (what Pinocchio's free-flyer uses)."""
    x, y, z, w = quat.unbind(-1)
    tx, ty, tz = 2 * x, 2 * y, 2 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    return torch.stack([torch.stack([1 - (tyy + tzz), txy - twz, txz + twy], -1),
                        torch.stack([txy + twz, 1 - (txx + tzz), tyz - twx], -1),
                        torch.stack([txz - twy, tyz + twx, 1 - (txx + tyy)], -1)], -2)


def affine_in_trig(parts: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """A joint's transform from its three parts (a level's to_child or placement): affine in the
    cosine and sine of the joint angle."""
    return parts[0] + c * parts[1] + s * parts[2]


def kinematics(tree: RigidBodyTree, q: torch.Tensor, v: torch.Tensor) -> Kinematics:
    """Forward pass for q (B, nq), v (B, nv)."""
    nv, batch = tree.nv, len(q)
    # free-flyer placement from xyz and the quaternion, after the joint's own placement
    motion = torch.cat([quaternion_matrix(q[:, 3:7]), q[:, :3, None]], -1)
    placement = tree.base_placement @ torch.cat([motion, tree.base_placement[3:].expand(batch, 1, 4)], -2)
    R, p = placement[:, :3, :3], placement[:, :3, 3]
    # RNEA's base acceleration a_0 = -gravity moved into the base frame (actInv):
    # linear R^T (a_lin - p x a_ang), angular R^T a_ang, as the two columns of one product
    a_lin, a_ang = tree.minus_gravity[:3].expand_as(p), tree.minus_gravity[3:].expand_as(p)
    columns = torch.stack([a_lin - torch.linalg.cross(p, a_ang), a_ang], -1)
    base_bias = (R.transpose(1, 2) @ columns).transpose(1, 2).flatten(1)
    stack = torch.cat([tree.base_columns.expand(batch, 6, nv), v[:, :6, None], base_bias[..., None]], -1)[:, None]
    stacks, placements = [stack], [placement[:, None]]
    for level in tree.levels:
        angle = q.index_select(1, level.q_index)[..., None, None]
        c, s = torch.cos(angle), torch.sin(angle)
        qd = v.index_select(1, level.v_index)[..., None]
        moved = affine_in_trig(level.to_child, c, s) @ stack.index_select(1, level.parent)
        vel = moved[..., nv] + level.motion[..., nv] * qd
        # v_i x (S qd) with S = [0; axis] is qd (v_lin x axis, w x axis)
        bias = moved[..., nv + 1] + qd * torch.linalg.cross(
            vel.unflatten(-1, (2, 3)), level.axis[:, None].expand(vel.shape[:-1] + (2, 3))).flatten(-2)
        stack = torch.cat([moved[..., :nv] + level.motion[..., :nv], vel[..., None], bias[..., None]], -1)
        stacks.append(stack)
        placements.append(placements[-1].index_select(1, level.parent) @ affine_in_trig(level.placement, c, s))
    return Kinematics(torch.cat(stacks, 1), torch.cat(placements, 1))


def link_forces(velocity, momentum, inertia_times_acceleration):
    """RNEA's link forces I a + v x* (I v), with the force cross product
    v x* f = (w x f_lin, w x f_ang + v_lin x f_lin)."""
    w, v_lin, f_lin, f_ang = velocity[..., 3:], velocity[..., :3], momentum[..., :3], momentum[..., 3:]
    cross = torch.linalg.cross
    return inertia_times_acceleration + torch.cat([cross(w, f_lin), cross(w, f_ang) + cross(v_lin, f_lin)], -1)


def mass_matrix_and_bias(tree: RigidBodyTree, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
    """M (B, nv, nv) as crba (armature included) and nle (B, nv) as nonLinearEffects."""
    nv, stack = tree.nv, kin.stack
    # [I J | I v | I a]; as an einsum, one product per link over the batch (faster than a broadcast matmul on a CPU)
    inertia_stack = torch.einsum("nij,bnjk->bnik", tree.inertia, stack)
    force = link_forces(stack[..., nv], inertia_stack[..., nv], inertia_stack[..., nv + 1])
    batch = len(stack)
    jacobian = stack[..., :nv].reshape(batch, -1, nv)
    inertia_jacobian_and_force = torch.cat([inertia_stack[..., :nv], force[..., None]], -1).reshape(batch, -1, nv + 1)
    both = jacobian.transpose(1, 2) @ inertia_jacobian_and_force
    return both[..., :nv] + torch.diag_embed(tree.armature), both[..., nv]


def foot_kinematics(tree: RigidBodyTree, kin: Kinematics):
    """Foot points in the world: positions (B, F, 3), velocities (B, F, 3) and
    LOCAL_WORLD_ALIGNED linear Jacobians (B, F, 3, nv)."""
    return _point_kinematics(tree, kin, tree.foot_link, tree.foot_p, tree.foot_p_skew)


def point_kinematics(tree: RigidBodyTree, kin: Kinematics, index: torch.Tensor | None = None):
    """As foot_kinematics, for every contact sphere centre (B, P, ...), or for the spheres
    index (B, K) of each robot (B, K, ...)."""
    if index is None:
        return _point_kinematics(tree, kin, tree.point_link, tree.point_p, tree.point_p_skew)
    nv, (batch, links) = tree.nv, kin.placement.shape[:2]
    # each robot's rows of the links of its spheres, as rows of the batch's (B N) links
    rows = (tree.point_link[index] + links * torch.arange(batch, device=index.device)[:, None]).flatten()
    link = kin.stack.flatten(0, 1).index_select(0, rows).unflatten(0, index.shape)
    placement = kin.placement.flatten(0, 1).index_select(0, rows).unflatten(0, index.shape)
    return _point_motion(nv, link, placement, tree.point_p[index], tree.point_p_skew[index])


def point_positions(tree: RigidBodyTree, placement: torch.Tensor, count: int | None = None) -> torch.Tensor:
    """The first `count` (default all) contact sphere centres in the world (B, count, 3), as
    point_kinematics, without their Jacobians; placement: the links' (Kinematics.placement)."""
    link, p = tree.point_link[:count], tree.point_p[:count]
    placement = placement[..., :3, :].index_select(1, link)
    return placement[..., 3] + (placement[..., :3] @ p[..., None])[..., 0]


def point_heights(tree: RigidBodyTree, placement: torch.Tensor) -> torch.Tensor:
    """(B, P): the world z of every contact sphere centre (as point_positions, summed in
    another order: one product for all); placement: the links' (Kinematics.placement)."""
    return placement[..., 2, :].flatten(1) @ tree.point_lift        # R's last row . p + z


def point_vertical_velocities(tree: RigidBodyTree, kin: Kinematics, v: torch.Tensor | None = None) -> torch.Tensor:
    """(B, P): the world z of every contact sphere centre's velocity, at the kinematics' own
    velocity or at v (B, nv) (the same configuration). With u = R' e_z, the world's up in the
    link frame, it is u . (v_lin + w x p) = u . v_lin + p . (u x w): two terms per link, then
    one product for all spheres."""
    nv = tree.nv
    twist = kin.stack[..., nv] if v is None else (kin.stack[..., :nv] @ v[:, None, :, None])[..., 0]
    up = kin.placement[..., 2, :3]
    along = torch.cat([torch.linalg.cross(up, twist[..., 3:]), (up * twist[..., :3]).sum(-1, keepdim=True)], -1)
    return along.flatten(1) @ tree.point_lift


def placements(tree: RigidBodyTree, q: torch.Tensor) -> torch.Tensor:
    """Kinematics.placement alone (B, N, 4, 4): the links' placements in the world at q."""
    motion = torch.cat([quaternion_matrix(q[:, 3:7]), q[:, :3, None]], -1)
    placement = tree.base_placement @ torch.cat([motion, tree.base_placement[3:].expand(len(q), 1, 4)], -2)
    out = [placement[:, None]]
    for level in tree.levels:
        angle = q.index_select(1, level.q_index)[..., None, None]
        out.append(out[-1].index_select(1, level.parent) @ affine_in_trig(level.placement, torch.cos(angle), torch.sin(angle)))
    return torch.cat(out, 1)


def _point_kinematics(tree, kin, link_index, p, p_skew):
    nv = tree.nv
    link = kin.stack.index_select(1, link_index)
    return _point_motion(nv, link, kin.placement.index_select(1, link_index), p, p_skew)


def _point_motion(nv, link, placement, p, p_skew):
    link = link[..., :nv + 1]    # [J | v] of each point's link
    R = placement[..., :3, :3]
    # velocity of a point p on the link: v_lin + w x p (a cross product per column), then to world axes
    world = R @ (link[..., :3, :] + torch.linalg.cross(link[..., 3:, :], p[..., :, None].expand_as(link[..., 3:, :]), dim=-2))
    position = placement[..., :3, 3] + (R @ p[..., None])[..., 0]
    return position, world[..., nv], world[..., :nv]


def accelerations(tree: RigidBodyTree, q, v, tau) -> torch.Tensor:
    """Free dynamics a = M^-1 (tau - nle), by batched Cholesky."""
    M, nle = mass_matrix_and_bias(tree, kinematics(tree, q, v))
    return cholesky_solve(M, tau - nle)


def cholesky_solve(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve lhs x = rhs for symmetric positive definite lhs (B, n, n), rhs (B, n).
    cholesky_ex skips the error check that would synchronise with the device, and two
    triangular solves (batched cuBLAS trsm on a GPU) avoid the MAGMA path that
    torch.cholesky_solve may take for batches; on this CPU they cost the same."""
    factor, _ = torch.linalg.cholesky_ex(lhs)
    y = torch.linalg.solve_triangular(factor, rhs[..., None], upper=False)
    return torch.linalg.solve_triangular(factor.mT, y, upper=True)[..., 0]


def _quaternion_product(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions (Eigen's operator*)."""
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    vector = aw * bv + bw * av + torch.linalg.cross(av, bv)
    return torch.cat([vector, aw * bw - (av * bv).sum(-1, keepdim=True)], -1)


def _quaternion_rotate(quat: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """quat * x for xyzw quaternions, Eigen's formula."""
    uv = 2 * torch.linalg.cross(quat[..., :3], x)
    return x + quat[..., 3:] * uv + torch.linalg.cross(quat[..., :3], uv)


def integrate(q: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
    """pinocchio.integrate for a free flyer then revolute joints: the base moves by the SE(3)
    exponential of the local twist dv[:, :6] composed on the right (M * exp6(dv)), with the
    quaternion kept in the previous one's hemisphere and renormalised to first order;
    the joints add dv[:, 6:]. Taylor branches as in Pinocchio, chosen by torch.where."""
    eps = torch.finfo(q.dtype).eps
    taylor = eps ** 0.25                # TaylorSeriesExpansion<Scalar>::precision<3>()
    lin, w, quat = dv[:, :3], dv[:, 3:6], q[:, 3:7]
    w2 = (w * w).sum(-1, keepdim=True)
    # translation of exp6
    t2 = w2 + eps * eps
    t = torch.sqrt(t2)
    small = t < taylor
    alpha_wxv = torch.where(small, 0.5 - t2 / 24, (1 - torch.cos(t)) / t2)
    alpha_w2 = torch.where(small, 1.0 / 6 - t2 / 120, (t - torch.sin(t)) / t2 / t)
    wxv = torch.linalg.cross(w, lin)
    trans = lin + alpha_wxv * wxv + alpha_w2 * torch.linalg.cross(w, wxv)
    # rotation of exp6 (exp3, whose angle is the same t): its Taylor test is on |w|^2
    quarter2 = w2 / 4
    exact = torch.cat([torch.sin(t / 2) * w / t, torch.cos(t / 2)], -1)
    series = torch.cat([0.5 * (1 - quarter2 / 6 + quarter2 * quarter2 / 120) * w,
                        1 - quarter2 / 2 + quarter2 * quarter2 / 24], -1)
    step = torch.where(w2 > taylor, exact, series)
    new_quat = _quaternion_product(quat, step)
    new_quat = torch.where((new_quat * quat).sum(-1, keepdim=True) < 0, -new_quat, new_quat)
    new_quat = new_quat * (3 - (new_quat * new_quat).sum(-1, keepdim=True)) / 2
    return torch.cat([_quaternion_rotate(quat, trans) + q[:, :3], new_quat, q[:, 7:] + dv[:, 6:]], -1)


def advance(q: torch.Tensor, v: torch.Tensor, v_next: torch.Tensor, h: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Semi-implicit Euler from (q, v) with the solved velocity v_next, the base's linear
    velocity carried in world axes (method section 3): the world velocity of the base origin
    gains h times its classical acceleration (the solved local acceleration plus w x v, at the
    start of the substep), the base moves by h times it, and turns by exp3(h w_next); the
    result is expressed in the new base frame again. Moving the local linear velocity with the
    body instead (pinocchio.integrate of h v_next) rotates it by an explicit Euler step, which
    adds |h w|^2 / 2 of its speed per substep: a spinning robot in flight gains momentum."""
    R = quaternion_matrix(q[:, 3:7])
    world = (R @ (v_next[:, :3] + h * torch.linalg.cross(v[:, 3:6], v[:, :3]))[..., None])[..., 0]
    turn = torch.cat([torch.zeros_like(v_next[:, :3]), h * v_next[:, 3:]], -1)
    q_next = integrate(q, turn)
    q_next = torch.cat([q[:, :3] + h * world, q_next[:, 3:]], -1)
    local = (quaternion_matrix(q_next[:, 3:7]).transpose(1, 2) @ world[..., None])[..., 0]
    return q_next, torch.cat([local, v_next[:, 3:]], -1)
