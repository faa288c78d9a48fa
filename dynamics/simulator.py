"""`Simulator`: one interface over the physics backends, in 32 ms control frames.

A backend is an immutable model (robot, contact, servo, substep) with
`step(state, targets, substeps) -> State` (dynamics/state.py); the Simulator owns the State.
Readings come out as torch tensors; targets and forces go in as tensors or arrays. Bad input
(wrong shape, NaN) is refused with an error, and a diverging state is raised, never passed on.
A loop that reads the state every frame reads it in the state's own arrays instead
(`joint_positions(as_tensor=False)`, `foot_positions(as_tensor=False)`, `state`), and makes and
fetches its arrays through `arrays`, the simulator's array world (dynamics.arrays).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import torch

from .arrays import NumpyArrays, TorchArrays
from .contact import ContactParams
from .parameters import contact_params, servo_params
from .robot import Robot
from .servo import ServoParams
from .state import KEYS, State

FRAME = 0.032          # Webots basic time step of the authors' world (method section 2)
RUNAWAY_SPEED = 1.0e3  # m/s or rad/s: no walking robot gets near this unless the state diverged


class SimulationDiverged(RuntimeError):
    """The state became non-finite or ran away; the message names the robots and the cause."""


BACKENDS = ("native", "torch")


def _backend(name: str):
    if name == "native":
        from .native_backend import NativeBackend
        return NativeBackend
    if name == "torch":
        from .torch_backend import TorchBackend
        return TorchBackend
    raise ValueError(f"unknown backend {name!r}; choose one of {', '.join(BACKENDS)}")


# The most substeps a control frame takes: 1,000 is 32 us substeps, 8 times finer than the finest
# that docs/fidelity.md compares (4 ms); beyond it a frame is a typo, and a run would not end.
MAX_SUBSTEPS = 1_000


def substeps_per_frame(substep: float, frame: float = FRAME) -> int:
    """How many substeps make a control frame; ValueError unless `substep` divides it into at
    most MAX_SUBSTEPS."""
    if not (isinstance(substep, (int, float, np.floating)) and np.isfinite(substep) and substep > 0):
        raise ValueError(f"substep must be > 0 seconds, got {substep!r}")
    if frame / substep > MAX_SUBSTEPS + 0.5:
        raise ValueError(f"substep {substep!r} s makes {frame / substep:.3g} substeps per control frame of "
                         f"{frame} s, above the limit of {MAX_SUBSTEPS:,}")
    substeps = int(round(frame / substep))
    if substeps < 1 or abs(substeps * substep - frame) > 1e-12:
        raise ValueError(f"substep {substep!r} s must divide the control frame {frame} s")
    return substeps


class Simulator:
    def __init__(self, robot: Robot, backend: str = "native", batch: int = 1,
                 substep: float = 0.016, frame: float = FRAME,
                 contact: ContactParams | None = None, servo: ServoParams | None = None,
                 device=None, dtype=None, threads: int = 1):
        if not isinstance(batch, (int, np.integer)) or batch < 1:
            raise ValueError(f"batch must be a positive integer, got {batch!r}")
        self.substeps = substeps_per_frame(substep, frame)
        self.robot, self.batch, self.frame, self.substep = robot, int(batch), frame, substep
        self.backend_name = backend
        # the robot's default sets (dynamics.parameters): the Webots world's for the Mantis,
        # else the project's, scaled to the robot's mass and motors
        self.contact = contact or contact_params(robot)
        self.servo = servo or servo_params(robot)
        self._options = dict(device=device, dtype=dtype, threads=threads)
        self.physics = _backend(backend)(robot, self.batch, self.contact, self.servo, substep, **self._options)
        self.dtype = dtype or torch.float64
        self.device = torch.device(device or "cpu")
        # the kind of array the state lives in, and what a loop over it makes its own arrays with
        self.arrays = (TorchArrays(self.device, self.dtype) if self.physics.takes_tensors else NumpyArrays())
        self.reset()
        # Index arrays where the state lives, so reading joints copies nothing to a GPU.
        q = self.state.q
        on_torch = isinstance(q, torch.Tensor)
        self._q_index, self._v_index = ((torch.as_tensor(i, device=q.device) if on_torch else i)
                                        for i in (robot.q_index, robot.v_index))

    @property
    def time(self) -> float:
        return self.state.time

    @property
    def refined_frames(self) -> np.ndarray:
        """(B,) frames redone with finer substeps by the runaway guard (state.py)."""
        return self.state.refined

    # --- setup ---------------------------------------------------------------------------
    def standing_configuration(self, joints=None) -> np.ndarray:
        """q with the base level, the given joint angles (default: the robot's stance, see
        robot.stance_source) and the lowest contact sphere just touching the ground."""
        robot = self.robot
        if joints is not None:
            joints = np.asarray(joints, dtype=float)
            if joints.shape != (robot.n_joints,) or not np.all(np.isfinite(joints)):
                raise ValueError(f"reset joints must be {robot.n_joints} finite angles, got {joints.tolist()!r}")
        q = pin.neutral(robot.model)
        q[robot.q_index] = robot.stance if joints is None else joints
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, q)
        bottoms = [data.oMf[f].translation[2] - r for f, r in zip(robot.foot_frames, robot.foot_radius)]
        # The body's own spheres too: a sole (talos) or a foot mesh (bolt, solo12) can reach
        # below the foot's frame, and a robot placed by its feet alone would start in the ground.
        points = self.physics.points
        for j, offset, r in list(zip(points.joint, points.offset, points.radius))[points.n_feet:]:
            bottoms.append(data.oMi[int(j)].act(offset)[2] - r)
        q[2] = -min(bottoms)
        return q

    def reset(self, joints=None, height_offset: float = 0.0) -> None:
        if not np.isfinite(height_offset):
            raise ValueError(f"reset height_offset must be finite, got {height_offset!r}")
        q = self.standing_configuration(joints)
        q[2] += height_offset
        nv = self.robot.model.nv
        nf = len(self.physics.points)      # contact spheres: the feet first, then the body's
        self.state: State = self.physics.initial_state({
            "q": np.tile(q, (self.batch, 1)), "v": np.zeros((self.batch, nv)),
            "anchor": np.zeros((self.batch, nf, 2)), "touching": np.zeros((self.batch, nf), bool),
            "base_force": np.zeros((self.batch, 3)), "last_force": np.zeros((self.batch, nf, 3))})

    def impair(self, effort, lost=None) -> None:
        """From now on the motors' torque limits are `effort` (n_joints,) and the contact spheres
        `lost` (P,) bool no longer reach the ground (dynamics.damage); the state goes on as it is.
        The same for every robot of the batch; the model's masses and the servo gains stay."""
        effort = np.asarray(effort, dtype=float)
        if effort.shape != (self.robot.n_joints,) or not np.all(np.isfinite(effort) & (effort >= 0)):
            raise ValueError(f"torque limits must be {self.robot.n_joints} finite numbers >= 0, got {effort.tolist()!r}")
        robot = dataclasses.replace(self.robot, effort=effort)
        self.physics = _backend(self.backend_name)(robot, self.batch, self.contact, self.servo, self.substep,
                                                   lost=lost, **self._options)

    def right(self, robots) -> None:
        """Right `robots` (indices into the batch) in place: each stands in the stance where it
        is, with the same x, y and heading, the base level at the stance's height (as reset()
        places it), every velocity zero and no contact remembered. The others, the time and any
        held base force are untouched."""
        rows = sorted({int(b) for b in robots})
        if not rows:
            return
        if rows[0] < 0 or rows[-1] >= self.batch:
            raise ValueError(f"robots to right must lie in [0, {self.batch}), got {rows}")
        state = self.state_dict()
        arrays = {k: (v.cpu().numpy().copy() if isinstance(v, torch.Tensor) else np.array(v)) for k, v in state.items()}
        stand = self.standing_configuration()
        x, y, z, w = (arrays["q"][rows, k] for k in range(3, 7))
        half_yaw = 0.5 * np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        q = np.tile(stand, (len(rows), 1))
        q[:, :2] = arrays["q"][rows, :2]
        q[:, 3:7] = np.stack([np.zeros_like(half_yaw), np.zeros_like(half_yaw), np.sin(half_yaw), np.cos(half_yaw)], 1)
        arrays["q"][rows] = q
        for key in ("v", "anchor", "last_force"):
            arrays[key][rows] = 0.0
        arrays["touching"][rows] = False
        self.load_state_dict(arrays)

    # --- stepping ------------------------------------------------------------------------
    def _batched(self, value, width: int, what: str) -> np.ndarray:
        array = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        if array.dtype.kind not in "biuf":   # a complex value would lose its imaginary part
            raise ValueError(f"{what} must be real numbers, got {array.dtype} values")
        array = array.astype(float, copy=False)
        if array.shape == (width,):
            array = np.broadcast_to(array, (self.batch, width))
        if array.shape != (self.batch, width):
            raise ValueError(f"{what} must have shape ({self.batch}, {width}), got {array.shape}")
        if not np.all(np.isfinite(array)):
            rows = sorted(set(np.argwhere(~np.isfinite(array))[:, 0].tolist()))
            raise ValueError(f"{what} contain NaN or infinite values (robots {rows})")
        return np.ascontiguousarray(array, dtype=float)

    def _check_tensor(self, value: torch.Tensor, width: int, what: str) -> None:
        """_batched's refusals, for a tensor left where it is (on its device, in its graph)."""
        if value.is_complex() or not (value.is_floating_point() or value.dtype in (torch.int64, torch.int32)):
            raise ValueError(f"{what} must be real numbers, got {value.dtype} values")
        if value.shape not in ((width,), (self.batch, width)):
            raise ValueError(f"{what} must have shape ({self.batch}, {width}), got {tuple(value.shape)}")
        bad = ~torch.isfinite(value.detach())
        if bool(bad.any()):
            rows = list(range(self.batch)) if value.dim() == 1 else bad.any(dim=1).nonzero().flatten().tolist()
            raise ValueError(f"{what} contain NaN or infinite values (robots {rows})")

    def step(self, targets, check: bool = True) -> None:
        """Advance one control frame with the joint position targets held (B, n_joints).

        check=False: a trusted caller (the trial loop) hands finite float64 targets of the
        right shape and calls check() itself once per evaluation; nothing is checked here."""
        if not check and not self.physics.takes_tensors:
            self.state = self.physics.step(self.state, targets, self.substeps)
            return
        if self.physics.takes_tensors and isinstance(targets, torch.Tensor):
            # Stays on the device and differentiable. Unless check=False the targets are refused
            # as any others are (one host sync); the state is not checked: call check() for that.
            if check:
                self._check_tensor(targets, self.robot.n_joints, "targets")
            self.state = self.physics.step(self.state, targets, self.substeps)
        else:
            targets = self._batched(targets, self.robot.n_joints, "targets")
            self.state = self.physics.step(self.state, targets, self.substeps)
            self.check()

    def check(self) -> None:
        """Raise SimulationDiverged if any robot's state is non-finite or runs away, naming the
        cause seen: a non-finite state, the base's speed, the joints running away, and whether
        an external base force was held on the robot."""
        bad = self.diverged()
        bad = np.asarray(bad.cpu().numpy() if isinstance(bad, torch.Tensor) else bad)
        if not bad.any():
            return
        q, v, force = (np.asarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x)
                       for x in (self.state.q, self.state.v, self.state.base_force))
        finite = np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(v), axis=1)
        base_fast = np.any(np.abs(v[:, :6]) >= RUNAWAY_SPEED, axis=1)
        joints_fast = np.any(np.abs(v[:, 6:]) >= RUNAWAY_SPEED, axis=1)
        causes = []
        for b in np.flatnonzero(bad):
            cause = ("non-finite state" if not finite[b] else
                     "joints running away" if joints_fast[b] and not base_fast[b] else
                     "base speed" + (" and joints running away" if joints_fast[b] else ""))
            if np.any(force[b] != 0):
                cause += f" under an external base force of {np.linalg.norm(force[b]):.4g} N"
            causes.append(f"robot {b}: {cause}")
        raise SimulationDiverged(
            f"simulation diverged at t = {self.time:.3f} s ({'; '.join(causes)}; speed limit "
            f"{RUNAWAY_SPEED:g} m/s or rad/s); try a smaller substep than {self.substep} s")

    def diverged(self):
        """(B,) bool: the robots check() reports (a non-finite state, or a speed past
        RUNAWAY_SPEED), in the state's own arrays: on a device, without a host sync."""
        q, v = (x.detach() if isinstance(x, torch.Tensor) else x for x in (self.state.q, self.state.v))
        if isinstance(q, torch.Tensor):
            return ~torch.isfinite(q).all(dim=1) | ~torch.isfinite(v).all(dim=1) | (v.abs() >= RUNAWAY_SPEED).any(dim=1)
        return ~np.isfinite(q).all(axis=1) | ~np.isfinite(v).all(axis=1) | (np.abs(v) >= RUNAWAY_SPEED).any(axis=1)

    def apply_base_force(self, force) -> None:
        """A constant world-frame force (B, 3) on the base origin, held until changed."""
        self.state = self.physics.with_base_force(self.state, self._batched(force, 3, "base force"))

    # --- readings ------------------------------------------------------------------------
    def _out(self, array) -> torch.Tensor:
        if isinstance(array, torch.Tensor):
            return array
        return torch.as_tensor(np.array(array), dtype=self.dtype, device=self.device)

    def joint_positions(self, as_tensor: bool = True):
        """(B, n_joints). as_tensor=False: in the state's own arrays (`arrays`), for a loop that
        reads them every frame."""
        joints = self.state.q[:, self._q_index]
        return self._out(joints) if as_tensor else joints

    def joint_velocities(self) -> torch.Tensor:
        return self._out(self.state.v[:, self._v_index])

    def base_pose(self) -> torch.Tensor:
        """(B, 7): position and unit quaternion (x, y, z, w) of the base in the world."""
        return self._out(self.state.q[:, :7])

    def contact_forces(self) -> torch.Tensor:
        """(B, n_feet, 3): ground force on each foot, world frame, at the last substep."""
        return self._out(self.state.last_force[:, :self.physics.points.n_feet])

    def all_contact_forces(self) -> torch.Tensor:
        """(B, P, 3): ground force on every contact sphere (the feet first, then the body's
        collision primitives, in the order of `contact_points()`), world frame, last substep."""
        return self._out(self.state.last_force)

    def contact_points(self):
        """The contact spheres (dynamics.collision.ContactPoints): joints, offsets, radii, links."""
        return self.physics.points

    def foot_positions(self, as_tensor: bool = True):
        """(B, n_feet, 3): foot sphere centres in the world frame. as_tensor=False: in the state's
        own arrays (numpy on the native backend, uncopied), for a loop that reads them every frame."""
        feet = self.physics.foot_positions(self.state)
        return self._out(feet) if as_tensor else feet

    def state_dict(self) -> dict:
        state = {k: self._out(getattr(self.state, k)).detach().clone() for k in KEYS}
        state["touching"] = state["touching"].bool()
        state["time"] = torch.tensor(self.time, dtype=torch.float64)
        state["refined_frames"] = torch.as_tensor(np.array(self.refined_frames))
        return state

    def load_state_dict(self, state: dict) -> None:
        arrays = {k: (v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v) for k, v in state.items()}
        self.state = self.physics.initial_state(arrays, time=float(arrays["time"]),
                                                refined=arrays.get("refined_frames"))
