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


def end_torques(tau, gain, effort, dqd):
    """The servo torque at the end of the substep for a change dqd of the joint velocities over
    it, held within the torque limit: clamp(tau - gain dqd, -effort, effort) (minus the gradient
    of a convex Huber function), and its derivative in dqd negated."""
    predicted = tau - gain * dqd
    held = predicted.abs() > effort
    return torch.minimum(torch.maximum(predicted, -effort), effort), torch.where(held, 0.0, gain)


def held_torques(tau, gain, effort, dqd):
    """end_torques's torque alone (the line search's slope needs no curvature)."""
    return torch.minimum(torch.maximum(tau - gain * dqd, -effort), effort)


def torque_pieces(tau, gain, effort, dqd):
    """Which piece of end_torques each joint is on (int8): 0 within the limit, 1 at +effort,
    2 at -effort."""
    predicted = tau - gain * dqd
    return (predicted > effort).to(torch.int8) + 2 * (predicted < -effort).to(torch.int8)


def torques_on_pieces(tau, gain, effort, dqd, pieces):
    """end_torques continued from the given pieces (torque_pieces): the torque and curvature of
    each piece's own potential, wherever dqd is."""
    within = pieces == 0
    torque = torch.where(within, tau - gain * dqd, torch.where(pieces == 1, effort, -effort))
    return torque, torch.where(within, gain, 0.0)
