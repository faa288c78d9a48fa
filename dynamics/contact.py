"""Penalty ground contact at the feet (ground plane z = 0), one robot, all feet at once.

Normal: a spring-damper on the sphere's penetration that never pulls. Tangential: a spring
anchored where the foot touched down, so static friction truly holds; when the spring would
exceed mu times the normal force the foot slips and the anchor is dragged along.

Spring and damping are integrated implicitly (MuJoCo's "implicit damping"): each force is
returned as an explicit part f_e, evaluated at the current state, plus a velocity gain d that
the integrator moves into its left-hand side, (M + h J^T d J) a = ... + J^T f_e. The gain
includes h k, which is the spring evaluated at the end of the substep.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ContactParams:
    stiffness: float = 2.0e5          # N/m, normal; static sinking about 2 mm per foot on the Mantis
    damping: float = 4.0e3            # N s/m, normal
    tangential_stiffness: float = 2.0e5   # N/m: a held foot creeps well under 1 mm
    tangential_damping: float = 4.0e3
    friction: float = 12.0            # Coulomb coefficient (Webots world of the authors: 12)

    def __post_init__(self):
        for name in ("stiffness", "damping", "tangential_stiffness", "tangential_damping", "friction"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"contact {name} must be finite and >= 0, got {value!r}")
        if self.stiffness == 0 or self.tangential_stiffness == 0:
            raise ValueError("contact stiffnesses must be > 0")


def contact_forces(p: ContactParams, h: float, pos, vel, radius, anchor, touching):
    """Forces on the feet at the start of a substep, every pushing foot assumed to stick.

    pos, vel: (F, 3) foot centres and their velocities in the world frame; radius (F,);
    anchor: (F, 2) tangential anchors; touching: (F,) bool, whether each foot touched last
    substep. Returns f_e (F, 3) and gain (F, 3) (the force at the end of the substep is
    f_e - gain * (vel_next - vel)), the normal force fn (F,) that bounds friction, the anchors
    (moved to where a foot touched down) and the new touching flags. `limit_friction` then
    lets the feet that would exceed the friction cone slip.
    """
    depth = radius - pos[:, 2]
    touching_now = depth > 0.0
    vz = vel[:, 2]
    pushing = touching_now & (p.stiffness * depth > p.damping * vz)   # never pull the foot down
    fn = pushing * (p.stiffness * depth - p.damping * vz)
    gz = pushing * (p.damping + h * p.stiffness)
    fz = pushing * (p.stiffness * depth) - gz * vz
    anchor = np.where((touching_now & ~touching)[:, None], pos[:, :2], anchor)
    kt, gt = p.tangential_stiffness, pushing * (p.tangential_damping + h * p.tangential_stiffness)
    ft = (pushing * -kt)[:, None] * (pos[:, :2] - anchor) - gt[:, None] * vel[:, :2]
    return np.column_stack([ft, fz]), np.column_stack([gt, gt, gz]), fn, anchor, touching_now


def limit_friction(p: ContactParams, force, gain, vel, vel_next, fn, slipping, direction):
    """One active-set pass of the friction cone, like servo.limit_torques: a sticking foot
    whose tangential force at the end of the substep would exceed mu fn slips, with a force of
    mu fn along that predicted force (so it brakes the foot without overshooting), and no
    implicit gain. Returns the new (slipping, direction) and the effective force and gain."""
    predicted = force[:, :2] - gain[:, :2] * (vel_next[:, :2] - vel[:, :2])
    size = np.sqrt(predicted[:, 0] ** 2 + predicted[:, 1] ** 2)
    new = ~slipping & (size > p.friction * fn)
    direction = np.where(new[:, None], predicted / np.maximum(size, 1e-300)[:, None], direction)
    slipping = slipping | new
    return slipping, direction, *slip_forces(p, force, gain, fn, slipping, direction)


def slip_forces(p: ContactParams, force, gain, fn, slipping, direction):
    """Force and gain with the slipping feet's tangential parts replaced by mu fn."""
    force, gain = force.copy(), gain.copy()
    force[:, :2] = np.where(slipping[:, None], (p.friction * fn)[:, None] * direction, force[:, :2])
    gain[:, :2] = np.where(slipping[:, None], 0.0, gain[:, :2])
    return force, gain


def release_pulling(force, gain, vel, vel_next):
    """The unilateral normal force as an active set: the feet whose normal force at the end of
    the substep, f_z - g_z (v_z,next - v_z), would pull (F,) bool. Such a foot is released (no
    force, no gain) and the system solved again; a released foot whose spring would push after
    that solve takes part again, as a torque-limited joint is freed."""
    return force[:, 2] - gain[:, 2] * (vel_next[:, 2] - vel[:, 2]) < 0.0


def released_forces(force, gain, released):
    keep = ~released[:, None]
    return np.where(keep, force, 0.0), np.where(keep, gain, 0.0)


def end_forces(p: ContactParams, pos, force, gain, vel, vel_next, slipping, anchor):
    """Forces at the end of the substep, and the anchors: slipping drags a foot's anchor so
    that its spring alone would carry the slip force."""
    actual = force - gain * (vel_next - vel)
    anchor = np.where(slipping[:, None], pos[:, :2] + actual[:, :2] / p.tangential_stiffness, anchor)
    return actual, anchor
