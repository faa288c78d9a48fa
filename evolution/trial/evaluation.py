"""What one evaluation window measures, for the B robots of a batch (method section 5): the
distance the base moved, the stability ratio (the share of frames with the base above the
support polygon of the feet that are down), whether the robot fell, and the fitness.

The support and fall tests' inputs are recorded frame by frame and tested once at the window's
end, over all its frames and robots, with array operations only, in the simulator's array world
(dynamics.arrays: numpy on the native backend, tensors on the torch backend's device); the window
ends with one host synchronisation (distances, ratios, falls and divergence flags together).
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
        """sim: the batch's Simulator; robot: its robot; protocol: evolution.trial.protocols' (its window
        length); fitness, fall_scores_zero: TrialConfig's. timed(stage, fn): how a caller that
        measures the loop wraps the support test's stages ("stability"; evolution.trial.loop.LoopObserver)."""
        timed = timed or (lambda stage, fn: fn)
        self.sim, self.frames_per_window = sim, protocol.evaluation_frames
        self.arrays = arrays = sim.arrays   # the simulator's array world: the records are of it
        self.fitness, self.fall_scores_zero = fitness, fall_scores_zero
        B, E, F = sim.batch, protocol.evaluation_frames, len(robot.foot_frames)
        self.n_feet = F     # the stability ratio uses the feet only (the first n_feet contact points)
        points = sim.contact_points()
        self.foot_radius = arrays.asarray(points.radius[:F])
        # The fall test's inputs: the base quaternion's x and y, and whether a contact sphere of
        # the body (any not on a foot's own moving link) touches.
        foot_joints = set(points.joint[:F].tolist())
        body = [i for i in range(F, len(points)) if int(points.joint[i]) not in foot_joints]
        self.base, self.feet = arrays.zeros((E, B, 2)), arrays.zeros((E, B, F, 2))
        self.down = arrays.zeros((E, B, F), dtype=bool)
        self.tilt, self.resting = arrays.zeros((E, B, 2)), arrays.zeros((E, B), dtype=bool)
        self.body_points = arrays.asarray(body, dtype="int64")
        self.start_xy = None    # (B, 2) base position where the window began
        self.frames = 0         # frames of the window recorded
        self.record = timed("stability", self._record)
        self.stable_frames = timed("stability", self._stable_frames)

    def checkpoint_fields(self) -> dict:
        """What a trial's checkpoint keeps of the evaluation (evolution.trial.checkpoint.FIELDS): where
        the window began and its stable frames, zeros, as a checkpoint is taken between two
        windows (the fields are kept so that older readers read newer checkpoints)."""
        return {"window_start": torch.zeros(1, 2, dtype=torch.float64), "stable": torch.zeros(1, dtype=torch.float64)}

    def follow_contact(self) -> None:
        """Read the feet's radii again, after a damage took some from the ground (dynamics.damage):
        a lost foot is never down."""
        self.foot_radius = self.arrays.asarray(self.sim.contact_points().radius[:self.n_feet])

    def base_xy(self):
        """(B, 2) base position, a copy in the simulator's arrays."""
        return self.arrays.copy(self.sim.state.q[:, :2])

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
        self.down[k] = feet[..., 2] < self.foot_radius
        self.tilt[k] = state.q[:, 3:5]
        if len(self.body_points):
            self.resting[k] = state.touching[:, self.body_points].any(1)
        self.frames = k + 1

    def _stable_frames(self):
        """(B,) frames of this window with the base above the support polygon: one vectorised
        test over all its frames and robots."""
        k, F, arrays = self.frames, self.n_feet, self.arrays
        B = self.base.shape[1]
        inside = inside_support(arrays.float64(self.base[:k].reshape(-1, 2)),
                                arrays.float64(self.feet[:k].reshape(-1, F, 2)), self.down[:k].reshape(-1, F),
                                xp=arrays.xp)
        return arrays.float64(inside.reshape(k, B).sum(0))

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
        robot's state diverged. The figures and the divergence test come to the host together
        (one host synchronisation on a device)."""
        ratio = self.stable_frames() / self.frames_per_window
        fell = self.fallen()
        bad = self.sim.diverged()
        distance = self.arrays.row_norms(self.base_xy() - self.start_xy)
        distance, ratio, bad, fell = self.arrays.to_host(distance, ratio, bad, fell)
        if bad.any():
            self.sim.check()   # raises, naming the robots and the cause
        if self.fall_scores_zero:
            distance = np.where(fell, 0.0, distance)
        return distance, ratio, score(distance, ratio, self.fitness), fell
