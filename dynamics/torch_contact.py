"""The contact laws described in contact.py, in torch: the formulas of the native backend
(dynamics/native/physics.cpp) term by term, with leading batch dimensions, masks instead of
branches, and gradients kept finite where a norm reaches zero. (The servo laws: torch_servo.py.)
"""
from __future__ import annotations

import torch

from .contact import ContactParams


def contact_forces(p: ContactParams, h: float, pos, vel, radius, anchor, touching):
    """pos, vel (..., F, 3); radius (F,); anchor (..., F, 2); touching (..., F) bool. Returns
    the sticking force and gain (..., F, 3), fn (..., F), the anchors and touching flags."""
    depth = radius - pos[..., 2]
    touching_now = depth > 0.0
    vz = vel[..., 2]
    pushing = touching_now & (p.stiffness * depth > p.damping * vz)   # never pull the foot down
    push = pushing.to(pos.dtype)
    fn = push * (p.stiffness * depth - p.damping * vz)
    gz = push * (p.damping + h * p.stiffness)
    fz = push * (p.stiffness * depth) - gz * vz
    anchor = torch.where((touching_now & ~touching)[..., None], pos[..., :2], anchor)
    kt, gt = p.tangential_stiffness, push * (p.tangential_damping + h * p.tangential_stiffness)
    ft = (push * -kt)[..., None] * (pos[..., :2] - anchor) - gt[..., None] * vel[..., :2]
    return torch.cat([ft, fz[..., None]], -1), torch.stack([gt, gt, gz], -1), fn, anchor, touching_now


def limit_friction(p: ContactParams, force, gain, vel, vel_next, fn, slipping, direction, stopped):
    """One active-set pass of the friction cone; returns (slipping, direction, force, gain, stopped).

    A sticking point whose predicted force leaves the cone slips, with the force mu fn along
    that prediction. A slipping point whose velocity at the end of the substep runs along its
    friction force has been stopped by it within the substep (the force would otherwise drive
    it, as a constant mu fn over the whole substep throws a light foot back at tens of m/s): it
    sticks again, and for the rest of the substep (`stopped`), so the set cannot cycle."""
    predicted = force[..., :2] - gain[..., :2] * (vel_next[..., :2] - vel[..., :2])
    squared = (predicted * predicted).sum(-1)
    overtaken = slipping & ((direction * vel_next[..., :2]).sum(-1) > 0.0)
    stopped = stopped | overtaken
    new = ~slipping & ~stopped & (torch.sqrt(squared) > p.friction * fn)
    # The floor keeps the gradients of sqrt and of the division finite where the force is
    # zero; it changes the direction only below ~1e-154 N (1e-19 N in float32), where the
    # slip force mu fn carries nothing either.
    size = torch.sqrt(squared.clamp_min(torch.finfo(squared.dtype).tiny))
    direction = torch.where(new[..., None], predicted / size[..., None], direction)
    slipping = (slipping & ~overtaken) | new
    # the slipping feet's tangential parts replaced by mu fn, with no implicit gain
    slip = slipping[..., None]
    force = torch.cat([torch.where(slip, (p.friction * fn)[..., None] * direction, force[..., :2]),
                       force[..., 2:]], -1)
    gain = torch.cat([torch.where(slip, torch.zeros_like(gain[..., :2]), gain[..., :2]), gain[..., 2:]], -1)
    return slipping, direction, force, gain, stopped


def release_pulling(force, gain, vel, vel_next):
    """The unilateral normal force: the feet whose end-of-substep normal force would pull
    (..., F) bool, as in contact.py."""
    return force[..., 2] - gain[..., 2] * (vel_next[..., 2] - vel[..., 2]) < 0.0


def released_forces(force, gain, released):
    """Force and gain with the released feet's rows zeroed."""
    keep = ~released[..., None]
    return torch.where(keep, force, torch.zeros_like(force)), torch.where(keep, gain, torch.zeros_like(gain))


def end_forces(p: ContactParams, pos, force, gain, vel, vel_next, slipping, anchor):
    """Forces at the end of the substep, and the anchors dragged by slipping feet."""
    actual = force - gain * (vel_next - vel)
    anchor = torch.where(slipping[..., None], pos[..., :2] + actual[..., :2] / p.tangential_stiffness, anchor)
    return actual, anchor
