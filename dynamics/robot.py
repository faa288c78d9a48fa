"""The robot description: any legged URDF read with Pinocchio, on a free-flying base.

A `Robot` never changes after loading (like a `pinocchio.Model`); simulators keep their own
state. Legs are found from the kinematic tree: a leg is a chain of revolute joints from the
base to a leaf link, and its foot is the chain's collision sphere or, failing that, the origin
of the deepest link of the chain.
"""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

MANTIS_URDF = Path(__file__).resolve().parent.parent / "urdf" / "mantis.urdf"

# Any DTD declaration can pull in external files or expand without bound; URDFs never need one.
_DOCTYPE = re.compile(rb"<!DOCTYPE|<!ENTITY", re.IGNORECASE)


class URDFError(ValueError):
    """A URDF that cannot describe a legged robot; the message names the file and the problem."""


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
            raise ValueError(f"{self.path}: legs have different joint counts {sorted(sizes)}")
        return sizes.pop()

    def middle_configuration(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)


def _read_xml(path: Path) -> tuple[bytes, ET.Element]:
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    raw = path.read_bytes()
    if _DOCTYPE.search(raw):
        raise URDFError(f"{path}: declares a DOCTYPE or XML entities, which are not resolved "
                        "(a URDF needs none); remove the declaration")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as err:
        raise URDFError(f"{path}: not well-formed XML ({err})") from None
    if root.tag != "robot":
        raise URDFError(f"{path}: root element is <{root.tag}>, expected <robot>")
    return raw, root


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(t) for t in (text or default).split()])


def _collision_sphere(link: ET.Element) -> tuple[np.ndarray, float] | None:
    for collision in link.findall("collision"):
        sphere = collision.find("geometry/sphere")
        if sphere is not None:
            origin = collision.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0")
            return xyz, float(sphere.get("radius"))
    return None


def _find_legs(path: Path, root: ET.Element):
    """Chains of revolute joints from the root link to leaves, in document order."""
    joints = root.findall("joint")
    children: dict[str, list[ET.Element]] = {}
    child_links = set()
    for j in joints:
        parent, child = j.find("parent").get("link"), j.find("child").get("link")
        children.setdefault(parent, []).append(j)
        child_links.add(child)
    links = {l.get("name"): l for l in root.findall("link")}
    roots = [name for name in links if name not in child_links]
    if len(roots) != 1:
        raise URDFError(f"{path}: expected one root link, found {roots}")
    legs = []

    def walk(link_name: str, chain: list[ET.Element], fixed_tail: list[ET.Element]):
        kids = children.get(link_name, [])
        if not kids:
            if chain:
                legs.append((chain, fixed_tail, link_name))
            return
        for j in kids:
            kind = j.get("type")
            child = j.find("child").get("link")
            if kind in ("revolute", "continuous"):
                if kind == "continuous" or j.find("limit") is None or j.find("limit").get("lower") is None:
                    raise URDFError(f"{path}: joint '{j.get('name')}' has no position limits")
                walk(child, chain + [j], [])
            elif kind == "fixed":
                walk(child, chain, fixed_tail + [j] if chain else [])
            else:
                raise URDFError(f"{path}: joint '{j.get('name')}' has unsupported type '{kind}'")

    walk(roots[0], [], [])
    if not legs:
        raise URDFError(f"{path}: no legs (no chain of revolute joints from the base to a foot)")
    return legs, links


def load_robot(path: str | Path = MANTIS_URDF) -> Robot:
    """Read a legged URDF; meshes are not needed (only inertias, joints and foot spheres)."""
    path = Path(path)
    raw, root = _read_xml(path)
    chains, links = _find_legs(path, root)
    try:
        model = pin.buildModelFromXML(raw.decode(), pin.JointModelFreeFlyer())
    except Exception as err:  # pinocchio raises plain RuntimeError/ValueError
        raise URDFError(f"{path}: Pinocchio cannot build a model ({err})") from None

    names, legs, leg_names, frames, radii = [], [], [], [], []
    for chain, fixed_tail, leaf in chains:
        leg = tuple(j.get("name") for j in chain)
        legs.append(leg)
        names.extend(leg)
        leg_names.append(_common_prefix(leg))
        last_joint = model.getJointId(leg[-1])
        # Foot: a collision sphere on the last moving link or a fixed link below it.
        offset, radius = pin.SE3.Identity(), 0.0
        placement = pin.SE3.Identity()
        candidates = [(chain[-1].find("child").get("link"), pin.SE3.Identity())]
        for j in fixed_tail:
            origin = j.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0")
            rpy = _floats(origin.get("rpy") if origin is not None else None, "0 0 0")
            placement = placement * pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
            candidates.append((j.find("child").get("link"), placement))
        offset = placement  # default: origin of the deepest link
        for link_name, link_placement in candidates:
            sphere = _collision_sphere(links[link_name])
            if sphere is not None:
                offset = link_placement * pin.SE3(np.eye(3), sphere[0])
                radius = sphere[1]
        frames.append(model.addFrame(pin.Frame(f"{leg_names[-1]}_contact", last_joint, offset,
                                               pin.FrameType.OP_FRAME)))
        radii.append(radius)

    ids = [model.getJointId(n) for n in names]
    joints = [model.joints[i] for i in ids]
    lower = np.array([model.lowerPositionLimit[j.idx_q] for j in joints])
    upper = np.array([model.upperPositionLimit[j.idx_q] for j in joints])
    if np.any(lower >= upper):
        bad = [n for n, lo, hi in zip(names, lower, upper) if lo >= hi]
        raise URDFError(f"{path}: joints {bad} have lower limit >= upper limit")
    return Robot(
        path=path, name=root.get("name", path.stem), model=model,
        joint_names=tuple(names), legs=tuple(legs), leg_names=tuple(leg_names),
        lower=lower, upper=upper,
        effort=np.array([model.effortLimit[j.idx_v] for j in joints]),
        velocity=np.array([model.velocityLimit[j.idx_v] for j in joints]),
        mass=float(sum(inertia.mass for inertia in model.inertias)),
        q_index=np.array([j.idx_q for j in joints]), v_index=np.array([j.idx_v for j in joints]),
        foot_frames=tuple(frames), foot_radius=np.array(radii),
    )


def _common_prefix(names: tuple[str, ...]) -> str:
    prefix = names[0]
    for n in names[1:]:
        while not n.startswith(prefix):
            prefix = prefix[:-1]
    return prefix.rstrip("_-") or names[0]
