"""A home stance computed from the kinematics when no SRDF or user stance is given.

The middle of the joint ranges is kept when the robot stands there statically: every foot on
the ground and the centre of mass well inside the feet's support polygon (the Mantis does).
Otherwise each foot is placed below its hip at one common depth by damped least squares on
Pinocchio's frame Jacobians, within the joint limits.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull, QhullError

DEPTH = 0.75        # default foot depth below the hips, as a fraction of the shortest leg's reach
MARGIN = 0.3        # centre of mass this far into the support polygon (fraction of its centroid's depth)
TOUCH = 0.02        # feet count as on the ground within this fraction of the stance height


def _kinematics(robot, joints):
    q = pin.neutral(robot.model)
    q[robot.q_index] = joints
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return q, data


def stands_statically(robot, joints) -> bool:
    q, data = _kinematics(robot, joints)
    feet = np.array([data.oMf[f].translation for f in robot.foot_frames])
    bottoms = feet[:, 2] - robot.foot_radius
    height = data.oMi[1].translation[2] - bottoms.min()
    if height <= 0 or np.ptp(bottoms) > TOUCH * height or len(feet) < 3:
        return False
    try:
        hull = ConvexHull(feet[:, :2])
    except QhullError:      # feet on a line: no support area
        return False
    com = pin.centerOfMass(robot.model, data, q)[:2]
    depth_of = lambda point: -np.max(hull.equations[:, :2] @ point + hull.equations[:, 2])
    return depth_of(com) >= MARGIN * depth_of(feet[hull.vertices, :2].mean(axis=0))


def feet_below_hips(robot, depth: float | None = None, iterations: int = 200):
    """Joint angles with each foot straight below its first joint, `depth` lower; and the depth."""
    middle = robot.middle_configuration()
    q, data = _kinematics(robot, middle)
    model = robot.model
    hips = [data.oMi[model.getJointId(leg[0])].translation.copy() for leg in robot.legs]
    feet = [data.oMf[f].translation.copy() for f in robot.foot_frames]
    if depth is None:   # reach: joint to joint to foot, along each leg
        reach = []
        for leg, foot in zip(robot.legs, feet):
            points = [data.oMi[model.getJointId(j)].translation for j in leg] + [foot]
            reach.append(sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:])))
        depth = DEPTH * min(reach)
    # Straight below the hip, keeping the foot's sideways offset of the mid-range pose.
    targets = [np.array([hip[0], foot[1], hip[2] - depth]) for hip, foot in zip(hips, feet)]
    joints = middle.copy()
    for _ in range(iterations):
        q, data = _kinematics(robot, joints)
        pin.computeJointJacobians(model, data, q)
        step = np.zeros(robot.n_joints)
        for f, target in zip(robot.foot_frames, targets):
            error = target - data.oMf[f].translation
            J = pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, robot.v_index]
            step += J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), error)
        joints = np.clip(joints + step, robot.lower, robot.upper)
        if np.abs(step).max() < 1e-10:
            break
    return joints, depth


def computed_stance(robot, depth: float | None = None):
    """(joint angles, how they were found)."""
    middle = robot.middle_configuration()
    if depth is None and stands_statically(robot, middle):
        return middle, "mid-range (stands statically there)"
    joints, depth = feet_below_hips(robot, depth)
    return joints, f"computed: feet {depth:.3f} m below the hips"
