"""The reference backend: Pinocchio's rigid-body algorithms, one robot per call, in float64.

Each substep: kinematics, mass matrix (crba), bias forces (nonLinearEffects) and stacked foot
Jacobians in one `computeAllTerms`; contact, servo and joint-stop forces; a Cholesky solve of
(M + h D) a = tau + J^T f - b with the spring and damping gains D taken implicitly, repeated
while the torque-limit and friction-cone active sets change; then semi-implicit Euler,
v += h a, q = integrate(q, h v). Free dynamics without any of that is
`pinocchio.aba` (see `accelerations`).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from .contact import (ContactParams, contact_forces, end_forces, limit_friction, release_pulling,
                      released_forces)
from .robot import Robot
from .servo import ServoParams, limit_torques, servo_torques, stop_torques

# At most this many active-set solves per substep (the first with no bound active), then at
# most one release solve per foot. On the tripod at 16 ms four passes were too few (the bound's
# release of still-pulling feet cost 16 % of the distance); eight settle it (12.19 m, as at 8 ms).
ACTIVE_SET_PASSES = 8

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
REFINE = 4            # substeps per substep when a frame is redone
SUSPECT_SPEED = 50.0  # m/s or rad/s: five times the motors' top speed; a frame that ends faster is redone


# Pinocchio 4 fills the whole mass matrix; earlier releases only its upper triangle.
_FULL_MASS = int(pin.__version__.split(".")[0]) >= 4


def _symmetric(upper: np.ndarray) -> np.ndarray:
    full = np.triu(upper)
    full += np.triu(upper, 1).T
    return full


def _solve_spd(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """M + h D is symmetric positive definite: a Cholesky solve (LAPACK dposv, a quarter of
    numpy.linalg.solve's cost at this size). Only a state already broken (NaN) makes it fail:
    the NaN answer then reaches the divergence check, which raises."""
    _, x, info = lapack.dposv(lhs, rhs)
    return x if info == 0 else np.full_like(rhs, np.nan)


def _sane(q: np.ndarray, v: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(q)) and np.all(np.abs(v) < SUSPECT_SPEED))


class PinocchioBackend:
    """Holds the state of B robots as numpy arrays and steps them one by one."""

    def __init__(self, robot: Robot, batch: int, contact: ContactParams, servo: ServoParams,
                 substep: float):
        self.robot, self.batch, self.contact, self.servo, self.h = robot, batch, contact, servo, substep
        self.model = robot.model
        self.datas = [self.model.createData() for _ in range(batch)]
        # The state (q, v, anchor, touching, base_force, last_force) comes from set_state:
        # Simulator.reset is the one place that builds it.

    # --- state -------------------------------------------------------------------------
    def state(self) -> dict[str, np.ndarray]:
        return {"q": self.q.copy(), "v": self.v.copy(), "anchor": self.anchor.copy(),
                "touching": self.touching.copy(), "base_force": self.base_force.copy(),
                "last_force": self.last_force.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        for key in ("q", "v", "anchor", "touching", "base_force", "last_force"):
            setattr(self, key, np.array(state[key], dtype=bool if key == "touching" else float))

    # --- physics -------------------------------------------------------------------------
    def step_frame(self, targets: np.ndarray, substeps: int) -> None:
        """One control frame. A robot whose state runs away within it (a rare violent
        configuration of an evolved gait) redoes the frame from its start with substeps
        REFINE times finer. Returns which robots were redone. A state that still runs away is
        left as it is, and the simulator raises."""
        refined = np.zeros(self.batch, dtype=bool)
        for b in range(self.batch):
            start = (self.q[b].copy(), self.v[b].copy(), self.anchor[b].copy(), self.touching[b].copy())
            for _ in range(substeps):
                self.substep(b, targets[b], self.h)
            if not _sane(self.q[b], self.v[b]):
                self.q[b], self.v[b], self.anchor[b], self.touching[b] = start
                for _ in range(substeps * REFINE):
                    self.substep(b, targets[b], self.h / REFINE)
                refined[b] = True
        return refined

    def foot_positions_all(self) -> np.ndarray:
        out = []
        for q, data in zip(self.q, self.datas):
            pin.framesForwardKinematics(self.model, data, q)
            out.append([data.oMf[f].translation for f in self.robot.foot_frames])
        return np.array(out)

    def substep(self, b: int, target: np.ndarray, h: float) -> None:
        model, data, robot = self.model, self.datas[b], self.robot
        q, v = self.q[b], self.v[b]
        pin.computeAllTerms(model, data, q, v)
        pin.updateFramePlacements(model, data)
        jac = np.concatenate([pin.getFrameJacobian(model, data, f, _LWA)[:3]
                              for f in robot.foot_frames])            # (3F, nv)
        pos = np.array([data.oMf[f].translation for f in robot.foot_frames])
        vel = (jac @ v).reshape(-1, 3)
        force, gain, fn, anchor, self.touching[b] = contact_forces(
            self.contact, h, pos, vel, robot.foot_radius, self.anchor[b], self.touching[b])
        vi, qd = robot.v_index, v[robot.v_index]
        tau, servo_gain = servo_torques(self.servo, h, target, q[robot.q_index], qd)
        stop, stop_gain = stop_torques(self.servo, h, q[robot.q_index], qd, robot.lower, robot.upper)
        rhs0 = -data.nle
        rhs0[:3] += data.oMi[1].rotation.T @ self.base_force[b]   # world force at the base origin
        rhs0[vi] += stop
        lhs0 = data.M.copy() if _FULL_MASS else _symmetric(data.M)
        lhs0[vi, vi] += h * stop_gain

        # Torque limits, friction cones and the unilateral normal force as active sets: solve,
        # hold the joints and feet that would exceed their bounds at the bound, release the
        # feet that would pull, and solve again until no set changes (ACTIVE_SET_PASSES at most).
        nf = len(pos)
        limited, sign = np.zeros(len(vi), dtype=bool), np.zeros(len(vi))
        slipping, direction = np.zeros(nf, dtype=bool), np.zeros((nf, 2))
        released = np.zeros(nf, dtype=bool)

        def solve(f_eff, g_eff, limited, sign):
            lhs = lhs0 + h * (jac.T * g_eff.ravel()) @ jac
            rhs = rhs0 + jac.T @ f_eff.ravel()
            lhs[vi, vi] += h * np.where(limited, 0.0, servo_gain)
            rhs[vi] += np.where(limited, sign * robot.effort, tau)
            a = _solve_spd(lhs, rhs)
            return a, (jac @ (v + h * a)).reshape(-1, 3)

        f_eff, g_eff = force, gain
        for _ in range(ACTIVE_SET_PASSES):
            a, vel_next = solve(f_eff, g_eff, limited, sign)
            used = f_eff, g_eff, slipping, limited, sign
            new_limited, new_sign = limit_torques(tau, servo_gain, qd, qd + h * a[vi], robot.effort, limited, sign)
            new_slipping, direction, f_next, g_next = limit_friction(
                self.contact, force, gain, vel, vel_next, fn, slipping, direction)
            new_released = release_pulling(force, gain, vel, vel_next)
            if ((new_limited == limited).all() and (new_slipping == slipping).all()
                    and (new_released == released).all()):
                break
            limited, sign, slipping, released = new_limited, new_sign, new_slipping, new_released
            f_eff, g_eff = released_forces(f_next, g_next, released)
        f_eff, g_eff, slipping, limited, sign = used
        # At the pass bound the last solve may still pull on a foot: release such feet and
        # solve again with the other sets as they were. Here release only grows, so this ends
        # within F solves, at the latest with every foot released and no ground force.
        while True:
            pulling = release_pulling(f_eff, g_eff, vel, vel_next)
            if not pulling.any():
                break
            f_eff, g_eff = released_forces(f_eff, g_eff, pulling)
            a, vel_next = solve(f_eff, g_eff, limited, sign)
        self.last_force[b], self.anchor[b] = end_forces(self.contact, pos, f_eff, g_eff, vel, vel_next,
                                                        slipping, anchor)
        self.v[b] = v + h * a
        self.q[b] = pin.integrate(model, q, h * self.v[b])

    def accelerations(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Free dynamics (no contact, no servo): pinocchio.aba for each robot; tau over all dofs."""
        return np.stack([pin.aba(self.model, self.datas[b], q[b], v[b], tau[b])
                         for b in range(len(q))])
