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

    def __post_init__(self):
        for name in ("position_gain", "velocity_gain", "max_velocity"):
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


def limit_torques(tau, gain, qd, qd_next, effort, limited, sign):
    """The torque limit, as one active-set pass: joints whose torque at the end of the
    substep (predicted by an unlimited solve) exceeds the limit get a constant torque at the
    limit and no implicit gain. Returns the new (limited, sign); the caller solves again.
    Deciding from the predicted rather than the current torque avoids bang-bang chatter."""
    predicted = tau - gain * (qd_next - qd)
    over = ~limited & (np.abs(predicted) > effort)
    return limited | over, np.where(over, np.sign(predicted), sign)
