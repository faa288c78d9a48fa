"""Legs from a URDF's kinematic tree.

A foot is the distal contact geometry of a chain of actuated joints from the base, and a leg is
the part of that chain that only its foot uses. Chains that some longer chain continues (a
rotor, an IMU, a collision sphere on a hip) end in no foot. A chain may start anywhere below the
base: behind fixed links, massless frames or servo bodies on fixed joints.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .urdf import URDFError

LEG_JOINTS = ("revolute", "continuous", "prismatic")
LOWEST = 0.25     # feet lie this fraction of the robot's zero-pose height above the lowest one
TREES_ONLY = ("the project simulates kinematic trees (each link the child of at most one joint, one root); "
              "a closed linkage must be cut to a tree, with its loop's joint left out or replaced by one actuated joint")


@dataclass(frozen=True)
class Tree:
    """The links of a URDF in depth-first order, with their parent joints and children."""

    links: dict[str, ET.Element]
    order: list[str]
    parent: dict[str, ET.Element]
    children: dict[str, list[ET.Element]]
    chains: dict[str, tuple[ET.Element, ...]]   # per link, the movable joints from the root to it

    @property
    def root(self) -> str:
        return self.order[0]


@dataclass(frozen=True)
class Legs:
    feet: tuple[str, ...]                       # the link carrying each foot
    joints: tuple[tuple[ET.Element, ...], ...]  # the leg's actuated joints, root to foot
    candidates: tuple[str, ...]                 # every distal contact link the tree offers

    @property
    def names(self) -> list[str]:
        return [j.get("name") for leg in self.joints for j in leg]


def child_link(joint: ET.Element) -> str:
    return joint.find("child").get("link")   # check_urdf has made sure both ends exist


def parent_link(joint: ET.Element) -> str:
    return joint.find("parent").get("link")


def read_tree(path: Path, root: ET.Element) -> Tree:
    """Links in depth-first order (children in document order) with their parent joints;
    iterative, so any depth is fine."""
    links = {link.get("name"): link for link in root.findall("link")}
    children: dict[str, list[ET.Element]] = {}
    parent: dict[str, ET.Element] = {}
    for j in root.findall("joint"):
        child = child_link(j)
        if child in parent:
            raise URDFError(path, f"closed linkage: link '{child}' is the child of joints "
                                  f"'{parent[child].get('name')}' and '{j.get('name')}'; {TREES_ONLY}")
        parent[child] = j
        children.setdefault(parent_link(j), []).append(j)
    roots = [name for name in links if name not in parent]
    if not roots:
        raise URDFError(path, f"closed linkage: every link is some joint's child; {TREES_ONLY}")
    if len(roots) != 1:
        raise URDFError(path, f"expected one root link, found {roots}")
    order, stack = [], [roots[0]]
    while stack:
        name = stack.pop()
        order.append(name)
        stack.extend(child_link(j) for j in reversed(children.get(name, [])))
    if len(order) != len(links):
        loose = sorted(set(links) - set(order))[:5]
        raise URDFError(path, f"links {loose} are not connected to the root link '{roots[0]}' (a loop)")
    return Tree(links, order, parent, children, _chains(order, parent))


def _chains(order, parent) -> dict[str, tuple[ET.Element, ...]]:
    chains = {order[0]: ()}
    for name in order[1:]:
        j = parent[name]
        up = chains[parent_link(j)]
        chains[name] = up + (j,) if j.get("type") != "fixed" else up
    return chains


def sphere(link: ET.Element):
    """(centre, radius) of the link's first collision sphere, or None."""
    for collision in link.findall("collision"):
        shape = collision.find("geometry/sphere")
        if shape is not None:
            origin = collision.find("origin")
            xyz = origin.get("xyz") if origin is not None else None
            return np.array([float(t) for t in (xyz or "0 0 0").split()]), float(shape.get("radius"))
    return None


def _contact_rank(link: ET.Element) -> int:
    return 2 if sphere(link) is not None else 1 if link.find("collision") is not None else 0


def _distal_groups(tree: Tree):
    """Maximal chains (no other chain continues them) and the links rigidly after each."""
    chains, groups = tree.chains, {}
    for name in tree.order:
        if chains[name]:
            groups.setdefault(tuple(id(j) for j in chains[name]), []).append(name)
    leaves = [name for name in tree.order if not tree.children.get(name)]
    maximal = {}
    for name in leaves:
        chain = chains[name]
        if chain and not any(len(chains[o]) > len(chain) and chains[o][:len(chain)] == chain
                             for o in leaves):
            maximal.setdefault(tuple(id(j) for j in chain), chain)
    return [(chain, groups[key]) for key, chain in maximal.items()]


def _zero_pose_height(name: str, tree: Tree) -> float:
    """Height of a link's contact point below the root link with every joint at zero."""
    path = []
    while name != tree.root:
        path.append(tree.parent[name])
        name = parent_link(tree.parent[name])
    point = sphere(tree.links[child_link(path[0])]) if path else None
    placement = fixed_placement(reversed(path))
    return float((placement * pin.SE3(np.eye(3), point[0] if point else np.zeros(3))).translation[2])


def fixed_placement(path_joints) -> pin.SE3:
    """The product of the joints' <origin> placements, in the order given (joints at zero)."""
    placement = pin.SE3.Identity()
    for j in path_joints:
        origin = j.find("origin")
        xyz = origin.get("xyz") if origin is not None else None
        rpy = origin.get("rpy") if origin is not None else None
        xyz = np.array([float(t) for t in (xyz or "0 0 0").split()])
        rpy = np.array([float(t) for t in (rpy or "0 0 0").split()])
        placement = placement * pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
    return placement


def find_legs(path: Path, tree: Tree, feet=None) -> Legs:
    """The feet (named, else found) and the actuated joints of each leg."""
    depth = {name: i for i, name in enumerate(tree.order)}
    # each maximal chain's foot: its link with the best contact geometry (sphere > any collision
    # > none), the deepest of those
    candidates = [max(group, key=lambda n: (_contact_rank(tree.links[n]), depth[n]))
                  for _, group in _distal_groups(tree)]
    chains = tree.chains
    if feet is not None:
        feet = [feet] if isinstance(feet, str) else list(feet)
        movable = [n for n in tree.order if chains[n]]
        bad = [f for f in feet if f not in tree.links or not chains[f]]
        if bad or len(set(feet)) != len(feet):
            raise URDFError(path, f"feet {bad or feet} are not distinct links below an actuated joint; "
                                  f"candidates: {candidates or movable[:40]}")
    else:
        feet = _lowest_feet(tree, candidates)
    if not feet:
        below = [n for n in tree.order if chains[n]][:40]
        raise URDFError(path, "no legs (no chain of actuated joints from the base to a foot)"
                              + (f"; name the feet among {below}" if below else ""))
    chosen = [chains[f] for f in feet]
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
    return Legs(tuple(feet), tuple(legs), tuple(candidates))


def _lowest_feet(tree: Tree, candidates: list[str]) -> list[str]:
    """Feet touch something (when any candidate does) and are the lowest points at the zero
    pose: this keeps the hands and head of a humanoid out. A chain congruent to a foot's (the
    same joint count and segment lengths: a mirror image, or a leg built turned over, whose
    foot points up at the zero pose) ends in a foot too."""
    touching = [c for c in candidates if _contact_rank(tree.links[c]) > 0] or candidates
    heights = {c: _zero_pose_height(c, tree) for c in touching}
    if not heights:
        return []
    top, bottom = _zero_pose_height(tree.root, tree), min(heights.values())
    reach = max(top - bottom, 0.0)
    lowest = [c for c in touching if heights[c] <= bottom + LOWEST * reach]
    poses = _zero_poses(tree)
    shapes = [_segments(tree, poses, c) for c in lowest]
    return [c for c in touching if c in lowest or any(_congruent(_segments(tree, poses, c), s) for s in shapes)]


def _zero_poses(tree: Tree) -> dict[str, pin.SE3]:
    """Each link's placement in the root link's frame with every joint at zero."""
    poses = {tree.root: pin.SE3.Identity()}
    for name in tree.order[1:]:
        j = tree.parent[name]
        poses[name] = poses[parent_link(j)] * fixed_placement([j])
    return poses


def _segments(tree: Tree, poses, foot: str) -> np.ndarray:
    """Distances from joint to joint to the foot's contact point along the foot's chain."""
    ball = sphere(tree.links[foot])
    points = [poses[child_link(j)].translation for j in tree.chains[foot]]
    points.append((poses[foot] * pin.SE3(np.eye(3), ball[0] if ball else np.zeros(3))).translation)
    return np.linalg.norm(np.diff(points, axis=0), axis=1)


def _congruent(a: np.ndarray, b: np.ndarray) -> bool:
    return len(a) == len(b) and bool(np.allclose(a, b, rtol=1e-3, atol=1e-6))


def chain_start(tree: Tree, leg: tuple[ET.Element, ...]) -> str:
    """Where the leg's chain starts: the link its first joint hangs from, and the fixed joints
    between that link and the root (or the actuated joint above it)."""
    start = parent_link(leg[0])
    fixed, name = [], start
    while name != tree.root and tree.parent[name].get("type") == "fixed":
        fixed.append(tree.parent[name])
        name = parent_link(tree.parent[name])
    if not fixed:
        return f"on link '{start}'" + (" (the root)" if start == tree.root else f" (below joint '{tree.parent[start].get('name')}')")
    massless = [child_link(j) for j in fixed if tree.links[child_link(j)].find("inertial") is None]
    behind = ", ".join(f"'{j.get('name')}'" for j in reversed(fixed))
    return (f"on link '{start}', behind fixed joint{'s' if len(fixed) > 1 else ''} {behind} from link '{name}'"
            + (f" (massless: {', '.join(massless)})" if massless else ""))


def leg_names(legs: Legs) -> tuple[list[str], str]:
    """Each leg's name and the rule that gave it: the common prefix of its joints' names (the
    first joint's name where they share none) when those are unique, else its foot link's name."""
    prefixes = [_common_prefix(tuple(j.get("name") for j in leg)) for leg in legs.joints]
    if len(set(prefixes)) == len(prefixes):
        return prefixes, "the common prefix of its joints' names, else its first joint's"
    return list(legs.feet), f"its foot link (its joints' common prefixes {sorted(set(prefixes))} are not unique)"


def _common_prefix(names: tuple[str, ...]) -> str:
    prefix = names[0]
    for n in names[1:]:
        while not n.startswith(prefix):
            prefix = prefix[:-1]
    return prefix.rstrip("_-") or names[0]


def foot_point(tree: Tree, leg: tuple[ET.Element, ...], foot: str):
    """(placement in the leg's last joint frame, radius) of the foot's contact point: the
    contact sphere's centre on the foot link, through the fixed joints below the leg's last
    moving link (composed here so the Mantis's frames stay bit for bit); radius 0 for a point."""
    fixed, name = [], foot
    while name != child_link(leg[-1]):
        j = tree.parent[name]
        if j.get("type") != "fixed":
            break
        fixed.append(j)
        name = parent_link(j)
    placement = fixed_placement(reversed(fixed))
    ball = sphere(tree.links[foot])
    return (placement * pin.SE3(np.eye(3), ball[0]), ball[1]) if ball else (placement, 0.0)
