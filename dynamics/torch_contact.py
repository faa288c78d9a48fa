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
    gt, gz = gain[..., 0], gain[..., 2]
    pz = force[..., 2] - gz * du[..., 2]
    pt = force[..., :2] - gain[..., :2] * du[..., :2]
    squared = (pt * pt).sum(-1)
    # The floor keeps the gradients of sqrt and of the division finite where the force is
    # zero; it changes the direction only below ~1e-154 N (1e-19 N in float32).
    size = torch.sqrt(squared.clamp_min(torch.finfo(squared.dtype).tiny))
    radius = p.friction * fn
    slipping = size > radius
    scale = torch.where(slipping, radius / size, torch.ones_like(size))
    end = torch.cat([pt * scale[..., None], pz.clamp_min(0.0)[..., None]], -1)
    if not stiffness:
        return end, None, slipping & (gt > 0.0)
    n = pt / size[..., None]
    eye = torch.eye(2, dtype=pt.dtype, device=pt.device)
    tangential = (gt * scale)[..., None, None] * (eye - slipping[..., None, None] * n[..., :, None] * n[..., None, :])
    zero = torch.zeros_like(tangential[..., :1])
    hessian = torch.cat([torch.cat([tangential, zero], -1),
                         torch.cat([zero.mT, (gz * (pz > 0.0))[..., None, None]], -1)], -2)
    return end, hessian, slipping & (gt > 0.0)


def dragged_anchors(p: ContactParams, pos, force, slipping, anchor):
    """A slipping point's anchor is dragged to where its spring alone carries the slip force."""
    return torch.where(slipping[..., None], pos[..., :2] + force[..., :2] / p.tangential_stiffness, anchor)
