"""Hand-set gaits for tests and demonstrations (not evolved)."""
from __future__ import annotations

import math

import numpy as np

from .robot import Robot


def tripod_gait(robot: Robot, coxa_amplitude=math.radians(15), femur_lift=math.radians(10)) -> np.ndarray:
    """(n_joints, 3) gait parameters of an alternating tripod for a hexapod laid out like the
    Mantis (legs RP RM RA LP LM LA, joints coxa femur tibia). Left coxae are mirrored (phase
    + pi): with the same sign on both sides the robot only rocks in place. Each femur lifts its
    leg while the coxa swings it forward."""
    if robot.n_legs != 6 or robot.joints_per_leg != 3:
        raise ValueError(f"tripod_gait needs 6 legs of 3 joints, {robot.path} has legs {robot.legs}")
    middle = robot.middle_configuration().reshape(6, 3)
    gait = np.zeros((6, 3, 3))
    for leg, name in enumerate(robot.leg_names):
        group = 0.0 if name[-2:] in ("RP", "RA", "LM") else math.pi
        left = name.startswith("L")
        gait[leg, 0] = (group + (math.pi if left else 0.0), coxa_amplitude, 0.0)
        gait[leg, 1] = (group + math.pi / 2, femur_lift, middle[leg, 1] - femur_lift / 2)
        gait[leg, 2] = (0.0, 0.0, middle[leg, 2])
    return gait.reshape(-1, 3)


class RandomSinusoids:
    """n seeded random sinusoidal gaits, joint targets offset + amplitude sin(2 pi f t + phase)
    sent straight to a Simulator (no pattern generator, no rate limit: the motors swing the legs
    as fast as they can). Per joint the offset is uniform within its limits, the amplitude
    uniform up to the distance to the nearer limit, the phase uniform; per gait the frequency
    uniform in [0.25, 1] Hz."""

    def __init__(self, robot: Robot, n: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        lower, upper = np.asarray(robot.lower), np.asarray(robot.upper)
        self.offset = rng.uniform(lower, upper, (n, len(lower)))
        self.amplitude = rng.uniform(0.0, 1.0, self.offset.shape) * np.minimum(self.offset - lower, upper - self.offset)
        self.frequency = rng.uniform(0.25, 1.0, n)
        self.phase = rng.uniform(0.0, 2 * np.pi, self.offset.shape)

    def targets(self, t: float) -> np.ndarray:
        """(n, n_joints) joint targets at time t (s)."""
        return self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency[:, None] * t + self.phase)
