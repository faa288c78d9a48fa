"""Batched torch versions of contact.contact_forces, servo.servo_torques and
servo.limit_torques: the same formulas term by term (read those modules for the physics),
with leading batch dimensions, masks instead of branches, and gradients kept finite.
"""
from __future__ import annotations

import torch

from .contact import ContactParams
from .servo import ServoParams


def contact_forces(p: ContactParams, h: float, pos, vel, radius, anchor, touching):
    """pos, vel (..., F, 3); radius (F,); anchor (..., F, 2); touching (..., F) bool.
    Returns force (..., F, 3), gain (..., F, 3), the new anchors and touching flags."""
    depth = radius - pos[..., 2]
    touching_now = depth > 0.0
    vz = vel[..., 2]
    pushing = touching_now & (p.stiffness * depth > p.damping * vz)   # never pull the foot down
    push = pushing.to(pos.dtype)
    fn = push * (p.stiffness * depth - p.damping * vz)
    gz = push * (p.damping + h * p.stiffness)
    fz = push * (p.stiffness * depth) - gz * vz

    anchor = torch.where((touching_now & ~touching)[..., None], pos[..., :2], anchor)
    stretch = pos[..., :2] - anchor
    vt = vel[..., :2]
    kt, ct = p.tangential_stiffness, p.tangential_damping
    trial = -kt * stretch - ct * vt
    # The floor keeps sqrt's gradient finite at zero; it changes the value only below
    # about 1e-154 N (float64), where stick and slip give the same force anyway.
    size = torch.sqrt((trial * trial).sum(-1).clamp_min(torch.finfo(pos.dtype).tiny))
    limit = p.friction * fn
    stick = pushing & (size <= limit)
    slip = (pushing & ~stick).to(pos.dtype)
    gt = stick.to(pos.dtype) * (ct + h * kt)
    capped = trial * (slip * limit / size)[..., None]
    ft = -kt * stick.to(pos.dtype)[..., None] * stretch - gt[..., None] * vt + capped
    anchor = torch.where(slip[..., None] > 0, pos[..., :2] + capped / kt, anchor)
    force = torch.cat([ft, fz[..., None]], -1)
    gain = torch.stack([gt, gt, gz], -1)
    return force, gain, anchor, touching_now


def servo_torques(p: ServoParams, h: float, target, q, qd):
    """Explicit torque and implicit velocity gain before the torque limit, each (..., n_joints)."""
    command = p.position_gain * (target - q)
    saturated = command.abs() > p.max_velocity
    gain = torch.where(saturated, torch.full_like(q, p.velocity_gain),
                       torch.full_like(q, p.velocity_gain * (1.0 + h * p.position_gain)))
    tau = torch.where(saturated, p.velocity_gain * (command.clamp(-p.max_velocity, p.max_velocity) - qd),
                      p.velocity_gain * p.position_gain * (target - q) - gain * qd)
    return tau, gain


def limit_torques(tau, gain, qd, qd_next, effort, limited, sign):
    """One active-set pass of the torque limit: free joints past the limit are held at it,
    held joints whose free torque no longer pushes past it are freed. Returns (limited, sign)."""
    predicted = tau - gain * (qd_next - qd)
    over = predicted.abs() > effort
    keep = limited & (sign * predicted > effort)
    new = ~limited & over
    return keep | new, torch.where(new, torch.sign(predicted), torch.where(keep, sign, torch.zeros_like(sign)))
