"""Contact geometry of a robot from its URDF collision elements, as spheres in link frames.

Each collision shape becomes contact primitives a ground contact can test: spheres
(centre, radius), with points as spheres of radius 0.

- sphere: itself;
- box: its 8 corners (the lowest point of a box over a plane is always a corner);
- capsule (a common URDF extension, axis along z): the spheres at its two ends (a capsule is
  their convex hull, so its lowest point is the lowest of theirs);
- cylinder (axis along z): `rim_points` points on each of its two rim circles; the lowest
  point lies on a rim, and the points miss it by at most radius (1 - cos(pi / rim_points));
- mesh (STL, OBJ, ... as trimesh reads them; `scale` applied): the 8 corners of its oriented
  bounding box, an outer bound of the mesh like the box; a mesh file that cannot be found or
  read is ignored and listed in `ignored`.

`CollisionGeometry.world_centres` / `lowest_points` give, for a Pinocchio model's data after
forwardKinematics, where every primitive is and its lowest point, for contact and for checks
that no part of the robot goes below the ground.
"""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .urdf import read_robot_file

RIM_POINTS = 12
_DTD = re.compile(rb"<!DOCTYPE|<!ENTITY", re.IGNORECASE)


class CollisionError(ValueError):
    """A collision element that cannot be read; the message names file, link and attribute."""


def _numbers(element, attribute: str, count: int, where: str, default: str | None = None) -> np.ndarray:
    text = element.get(attribute, default)
    try:
        values = np.array([float(t) for t in (text or "").split()])
    except ValueError:
        values = np.array([])
    if values.size != count or not np.all(np.isfinite(values)):
        raise CollisionError(f"{where}: {attribute}={text!r} is not {count} finite number(s)")
    return values


def _positive(element, attribute: str, count: int, where: str) -> np.ndarray:
    values = _numbers(element, attribute, count, where)
    if np.any(values <= 0):
        raise CollisionError(f"{where}: {attribute}={element.get(attribute)!r} must be > 0")
    return values


def _origin(element, where: str) -> pin.SE3:
    origin = element.find("origin")
    if origin is None:
        return pin.SE3.Identity()
    xyz = _numbers(origin, "xyz", 3, f"{where} <origin>", "0 0 0")
    rpy = _numbers(origin, "rpy", 3, f"{where} <origin>", "0 0 0")
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)


def mesh_file(filename: str, urdf: Path) -> Path | None:
    """A mesh's file: package://NAME/rest under the nearest ancestor folder NAME of the URDF,
    file:// paths, or paths relative to the URDF's folder; None for one not found, and for one
    outside that folder (the package's, else the URDF's): a robot file reads no other file, and
    says nothing of whether one exists."""
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        for folder in urdf.resolve().parents:
            if folder.name == package and (folder / rest).is_file():
                return folder / rest if (folder / rest).resolve().is_relative_to(folder) else None
        return None
    path = Path(filename[len("file://"):] if filename.startswith("file://") else filename)
    path = path if path.is_absolute() else urdf.parent / path
    inside = path.resolve().is_relative_to(urdf.resolve().parent)
    return path if inside and path.is_file() else None


def _mesh_corners(shape, urdf: Path, where: str) -> tuple[np.ndarray | None, str]:
    """The 8 corners of a mesh's oriented bounding box, or None and why not."""
    found = mesh_file(shape.get("filename", ""), urdf)
    if found is None:
        return None, ""
    scale = _numbers(shape, "scale", 3, where, "1 1 1")
    try:
        import trimesh
        mesh = trimesh.load(found, force="mesh")
        corners = np.asarray(mesh.bounding_box_oriented.vertices, dtype=float) * scale
    except Exception as err:    # any reader failure: the mesh is left out, with the reason
        return None, f" ({type(err).__name__}: {err})"
    if corners.shape != (8, 3) or not np.all(np.isfinite(corners)):
        return None, " (no bounding box)"
    return corners, ""


def _shape_primitives(shape, where: str, rim_points: int, urdf: Path | None = None):
    """(kind, centres (n, 3), radii (n,)) in the shape's own frame; (None, why) for a mesh
    that cannot be read."""
    if shape.tag == "sphere":
        return "sphere", np.zeros((1, 3)), _positive(shape, "radius", 1, where)
    if shape.tag == "box":
        half = _positive(shape, "size", 3, where) / 2.0
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return "box corner", signs * half, np.zeros(8)
    if shape.tag in ("cylinder", "capsule"):
        radius = _positive(shape, "radius", 1, where)[0]
        half = _positive(shape, "length", 1, where)[0] / 2.0
        if shape.tag == "capsule":
            return "capsule end", np.array([[0.0, 0.0, -half], [0.0, 0.0, half]]), np.full(2, radius)
        angle = 2.0 * np.pi * np.arange(rim_points) / rim_points   # libm's, not numpy's (evolution.trial.controller says why)
        ring = np.stack([radius * np.array([math.cos(a) for a in angle]),
                         radius * np.array([math.sin(a) for a in angle]), np.zeros(rim_points)], axis=1)
        centres = np.concatenate([ring + (0.0, 0.0, -half), ring + (0.0, 0.0, half)])
        return "cylinder rim", centres, np.zeros(2 * rim_points)
    if shape.tag == "mesh":
        corners, why = _mesh_corners(shape, urdf, where) if urdf is not None else (None, "")
        return ("mesh box corner", corners, np.zeros(8)) if corners is not None else (None, why)
    raise CollisionError(f"{where}: geometry <{shape.tag}> is not a sphere, box, cylinder, capsule or mesh")


@dataclass(frozen=True)
class LinkPrimitives:
    """One link's contact primitives in the link frame."""
    link: str
    kinds: tuple[str, ...]
    centres: np.ndarray     # (n, 3)
    radii: np.ndarray       # (n,)


def read_collision(path, rim_points: int = RIM_POINTS) -> tuple[dict[str, LinkPrimitives], tuple[str, ...]]:
    """Per link with collision shapes, its primitives; and a note for every ignored mesh.

    The URDF is parsed as plain XML (a DOCTYPE or entity declaration is refused, not resolved).
    """
    path = Path(path)
    if not isinstance(rim_points, (int, np.integer)) or rim_points < 3:
        raise CollisionError(f"rim_points must be an integer >= 3, got {rim_points!r}")
    raw = read_robot_file(path)
    if _DTD.search(raw):
        raise CollisionError(f"{path}: declares a DOCTYPE or entities, which are not resolved; remove them")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as err:
        raise CollisionError(f"{path}: not well-formed XML ({err})") from None
    links, ignored = {}, []
    for link in root.findall("link"):
        name = link.get("name")
        kinds, centres, radii = [], [], []
        for i, collision in enumerate(link.findall("collision")):
            where = f"{path}: link '{name}' <collision> {i}"
            geometry = collision.find("geometry")
            if geometry is None or len(geometry) == 0:
                raise CollisionError(f"{where}: has no <geometry>")
            shape = geometry[0]
            found = _shape_primitives(shape, f"{where} <{shape.tag}>", rim_points, path)
            if found[0] is None:
                ignored.append(f"link '{name}' <collision> {i}: mesh {shape.get('filename')!r} ignored{found[1]}")
                continue
            kind, c, r = found
            placement = _origin(collision, where)
            kinds += [kind] * len(r)
            centres.append(c @ placement.rotation.T + placement.translation)
            radii.append(r)
        if kinds:
            links[name] = LinkPrimitives(name, tuple(kinds), np.concatenate(centres), np.concatenate(radii))
    return links, tuple(ignored)


class CollisionGeometry:
    """All contact primitives of a robot, attached to the joints of a Pinocchio model."""

    def __init__(self, path, model: pin.Model, rim_points: int = RIM_POINTS):
        self.links, self.ignored = read_collision(path, rim_points)
        joint, centres, names, kinds, radii = [], [], [], [], []
        for name, prims in self.links.items():
            if not model.existFrame(name, pin.BODY):
                raise CollisionError(f"{path}: link '{name}' is not a body of the model")
            frame = model.frames[model.getFrameId(name, pin.BODY)]
            # The link frame relative to its joint (links fixed to a moving link share its joint).
            centres.append(prims.centres @ frame.placement.rotation.T + frame.placement.translation)
            joint += [frame.parentJoint] * len(prims.radii)
            names += [name] * len(prims.radii)
            kinds += list(prims.kinds)
            radii.append(prims.radii)
        self.link_of = tuple(names)            # per primitive
        self.kinds = tuple(kinds)
        self.joint = np.array(joint, dtype=int)
        self.centres_in_joint = np.concatenate(centres) if centres else np.zeros((0, 3))
        self.radii = np.concatenate(radii) if radii else np.zeros(0)

    def __len__(self) -> int:
        return len(self.radii)

    def world_centres(self, data: pin.Data) -> np.ndarray:
        """(n, 3) world centres, from data.oMi (call pin.forwardKinematics first)."""
        rotations = np.array([m.rotation for m in data.oMi])[self.joint]
        origins = np.array([m.translation for m in data.oMi])[self.joint]
        return np.einsum("nij,nj->ni", rotations, self.centres_in_joint) + origins

    def lowest_points(self, data: pin.Data) -> np.ndarray:
        """(n, 3) the lowest point of each primitive (world z up)."""
        return self.world_centres(data) - np.outer(self.radii, (0.0, 0.0, 1.0))

    def lowest(self, data: pin.Data) -> tuple[float, str]:
        """The lowest height any primitive reaches, and the link it belongs to."""
        z = self.lowest_points(data)[:, 2]
        i = int(np.argmin(z))
        return float(z[i]), self.link_of[i]


@dataclass(frozen=True)
class ContactPoints:
    """The spheres the ground acts on, each on a joint of the model: the robot's feet first
    (n_feet of them, in foot order), then, for whole-body contact, every other collision
    primitive of the URDF (a foot's own sphere is not repeated)."""
    joint: np.ndarray       # (P,) Pinocchio joint id carrying each sphere
    offset: np.ndarray      # (P, 3) its centre in that joint's frame
    radius: np.ndarray      # (P,)
    link: tuple[str, ...]   # (P,) the link each came from
    n_feet: int

    def __len__(self) -> int:
        return len(self.radius)


def contact_points(robot, whole_body: bool = True) -> ContactPoints:
    """The feet of `robot` (a dynamics.Robot), then with whole_body its URDF collision primitives."""
    model = robot.model
    frames = [model.frames[f] for f in robot.foot_frames]
    joint = [f.parentJoint for f in frames]
    offset = [np.array(f.placement.translation) for f in frames]
    radius = list(np.asarray(robot.foot_radius, float))
    link = list(robot.feet) if robot.feet else [f.name for f in frames]
    if whole_body:
        geometry = CollisionGeometry(robot.path, model)
        for j, c, r, name in zip(geometry.joint, geometry.centres_in_joint, geometry.radii, geometry.link_of):
            if any(j == jf and abs(r - rf) < 1e-12 and np.allclose(c, of, atol=1e-9)
                   for jf, of, rf in zip(joint[:len(frames)], offset, radius)):
                continue    # the foot's own sphere
            joint.append(int(j)), offset.append(c), radius.append(float(r)), link.append(name)
    return ContactPoints(np.array(joint, dtype=np.int64), np.reshape(offset, (-1, 3)), np.array(radius),
                         tuple(link), len(frames))
