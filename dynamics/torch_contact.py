"""The contact laws described in contact.py, in torch: the formulas of the native backend
(dynamics/native/physics.cpp) term by term, with leading batch dimensions, masks instead of
branches, and gradients kept finite where a norm reaches zero. (The servo laws: torch_servo.py.)
"""
from __future__ import annotations

import torch

from .contact import ContactParams


def contact_forces(p: ContactParams, h: float, pos, vel, radius, anchor, touching):
    """pos, vel (..., F, 3); radius (F,); anchor (..., F, 2); touching (..., F) bool. Returns
    the sticking force and gain (..., F, 3), fn (..., F), the anchors and touching flags.
    Every sphere gets the normal law's full gain, above the ground too (speculative contact:
    end_contact's max(0, .) decides); friction only where the start-of-substep law pushes."""
    depth = radius - pos[..., 2]
    touching_now = depth > 0.0
    vz = vel[..., 2]
    pushing = touching_now & (p.stiffness * depth > p.damping * vz)   # never pull the foot down
    push = pushing.to(pos.dtype)
    fn = push * (p.stiffness * depth - p.damping * vz)
    gz = torch.full_like(depth, p.damping + h * p.stiffness)
    fz = p.stiffness * depth + p.damping * depth.clamp_max(0.0) / h - gz * vz
    anchor = torch.where((touching_now & ~touching)[..., None], pos[..., :2], anchor)
    kt, gt = p.tangential_stiffness, push * (p.tangential_damping + h * p.tangential_stiffness)
    ft = (push * -kt)[..., None] * (pos[..., :2] - anchor) - gt[..., None] * vel[..., :2]
    return torch.cat([ft, fz[..., None]], -1), torch.stack([gt, gt, gz], -1), fn, anchor, touching_now


def end_contact(p: ContactParams, force, gain, fn, du, stiffness: bool = True):
    """The contact law at the end of the substep, for a change du (..., F, 3) of the points'
    velocities over it: the force (..., F, 3), its Jacobian in du negated (..., F, 3, 3; None
    with stiffness=False) and which points slip (..., F) bool. The force is minus the gradient
    of a convex potential in du (a squared ramp and a Huber function), which makes the substep
    a convex minimisation.

    Normal: max(0, f_z - g_z du_z), the implicit spring-damper that never pulls. Tangential: the
    implicit anchor spring f_t - g_t du_t projected onto the friction disc of radius mu fn (fn:
    the normal force at the substep's start), i.e. Coulomb's law with the largest dissipation."""
    (planar, normal), slipping, pieces = _end_pieces(p, force, gain, fn, du)
    end = torch.cat([planar, normal[..., None]], -1)
    if not stiffness:
        return end, None, slipping
    tangential, n, slip, normal = pieces
    eye = torch.eye(2, dtype=n.dtype, device=n.device)
    tangential = tangential[..., None, None] * (eye - slip[..., None, None] * n[..., :, None] * n[..., None, :])
    zero = torch.zeros_like(tangential[..., :1])
    hessian = torch.cat([torch.cat([tangential, zero], -1),
                         torch.cat([zero.mT, normal[..., None, None]], -1)], -2)
    return end, hessian, slipping


def end_contact_rows(p: ContactParams, force, gain, fn, du, jac):
    """end_contact's force (..., F, 3) and its Hessian times the points' Jacobians jac
    (..., F, 3, n) (..., F, 3, n), from the Hessian's structure (a scaled projection in the
    plane, a gain on z) instead of F 3x3 matrix products (which cost the torch twin's Newton
    step more than all the rest on a CPU); with each point's piece (..., F) int8 (1: the normal
    force pushes, + 2: it slips) and whether its slip force is curved (..., F) bool (slipping
    with a force of positive size, which turns with the velocity), as the native solve's."""
    (end_t, end_z), slipping, (tangential, n, slip, normal) = _end_pieces(p, force, gain, fn, du)
    end = torch.cat([end_t, end_z[..., None]], -1)
    planar = jac[..., :2, :]
    along = (n[..., :, None] * planar).sum(-2, keepdim=True)      # n' J_t
    planar = tangential[..., None, None] * (planar - (slip[..., None] * n)[..., None] * along)
    piece = (normal > 0.0).to(torch.int8) + 2 * slipping.to(torch.int8)
    curved = slipping & ((end_t * end_t).sum(-1) > 0.0)
    return end, torch.cat([planar, normal[..., None, None] * jac[..., 2:, :]], -2), piece, curved


def end_contact_power(p: ContactParams, force, gain, fn, du, rate):
    """(...): the sum over the points of end_contact's force (at du) dotted with rate (..., F, 3)
    (the Newton line search's slope, where only this is needed: _end_force's arithmetic, less
    what the Hessian and the slipping points take)."""
    pz = force[..., 2] - gain[..., 2] * du[..., 2]
    pt = force[..., :2] - gain[..., :2] * du[..., :2]
    size = torch.sqrt((pt * pt).sum(-1).clamp_min(torch.finfo(pt.dtype).tiny))
    radius = p.friction * fn
    scale = torch.where(size > radius, radius / size, torch.ones_like(size))
    return (pt * scale[..., None] * rate[..., :2]).sum((-1, -2)) + (pz.clamp_min(0.0) * rate[..., 2]).sum(-1)


def _end_pieces(p: ContactParams, force, gain, fn, du):
    """end_contact's force (its planar (..., F, 2) and normal (..., F) parts), slipping points
    and its Hessian's parts: the tangential gain (..., F), the slip direction n (..., F, 2),
    which points slip as 0 or 1 (..., F) and the normal gain (..., F); the Hessian is
    tangential (I - slip n n') in the plane and normal on z."""
    end, slipping, (pt, pz, size, scale), raw = _end_force(p, force, gain, fn, du)
    pieces = (gain[..., 0] * scale, pt / size[..., None], raw.to(pt.dtype), gain[..., 2] * (pz > 0.0))
    return end, slipping, pieces


def _end_force(p: ContactParams, force, gain, fn, du):
    """end_contact's force parts, its slipping points, the terms (pt, pz, size, scale) its
    Hessian is built from, and where the spring exceeds the disc (gain or none)."""
    pz = force[..., 2] - gain[..., 2] * du[..., 2]
    pt = force[..., :2] - gain[..., :2] * du[..., :2]
    squared = (pt * pt).sum(-1)
    # The floor keeps the gradients of sqrt and of the division finite where the force is
    # zero; it changes the direction only below ~1e-154 N (1e-19 N in float32).
    size = torch.sqrt(squared.clamp_min(torch.finfo(squared.dtype).tiny))
    radius = p.friction * fn
    slipping = size > radius
    scale = torch.where(slipping, radius / size, torch.ones_like(size))
    return (pt * scale[..., None], pz.clamp_min(0.0)), slipping & (gain[..., 0] > 0.0), (pt, pz, size, scale), slipping


def dragged_anchors(p: ContactParams, pos, force, slipping, anchor):
    """A slipping point's anchor is dragged to where its spring alone carries the slip force."""
    return torch.where(slipping[..., None], pos[..., :2] + force[..., :2] / p.tangential_stiffness, anchor)
