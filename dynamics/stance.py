"""The home stance: an SRDF's standing group_state, else the user's angles, else one computed
from the kinematics.

The middle of the joint ranges is kept when the robot stands there statically: every foot on
the ground and the centre of mass well inside the feet's support polygon (the Mantis does).
Otherwise each foot is placed below its hip at one common depth by damped least squares on
Pinocchio's frame Jacobians, within the joint limits.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull, QhullError

from .urdf import URDFError, captured_stderr, read_urdf

DEPTH = 0.75        # default foot depth below the hips, as a fraction of the shortest leg's reach
MARGIN = 0.3        # centre of mass this far into the support polygon (fraction of its centroid's depth)
# The SRDF group_state read as the home stance: these, else the first named standing_...
STANCE_NAMES = ("standing", "half_sitting")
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


def srdf_beside(path: Path) -> Path | None:
    """An SRDF next to the URDF, or in the ../srdf folder of a ROS description package (of the
    same name, or the only one there)."""
    folder = path.parent.parent / "srdf"
    for candidate in (path.with_suffix(".srdf"), folder / f"{path.stem}.srdf"):
        if candidate.is_file():
            return candidate
    only = sorted(folder.glob("*.srdf")) if folder.is_dir() else []
    return only[0] if len(only) == 1 else None


def srdf_stance(path: Path, srdf: Path, model: pin.Model):
    if not srdf.is_file():
        raise FileNotFoundError(f"SRDF not found: {srdf}")
    states = [g.get("name") for g in read_urdf(srdf, root_tag="robot").iter("group_state")]  # same safety rules
    with captured_stderr() as err_text:
        try:
            pin.loadReferenceConfigurations(model, str(srdf), False)
            failure = None
        except Exception as err:  # Pinocchio raises plain RuntimeError/ValueError
            failure = err
    if failure is not None:
        raise URDFError(srdf, f"Pinocchio cannot read its reference configurations ({failure}"
                              f"{'; ' + err_text.text if err_text.text else ''})")
    wanted = [n for n in STANCE_NAMES if n in states] + [n for n in states if n and n.startswith("standing")]
    for name in wanted:
        if name in model.referenceConfigurations:
            return np.array(model.referenceConfigurations[name]), name
    return None, None


def user_stance(path, names, stance, lower, upper) -> np.ndarray:
    if isinstance(stance, dict):
        unknown = sorted(set(stance) - set(names))
        if unknown or set(stance) != set(names):
            raise ValueError(f"stance: give an angle for each of {list(names)} (unknown: {unknown})")
        stance = [stance[n] for n in names]
    angles = np.asarray(stance, dtype=float)
    if angles.shape != (len(names),) or not np.all(np.isfinite(angles)):
        raise ValueError(f"stance: expected {len(names)} finite joint angles, got {np.shape(stance)}")
    outside = [n for n, a, lo, hi in zip(names, angles, lower, upper) if not lo <= a <= hi]
    if outside:
        raise ValueError(f"stance: angles of {outside} lie outside their joint limits")
    return angles
