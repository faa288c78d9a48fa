"""The native backend: whole control frames of B robots in C++ on Pinocchio (dynamics/native/
physics.cpp, built by pip through scikit-build-core), one call per frame, robots split over
`threads` threads with the GIL released. The physics is that of the torch twin, law by law."""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from . import state as contract
from .collision import contact_points
from .contact import ContactParams
from .damage import out_of_reach
from .robot import Robot
from .servo import ServoParams
from .state import State

try:
    from . import _native
except ImportError as err:  # pragma: no cover - an install without the compiled extension
    raise ImportError("the native backend is not built: reinstall the package with "
                      "`pip install -e .` (it needs a C++ compiler and CMake), or use "
                      f"backend='torch' ({err})") from None
if _native.pinocchio_version != pin.__version__:
    raise ImportError(f"dynamics._native was compiled against Pinocchio {_native.pinocchio_version} but "
                      f"Pinocchio {pin.__version__} is installed: reinstall the package (`pip install -e .`)")


def _contact(p: ContactParams):
    return _native.ContactParams(stiffness=p.stiffness, damping=p.damping, tangential_stiffness=p.tangential_stiffness,
                                 tangential_damping=p.tangential_damping, friction=p.friction)


def _servo(p: ServoParams):
    return _native.ServoParams(position_gain=p.position_gain, velocity_gain=p.velocity_gain,
                               max_velocity=p.max_velocity, stop_stiffness=p.stop_stiffness,
                               stop_damping=p.stop_damping)


def solver_params():
    """The Newton solve's constants of dynamics.state, as the C++ solve takes them."""
    return _native.SolverParams(iterations=contract.NEWTON_ITERATIONS, line_search=contract.LINE_SEARCH,
                                tolerance=contract.NEWTON_TOLERANCE, secant_slack=contract.SECANT_SLACK)


def _rows(*arrays, dtype=np.float64):
    return [np.array(a, dtype=dtype, order="C") for a in arrays]


# --- the C++ laws one by one (the functions the substep calls), for tests against the torch
# twin's (dynamics.torch_contact and torch_servo); every argument has one row per point or joint.
def contact_law(p: ContactParams, h: float, pos, vel, radius, anchor, touching) -> tuple:
    """(force, gain, fn, anchor, touching) of contact.contact_forces, as a substep computes them."""
    pos, vel, radius, anchor = _rows(pos, vel, radius, anchor)
    (touching,) = _rows(touching, dtype=bool)
    force, gain, fn = np.empty_like(pos), np.empty_like(pos), np.empty_like(radius)
    _native.contact_law(_contact(p), float(h), pos, vel, radius, anchor, touching, force, gain, fn)
    return force, gain, fn, anchor, touching


def servo_law(p: ServoParams, h: float, target, q, qd) -> tuple:
    """(torque, implicit gain) of servo.servo_torques."""
    target, q, qd = _rows(target, q, qd)
    tau, gain = np.empty_like(q), np.empty_like(q)
    _native.servo_law(_servo(p), float(h), target, q, qd, tau, gain)
    return tau, gain


def stop_law(p: ServoParams, h: float, q, qd, lower, upper) -> tuple:
    """(torque, implicit gain) of servo.stop_torques."""
    q, qd, lower, upper = _rows(q, qd, lower, upper)
    tau, gain = np.empty_like(q), np.empty_like(q)
    _native.stop_law(_servo(p), float(h), q, qd, lower, upper, tau, gain)
    return tau, gain


def end_torques(tau, gain, effort, dqd) -> tuple:
    """(torque, curvature) of servo.end_torques, as the substep's solve takes them."""
    tau, gain, effort, dqd = _rows(tau, gain, effort, dqd)
    torque, curvature = np.empty_like(tau), np.empty_like(tau)
    _native.end_torque_law(tau, gain, effort, dqd, torque, curvature)
    return torque, curvature


def end_contact(p: ContactParams, force, gain, fn, du) -> tuple:
    """(force, stiffness, slipping) of contact.end_contact, as the substep's solve takes them."""
    force, gain, fn, du = _rows(force, gain, fn, du)
    out, stiffness, slipping = np.empty_like(force), np.empty((len(force), 3, 3)), np.empty(len(force), dtype=bool)
    _native.end_contact_law(_contact(p), force, gain, fn, du, out, stiffness, slipping)
    return out, stiffness, slipping


def line_search(s0: float, s1: float, slope) -> float:
    """The Newton step's length along a direction on which phi has slope s0 at 0, s1 at 1 and
    slope(t) (monotone) at t, as the substep's solve finds it (torch_backend._line_search)."""
    return _native.line_search(solver_params(), float(s0), float(s1), slope)


class NativeBackend:
    """Immutable: the compiled model of the robot and the laws' parameters."""

    takes_tensors = False      # targets go in as float64 arrays (the Simulator checks them)

    def __init__(self, robot: Robot, batch: int, contact: ContactParams, servo: ServoParams,
                 substep: float, device=None, dtype=None, threads: int = 1, lost=None):
        """lost: (P,) bool, the contact spheres a damage took from the ground (dynamics.damage)."""
        if not isinstance(threads, (int, np.integer)) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.robot, self.batch, self.h, self.threads = robot, batch, substep, int(threads)
        self.points = out_of_reach(contact_points(robot, contact.whole_body), lost)
        points = self.points
        self._model = _native.NativeModel(
            robot.model.saveToString(),
            points=_native.PointSpec(joint=[int(j) for j in points.joint],
                                     offset=[float(x) for x in points.offset.ravel()],
                                     radius=[float(r) for r in points.radius],
                                     foot_frames=[int(f) for f in robot.foot_frames]),
            joints=_native.JointSpec(q_index=[int(i) for i in robot.q_index], v_index=[int(i) for i in robot.v_index],
                                     lower=[float(x) for x in robot.lower], upper=[float(x) for x in robot.upper],
                                     effort=[float(x) for x in robot.effort]),
            contact=_contact(contact), servo=_servo(servo), solver=solver_params(),
            guard=_native.GuardParams(refine=contract.REFINE, suspect_speed=contract.SUSPECT_SPEED,
                                      suspect_depth=contract.SUSPECT_DEPTH))

    def initial_state(self, arrays: dict, time: float = 0.0, refined=None) -> State:
        """A State of this backend's arrays (copies) from arrays of any kind."""
        out = {k: np.array(np.asarray(arrays[k]), dtype=bool if k == "touching" else np.float64, order="C")
               for k in contract.KEYS}
        refined = np.zeros(self.batch, np.int64) if refined is None else np.array(refined, np.int64)
        return State(**out, time=float(time), refined=refined, min_normal=np.full(self.batch, np.nan))

    def with_base_force(self, state: State, force: np.ndarray) -> State:
        return state.replace(base_force=np.array(force, dtype=np.float64, order="C"))

    def step(self, state: State, targets, substeps: int) -> State:
        """One control frame: `substeps` substeps with the targets (B, n_joints) held."""
        # At batch 1 this wrapper's numpy calls are a good part of a frame: no copy that is not
        # needed, and no up-front test of the targets (the C++ step refuses non-finite targets
        # before it touches anything, and writes every robot's min_normal and refined).
        copy = {k: getattr(state, k).copy() for k in contract.KEYS}
        min_normal, refined = np.empty(self.batch), np.empty(self.batch, dtype=bool)
        feet = np.empty((self.batch, self.points.n_feet, 3))
        # a copy only where needed (np.require's own checks took 4.8 us a call, these 1.2 us: timeit
        # on a (1, 18) float64 array)
        if not (type(targets) is np.ndarray and targets.dtype == np.float64 and targets.flags.c_contiguous
                and targets.flags.writeable):
            targets = np.array(targets, dtype=np.float64, order="C")
        args = [copy["q"], copy["v"], copy["anchor"], copy["touching"], copy["base_force"], copy["last_force"],
                targets, int(substeps), self.h, self.threads, min_normal, refined, feet]
        undefined = None
        try:
            self._model.step(*args)
        except ValueError:
            # The Simulator refuses non-finite targets; an unchecked caller (the trial loop, whose
            # targets come from the state) gets a non-finite state for those robots, which its
            # check() then reports as diverged.
            finite = np.isfinite(targets).all(axis=-1) if targets.ndim == 2 else None
            if finite is None or finite.all():
                raise
            undefined = ~finite
            args[6] = np.where(undefined[:, None], 0.0, targets)
            self._model.step(*args)
        if undefined is not None:
            copy["q"][undefined] = np.nan
            feet[undefined] = np.nan
        return State(**copy, time=state.time + substeps * self.h, refined=state.refined + refined,
                     min_normal=min_normal, feet=feet)

    def foot_positions(self, state: State) -> np.ndarray:
        """(B, n_feet, 3): the frame's own, where the state came from a frame (not a copy: read only)."""
        return state.feet if state.feet is not None else self.point_positions(state, self.points.n_feet)

    def solver_counts(self) -> dict:
        """The work of the substeps since the last call, over all robots: substeps, Newton solves,
        evaluations of the objective's slope (the line search's) and spheres that entered the
        solve after a solve (the speculative broadphase's misses, each costing further solves)."""
        substeps, solves, slopes, entered = self._model.take_counts()
        return {"substeps": substeps, "solves": solves, "slopes": slopes, "entered": entered}

    def point_positions(self, state: State, n: int | None = None) -> np.ndarray:
        """(B, n, 3) centres of the first n contact spheres (default all; the feet come first)."""
        out = np.empty((self.batch, len(self.points) if n is None else n, 3))
        self._model.point_positions(np.ascontiguousarray(state.q, dtype=np.float64), out)
        return out

    def accelerations(self, q, v, tau) -> np.ndarray:
        """Free dynamics (no contact, no servo): Pinocchio's ABA for each robot; tau over all dofs."""
        q, v, tau = (np.array(x, dtype=np.float64, order="C", ndmin=2) for x in (q, v, tau))
        out = np.empty_like(v)
        self._model.accelerations(q, v, tau, out)
        return out

    # --- the substep's stages one by one (physics.cpp's namespace stage), for tests against the
    # torch twin's (tests/test_law_parity.py); arrays with one row per robot, any number of rows.
    def kinematics(self, q, v) -> tuple:
        """(M (B, nv, nv), nle (B, nv)) at the substep's start: crba (armature included) and
        nonLinearEffects."""
        q, v = _rows(q, v)
        M, nle = np.empty((len(v), v.shape[1], v.shape[1])), np.empty_like(v)
        self._model.kinematics(q, v, M, nle)
        return M, nle

    def broadphase(self, q, v, h: float | None = None) -> tuple:
        """(pos (B, P, 3), inside (B, P)): every sphere's centre, and whether it enters the solve at
        the substep's start (in the ground, or carried in by its velocity within the substep)."""
        q, v = _rows(q, v)
        pos, inside = np.empty((len(q), len(self.points), 3)), np.empty((len(q), len(self.points)), dtype=bool)
        self._model.broadphase(q, v, float(h or self.h), pos, inside)
        return pos, inside

    def contact_terms(self, q, v, anchor, touching, h: float | None = None) -> tuple:
        """(jac (B, P, 3, nv), vel (B, P, 3), force, gain (B, P, 3), fn (B, P), anchor, touching):
        every sphere's linear Jacobian, velocity and start-of-substep law, as it enters the solve."""
        q, v, anchor = _rows(q, v, anchor)
        (touching,) = _rows(touching, dtype=bool)
        B, P, nv = len(q), len(self.points), v.shape[1]
        jac, vel, force, gain, fn = (np.empty((B, P, 3, nv)), np.empty((B, P, 3)), np.empty((B, P, 3)),
                                     np.empty((B, P, 3)), np.empty((B, P)))
        self._model.contact_terms(q, v, float(h or self.h), anchor, touching, jac, vel, force, gain, fn)
        return jac, vel, force, gain, fn, anchor, touching

    def joint_terms(self, q, v, targets, base_force, h: float | None = None) -> tuple:
        """(rhs0 (B, nv), lhs0 (B, nv, nv), tau, gain (B, n_joints)): the servos' laws and the
        solve's terms without contact (phi's gradient at 0 is -rhs0, its Hessian lhs0 / h)."""
        q, v, targets, base_force = _rows(q, v, targets, base_force)
        B, nv = len(q), v.shape[1]
        rhs0, lhs0, tau, gain = np.empty((B, nv)), np.empty((B, nv, nv)), np.empty_like(targets), np.empty_like(targets)
        self._model.joint_terms(q, v, targets, base_force, float(h or self.h), rhs0, lhs0, tau, gain)
        return rhs0, lhs0, tau, gain

    def solve(self, state: State, targets, torque_pieces=None, h: float | None = None) -> dict:
        """One substep's solve from `state` (its first Newton step continuing each servo torque from
        torque_pieces (B, n_joints), default 0: a frame's start) and its end: the velocity change
        x (B, nv), each sphere's end force last_force (B, P, 3), anchor, touching, whether it was in
        the solve (inside, B x P) and each torque's piece at the end (torque_pieces)."""
        q, v, anchor, base_force, targets = _rows(state.q, state.v, state.anchor, state.base_force, targets)
        (touching,) = _rows(state.touching, dtype=bool)
        B, P = len(q), len(self.points)
        pieces = (np.zeros(targets.shape, np.int8) if torque_pieces is None
                  else np.array(torque_pieces, dtype=np.int8, order="C"))
        x, last_force, inside = np.empty_like(v), np.zeros((B, P, 3)), np.empty((B, P), dtype=bool)
        self._model.solve(q, v, anchor, touching, base_force, targets, float(h or self.h), pieces, x, last_force,
                          inside)
        return {"x": x, "last_force": last_force, "anchor": anchor, "touching": touching, "inside": inside,
                "torque_pieces": pieces}

    def advance(self, q, v, v_next, h: float | None = None) -> tuple:
        """(q, v) after semi-implicit Euler from (q, v) with the solved velocity v_next."""
        q, v, v_next = _rows(q, v, v_next)
        self._model.advance(q, v, v_next, float(h or self.h))
        return q, v
