"""The robot description: any legged URDF read with Pinocchio, on a free-flying base.

A `Robot` never changes after loading (like a `pinocchio.Model`); simulators keep their own
state. Loading goes in stages: the file is parsed and screened (dynamics.urdf), its legs found
in the kinematic tree (dynamics.legs), their limits and efforts completed (dynamics.limits),
the model built and checked, and the home stance chosen (dynamics.stance). Actuated joints
outside every leg (arms, a head, a spine) are locked at the stance.

Run ``python -m dynamics.robot URDF`` to see what is read from a description.
"""
from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .collision import mesh_file
from .legs import Legs, Tree, chain_start, child_link, find_legs, foot_point, leg_names, read_tree
from .limits import parse_effort, parse_joint_limits, set_effort, set_limits
from .stance import computed_stance, margins, srdf_beside, srdf_stance, stance_warnings, user_stance
from .urdf import URDFError, body_problems, captured_stderr, check_urdf, drop_bad_visuals, read_urdf, robot_file

__all__ = ["MANTIS_URDF", "Robot", "load_robot", "main", "parse_effort", "parse_feet", "parse_joint_limits", "warn"]

# The Mantis lives in the repository's urdf/; a wheel carries it beside this package
# (CMakeLists.txt installs it there), so that a non-editable install finds it too.
_IN_REPOSITORY = Path(__file__).resolve().parent.parent / "urdf" / "mantis.urdf"
MANTIS_URDF = _IN_REPOSITORY if _IN_REPOSITORY.exists() else Path(__file__).resolve().parent / "urdf" / "mantis.urdf"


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
    leg_starts: tuple[str, ...] = ()    # per leg, where its chain starts (legs.chain_start)
    leg_naming: str = ""                # the rule that named the legs
    warnings: tuple[str, ...] = ()      # values a person would question (stance.stance_warnings)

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
        """What was read and decided, and why: legs, where each chain starts, joint ranges,
        the stance with its source and margins, and the warnings."""
        margin = margins(self)
        lines = [f"robot {self.name} ({self.path})",
                 f"  mass {self.mass:.3f} kg, {self.n_legs} legs, {self.n_joints} joints",
                 f"  stance: {self.stance_source}; nearest a limit: {margin.min():.0%} of a range",
                 f"  legs named after {self.leg_naming}" if self.leg_naming else ""]
        for k, (leg, name, foot, radius) in enumerate(zip(self.legs, self.leg_names, self.feet, self.foot_radius)):
            shape = f"sphere r = {radius:g} m" if radius > 0 else "point"
            lines.append(f"  leg {name}: foot on link {foot} ({shape})")
            if k < len(self.leg_starts):
                lines.append(f"    chain starts {self.leg_starts[k]}")
            for joint in leg:
                i = self.joint_names.index(joint)
                lines.append(f"    {joint:24s} [{self.lower[i]:+.4f}, {self.upper[i]:+.4f}] rad  "
                             f"effort {self.effort[i]:g}  stance {self.stance[i]:+.4f}  margin {margin[i]:.0%}")
        for joint, where in self.given_limits:
            lines.append(f"  limits of {joint} given by {where}")
        for joint, where in self.given_effort:
            lines.append(f"  effort of {joint} given by {where}")
        if self.locked:
            lines.append(f"  locked at the stance: {', '.join(self.locked)}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(line for line in lines if line)


def load_robot(path: str | Path = MANTIS_URDF, *, feet=None, srdf=None, stance=None,
               joint_limits=None, stance_height: float | None = None, effort=None) -> Robot:
    """Read a legged URDF (a path, or package://NAME/PATH: dynamics.urdf.robot_file); meshes are
    not needed (only inertias, joints and foot spheres).

    feet: link names of the feet when the heuristic cannot tell (the error lists candidates).
    srdf: an SRDF whose 'standing' group_state is the stance (default: one found beside the URDF;
        False: none).
    stance: joint angles (in joint order, or {joint: angle}) when there is no SRDF stance.
    joint_limits: for joints without limits: R (every one gets [-R, R] rad) or a TOML file.
    stance_height: foot depth below the hips for a computed stance (default: 0.75, 0.6 or 0.45 of
        the shortest leg's reach, the first that stands; stance.computed_stance).
    effort: for leg joints without an effort: N (N m or N) or a TOML file (limits.EFFORT_HELP).

    What is left out of the file is in `notes`: <visual> elements with bad numbers (only drawn)
    and collision meshes that cannot be found (no ground contact there).
    """
    path = robot_file(path)
    root, notes = _parse(path)
    tree = read_tree(path, root)
    legs = find_legs(path, tree, feet)
    given_effort = set_effort(path, legs.joints, effort)
    given, _ = set_limits(path, legs.joints, joint_limits)
    # Pinocchio gets the tree the screen checked, not the file: one reading of every name and
    # number (expat folds a tab or newline in an attribute into a space, tinyxml2 keeps it).
    full_model = _build(path, ET.tostring(root, encoding="unicode"))
    # Reference joint angles of the full model: the SRDF's standing, else the neutral pose.
    srdf_path = None if srdf is False else Path(srdf) if srdf is not None else srdf_beside(path)
    q_full, stance_name = srdf_stance(path, srdf_path, full_model) if srdf_path is not None else (None, None)
    model, locked = _reduced(full_model, legs.names, q_full)
    _check_bodies(path, root, tree, model)
    robot = _robot(path, root, tree, legs, model, notes=tuple(notes), given_limits=given,
                   locked=locked, given_effort=given_effort)
    names, lower, upper = robot.joint_names, robot.lower, robot.upper
    if stance_name:
        angles = np.clip([q_full[full_model.joints[full_model.getJointId(n)].idx_q] for n in names], lower, upper)
        source = f"SRDF {srdf_path.name} '{stance_name}'"
    elif stance is not None:
        angles, source = user_stance(path, names, stance, lower, upper), "given by the user"
    else:
        angles, source = computed_stance(robot, stance_height)
    object.__setattr__(robot, "stance", np.asarray(angles, dtype=float))
    object.__setattr__(robot, "stance_source", source)
    object.__setattr__(robot, "warnings", tuple(stance_warnings(robot)))
    return robot


def _parse(path: Path) -> tuple[ET.Element, list[str]]:
    """The screened XML tree and the notes on what of it is left out."""
    root = read_urdf(path)
    notes = drop_bad_visuals(root)
    check_urdf(path, root)
    return root, notes + _missing_collision_meshes(path, root)


def _reduced(model: pin.Model, leg_joints: list[str], q_full) -> tuple[pin.Model, tuple[str, ...]]:
    """The model with every actuated joint outside the legs locked at the reference angles
    (the SRDF's, else the neutral pose), and the names of those joints."""
    reference = q_full if q_full is not None else pin.neutral(model)
    locked = [j.id for j in model.joints[1:] if model.names[j.id] not in leg_joints and j.nv > 0
              and model.names[j.id] != "root_joint"]
    names = tuple(model.names[i] for i in locked)
    if not locked:
        return model, names
    # buildReducedModel finds frames by name alone, and a link named as a joint matches two:
    # such links' frames are renamed for the reduction and given their names back after it.
    clashing = {f.name for f in model.frames if f.type == pin.FrameType.BODY} & set(model.names)
    model = _renamed_bodies(model.copy(), {n: f"{n} (link)" for n in clashing})
    reduced = pin.buildReducedModel(model, locked, reference)
    return _renamed_bodies(reduced, {f"{n} (link)": n for n in clashing}), names


def _renamed_bodies(model: pin.Model, names: dict[str, str]) -> pin.Model:
    for i, frame in enumerate(model.frames):
        if frame.type == pin.FrameType.BODY and frame.name in names:
            frame.name = names[frame.name]
            model.frames[i] = frame
    return model


def _check_bodies(path: Path, root: ET.Element, tree: Tree, model: pin.Model) -> None:
    """The rigid bodies Pinocchio simulates have a possible mass and inertia (urdf.body_problems)."""
    child = {j.get("name"): child_link(j) for j in root.findall("joint")} | {"root_joint": tree.root}
    problems = body_problems(model, [child.get(n, n) for n in model.names])
    if problems:
        raise URDFError(path, problems)


def _robot(path: Path, root: ET.Element, tree: Tree, legs: Legs, model: pin.Model, **fields) -> Robot:
    """The Robot of the built model, with a contact frame added at each foot (no stance yet)."""
    names = legs.names
    joints = [model.joints[model.getJointId(n)] for n in names]
    frames, radii = [], []
    named, naming = leg_names(legs)
    for leg, foot, name in zip(legs.joints, legs.feet, named):
        offset, radius = foot_point(tree, leg, foot)
        frames.append(model.addFrame(pin.Frame(f"{name}_contact", model.getJointId(leg[-1].get("name")),
                                               offset, pin.FrameType.OP_FRAME)))
        radii.append(radius)
    return Robot(
        path=path, name=root.get("name", path.stem), model=model,
        joint_names=tuple(names), legs=tuple(tuple(j.get("name") for j in leg) for leg in legs.joints),
        leg_names=tuple(named),
        lower=np.array([model.lowerPositionLimit[j.idx_q] for j in joints]),
        upper=np.array([model.upperPositionLimit[j.idx_q] for j in joints]),
        effort=np.array([model.effortLimit[j.idx_v] for j in joints]),
        velocity=np.array([model.velocityLimit[j.idx_v] for j in joints]),
        mass=float(sum(inertia.mass for inertia in model.inertias)),
        q_index=np.array([j.idx_q for j in joints]), v_index=np.array([j.idx_v for j in joints]),
        foot_frames=tuple(frames), foot_radius=np.array(radii), feet=legs.feet,
        leg_starts=tuple(chain_start(tree, leg) for leg in legs.joints), leg_naming=naming, **fields)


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


def _missing_collision_meshes(path: Path, root: ET.Element) -> list[str]:
    """One note naming every collision mesh whose file is not found (the contact leaves it out)."""
    missing = [f"link '{link.get('name')}' {mesh.get('filename')!r}" for link in root.findall("link")
               for mesh in link.findall("collision/geometry/mesh") if mesh_file(mesh.get("filename", ""), path) is None]
    if not missing:
        return []
    return [f"{len(missing)} collision mesh(es) not found, so left out of the ground contact: {', '.join(missing)}"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m dynamics.robot",
                                description="Print what is read from a legged robot's URDF and what was decided, and why.")
    p.add_argument("urdf", type=Path, nargs="?", help="a legged robot's URDF (default: the Mantis, urdf/mantis.urdf)")
    p.add_argument("--srdf", type=Path, help="SRDF with a 'standing' group_state (default: one beside the URDF)")
    p.add_argument("--feet", help="comma-separated link names of the feet, when the heuristic cannot tell")
    p.add_argument("--joint-limits", help="R (rad) or a TOML file: limits for joints that have none")
    p.add_argument("--effort", help="N or a TOML file: the effort of leg joints that have none")
    p.add_argument("--hold", type=float, metavar="S", help="hold the stance S seconds in the simulator and say how the base moved")
    p.add_argument("--png", type=Path, metavar="FILE", help="draw the stance from the side and from above into FILE")
    args = p.parse_args(argv)
    try:
        if args.hold is not None and not (np.isfinite(args.hold) and 0 < args.hold <= 60):
            raise ValueError(f"--hold {args.hold!r}: give a number of seconds in (0, 60]")
        if args.png is not None and not args.png.parent.is_dir():
            raise FileNotFoundError(f"--png {args.png}: folder {args.png.parent} not found")
        robot = load_robot(args.urdf or MANTIS_URDF, srdf=args.srdf, feet=parse_feet(args.feet),
                           joint_limits=parse_joint_limits(args.joint_limits), effort=parse_effort(args.effort))
    except (URDFError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    warn(robot, questions=False)   # the summary says them
    try:
        print(robot.summary())
        if args.hold is not None or args.png is not None:
            from .stance_view import draw, hold   # the simulator, only when asked for
            if args.hold is not None:
                sink, share, tilt = hold(robot, args.hold)
                print(f"  held in its stance for {args.hold:g} s (native simulator): the base sinks {1000 * sink:.1f} mm "
                      f"({share:.1%} of the centre of mass's height) and tilts {tilt:.2f} deg")
            if args.png is not None:
                draw(robot, args.png)
                print(f"  stance drawn in {args.png}")
    except BrokenPipeError:   # piped into head: fine
        sys.stderr.close()
    return 0


def warn(robot: Robot, file=None, questions: bool = True) -> None:
    """The robot's notes (what of its file is left out) and, with questions, its values a person
    would question (stance.stance_warnings), one line each on stderr: the command lines that
    load a robot say them once."""
    for note in (*robot.notes, *(robot.warnings if questions else ())):
        print(f"warning: {robot.path}: {note}", file=file or sys.stderr)


def parse_feet(text: str | None):
    """The --feet option: 'a,b,c' -> ['a', 'b', 'c']; ValueError for an empty name (',,,')."""
    if not text:
        return None
    names = [t.strip() for t in text.split(",")]
    if not all(names):
        raise ValueError(f"feet {text!r}: give link names separated by commas, none of them empty")
    return names


if __name__ == "__main__":
    from dynamics.robot import main as package_main   # the package's copy, not this __main__ one
    raise SystemExit(package_main())
