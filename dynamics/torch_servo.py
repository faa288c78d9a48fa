"""The servo and joint-stop laws described in servo.py, in torch: the formulas of the native
backend (dynamics/native/physics.cpp) term by term, with leading batch dimensions and masks
instead of branches.
"""
from __future__ import annotations

import torch

from .servo import ServoParams


def servo_torques(p: ServoParams, h: float, target, q, qd):
    """Explicit torque and implicit velocity gain before the torque limit, each (..., n_joints)."""
    command = p.position_gain * (target - q)
    saturated = command.abs() > p.max_velocity
    gain = torch.where(saturated, torch.full_like(q, p.velocity_gain),
                       torch.full_like(q, p.velocity_gain * (1.0 + h * p.position_gain)))
    tau = torch.where(saturated, p.velocity_gain * (command.clamp(-p.max_velocity, p.max_velocity) - qd),
                      p.velocity_gain * p.position_gain * (target - q) - gain * qd)
    return tau, gain


def stop_torques(p: ServoParams, h: float, q, qd, lower, upper):
    """Penalty torques of the joint stops: explicit part and implicit gain."""
    beyond = (q - lower).clamp_max(0.0) + (q - upper).clamp_min(0.0)
    gain = (beyond != 0.0).to(q.dtype) * (p.stop_damping + h * p.stop_stiffness)
    return -p.stop_stiffness * beyond - gain * qd, gain


def limit_torques(tau, gain, qd, qd_next, effort, limited, sign):
    """One active-set pass of the torque limit: free joints past the limit are held at it,
    held joints whose free torque no longer pushes past it are freed. Returns (limited, sign)."""
    predicted = tau - gain * (qd_next - qd)
    over = predicted.abs() > effort
    keep = limited & (sign * predicted > effort)
    new = ~limited & over
    return keep | new, torch.where(new, torch.sign(predicted), torch.where(keep, sign, torch.zeros_like(sign)))
