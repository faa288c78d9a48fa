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


@dataclass
class _Level:
    """Constants of the joints at one depth of the tree."""
    parent: torch.Tensor      # (n,) index of each joint's parent in the level above
    q_index: torch.Tensor     # (n,) position in q
    v_index: torch.Tensor     # (n,) position in v
    placement_R: torch.Tensor  # (n, 3, 3) joint placement in the parent joint's frame
    placement_p: torch.Tensor  # (n, 3)
    placement_p_skew: torch.Tensor  # (n, 3, 3)
    axis: torch.Tensor        # (n, 3)
    axis_skew: torch.Tensor   # (n, 3, 3)
    axis_outer: torch.Tensor  # (n, 3, 3) axis axis^T
    motion: torch.Tensor      # (n, 6, nv + 1): motion subspace S in the joint's column of J and in v


class RigidBodyTree:
    """Constant tensors of a free-flyer `pinocchio.Model` (any revolute joints below the base)
    plus the foot points, on one device and dtype."""

    def __init__(self, model: pin.Model, foot_frames, device=None, dtype=torch.float64):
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
            placement_p = t([model.jointPlacements[i].translation for i in joints])
            self.levels.append(_Level(
                parent=index([above.index(model.parents[i]) for i in joints]),
                q_index=index([model.joints[i].idx_q for i in joints]),
                v_index=index([model.joints[i].idx_v for i in joints]),
                placement_R=t([model.jointPlacements[i].rotation for i in joints]),
                placement_p=placement_p, placement_p_skew=skew(placement_p),
                axis=t(axis), axis_skew=skew(t(axis)), axis_outer=t(axis[:, :, None] * axis[:, None, :]),
                motion=t(motion)))
        self.base_R = t(model.jointPlacements[1].rotation)
        self.base_p = t(model.jointPlacements[1].translation)
        self.base_columns = t(np.eye(6, self.nv))
        self.inertia = t([model.inertias[i].matrix() for i in self.link_order])   # (N, 6, 6)
        self.armature = t(model.armature)
        self.minus_gravity = -t(model.gravity.vector)                            # a_0 of RNEA

        frames = [model.frames[f] for f in foot_frames]
        self.foot_link = index([self.link_order.index(f.parentJoint) for f in frames])
        self.foot_p = t([f.placement.translation for f in frames])
        self.foot_p_skew = skew(self.foot_p)


@dataclass
class Kinematics:
    """Per link, in stacking order: stack (B, N, 6, nv + 2) = [J | v | a] in the link frame,
    and the link placement in the world, rotation (B, N, 3, 3) and position (B, N, 3)."""
    stack: torch.Tensor
    rotation: torch.Tensor
    position: torch.Tensor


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


def _motion_to_child(R: torch.Tensor, p_skew: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Pinocchio's SE3(R, p).actInv on stacks of motions m (..., 6, k): parent frame to child."""
    Rt = R.transpose(-1, -2)
    lin, ang = m[..., :3, :], m[..., 3:, :]
    return torch.cat([Rt @ (lin - p_skew @ ang), Rt @ ang], -2)


def kinematics(tree: RigidBodyTree, q: torch.Tensor, v: torch.Tensor) -> Kinematics:
    """Forward pass for q (B, nq), v (B, nv)."""
    nv, batch = tree.nv, len(q)
    R = tree.base_R @ quaternion_matrix(q[:, 3:7])
    p = tree.base_p + (tree.base_R @ q[:, :3, None])[..., 0]
    base_bias = _motion_to_child(R, skew(p), tree.minus_gravity.expand(batch, 6)[..., None])
    stack = torch.cat([tree.base_columns.expand(batch, 6, nv), v[:, :6, None], base_bias], -1)[:, None]
    stacks, rotations, positions = [stack], [R[:, None]], [p[:, None]]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    for level in tree.levels:
        angle = q.index_select(1, level.q_index)[..., None, None]
        qd = v.index_select(1, level.v_index)[..., None]
        c, s = torch.cos(angle), torch.sin(angle)
        # Pinocchio's toRotationMatrix(axis, cos, sin) for a revolute joint
        local_R = level.placement_R @ (c * eye + s * level.axis_skew + (1 - c) * level.axis_outer)
        moved = _motion_to_child(local_R, level.placement_p_skew, stack.index_select(1, level.parent))
        vel = moved[..., nv] + level.motion[..., nv] * qd
        # v_i x (S qd) with S = [0; axis] is qd (v_lin x axis, w x axis)
        bias = moved[..., nv + 1] + qd * torch.linalg.cross(vel.unflatten(-1, (2, 3)), level.axis[:, None].expand(vel.shape[:-1] + (2, 3))).flatten(-2)
        stack = torch.cat([moved[..., :nv] + level.motion[..., :nv], vel[..., None], bias[..., None]], -1)
        parent_R = rotations[-1].index_select(1, level.parent)
        positions.append(positions[-1].index_select(1, level.parent) + (parent_R @ level.placement_p[..., None])[..., 0])
        rotations.append(parent_R @ local_R)
        stacks.append(stack)
    return Kinematics(torch.cat(stacks, 1), torch.cat(rotations, 1), torch.cat(positions, 1))


def mass_matrix_and_bias(tree: RigidBodyTree, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
    """M (B, nv, nv) as crba (armature included) and nle (B, nv) as nonLinearEffects."""
    nv, stack = tree.nv, kin.stack
    inertia_stack = tree.inertia @ stack                       # [I J | I v | I a]
    vel, momentum = stack[..., nv], inertia_stack[..., nv]
    # force cross product v x* (I v) = (w x f_lin, w x f_ang + v_lin x f_lin)
    w, v_lin, f_lin, f_ang = vel[..., 3:], vel[..., :3], momentum[..., :3], momentum[..., 3:]
    cross = torch.linalg.cross
    force = inertia_stack[..., nv + 1] + torch.cat([cross(w, f_lin), cross(w, f_ang) + cross(v_lin, f_lin)], -1)
    batch = len(stack)
    jacobian = stack[..., :nv].reshape(batch, -1, nv)
    both = jacobian.transpose(1, 2) @ torch.cat([inertia_stack[..., :nv], force[..., None]], -1).reshape(batch, -1, nv + 1)
    return both[..., :nv] + torch.diag_embed(tree.armature), both[..., nv]


def foot_kinematics(tree: RigidBodyTree, kin: Kinematics):
    """Foot points in the world: positions (B, F, 3), velocities (B, F, 3) and
    LOCAL_WORLD_ALIGNED linear Jacobians (B, F, 3, nv)."""
    nv = tree.nv
    link = kin.stack[:, tree.foot_link, :, :nv + 1]            # [J | v] of each foot's link
    R = kin.rotation[:, tree.foot_link]
    # velocity of a point p on the link: v_lin + w x p = v_lin - skew(p) w, then to world axes
    world = R @ (link[..., :3, :] - tree.foot_p_skew @ link[..., 3:, :])
    position = kin.position[:, tree.foot_link] + (R @ tree.foot_p[..., None])[..., 0]
    return position, world[..., nv], world[..., :nv]


def accelerations(tree: RigidBodyTree, q, v, tau) -> torch.Tensor:
    """Free dynamics a = M^-1 (tau - nle), by batched Cholesky."""
    M, nle = mass_matrix_and_bias(tree, kinematics(tree, q, v))
    return cholesky_solve(M, tau - nle)


def cholesky_solve(lhs: torch.Tensor, rhs: torch.Tensor) -> torch.Tensor:
    """Solve lhs x = rhs for symmetric positive definite lhs (B, n, n), rhs (B, n). The _ex
    variant skips the error check, which would synchronise with the device."""
    factor, _ = torch.linalg.cholesky_ex(lhs)
    return torch.cholesky_solve(rhs[..., None], factor)[..., 0]


def _quaternion_product(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of xyzw quaternions (Eigen's operator*)."""
    av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
    return torch.cat([aw * bv + bw * av + torch.linalg.cross(av, bv), aw * bw - (av * bv).sum(-1, keepdim=True)], -1)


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
    # rotation of exp6 (exp3): note its Taylor test is on the squared angle
    angle = torch.sqrt(w2 + eps * eps)
    quarter2 = w2 / 4
    exact = torch.cat([torch.sin(angle / 2) * w / angle, torch.cos(angle / 2)], -1)
    series = torch.cat([0.5 * (1 - quarter2 / 6 + quarter2 * quarter2 / 120) * w,
                        1 - quarter2 / 2 + quarter2 * quarter2 / 24], -1)
    step = torch.where(w2 > taylor, exact, series)
    new_quat = _quaternion_product(quat, step)
    new_quat = torch.where((new_quat * quat).sum(-1, keepdim=True) < 0, -new_quat, new_quat)
    new_quat = new_quat * (3 - (new_quat * new_quat).sum(-1, keepdim=True)) / 2
    return torch.cat([_quaternion_rotate(quat, trans) + q[:, :3], new_quat, q[:, 7:] + dv[:, 6:]], -1)
