"""The robot description: any legged URDF read with Pinocchio, on a free-flying base.

A `Robot` never changes after loading (like a `pinocchio.Model`); simulators keep their own
state. Legs come from the kinematic tree: a foot is the distal contact geometry of a chain of
actuated joints from the base, and a leg is the part of that chain that only its foot uses.
Chains that some longer chain continues (a rotor, an IMU, a collision sphere on a hip) end in
no foot. Actuated joints outside every leg (arms, a head, a spine) are locked at the stance.

Run ``python -m dynamics.robot URDF`` to see what is read from a description.
"""
from __future__ import annotations

import argparse
import sys
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .stance import computed_stance
from .collision import mesh_file
from .urdf import URDFError, body_problems, captured_stderr, check_urdf, drop_bad_visuals, read_urdf

# The Mantis lives in the repository's urdf/; a wheel carries it beside this package
# (CMakeLists.txt installs it there), so that a non-editable install finds it too.
_IN_REPOSITORY = Path(__file__).resolve().parent.parent / "urdf" / "mantis.urdf"
MANTIS_URDF = _IN_REPOSITORY if _IN_REPOSITORY.exists() else Path(__file__).resolve().parent / "urdf" / "mantis.urdf"
LEG_JOINTS = ("revolute", "continuous", "prismatic")
# The SRDF group_state read as the home stance: these, else the first named standing_...
STANCE_NAMES = ("standing", "half_sitting")
LOWEST = 0.25     # feet lie this fraction of the robot's zero-pose height above the lowest one       # the SRDF group_state read as the home stance
TREES_ONLY = ("the project simulates kinematic trees (each link the child of at most one joint, one root); "
              "a closed linkage must be cut to a tree, with its loop's joint left out or replaced by one actuated joint")
LIMITS_HELP = ("give limits with joint_limits=R (every unlimited joint gets [-R, R] rad; "
               "--joint-limits R on the command line) or a TOML file (default = [lo, hi] and/or "
               "a [joints] table of name = [lo, hi])")
EFFORT_HELP = ("give it with effort=N (every leg joint without one gets N, in N m or N; --effort N on the "
               "command line) or a TOML file (default = N and/or a [joints] table of name = N)")


@dataclass(frozen=True, eq=False)
class Robot:
    """Immutable description of a legged robot. Arrays are in `joint_names` order."""

    path: Path
    name: str
    model: pin.Model            # free-flyer model; q = [xyz, quat(xyzw), joints], v = [lin, ang, joints]
    joint_names: tuple[str, ...]
    legs: tuple[tuple[str, ...], ...]  # joint names per leg, in leg order
    leg_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    velocity: np.ndarray
    mass: float
    q_index: np.ndarray        # position of each joint in pinocchio's q
    v_index: np.ndarray        # position of each joint in pinocchio's v
    foot_frames: tuple[int, ...]  # pinocchio frame ids at the foot centres
    foot_radius: np.ndarray    # contact sphere radius per foot (0 for a point foot)
    feet: tuple[str, ...] = ()          # the link carrying each foot
    stance: np.ndarray | None = None    # home joint angles; reset() starts from them
    stance_source: str = "mid-range"
    given_limits: tuple[tuple[str, str], ...] = ()  # (joint, where its limits came from)
    locked: tuple[str, ...] = ()        # actuated joints outside the legs, held at the stance
    given_effort: tuple[tuple[str, str], ...] = ()  # (joint, where its effort came from)
    notes: tuple[str, ...] = ()         # what of the file is left out (never what the physics needs)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_legs(self) -> int:
        return len(self.legs)

    @property
    def joints_per_leg(self) -> int:
        sizes = {len(leg) for leg in self.legs}
        if len(sizes) != 1:
            counts = ", ".join(f"{n} {len(leg)}" for n, leg in zip(self.leg_names, self.legs))
            raise ValueError(f"{self.path}: legs have different joint counts ({counts}); the arms "
                             "need the same count on every leg: name other feet with --feet")
        return sizes.pop()

    def middle_configuration(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    def summary(self) -> str:
        lines = [f"robot {self.name} ({self.path})",
                 f"  mass {self.mass:.3f} kg, {self.n_legs} legs, {self.n_joints} joints",
                 f"  stance: {self.stance_source}"]
        for leg, name, foot, radius in zip(self.legs, self.leg_names, self.feet, self.foot_radius):
            shape = f"sphere r = {radius:g} m" if radius > 0 else "point"
            lines.append(f"  leg {name}: foot on link {foot} ({shape})")
            for joint in leg:
                i = self.joint_names.index(joint)
                lines.append(f"    {joint:24s} [{self.lower[i]:+.4f}, {self.upper[i]:+.4f}] rad  "
                             f"effort {self.effort[i]:g}  stance {self.stance[i]:+.4f}")
        for joint, where in self.given_limits:
            lines.append(f"  limits of {joint} given by {where}")
        for joint, where in self.given_effort:
            lines.append(f"  effort of {joint} given by {where}")
        if self.locked:
            lines.append(f"  locked at the stance: {', '.join(self.locked)}")
        return "\n".join(lines)


# --- the kinematic tree ----------------------------------------------------------------------

def _link(joint: ET.Element, end: str) -> str:
    return joint.find(end).get("link")   # check_urdf has made sure both ends exist


def _tree(path: Path, root: ET.Element):
    """Links in depth-first order (children in document order) with their parent joints;
    iterative, so any depth is fine."""
    links = {link.get("name"): link for link in root.findall("link")}
    children: dict[str, list[ET.Element]] = {}
    parent: dict[str, ET.Element] = {}
    for j in root.findall("joint"):
        child = _link(j, "child")
        if child in parent:
            raise URDFError(path, f"closed linkage: link '{child}' is the child of joints "
                                  f"'{parent[child].get('name')}' and '{j.get('name')}'; {TREES_ONLY}")
        parent[child] = j
        children.setdefault(_link(j, "parent"), []).append(j)
    roots = [name for name in links if name not in parent]
    if not roots:
        raise URDFError(path, f"closed linkage: every link is some joint's child; {TREES_ONLY}")
    if len(roots) != 1:
        raise URDFError(path, f"expected one root link, found {roots}")
    order, stack = [], [roots[0]]
    while stack:
        name = stack.pop()
        order.append(name)
        stack.extend(_link(j, "child") for j in reversed(children.get(name, [])))
    if len(order) != len(links):
        loose = sorted(set(links) - set(order))[:5]
        raise URDFError(path, f"links {loose} are not connected to the root link '{roots[0]}' (a loop)")
    return links, order, parent, children


def _chains(order, parent) -> dict[str, tuple[ET.Element, ...]]:
    """For each link, the movable joints from the root down to it."""
    chains = {order[0]: ()}
    for name in order[1:]:
        j = parent[name]
        up = chains[_link(j, "parent")]
        chains[name] = up + (j,) if j.get("type") != "fixed" else up
    return chains


def _sphere(link: ET.Element):
    for collision in link.findall("collision"):
        sphere = collision.find("geometry/sphere")
        if sphere is not None:
            origin = collision.find("origin")
            xyz = origin.get("xyz") if origin is not None else None
            return np.array([float(t) for t in (xyz or "0 0 0").split()]), float(sphere.get("radius"))
    return None


def _contact_rank(link: ET.Element) -> int:
    return 2 if _sphere(link) is not None else 1 if link.find("collision") is not None else 0


def _distal_groups(order, chains, children):
    """Maximal chains (no other chain continues them) and the links rigidly after each."""
    groups: dict[tuple, list[str]] = {}
    for name in order:
        if chains[name]:
            groups.setdefault(tuple(id(j) for j in chains[name]), []).append(name)
    leaves = [name for name in order if not children.get(name)]
    maximal = {}
    for name in leaves:
        chain = chains[name]
        if chain and not any(len(chains[o]) > len(chain) and chains[o][:len(chain)] == chain
                             for o in leaves):
            maximal.setdefault(tuple(id(j) for j in chain), chain)
    return [(chain, groups[key]) for key, chain in maximal.items()]


def _foot_of(group, links, depth) -> str:
    """The group's link with the best contact geometry (sphere > any collision > none), deepest."""
    return max(group, key=lambda n: (_contact_rank(links[n]), depth[n]))


def _zero_pose_height(name, links, parent, root_link) -> float:
    """Height of a link's contact point below the root link with every joint at zero."""
    path = []
    while name != root_link:
        path.append(parent[name])
        name = _link(parent[name], "parent")
    point = _sphere(links[_link(path[0], "child")]) if path else None
    placement = _fixed_placement(reversed(path))
    return float((placement * pin.SE3(np.eye(3), point[0] if point else np.zeros(3))).translation[2])


def _fixed_placement(path_joints) -> pin.SE3:
    placement = pin.SE3.Identity()
    for j in path_joints:
        origin = j.find("origin")
        xyz = origin.get("xyz") if origin is not None else None
        rpy = origin.get("rpy") if origin is not None else None
        xyz = np.array([float(t) for t in (xyz or "0 0 0").split()])
        rpy = np.array([float(t) for t in (rpy or "0 0 0").split()])
        placement = placement * pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
    return placement


# --- limits ----------------------------------------------------------------------------------

def _effort_option(effort):
    """effort -> (default N or None, {joint: N}, description), like _limit_option."""
    if effort is None:
        return None, {}, ""

    def positive(value, where):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value > 0):
            raise ValueError(f"{where} = {value!r}: an effort must be a finite number > 0 (N m or N)")
        return float(value)

    if isinstance(effort, (int, float)) and not isinstance(effort, bool):
        n = positive(effort, "effort")
        return n, {}, f"the default effort {n:g}"
    file = Path(effort)
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"effort file not found: {file}") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{file}: not a readable TOML file of joint efforts ({err})") from None
    if set(data) - {"default", "joints"} or not isinstance(data.get("joints", {}), dict):
        raise ValueError(f"{file}: expected only 'default = N' and a [joints] table, got {sorted(data)}")
    default = positive(data["default"], f"{file}: default") if "default" in data else None
    return default, {name: positive(v, f"{file}: joints.{name}") for name, v in data.get("joints", {}).items()}, str(file)


def _set_effort(path, legs, effort):
    """Give leg joints the efforts of the option (in the XML, as _set_limits does limits): the
    default to joints whose URDF has none, a [joints] entry to its joint whatever the URDF says."""
    default, per_joint, where = _effort_option(effort)
    leg_names = {j.get("name") for leg in legs for j in leg}
    missing = sorted(set(per_joint) - leg_names)
    if missing:
        raise URDFError(path, f"efforts given for {missing}, which are not leg joints (leg joints: {sorted(leg_names)})")
    given = []
    for j in (j for leg in legs for j in leg):
        name, limit = j.get("name"), j.find("limit")
        absent = limit is None or limit.get("effort") is None
        if name in per_joint or (absent and default is not None):
            if limit is None:
                limit = ET.SubElement(j, "limit")
            limit.set("effort", repr(per_joint.get(name, default)))
            given.append((name, where + (" (the URDF has none)" if absent else "")))
    return tuple(given)


def _limit_option(joint_limits):
    """joint_limits -> (default (lo, hi) or None, {joint: (lo, hi)}, description)."""
    if joint_limits is None:
        return None, {}, ""
    if isinstance(joint_limits, (int, float)) and not isinstance(joint_limits, bool):
        r = float(joint_limits)
        if not (np.isfinite(r) and r > 0):
            raise ValueError(f"joint_limits={joint_limits!r}: a default span must be a finite angle > 0 rad")
        return (-r, r), {}, f"the default span [-{r:g}, {r:g}] rad"
    file = Path(joint_limits)
    if file.exists() and not file.is_file():   # a pipe would block the read
        raise ValueError(f"{file}: not a regular file, so not a TOML file of joint limits")
    try:
        data = tomllib.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"joint limits file not found: {file}") from None
    except RecursionError:   # tomllib reads nested tables recursively
        raise ValueError(f"{file}: tables nested too deeply for a TOML file of joint limits") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{file}: not a readable TOML file of joint limits ({err})") from None
    unknown = set(data) - {"default", "joints"}
    if unknown or not isinstance(data.get("joints", {}), dict):
        raise ValueError(f"{file}: expected only 'default = [lo, hi]' and a [joints] table, got {sorted(data)}")

    def pair(value, where):
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
              and all(np.isfinite(value)) and value[0] < value[1])
        if not ok:
            raise ValueError(f"{file}: {where} = {value!r} must be [lower, upper] finite radians, lower < upper")
        return float(value[0]), float(value[1])

    default = pair(data["default"], "default") if "default" in data else None
    joints = {name: pair(v, f"joints.{name}") for name, v in data.get("joints", {}).items()}
    return default, joints, str(file)


def _set_limits(path, legs, joint_limits):
    """Give every leg joint finite limits (in the XML, so Pinocchio reads a limited 1-dof joint)."""
    default, per_joint, where = _limit_option(joint_limits)
    leg_names = {j.get("name") for leg in legs for j in leg}
    missing = sorted(set(per_joint) - leg_names)
    if missing:
        raise URDFError(path, f"joint limits given for {missing}, which are not leg joints "
                              f"(leg joints: {sorted(leg_names)})")
    given, problems = [], []
    for j in (j for leg in legs for j in leg):
        name, limit = j.get("name"), j.find("limit")
        unlimited = (j.get("type") == "continuous" or limit is None
                     or limit.get("lower") is None or limit.get("upper") is None)
        if name in per_joint or (unlimited and default is not None):
            lo, hi = per_joint.get(name, default)
            if limit is None:
                limit = ET.SubElement(j, "limit")
            limit.set("lower", repr(lo))
            limit.set("upper", repr(hi))
            if j.get("type") == "continuous":
                j.set("type", "revolute")
            given.append((name, f"{where}" + (" (the URDF has none)" if unlimited else "")))
        elif unlimited:
            problems.append(f"joint '{name}' has no position limits ({j.get('type')}); {LIMITS_HELP}")
            continue
        lo, hi = float(limit.get("lower")), float(limit.get("upper"))
        if not lo < hi:
            problems.append(f"joint '{name}' <limit>: lower={limit.get('lower')} is not below upper={limit.get('upper')}")
        effort = limit.get("effort")
        if effort is None:
            problems.append(f"joint '{name}' <limit> has no effort (an actuated leg joint needs one); {EFFORT_HELP}")
        elif not float(effort) > 0:
            problems.append(f"joint '{name}' <limit>: effort={effort!r} must be > 0 (an actuated leg joint)")
        velocity = limit.get("velocity")
        if velocity is None or not float(velocity) > 0:
            problems.append(f"joint '{name}' <limit>: velocity={velocity!r} must be > 0 (an actuated leg joint)")
    if problems:
        raise URDFError(path, problems)
    return tuple(given), bool(given)


# --- loading ---------------------------------------------------------------------------------

def _beside(path: Path) -> Path | None:
    """An SRDF next to the URDF, or in the ../srdf folder of a ROS description package (of the
    same name, or the only one there)."""
    folder = path.parent.parent / "srdf"
    for candidate in (path.with_suffix(".srdf"), folder / f"{path.stem}.srdf"):
        if candidate.is_file():
            return candidate
    only = sorted(folder.glob("*.srdf")) if folder.is_dir() else []
    return only[0] if len(only) == 1 else None


def _srdf_stance(path: Path, srdf: Path, model: pin.Model):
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


def _build(path: Path, xml: str) -> pin.Model:
    with captured_stderr() as err_text:
        try:
            model, failure = pin.buildModelFromXML(xml, pin.JointModelFreeFlyer()), None
        except Exception as err:  # pinocchio raises plain RuntimeError/ValueError
            model, failure = None, err
    if failure is not None:
        said = "; ".join(line for line in err_text.text.splitlines() if line.strip())
        raise URDFError(path, f"Pinocchio cannot build a model ({failure}{'; ' + said if said else ''})")
    return model


def load_robot(path: str | Path = MANTIS_URDF, *, feet=None, srdf=None, stance=None,
               joint_limits=None, stance_height: float | None = None, effort=None) -> Robot:
    """Read a legged URDF; meshes are not needed (only inertias, joints and foot spheres).

    feet: link names of the feet when the heuristic cannot tell (the error lists candidates).
    srdf: an SRDF whose 'standing' group_state is the stance (default: one found beside the URDF;
        False: none).
    stance: joint angles (in joint order, or {joint: angle}) when there is no SRDF stance.
    joint_limits: for joints without limits: R (every one gets [-R, R] rad) or a TOML file.
    stance_height: foot depth below the hips for a computed stance (default 0.75 of the reach).
    effort: for leg joints without an effort: N (N m or N) or a TOML file (EFFORT_HELP).

    What is left out of the file is in `notes`: <visual> elements with bad numbers (only drawn)
    and collision meshes that cannot be found (no ground contact there).
    """
    path = Path(path)
    root = read_urdf(path)
    notes = drop_bad_visuals(root)
    check_urdf(path, root)
    notes += _missing_collision_meshes(path, root)
    links, order, parent, children = _tree(path, root)
    chains = _chains(order, parent)
    depth = {name: i for i, name in enumerate(order)}
    groups = _distal_groups(order, chains, children)
    candidates = [_foot_of(group, links, depth) for _, group in groups]
    if feet is not None:
        feet = [feet] if isinstance(feet, str) else list(feet)
        movable = [n for n in order if chains[n]]
        bad = [f for f in feet if f not in links or not chains[f]]
        if bad or len(set(feet)) != len(feet):
            raise URDFError(path, f"feet {bad or feet} are not distinct links below an actuated joint; "
                                  f"candidates: {candidates or movable[:40]}")
        chosen = [chains[f] for f in feet]
    else:
        # Feet touch something (when any candidate does) and are the lowest points at the zero
        # pose: this keeps the hands and head of a humanoid out.
        touching = [c for c in candidates if _contact_rank(links[c]) > 0] or candidates
        heights = {c: _zero_pose_height(c, links, parent, order[0]) for c in touching}
        if heights:
            top, bottom = _zero_pose_height(order[0], links, parent, order[0]), min(heights.values())
            reach = max(top - bottom, 0.0)
        feet = [c for c in touching if heights[c] <= bottom + LOWEST * reach]
        chosen = [chains[f] for f in feet]
    if not feet:
        below = [n for n in order if chains[n]][:40]
        raise URDFError(path, "no legs (no chain of actuated joints from the base to a foot)"
                              + (f"; name the feet among {below}" if below else ""))
    # A leg is the part of its chain that no other foot uses: a spine shared by legs is locked.
    counts: dict[int, int] = {}
    for chain in chosen:
        for j in chain:
            counts[id(j)] = counts.get(id(j), 0) + 1
    legs = [tuple(j for j in chain if counts[id(j)] == 1) for chain in chosen]
    for foot, leg in zip(feet, legs):
        if not leg:
            raise URDFError(path, f"foot '{foot}' has no actuated joint of its own; candidates: {candidates}")
        for j in leg:
            if j.get("type") not in LEG_JOINTS:
                raise URDFError(path, f"joint '{j.get('name')}' of the leg to '{foot}' has type "
                                      f"'{j.get('type')}'; a leg joint is revolute, continuous or prismatic")
    given_effort = _set_effort(path, legs, effort)
    given, _ = _set_limits(path, legs, joint_limits)
    # Pinocchio gets the tree the screen checked, not the file: one reading of every name and
    # number (expat folds a tab or newline in an attribute into a space, tinyxml2 keeps it).
    xml = ET.tostring(root, encoding="unicode")
    model = _build(path, xml)
    names = [j.get("name") for leg in legs for j in leg]

    # Reference joint angles of the full model: the SRDF's standing, else the neutral pose.
    srdf_path = None if srdf is False else Path(srdf) if srdf is not None else _beside(path)
    q_full, stance_name = (_srdf_stance(path, srdf_path, model) if srdf_path is not None else (None, None))
    source = f"SRDF {srdf_path.name} '{stance_name}'" if stance_name else None
    reference = q_full if q_full is not None else pin.neutral(model)
    locked = [j.id for j in model.joints[1:] if model.names[j.id] not in names and j.nv > 0
              and model.names[j.id] != "root_joint"]
    locked_names = tuple(model.names[i] for i in locked)
    full_model = model
    if locked:
        model = pin.buildReducedModel(model, locked, reference)
    child = {j.get("name"): _link(j, "child") for j in root.findall("joint")} | {"root_joint": order[0]}
    problems = body_problems(model, [child.get(n, n) for n in model.names])
    if problems:
        raise URDFError(path, problems)
    ids = [model.getJointId(n) for n in names]
    joints = [model.joints[i] for i in ids]
    q_index = np.array([j.idx_q for j in joints])
    lower = np.array([model.lowerPositionLimit[j.idx_q] for j in joints])
    upper = np.array([model.upperPositionLimit[j.idx_q] for j in joints])

    frames, radii, leg_names = [], [], []
    for leg, foot in zip(legs, feet):
        leg_names.append(_common_prefix(tuple(j.get("name") for j in leg)))
        # Foot: the contact sphere's centre on the foot link, through the fixed joints below the
        # leg's last moving link (composed here so the Mantis's frames stay bit for bit).
        fixed, name = [], foot
        while name != _link(leg[-1], "child"):
            j = parent[name]
            if j.get("type") != "fixed":
                break
            fixed.append(j)
            name = _link(j, "parent")
        placement = _fixed_placement(reversed(fixed))
        sphere = _sphere(links[foot])
        offset, radius = (placement * pin.SE3(np.eye(3), sphere[0]), sphere[1]) if sphere else (placement, 0.0)
        frames.append(model.addFrame(pin.Frame(f"{leg_names[-1]}_contact", model.getJointId(leg[-1].get("name")),
                                               offset, pin.FrameType.OP_FRAME)))
        radii.append(radius)

    robot = Robot(
        path=path, name=root.get("name", path.stem), model=model,
        joint_names=tuple(names), legs=tuple(tuple(j.get("name") for j in leg) for leg in legs),
        leg_names=tuple(leg_names), lower=lower, upper=upper,
        effort=np.array([model.effortLimit[j.idx_v] for j in joints]),
        velocity=np.array([model.velocityLimit[j.idx_v] for j in joints]),
        mass=float(sum(inertia.mass for inertia in model.inertias)),
        q_index=q_index, v_index=np.array([j.idx_v for j in joints]),
        foot_frames=tuple(frames), foot_radius=np.array(radii), feet=tuple(feet),
        given_limits=given, locked=locked_names, given_effort=given_effort, notes=tuple(notes))
    if source is not None:
        angles = np.clip([q_full[full_model.joints[full_model.getJointId(n)].idx_q] for n in names], lower, upper)
    elif stance is not None:
        angles, source = _user_stance(path, names, stance, lower, upper), "given by the user"
    else:
        angles, source = computed_stance(robot, stance_height)
    object.__setattr__(robot, "stance", np.asarray(angles, dtype=float))
    object.__setattr__(robot, "stance_source", source)
    return robot


def _missing_collision_meshes(path: Path, root: ET.Element) -> list[str]:
    """One note naming every collision mesh whose file is not found (the contact leaves it out)."""
    missing = [f"link '{link.get('name')}' {mesh.get('filename')!r}" for link in root.findall("link")
               for mesh in link.findall("collision/geometry/mesh") if mesh_file(mesh.get("filename", ""), path) is None]
    if not missing:
        return []
    return [f"{len(missing)} collision mesh(es) not found, so left out of the ground contact: {', '.join(missing)}"]


def _user_stance(path, names, stance, lower, upper) -> np.ndarray:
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


def _common_prefix(names: tuple[str, ...]) -> str:
    prefix = names[0]
    for n in names[1:]:
        while not n.startswith(prefix):
            prefix = prefix[:-1]
    return prefix.rstrip("_-") or names[0]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dynamics.robot",
                                description="Print what is read from a legged robot's URDF.")
    p.add_argument("urdf", type=Path, nargs="?", help="a legged robot's URDF (default: the Mantis, urdf/mantis.urdf)")
    p.add_argument("--srdf", type=Path, help="SRDF with a 'standing' group_state (default: one beside the URDF)")
    p.add_argument("--feet", help="comma-separated link names of the feet, when the heuristic cannot tell")
    p.add_argument("--joint-limits", help="R (rad) or a TOML file: limits for joints that have none")
    p.add_argument("--effort", help="N or a TOML file: the effort of leg joints that have none")
    args = p.parse_args(argv)
    try:
        robot = load_robot(args.urdf or MANTIS_URDF, srdf=args.srdf, feet=parse_feet(args.feet),
                           joint_limits=parse_joint_limits(args.joint_limits), effort=parse_effort(args.effort))
    except (URDFError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    warn(robot)
    try:
        print(robot.summary())
    except BrokenPipeError:   # piped into head: fine
        sys.stderr.close()
    return 0


def warn(robot: Robot, file=None) -> None:
    """The robot's notes (what of its file is left out), one line each on stderr: the command
    lines that load a robot say them once."""
    for note in robot.notes:
        print(f"warning: {robot.path}: {note}", file=file or sys.stderr)


def parse_feet(text: str | None):
    """The --feet option: 'a,b,c' -> ['a', 'b', 'c']; ValueError for an empty name (',,,')."""
    if not text:
        return None
    names = [t.strip() for t in text.split(",")]
    if not all(names):
        raise ValueError(f"feet {text!r}: give link names separated by commas, none of them empty")
    return names


def parse_effort(text: str | None):
    """The --effort option: a number (N m or N) or a TOML file's path."""
    return parse_joint_limits(text)


def parse_joint_limits(text: str | None):
    """The --joint-limits option: a number (rad) or a TOML file's path."""
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        return Path(text)


if __name__ == "__main__":
    from dynamics.robot import main as package_main   # the package's copy, not this __main__ one
    raise SystemExit(package_main())
