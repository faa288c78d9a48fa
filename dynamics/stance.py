"""The home stance: an SRDF's standing group_state, else the user's angles, else one computed
from the kinematics.

The middle of the joint ranges is kept when the robot stands there statically (every foot on
the ground, the rest of the robot clear of it, the centre of mass well inside the feet's support
polygon; the Mantis does) and no joint spans more than half a turn. Otherwise the feet are
placed in one horizontal plane below the hips and out from them, symmetric for mirror-image
legs, by least squares on Pinocchio's frame Jacobians (scipy), every joint kept a tenth of its
range inside its limits. The checks here (margins, mirror pairs, asymmetry, warnings) say how
any stance, the SRDF's and the user's too, sits in the joint ranges.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares
from scipy.spatial import ConvexHull, QhullError

from .collision import contact_points
from .urdf import URDFError, captured_stderr, read_urdf, some_names

# A computed stance places the feet DEPTHS below the hips and SPREADS out from them (fractions of
# the shortest leg's reach, tried in this order), keeping each joint KEEP of its range from its
# limits; a foot within REACHED of its place (a fraction of the reach) is placed.
DEPTHS = (0.75, 0.6, 0.45)
SPREADS = (0.25, 0.0, 0.45)
KEEP = 0.1
HALF_TURN = np.pi
REACHED = 0.01
ASYMMETRY = 0.01    # mirror-image legs within this fraction of the reach count as symmetric
MARGIN = 0.3        # centre of mass this far into the support polygon (fraction of its centroid's depth)
# The SRDF group_state read as the home stance: these, else the first named standing_...
STANCE_NAMES = ("standing", "half_sitting")
TOUCH = 0.02        # feet count as on the ground within this fraction of the stance height
CLEAR = 0.1         # the rest of the robot this fraction of the stance height above the ground


def _kinematics(robot, joints):
    q = pin.neutral(robot.model)
    q[robot.q_index] = joints
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return q, data


def stands_statically(robot, joints, points=None) -> bool:
    """Every foot on the ground (the lowest within TOUCH of the stance height, the centre of
    mass's height above the lowest foot), the rest of the robot's contact points (`points`,
    collision.contact_points) but the feet's own links CLEAR of it, and the centre of mass
    MARGIN into the feet's support polygon."""
    q, data = _kinematics(robot, joints)
    feet = np.array([data.oMf[f].translation for f in robot.foot_frames])
    bottoms = feet[:, 2] - robot.foot_radius
    com = pin.centerOfMass(robot.model, data, q)
    height = com[2] - bottoms.min()
    if height <= 0 or np.ptp(bottoms) > TOUCH * height or len(feet) < 3:
        return False
    if points is not None:
        feet_joints = set(points.joint[:points.n_feet].tolist())
        body = [data.oMi[int(j)].act(c)[2] - r for j, c, r in zip(points.joint, points.offset, points.radius)
                if int(j) not in feet_joints]
        if body and min(body) < bottoms.min() + CLEAR * height:
            return False
    try:
        hull = ConvexHull(feet[:, :2])
    except QhullError:      # feet on a line: no support area
        return False
    depth_of = lambda point: -np.max(hull.equations[:, :2] @ point + hull.equations[:, 2])
    return depth_of(com[:2]) >= MARGIN * depth_of(feet[hull.vertices, :2].mean(axis=0))


def reaches(robot) -> np.ndarray:
    """Per leg, the length joint to joint to foot (the same at every joint angle)."""
    _, data = _kinematics(robot, robot.middle_configuration())
    out = []
    for leg, frame in zip(robot.legs, robot.foot_frames):
        points = [data.oMi[robot.model.getJointId(j)].translation for j in leg] + [data.oMf[frame].translation]
        out.append(sum(np.linalg.norm(b - a) for a, b in zip(points, points[1:])))
    return np.array(out)


def computed_stance(robot, depth: float | None = None):
    """(joint angles, how they were found): the mid-range when the robot stands there and no
    joint spans more than half a turn (the middle of a wider range is no pose of its own), else
    the first placement of the feet (DEPTHS, then SPREADS) that keeps every joint KEEP inside
    its range and stands."""
    middle, points = robot.middle_configuration(), contact_points(robot)
    plain = np.all(robot.upper - robot.lower <= HALF_TURN)
    if depth is None and plain and stands_statically(robot, middle, points):
        return middle, "mid-range (stands statically there)"
    reach = float(reaches(robot).min())
    depths = [depth] if depth is not None else [f * reach for f in DEPTHS]
    tried = []
    for height in depths:
        for spread in SPREADS:
            joints, miss = placed_feet(robot, height, spread * reach)
            stands = miss <= REACHED * reach and stands_statically(robot, joints, points)
            tried.append((not stands, miss, height, spread, joints))
            if stands:
                return joints, f"computed: feet {height:.3f} m below the hips, {spread * reach:.3f} m out"
    _, miss, height, spread, joints = min(tried, key=lambda t: t[:2])
    return joints, (f"computed: feet {height:.3f} m below the hips, {spread * reach:.3f} m out "
                    f"(no placement tried stands statically; a foot misses its place by {miss:.3f} m)")


def placed_feet(robot, depth: float, out: float):
    """Joint angles that put every foot `depth` below the hips' mean height and `out` from its
    hip, away from the hips' centre, each joint at least KEEP of its range from its limits;
    and the largest distance of a foot from its place. The places are symmetric for mirror-image
    legs and lie in one horizontal plane (a level body); of the solutions, each leg takes the one
    with its joints highest (knees up), a choice that mirroring keeps."""
    middle = robot.middle_configuration()
    _, data = _kinematics(robot, middle)
    hips = np.array([data.oMi[robot.model.getJointId(leg[0])].translation for leg in robot.legs])
    centre = hips.mean(axis=0)
    joints, worst = middle.copy(), 0.0
    for k, leg in enumerate(robot.legs):
        away = hips[k, :2] - centre[:2]
        if np.linalg.norm(away) < 1e-9:   # a hip at the centre: out along its foot's mid-range direction
            away = data.oMf[robot.foot_frames[k]].translation[:2] - hips[k, :2]
        away = away / max(np.linalg.norm(away), 1e-12)
        target = np.r_[hips[k, :2] + out * away, centre[2] - depth]
        angles, miss = _leg_to(robot, k, target)
        joints[[robot.joint_names.index(j) for j in leg]] = angles
        worst = max(worst, miss)
    return joints, worst


def _leg_to(robot, k: int, target: np.ndarray):
    """The leg's joint angles that bring its foot nearest the target within the kept range:
    least squares from the range's centre and halfway to its corners; the nearest, then the
    one with its joints highest."""
    index = [robot.joint_names.index(j) for j in robot.legs[k]]
    lo, hi = robot.lower[index], robot.upper[index]
    lo, hi = lo + KEEP * (hi - lo), hi - KEEP * (hi - lo)
    model, frame = robot.model, robot.foot_frames[k]
    ids = [model.getJointId(j) for j in robot.legs[k]]
    columns = robot.v_index[index]
    q, data = _kinematics(robot, robot.middle_configuration())
    q_index = robot.q_index[index]

    def residual(angles):
        q[q_index] = angles
        pin.framesForwardKinematics(model, data, q)
        return data.oMf[frame].translation - target

    def jacobian(angles):
        q[q_index] = angles
        return pin.computeFrameJacobian(model, data, q, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, columns]

    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    corners = np.array(np.meshgrid(*[[-0.5, 0.5]] * len(index))).reshape(len(index), -1).T
    best = None
    for start in np.vstack([centre, centre + corners * half]):
        fit = least_squares(residual, start, jac=jacobian, bounds=(lo, hi), xtol=1e-10, ftol=1e-10, gtol=1e-10)
        miss = float(np.linalg.norm(residual(fit.x)))
        height = sum(data.oMi[i].translation[2] for i in ids[1:])
        key = (round(miss, 6), -round(height, 6))
        if best is None or key < best[0]:
            best = (key, fit.x.copy(), miss)
    return best[1], best[2]


def margins(robot, joints=None) -> np.ndarray:
    """Per joint, the distance of the stance (or `joints`) from its nearer limit, as a fraction
    of the joint's range."""
    joints = robot.stance if joints is None else joints
    return np.minimum(joints - robot.lower, robot.upper - joints) / (robot.upper - robot.lower)


def mirror_pairs(robot) -> list[tuple[int, int]]:
    """Legs (k, m) whose first joints mirror each other across the vertical plane through the
    hips' centre along x (within a thousandth of the hips' spread: numbers rounded in a URDF),
    with the same number of joints."""
    _, data = _kinematics(robot, robot.middle_configuration())
    hips = np.array([data.oMi[robot.model.getJointId(leg[0])].translation for leg in robot.legs])
    centre, size = hips[:, 1].mean(), np.ptp(hips, axis=0).max()
    pairs = []
    for k in range(robot.n_legs):
        for m in range(k + 1, robot.n_legs):
            mirrored = hips[k] * [1, -1, 1] + [0, 2 * centre, 0]
            if len(robot.legs[k]) == len(robot.legs[m]) and np.linalg.norm(mirrored - hips[m]) <= 1e-3 * size:
                pairs.append((k, m))
    return pairs


def asymmetry(robot, joints=None) -> float:
    """The largest distance between a joint or foot of a leg and the mirror image of its match
    on the mirror-image leg, in the stance (or `joints`); 0 for a robot without mirror pairs."""
    _, data = _kinematics(robot, robot.stance if joints is None else joints)
    points = [np.array([data.oMi[robot.model.getJointId(j)].translation for j in leg]
                       + [data.oMf[frame].translation]) for leg, frame in zip(robot.legs, robot.foot_frames)]
    centre = np.mean([p[0, 1] for p in points])
    return max((float(np.abs(points[k] * [1, -1, 1] + [0, 2 * centre, 0] - points[m]).max())
                for k, m in mirror_pairs(robot)), default=0.0)


def stance_warnings(robot) -> list[str]:
    """Values a person would question, one line each: ranges of a full turn or more, ranges of
    more than half a turn, joints of the stance near a limit, a stance that does not stand or
    is not symmetric."""
    out, names = [], np.array(robot.joint_names)
    span = robot.upper - robot.lower
    full = span >= 2 * np.pi - 1e-6
    if full.any():
        i = int(np.argmax(full))
        out.append(f"{some_names(names[full])} span a full turn or more ({names[i]} [{robot.lower[i]:+.2f}, "
                   f"{robot.upper[i]:+.2f}] rad): are these limits real?")
    wide = (span > HALF_TURN) & ~full
    if wide.any():
        i = int(np.argmax(wide))
        mid = 0.5 * (robot.lower[i] + robot.upper[i])
        taken = "is" if robot.stance_source.startswith("mid-range") else "is not"
        out.append(f"{some_names(names[wide])} span more than half a turn ({names[i]} [{robot.lower[i]:+.2f}, "
                   f"{robot.upper[i]:+.2f}] rad, whose middle {mid:+.2f} rad {taken} taken as the stance)")
    near = margins(robot) < KEEP - 1e-9
    if near.any():
        i = int(np.argmin(margins(robot)))
        out.append(f"the stance puts {some_names(names[near])} within {KEEP:.0%} of their range of a limit "
                   f"({names[i]} at {robot.stance[i]:+.3f} in [{robot.lower[i]:+.3f}, {robot.upper[i]:+.3f}] rad)")
    if "no placement" in robot.stance_source:
        out.append("the computed stance does not stand statically: give an SRDF with a standing group_state beside the URDF (or --srdf)")
    gap = asymmetry(robot)
    if gap > ASYMMETRY * float(reaches(robot).min()):
        out.append(f"the stance is not symmetric: a joint or foot lies {gap:.3f} m from the mirror image of its match")
    return out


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
