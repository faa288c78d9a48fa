"""Penalty ground contact (ground plane z = 0) of the feet and, with whole_body, of every
collision primitive of the URDF (collision.contact_points): the law and its parameters. The law
is written twice, in C++ (dynamics/native/physics.cpp) and in torch (torch_contact.py), and the
two are held equal by tests/test_native_backend.py.

Normal: a spring-damper on the sphere's penetration that never pulls. Tangential: a spring
anchored where the foot touched down, so static friction truly holds; when the spring would
exceed mu times the normal force the foot slips and the anchor is dragged along.

Spring and damping are integrated implicitly (MuJoCo's "implicit damping"): each force is
returned as an explicit part f_e, evaluated at the current state, plus a velocity gain d that
the integrator moves into its left-hand side, (M + h J^T d J) a = ... + J^T f_e. The gain
includes h k, which is the spring evaluated at the end of the substep.

Three active sets make the implicit force obey its bounds: a sticking foot whose tangential force
at the end of the substep would exceed mu fn slips, with mu fn along that predicted force and no
tangential gain (its anchor dragged so that its spring alone carries the slip force), while a
slipping foot whose velocity at the end of the substep runs along that force has been stopped by
it within the substep and sticks again, for the rest of the substep (a constant mu fn over the
whole substep would throw a light foot back at tens of m/s); and a foot
whose normal force at the end of the substep, f_z - g_z (v_z,next - v_z), would pull is released
(no force, no gain), while a released foot whose spring would push after the next solve takes
part again (in the first state.REENGAGE_PASSES passes; then release only grows, so the set
settles). While the released set moves, the torque limits wait: changing both at once can cycle
between a held joint on a released foot and a free joint on a pushing one. The system is solved
again until no set changes (state.ACTIVE_SET_PASSES at most); at that bound the sets of the last
solve are kept, the feet it still pulls on are released and the system solved again, release
only growing, so within one more solve per foot the ground pulls on no foot, at any substep.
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
    # Whole-body contact: every collision primitive of the URDF (collision.contact_points)
    # touches the ground, not only the feet; the same law and active sets apply to each.
    whole_body: bool = True

    def __post_init__(self):
        for name in ("stiffness", "damping", "tangential_stiffness", "tangential_damping", "friction"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"contact {name} must be finite and >= 0, got {value!r}")
        if self.stiffness == 0 or self.tangential_stiffness == 0:
            raise ValueError("contact stiffnesses must be > 0")

    @classmethod
    def for_robot(cls, robot, **changes) -> "ContactParams":
        """The defaults, tuned on the 236 kg Mantis, scaled for `robot`: every stiffness and
        damping times robot.mass / 236 kg, so the static sink under the robot's own weight and
        the contact's time constants stay those of the Mantis (exactly the defaults there).
        Unscaled, a 13 kg quadruped stands on springs 18 times too stiff for its mass."""
        scale, d = robot.mass / MANTIS_MASS, cls()
        values = dict(stiffness=d.stiffness * scale, damping=d.damping * scale,
                      tangential_stiffness=d.tangential_stiffness * scale,
                      tangential_damping=d.tangential_damping * scale)
        return cls(**{**values, **changes})

    @classmethod
    def webots(cls, **changes) -> "ContactParams":
        """The authors' Webots world as a spring-damper. ODE solves a contact row with the
        contact's softERP and softCFM (Webots' ContactProperties; the world's ERP 0.62 applies
        to joints, not contacts): softERP 0.2 (default), softCFM 1e-5, at the 32 ms basic step,
        k = ERP / (h CFM) = 6.25e5 N/m, c = (1 - ERP) / CFM = 8e4 N s/m; coulombFriction 12.
        ODE's friction is a rigid velocity row inside the pyramid: here the tangential spring
        keeps the project's value (no Webots number maps onto it). Whole-body contact, as every
        Webots solid has a bounding object. With ServoParams.webots() stable at 2 ms substeps,
        not at 4 to 16 ms (tests/test_webots_params.py)."""
        erp, cfm, h = WEBOTS_SOFT_ERP, WEBOTS_SOFT_CFM, WEBOTS_STEP
        values = dict(stiffness=erp / (h * cfm), damping=(1.0 - erp) / cfm, friction=12.0, whole_body=True)
        return cls(**{**values, **changes})


MANTIS_MASS = 236.0        # kg, the robot the defaults were tuned on
WEBOTS_STEP = 0.032        # s, the world's basicTimeStep
WEBOTS_SOFT_ERP = 0.2      # ContactProperties softERP (Webots default)
WEBOTS_SOFT_CFM = 1.0e-5   # ContactProperties softCFM of the authors' world
