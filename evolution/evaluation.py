"""What one evaluation window measures, for the B robots of a batch (method section 5): the
distance the base moved, the stability ratio (the share of frames with the base above the
support polygon of the feet that are down), whether the robot fell, and the fitness.

The support and fall tests' inputs are recorded frame by frame and tested once at the window's
end, over all its frames and robots, with array operations only. On the native backend the
arrays are numpy; on the torch backend tensors on its device, and the window ends with one host
synchronisation (distances, ratios, falls and divergence flags together).
"""
from __future__ import annotations

import numpy as np
import torch

from .stability import inside_support


def score(distance, ratio, fitness: str):
    """The fitness of evaluations (arrays alike) by the rule `fitness` (TrialConfig's)."""
    return distance * ratio if fitness == "distance_x_stability" else distance


class Evaluation:
    def __init__(self, sim, robot, protocol, fitness: str = "distance", fall_scores_zero: bool = False,
                 timed=None):
        """sim: the batch's Simulator; robot: its robot; protocol: evolution.protocols' (its window
        length); fitness, fall_scores_zero: TrialConfig's. timed(stage, fn): how a caller that
        measures the loop wraps the support test's stages ("stability"; evolution.loop.LoopObserver)."""
        timed = timed or (lambda stage, fn: fn)
        self.sim, self.frames_per_window = sim, protocol.evaluation_frames
        self.fitness, self.fall_scores_zero = fitness, fall_scores_zero
        self.on_numpy = isinstance(sim.state.q, np.ndarray)
        B, E, F = sim.batch, protocol.evaluation_frames, len(robot.foot_frames)
        self.n_feet = F     # the stability ratio uses the feet only (the first n_feet contact points)
        points = sim.contact_points()
        radius = points.radius[:F]
        self.foot_radius = radius.copy() if self.on_numpy else torch.as_tensor(radius, dtype=sim.dtype,
                                                                                device=sim.device)
        # The fall test's inputs: the base quaternion's x and y, and whether a contact sphere of
        # the body (any not on a foot's own moving link) touches.
        foot_joints = set(points.joint[:F].tolist())
        body = [i for i in range(F, len(points)) if int(points.joint[i]) not in foot_joints]
        if self.on_numpy:
            self.base, self.feet = np.zeros((E, B, 2)), np.zeros((E, B, F, 2))
            self.down = np.zeros((E, B, F), dtype=bool)
            self.tilt, self.resting = np.zeros((E, B, 2)), np.zeros((E, B), dtype=bool)
            self.body_points = np.array(body, dtype=np.int64)
        else:
            z = dict(device=sim.device, dtype=sim.dtype)
            self.base, self.feet = torch.zeros(E, B, 2, **z), torch.zeros(E, B, F, 2, **z)
            self.down = torch.zeros(E, B, F, dtype=torch.bool, device=sim.device)
            self.tilt = torch.zeros(E, B, 2, **z)
            self.resting = torch.zeros(E, B, dtype=torch.bool, device=sim.device)
            self.body_points = torch.as_tensor(body, dtype=torch.int64, device=sim.device)
        self.start_xy = None    # (B, 2) base position where the window began
        self.frames = 0         # frames of the window recorded
        self.record = timed("stability", self._record)
        self.stable_frames = timed("stability", self._stable_frames)

    def follow_contact(self) -> None:
        """Read the feet's radii again, after a damage took some from the ground (dynamics.damage):
        a lost foot is never down."""
        radius = self.sim.contact_points().radius[:self.n_feet]
        self.foot_radius = radius.copy() if self.on_numpy else torch.as_tensor(radius, dtype=self.sim.dtype,
                                                                                device=self.sim.device)

    def base_xy(self):
        """(B, 2) base position: a numpy copy, or a tensor on the device."""
        q = self.sim.state.q
        return q[:, :2].copy() if self.on_numpy else q[:, :2].clone()

    def start(self) -> None:
        """A window begins at the simulator's present state."""
        self.start_xy = self.base_xy()
        self.frames = 0

    def _record(self) -> None:
        """The support and fall tests' inputs of this frame, read from the physics state."""
        sim, k = self.sim, self.frames
        state = sim.state
        self.base[k] = state.q[:, :2]
        feet = sim.foot_positions(as_tensor=False)
        self.feet[k] = feet[..., :2]
        # A foot is down when its sphere reaches the ground, pushing or not: the authors' feet
        # carry Webots TouchSensors of the default type "bumper", which report a collision, not a
        # force (a stiff, damped contact leaves a lifting foot in the ground without force).
        if self.on_numpy:
            np.less(feet[..., 2], self.foot_radius, out=self.down[k])
        else:
            self.down[k] = feet[..., 2] < self.foot_radius
        self.tilt[k] = state.q[:, 3:5]
        if len(self.body_points):
            self.resting[k] = state.touching[:, self.body_points].any(1)
        self.frames = k + 1

    def _stable_frames(self):
        """(B,) frames of this window with the base above the support polygon: one vectorised
        test over all its frames and robots."""
        k, F = self.frames, self.n_feet
        B = self.base.shape[1]
        if self.on_numpy:
            inside = inside_support(self.base[:k].reshape(-1, 2), self.feet[:k].reshape(-1, F, 2),
                                    self.down[:k].reshape(-1, F))
            return inside.reshape(k, B).sum(axis=0).astype(np.float64)
        inside = inside_support(self.base[:k].reshape(-1, 2).double(), self.feet[:k].reshape(-1, F, 2).double(),
                                self.down[:k].reshape(-1, F))
        return inside.reshape(k, B).sum(dim=0).double()

    def fallen(self):
        """(B,) bool: the robot fell during this window (docs/method.md, section 5): the base's
        up axis pointed below the horizon at some frame (its world z, 1 - 2 (x^2 + y^2) from
        the quaternion, below 0), or the body touched the ground in more than half the frames
        of an evaluation."""
        k = self.frames
        tilt = self.tilt[:k]
        upside = (tilt * tilt).sum(-1) > 0.5
        resting = self.resting[:k].sum(0) > self.frames_per_window / 2
        return upside.any(0) | resting

    def figures(self):
        """(distance, ratio, fitness, fell) of the window as numpy (B,); SimulationDiverged where a
        robot's state diverged (one host sync on the torch backend)."""
        stable = self.stable_frames()
        ratio = stable / self.frames_per_window
        fell = self.fallen()
        if self.on_numpy:
            self.sim.check()
            distance = np.linalg.norm(self.base_xy() - self.start_xy, axis=1)
        else:   # the divergence test on the device, fetched with the figures
            bad = self.sim.diverged()
            distance = torch.linalg.vector_norm((self.base_xy() - self.start_xy).double(), dim=1)
            packed = torch.stack([distance, ratio, bad.double(), fell.double()]).cpu().numpy()
            if packed[2].any():
                self.sim.check()   # raises, naming the robots and the cause
            distance, ratio, fell = packed[0], packed[1], packed[3] > 0
        if self.fall_scores_zero:
            distance = np.where(fell, 0.0, distance)
        return distance, ratio, score(distance, ratio, self.fitness), fell
