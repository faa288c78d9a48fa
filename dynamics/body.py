"""Measures of a robot standing in its stance: leg length (for the pattern generator's Froude
scaling) and body length (for distances that compare across robots).

Both come from the robot's kinematics at the stance with the base level (Pinocchio's forward
kinematics); the feet are taken to stand on the ground.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .robot import Robot


def stance_points(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """(hips, feet), each (n_legs, 3) in the base frame at the stance: the origin of each leg's
    first joint, and each foot sphere's lowest point."""
    model = robot.model
    data = model.createData()
    q = pin.neutral(model)
    q[robot.q_index] = robot.stance
    pin.framesForwardKinematics(model, data, q)
    hips = np.array([data.oMi[model.getJointId(leg[0])].translation for leg in robot.legs])
    feet = np.array([data.oMf[f].translation for f in robot.foot_frames])
    feet[:, 2] -= np.asarray(robot.foot_radius, float)
    return hips, feet


def leg_length(robot: Robot) -> float:
    """Hip height (m): the mean height of the legs' first joints above their feet at the stance,
    the length of the inverted pendulum that the Froude number of walking uses."""
    hips, feet = stance_points(robot)
    height = float(np.mean(hips[:, 2] - feet[:, 2]))
    if not (np.isfinite(height) and height > 0):
        raise ValueError(f"{robot.path}: the legs' first joints are not above the feet at the stance "
                         f"(mean hip height {height:.4g} m), so the robot has no leg length to scale its gait by")
    return height


def body_length(robot: Robot) -> float:
    """Body length (m): the fore-aft (base x) extent of the standing robot's hips and feet."""
    hips, feet = stance_points(robot)
    return float(np.ptp(np.concatenate([hips[:, 0], feet[:, 0]])))
