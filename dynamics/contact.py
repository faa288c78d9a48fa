"""Penalty ground contact (ground plane z = 0) of the feet and, with whole_body, of every
collision primitive of the URDF (collision.contact_points): the law and its parameters. The law
is written twice, in C++ (dynamics/native/physics.cpp) and in torch (torch_contact.py), and the
two are held equal by tests/test_native_backend.py.

Normal: a spring-damper on the sphere's penetration that never pulls. Tangential: a spring
anchored where the foot touched down, so static friction truly holds; when the spring would
exceed mu times the normal force the foot slips and the anchor is dragged along.

Speculative contact: a sphere enters a substep's solve if it is in the ground at the start or
would be at the end (by its velocity at the start, or by the solved velocity, after which the
solve goes on), and every sphere in the solve has the normal law's full gain, wherever it is
and however it moves at the start: its end-of-substep normal force is max(0, k d_end + c
(d_end - max(d, 0)) / h), d and d_end = d - h u its depths at the start and the end (u its end
velocity), i.e. max(0, k d_end - c u) for one in the ground at the start (the law before) and
max(0, (k + c / h) d_end) for one above it (the damper on the depth gained within the
substep), zero unless it would end in the ground. Without it a foot swung down was first seen
deep in the ground, and one that was leaving the ground at a substep's start had no force while
the servos drove it back in (python -m benchmarks.speed.redo: 128 of 1,000 frames of random
sinusoidal gaits redone at 16 ms, now none). Friction needs the start-of-substep law to push.

Spring and damping are integrated implicitly (MuJoCo's "implicit damping"): each force is
returned as an explicit part f_e, evaluated at the current state, plus a velocity gain d that
the integrator moves into its left-hand side, (M + h J^T d J) a = ... + J^T f_e. The gain
includes h k, which is the spring evaluated at the end of the substep.

The bounds make the end-of-substep forces piecewise: the normal force is max(0, f_z - g_z du_z)
(it never pulls), the tangential force is the anchor spring's f_t - g_t du_t projected onto the
friction disc of radius mu fn (fn: the normal force at the substep's start), and a servo's torque
is clamped to its limit (servo.py); du is the point's velocity change over the substep. Each is
minus the gradient of a convex function (a squared ramp, a Huber function), so the substep's
velocity change minimises a strictly convex objective, x' (M + h D) x / 2h - rhs' x plus those
functions, whose minimum is unique and momentum-consistent. Newton's method finds it, each step
taken to the minimum of the objective along it (the root of its slope, state.py's constants),
the first built on each servo torque's piece at the last substep's end. Unlike an active set, which switched whole
points on and off, it cannot cycle: the active sets it replaces once left a foot released while
it sank 1.2 m into the ground, a pushing normal and its friction undone together.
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
    # touches the ground, not only the feet; the same law applies to each.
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
        Webots solid has a bounding object. The Mantis's default (dynamics.parameters). With
        ServoParams.webots() the runaway guard redoes no frame of 50 random genomes' evaluations
        at 2, 16 or 32 ms (tests/test_webots_params.py holds them under 0.1 %; 1.5 % at 16 ms
        were redone before the speculative broadphase, where a fast foot ended a substep deep
        in the ground)."""
        erp, cfm, h = WEBOTS_SOFT_ERP, WEBOTS_SOFT_CFM, WEBOTS_STEP
        values = dict(stiffness=erp / (h * cfm), damping=(1.0 - erp) / cfm, friction=12.0, whole_body=True)
        return cls(**{**values, **changes})


MANTIS_MASS = 236.0        # kg, the robot the defaults were tuned on
WEBOTS_STEP = 0.032        # s, the world's basicTimeStep
WEBOTS_SOFT_ERP = 0.2      # ContactProperties softERP (Webots default)
WEBOTS_SOFT_CFM = 1.0e-5   # ContactProperties softCFM of the authors' world
