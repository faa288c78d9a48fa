"""Reading a URDF safely and checking its physics before Pinocchio sees it.

Pinocchio (through urdfdom) replaces a number it cannot read with a default, accepts a negative
mass and writes its reasons for refusing a file to stderr. Here every number that reaches the
dynamics is read and checked first, and each problem becomes one message naming the file, the
link or joint, and the attribute.
"""
from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

MAX_BYTES = 16 * 2**20      # far above any real robot description (a few hundred kB at most)
MAX_ELEMENTS = 5000         # links + joints; real legged robots have well under 200
# Beyond these a number is a typo or an attack, and the dynamics would overflow: a mass or length
# of 1e9 (kg, m) is already absurd; limits allow a wide "unlimited" velocity or effort.
LARGEST = 1e9
LARGEST_LIMIT = 1e30
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")

# Any DTD declaration can pull in external files or expand without bound; URDFs never need one.
_DOCTYPE = re.compile(rb"<!DOCTYPE|<!ENTITY", re.IGNORECASE)


class URDFError(ValueError):
    """A URDF that cannot describe a legged robot; the message names the file and the problem."""

    def __init__(self, path, problems):
        self.path = Path(path)
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("; ".join(f"{self.path}: {p}" for p in self.problems))


def read_urdf(path: Path, root_tag: str = "robot") -> ET.Element:
    """The root element of a well-formed URDF (or SRDF) within the size limits; DTDs refused."""
    if not path.is_file():
        raise FileNotFoundError(f"URDF not found: {path}")
    size = path.stat().st_size
    if size > MAX_BYTES:
        raise URDFError(path, f"file is {size} bytes, above the {MAX_BYTES}-byte limit for a URDF")
    raw = path.read_bytes()
    if _DOCTYPE.search(raw):
        raise URDFError(path, "declares a DOCTYPE or XML entities, which are not resolved "
                              "(a URDF needs none); remove the declaration")
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as err:
        raise URDFError(path, f"not well-formed XML ({err})") from None
    if root.tag != root_tag:
        raise URDFError(path, f"root element is <{root.tag}>, expected <{root_tag}>")
    count = len(root.findall("link")) + len(root.findall("joint"))
    if count > MAX_ELEMENTS:
        raise URDFError(path, f"{count} links and joints, above the limit of {MAX_ELEMENTS}")
    return root


def numbers(element: ET.Element | None, attribute: str, count: int, where: str, problems: list,
            default: str | None = None, largest: float = LARGEST) -> np.ndarray | None:
    """`count` finite numbers (|x| <= largest) from an attribute, or None with the problem recorded."""
    text = None if element is None else element.get(attribute)
    if text is None:
        if default is None:
            problems.append(f"{where}: attribute '{attribute}' is missing")
            return None
        text = default
    try:
        values = np.array([float(t) for t in text.split()])
    except ValueError:
        problems.append(f"{where}: {attribute}={text!r} is not {count} number(s)")
        return None
    if values.size != count:
        problems.append(f"{where}: {attribute}={text!r} has {values.size} number(s), expected {count}")
        return None
    if not np.all(np.isfinite(values)):
        problems.append(f"{where}: {attribute}={text!r} is not finite")
        return None
    if np.any(np.abs(values) > largest):
        problems.append(f"{where}: {attribute}={text!r} is out of range (|x| > {largest:g})")
        return None
    return values


def _origin(element: ET.Element, where: str, problems: list) -> None:
    origin = element.find("origin")
    if origin is not None:
        numbers(origin, "xyz", 3, f"{where} <origin>", problems, "0 0 0")
        numbers(origin, "rpy", 3, f"{where} <origin>", problems, "0 0 0")


def _check_inertial(name: str, inertial: ET.Element, problems: list) -> None:
    where = f"link '{name}' <inertial>"
    _origin(inertial, where, problems)
    mass = numbers(inertial.find("mass"), "value", 1, f"{where} <mass>", problems)
    element = inertial.find("inertia")
    values = [numbers(element, k, 1, f"{where} <inertia>", problems, "0") for k in INERTIA]
    if mass is None or any(v is None for v in values):
        return
    xx, xy, xz, yy, yz, zz = (float(v[0]) for v in values)
    principal = np.linalg.eigvalsh(np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]))
    # Per link only what no real description has: a negative mass or a negative moment. Zero
    # and degenerate links (frames, point masses) are common; the rigid bodies they are merged
    # into are checked by check_bodies.
    if mass[0] < 0:
        problems.append(f"{where} <mass>: value={float(mass[0])!r} is negative")
    if principal[0] < -1e-9 * abs(principal).max() - 1e-12:   # rounding in the file is fine
        problems.append(f"{where} <inertia>: not positive semi-definite (principal moments {principal.tolist()})")


def _check_link(link: ET.Element, problems: list) -> None:
    name = link.get("name")
    inertial = link.find("inertial")
    if inertial is not None:
        _check_inertial(name, inertial, problems)
    for tag in ("collision", "visual"):
        for i, item in enumerate(link.findall(tag)):
            where = f"link '{name}' <{tag}> {i}"
            _origin(item, where, problems)
            geometry = item.find("geometry")
            if geometry is None or len(geometry) == 0:
                problems.append(f"{where}: has no <geometry>")
                continue
            shape = geometry[0]
            sizes = {"sphere": [("radius", 1)], "box": [("size", 3)],
                     "cylinder": [("radius", 1), ("length", 1)]}.get(shape.tag, [])
            for attribute, count in sizes:
                value = numbers(shape, attribute, count, f"{where} <{shape.tag}>", problems)
                if value is not None and np.any(value <= 0):
                    problems.append(f"{where} <{shape.tag}>: {attribute}={shape.get(attribute)!r} must be > 0")


def _check_joint(joint: ET.Element, links: set, problems: list) -> None:
    name, kind = joint.get("name"), joint.get("type")
    where = f"joint '{name}'"
    if kind not in JOINT_TYPES:
        problems.append(f"{where}: type={kind!r} is not one of {JOINT_TYPES}")
    for end in ("parent", "child"):
        element = joint.find(end)
        link = None if element is None else element.get("link")
        if link is None:
            problems.append(f"{where}: has no <{end} link=...>")
        elif link not in links:
            problems.append(f"{where}: <{end}> names link '{link}', which does not exist")
    _origin(joint, where, problems)
    axis = joint.find("axis")
    if axis is not None:
        xyz = numbers(axis, "xyz", 3, f"{where} <axis>", problems, "1 0 0")
        if xyz is not None and not np.linalg.norm(xyz) > 0:
            if kind != "fixed":
                problems.append(f"{where} <axis>: xyz={axis.get('xyz')!r} is the zero vector")
    limit = joint.find("limit")
    if limit is not None:
        for attribute in ("lower", "upper", "effort", "velocity"):
            if limit.get(attribute) is not None:
                numbers(limit, attribute, 1, f"{where} <limit>", problems, largest=LARGEST_LIMIT)
    for tag, attributes in (("dynamics", ("damping", "friction")), ("mimic", ("multiplier", "offset")),
                            ("safety_controller", ("soft_lower_limit", "soft_upper_limit",
                                                   "k_position", "k_velocity"))):
        element = joint.find(tag)
        for attribute in attributes:
            if element is not None and element.get(attribute) is not None:
                numbers(element, attribute, 1, f"{where} <{tag}>", problems, largest=LARGEST_LIMIT)


def check_urdf(path: Path, root: ET.Element) -> None:
    """Raise URDFError listing every unreadable or unphysical number, name or reference."""
    problems: list[str] = []
    links: set[str] = set()
    for tag in ("link", "joint"):
        seen = set()
        for element in root.findall(tag):
            name = element.get("name")
            if not name:
                problems.append(f"a <{tag}> has no name")
            elif name in seen:
                problems.append(f"{tag} name '{name}' is used twice")
            seen.add(name)
        if tag == "link":
            links = seen
    for link in root.findall("link"):
        _check_link(link, problems)
    for joint in root.findall("joint"):
        _check_joint(joint, links, problems)
    if problems:
        raise URDFError(path, problems)


TRIANGLE = 1e-6     # relative slack on I3 <= I1 + I2, for rounding in the description


def body_problems(model, names) -> list[str]:
    """The rigid bodies Pinocchio simulates (a moving link with its fixed links merged in):
    mass finite and > 0, rotational inertia symmetric positive definite and a possible one."""
    problems = []
    for i in range(1, model.njoints):
        inertia, where = model.inertias[i], f"body of link '{names[i]}'"
        mass, I = inertia.mass, np.array(inertia.inertia)
        if not (np.isfinite(mass) and mass > 0):
            problems.append(f"{where}: mass {mass!r} must be finite and > 0 (its link and the links fixed to it)")
            continue
        if not np.all(np.isfinite(I)) or not np.all(np.isfinite(inertia.lever)):
            problems.append(f"{where}: inertia or centre of mass is not finite")
            continue
        if not np.allclose(I, I.T, rtol=1e-9, atol=0):
            problems.append(f"{where}: inertia is not symmetric")
            continue
        principal = np.linalg.eigvalsh(I)
        if principal[0] <= 0:
            problems.append(f"{where}: inertia is not positive definite (principal moments {principal.tolist()})")
        elif principal[2] > (principal[0] + principal[1]) * (1 + TRIANGLE):
            problems.append(f"{where}: principal moments {principal.tolist()} break the triangle inequality")
    return problems


class captured_stderr:
    """Collect what C++ code (urdfdom, Pinocchio) writes to file descriptor 2."""

    def __enter__(self):
        self._file = tempfile.TemporaryFile()
        self._saved = os.dup(2)
        os.dup2(self._file.fileno(), 2)
        self.text = ""
        return self

    def __exit__(self, *exc):
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._file.seek(0)
        self.text = self._file.read().decode(errors="replace").strip()
        self._file.close()
        return False
