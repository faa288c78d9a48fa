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
    """Forces on the feet at the start of a substep.

    pos, vel: (F, 3) foot centres and their velocities in the world frame; radius (F,);
    anchor: (F, 2) tangential anchors; touching: (F,) bool, whether each foot touched last
    substep. Returns f_e (F, 3), gain (F, 3) for the implicit velocity terms, the new anchors
    and the new touching flags.
    """
    depth = radius - pos[:, 2]
    touching_now = depth > 0.0
    vz = vel[:, 2]
    pushing = touching_now & (p.stiffness * depth > p.damping * vz)   # never pull the foot down
    fn = pushing * (p.stiffness * depth - p.damping * vz)
    gz = pushing * (p.damping + h * p.stiffness)
    fz = pushing * (p.stiffness * depth) - gz * vz

    # A foot that just touched down anchors where it is.
    anchor = np.where((touching_now & ~touching)[:, None], pos[:, :2], anchor)
    stretch = pos[:, :2] - anchor
    vt = vel[:, :2]
    kt, ct = p.tangential_stiffness, p.tangential_damping
    trial = -kt * stretch - ct * vt
    size = np.sqrt(trial[:, 0] ** 2 + trial[:, 1] ** 2)
    limit = p.friction * fn
    stick = pushing & (size <= limit)
    slip = pushing & ~stick
    gt = stick * (ct + h * kt)
    capped = trial * (slip * limit / np.maximum(size, 1e-300))[:, None]
    ft = (stick * -kt)[:, None] * stretch - gt[:, None] * vt + capped
    # Slipping drags the anchor so that the spring alone carries the capped force.
    anchor = np.where(slip[:, None], pos[:, :2] + capped / kt, anchor)
    force = np.column_stack([ft, fz])
    gain = np.column_stack([gt, gt, gz])
    return force, gain, anchor, touching_now
