"""Webots-like position servo: a P controller on velocity under a torque limit.

The commanded velocity is Kp (target - q), limited to the motor's maximum velocity; a stiff
velocity loop (gain Kd) delivers it, limited to the motor's torque. As in contact.py the torque
is split into an explicit part and an implicit velocity gain; the gain Kd (1 + h Kp) also
evaluates the position error at the end of the substep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ServoParams:
    position_gain: float = 10.0       # 1/s: Webots' default P gain on velocity
    velocity_gain: float = 1.0e4      # N m s/rad: velocity-loop stiffness (stiffer creeps less, but drifts at large substeps)
    max_velocity: float = 10.0        # rad/s (Webots default)
    stop_stiffness: float = 1.0e5     # N m/rad: the joint's mechanical stops at its limits
    stop_damping: float = 1.0e3       # N m s/rad, while pressed against a stop

    def __post_init__(self):
        for name in ("position_gain", "velocity_gain", "max_velocity", "stop_stiffness", "stop_damping"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"servo {name} must be finite and > 0, got {value!r}")


def servo_torques(p: ServoParams, h: float, target, q, qd):
    """Joint torques before the torque limit: explicit part and implicit velocity gain, so that
    the torque at the end of the substep is tau - gain * (qd_next - qd). Each (n_joints,)."""
    command = p.position_gain * (target - q)
    saturated = np.abs(command) > p.max_velocity
    gain = np.where(saturated, p.velocity_gain, p.velocity_gain * (1.0 + h * p.position_gain))
    tau = np.where(saturated, p.velocity_gain * (np.clip(command, -p.max_velocity, p.max_velocity) - qd),
                   p.velocity_gain * p.position_gain * (target - q) - gain * qd)
    return tau, gain


def stop_torques(p: ServoParams, h: float, q, qd, lower, upper):
    """Penalty torques of the joint stops (outside the motor, not torque limited): explicit
    part and implicit gain. Without stops a torque-limited motor lets a leg fold into
    configurations far outside its range, where the simulation is no longer meaningful."""
    beyond = np.minimum(q - lower, 0.0) + np.maximum(q - upper, 0.0)
    pressed = beyond != 0.0
    gain = pressed * (p.stop_damping + h * p.stop_stiffness)
    return -p.stop_stiffness * beyond - gain * qd, gain


def limit_torques(tau, gain, qd, qd_next, effort, limited, sign):
    """One active-set pass of the torque limit (a box constraint on the implicit torque).

    Given the velocities of the last solve, a free joint whose torque at the end of the
    substep exceeds the limit is held at the limit (constant torque, no implicit gain); a held
    joint whose free torque would no longer push past the limit in its direction is freed.
    Returns the new (limited, sign); the caller solves again until nothing changes. Deciding
    from the end-of-substep torque rather than the current one avoids bang-bang chatter.
    """
    predicted = tau - gain * (qd_next - qd)
    over = np.abs(predicted) > effort
    keep = limited & (sign * predicted > effort)
    new = ~limited & over
    return keep | new, np.where(new, np.sign(predicted), np.where(keep, sign, 0.0))
