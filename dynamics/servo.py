"""Webots-like position servo: a P controller on velocity under a torque limit.

The commanded velocity is Kp (target - q), limited to the motor's maximum velocity; a stiff
velocity loop (gain Kd) delivers it, limited to the motor's torque. As in contact.py the torque
is split into an explicit part and an implicit velocity gain; the gain Kd (1 + h Kp) also
evaluates the position error at the end of the substep. The torque limit is a box on the
end-of-substep torque: the torque is clamped to it, a Huber piece of the substep's convex
objective (contact.py), which the Newton solve finds without switching sets. Joint stops
are penalty springs with damping outside the motor (not torque limited). Written in C++
(dynamics/native/physics.cpp) and torch (torch_servo.py).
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

    @classmethod
    def for_robot(cls, robot, **changes) -> "ServoParams":
        """The defaults, tuned on the Mantis, scaled for `robot`: the velocity-loop gain times
        the robot's largest motor torque over the Mantis's (3750 N m), so the same velocity
        error saturates its strongest motor. Unscaled, a 24 N m motor of a light quadruped is
        at its torque limit (held at it, with no gain) for a velocity error of 2 mrad/s."""
        return cls(**{**dict(velocity_gain=cls().velocity_gain * float(max(robot.effort)) / MANTIS_EFFORT), **changes})

    @classmethod
    def webots(cls, **changes) -> "ServoParams":
        """Webots' RotationalMotor with maxTorque only: P gain 10, maxVelocity 10 rad/s, and the
        velocity held by an ODE joint-motor row up to the torque limit, whose only softness is
        the joint's CFM (the world's 1e-5): a velocity loop of gain 1 / CFM = 1e5 N m s/rad.
        Static deflection of the standing Mantis 0.8 mm at the feet (tests). The Mantis's
        default, with ContactParams.webots()."""
        return cls(**{**dict(position_gain=10.0, velocity_gain=1.0 / WEBOTS_CFM, max_velocity=10.0), **changes})


MANTIS_EFFORT = 3750.0     # N m, the Mantis's largest motor torque (femur)
WEBOTS_CFM = 1.0e-5        # WorldInfo CFM, which ODE joints and motors take
