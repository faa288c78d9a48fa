"""Reading a URDF safely and checking its physics before Pinocchio sees it.

Pinocchio (through urdfdom) replaces a number it cannot read with a default, accepts a negative
mass and writes its reasons for refusing a file to stderr. Here every number that reaches the
dynamics is read and checked first, and each problem becomes one message naming the file, the
link or joint, and the attribute.
"""
from __future__ import annotations

import os
import re
import stat
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

MAX_BYTES = 16 * 2**20      # far above any real robot description (a few hundred kB at most)
MAX_ELEMENTS = 5000         # links + joints; real legged robots have well under 200
# Bounds of the XML itself. Measured on the 70 URDFs of example-robot-data (the venv's copy) and
# the Mantis: at most 3,851 elements and 4,140 attributes in a file (tiago_dual), 12 attributes on
# one element (pr2), nesting depth 7 (alex). urdfdom's XML parser (tinyxml2) looks attributes up
# in time quadratic in their count per element, so that bound keeps Pinocchio's parse short.
MAX_XML_ELEMENTS = 50_000
MAX_ATTRIBUTES = 64         # per element
MAX_XML_ATTRIBUTES = 200_000
MAX_DEPTH = 32
MAX_NAME = 256              # characters in a link, joint or robot name
# Bounds on each number's magnitude, from the same files: the largest seen, with a margin of 20
# to 1,000 that no real robot is near; beyond them the dynamics overflow or lose all precision.
LENGTH = 100.0              # m: origins, geometry, axes; largest seen 2.4 m (the Mantis's body box)
ANGLE = 100.0               # rad: rpy; largest seen 4.71 (talos)
MASS = 1e4                  # kg per link; largest seen 200 kg (the Mantis's body)
MOMENT = 1e5                # kg m^2 per inertia entry; largest seen 113 (the Mantis's body)
POSITION_LIMIT = 1e20       # rad or m; iris writes 1e16 for "unlimited"
EFFORT = 1e7                # N m or N; largest seen 5e4 (baxter)
VELOCITY = 1e6              # rad/s or m/s; largest seen 1e4 (baxter)
JOINT_LAW = 1e9             # damping, friction, mimic and safety gains; largest seen 2e6 (pr2 k_velocity)
JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")

# One grammar for a number, the one urdfdom reads (std::istringstream in the classic locale, read
# to its end) and float() reads alike: ASCII digits, an optional sign, fraction and exponent. No
# whitespace, no other digits (float() takes "\u0661" and " 1 ", urdfdom refuses both and drops
# the value), no inf, nan or hexadecimal. A list of numbers is split on ASCII spaces only, as
# urdfdom splits it.
NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")

# Any DTD declaration can pull in external files or expand without bound; URDFs never need one.
_DOCTYPE = re.compile(r"<!DOCTYPE|<!ENTITY", re.IGNORECASE)
# urdfdom reads every file as UTF-8 whatever it declares; expat would honour the declaration.
_ENCODING = re.compile(r"\A\ufeff?<\?xml[^>]*?encoding\s*=\s*[\"']([^\"']*)[\"']")


class URDFError(ValueError):
    """A URDF that cannot describe a legged robot; the message names the file and the problem."""

    def __init__(self, path, problems):
        self.path = Path(path)
        self.problems = [problems] if isinstance(problems, str) else list(problems)
        super().__init__("; ".join(f"{self.path}: {p}" for p in self.problems))


def some_names(names, shown: int = 3) -> str:
    """'a', 'b', 'c' and N more: a few names of a long list, for a message of one short line."""
    names = [str(n) for n in names]
    listed = ", ".join(f"'{n}'" for n in names[:shown])
    return listed + (f" and {len(names) - shown} more" if len(names) > shown else "")


PACKAGE = "package://"


def package_folders() -> list[Path]:
    """Where a robot named package://NAME/... is looked for, in order: each folder of
    ROS_PACKAGE_PATH, then the share/ folder of this interpreter's cmeel packages (where
    example-robot-data installs its robots)."""
    ros = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    return ros + [Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"]


def robot_file(name) -> Path:
    """The file a robot's name means: a path as it is, or package://NAME/rest, which is NAME/rest
    in the first of package_folders() that has it (FileNotFoundError naming the folders looked
    in). A study file that names a robot so reruns on any machine that has the package."""
    if not (isinstance(name, str) and name.startswith(PACKAGE)):
        return Path(name)
    package, _, rest = name[len(PACKAGE):].partition("/")
    if package in ("", ".", "..") or not rest or ".." in Path(rest).parts or Path(rest).is_absolute():
        raise FileNotFoundError(f"URDF not found: {name} (a package's file is package://NAME/PATH, PATH inside the package)")
    folders = package_folders()
    for folder in folders:
        if (folder / package / rest).is_file():
            return folder / package / rest
    raise FileNotFoundError(f"URDF not found: {name} (no package {package!r} with {rest} in "
                            f"{', '.join(map(str, folders))}: ROS_PACKAGE_PATH, then the installed cmeel packages)")


def robot_exists(name) -> bool:
    """Whether the robot's name (a path or package://...) means a file here."""
    try:
        return robot_file(name).is_file()
    except FileNotFoundError:
        return False


def read_robot_file(path, what: str = "URDF", limit: int | None = None) -> bytes:
    """The bytes of a file that describes a robot (a URDF, an SRDF, a TOML of limits or efforts):
    a regular file of at most `limit` bytes (default MAX_BYTES). It is opened without blocking
    and looked at before anything is read, so a pipe, a device or a directory is refused (URDFError)
    instead of waited on or read without end; FileNotFoundError where there is none. Every
    reader of a robot's files (loading, hashing, checking a cluster's copies) reads through it;
    a package://NAME/... name is found as robot_file finds it."""
    path, limit = robot_file(path), MAX_BYTES if limit is None else limit
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise URDFError(path, f"not a regular file (a {what} is read from a file, not a pipe, device or directory)")
        if info.st_size > limit:
            raise URDFError(path, f"file is {info.st_size} bytes, above the {limit}-byte limit for a {what}")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:   # it grew while being read
        raise URDFError(path, f"more than the {limit}-byte limit for a {what}")
    return data


def read_urdf(path: Path, root_tag: str = "robot") -> ET.Element:
    """The root element of a well-formed URDF (or SRDF): a regular file of UTF-8 text within the
    size and XML bounds above; DTDs refused."""
    raw = read_robot_file(path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise URDFError(path, f"not UTF-8 text (byte {err.start} is {raw[err.start]:#04x}); "
                              "a URDF is read as UTF-8") from None
    declared = _ENCODING.match(text)
    if declared and declared[1].lower() != "utf-8":
        raise URDFError(path, f"declares encoding {declared[1]!r}; a URDF is read as UTF-8 "
                              "(Pinocchio ignores the declaration), so save it as UTF-8")
    if _DOCTYPE.search(text):
        raise URDFError(path, "declares a DOCTYPE or XML entities, which are not resolved "
                              "(a URDF needs none); remove the declaration")
    root = _parse(path, text)
    if root.tag != root_tag:
        raise URDFError(path, f"root element is <{root.tag}>, expected <{root_tag}>")
    count = len(root.findall("link")) + len(root.findall("joint"))
    if count > MAX_ELEMENTS:
        raise URDFError(path, f"{count} links and joints, above the limit of {MAX_ELEMENTS}")
    return root


_CHUNK = 1 << 20   # expat rescans an unfinished tag at each feed: few, large feeds


def _parse(path: Path, text: str) -> ET.Element:
    """The XML tree, parsed in pieces and refused as soon as it passes a bound. Fed as text,
    expat reads it as UTF-8, as urdfdom does."""
    parser = ET.XMLPullParser(("start", "end"))
    elements = attributes = depth = 0
    root = None
    try:
        for at in range(0, len(text), _CHUNK):
            parser.feed(text[at:at + _CHUNK])
            for event, element in parser.read_events():
                if event == "end":
                    depth -= 1
                    continue
                elements, attributes, depth = elements + 1, attributes + len(element.attrib), depth + 1
                root = element if root is None else root
                problem = (f"<{element.tag[:40]}> has {len(element.attrib)} attributes, above the limit of "
                           f"{MAX_ATTRIBUTES}" if len(element.attrib) > MAX_ATTRIBUTES else
                           f"more than {MAX_XML_ELEMENTS} elements" if elements > MAX_XML_ELEMENTS else
                           f"more than {MAX_XML_ATTRIBUTES} attributes" if attributes > MAX_XML_ATTRIBUTES else
                           f"elements nested more than {MAX_DEPTH} deep" if depth > MAX_DEPTH else None)
                if problem:
                    raise URDFError(path, f"{problem}; no robot description is near it")
        parser.close()
        for _ in parser.read_events():
            pass
        return root
    except ET.ParseError as err:
        raise URDFError(path, f"not well-formed XML ({err})") from None


def numbers(element: ET.Element | None, attribute: str, count: int, where: str, problems: list,
            default: str | None = None, largest: float = LENGTH) -> np.ndarray | None:
    """`count` numbers of the one grammar (NUMBER), |x| <= largest, from an attribute, or None
    with the problem recorded."""
    text = None if element is None else element.get(attribute)
    if text is None:
        if default is None:
            problems.append(f"{where}: attribute '{attribute}' is missing")
            return None
        text = default
    pieces = [text] if count == 1 else [t for t in text.split(" ") if t]
    if not all(NUMBER.fullmatch(t) for t in pieces):
        problems.append(f"{where}: {attribute}={text!r} is not {count} number(s) (ASCII decimal: digits, "
                        "an optional sign, point and exponent; lists separated by spaces)")
        return None
    values = np.array([float(t) for t in pieces])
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
        numbers(origin, "rpy", 3, f"{where} <origin>", problems, "0 0 0", largest=ANGLE)


def _check_inertial(name: str, inertial: ET.Element, problems: list) -> None:
    where = f"link '{name}' <inertial>"
    _origin(inertial, where, problems)
    mass = numbers(inertial.find("mass"), "value", 1, f"{where} <mass>", problems, largest=MASS)
    element = inertial.find("inertia")
    values = [numbers(element, k, 1, f"{where} <inertia>", problems, "0", largest=MOMENT) for k in INERTIA]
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
    for i, item in enumerate(link.findall("collision")):   # <visual>: drop_bad_visuals
        _check_shape(item, f"link '{name}' <collision> {i}", problems)


def _check_shape(item: ET.Element, where: str, problems: list) -> None:
    """A <collision> or <visual> element: its origin, a geometry, and positive sizes."""
    _origin(item, where, problems)
    geometry = item.find("geometry")
    if geometry is None or len(geometry) == 0:
        problems.append(f"{where}: has no <geometry>")
        return
    shape = geometry[0]
    sizes = {"sphere": [("radius", 1)], "box": [("size", 3)],
             "cylinder": [("radius", 1), ("length", 1)]}.get(shape.tag, [])
    for attribute, count in sizes:
        value = numbers(shape, attribute, count, f"{where} <{shape.tag}>", problems)
        if value is not None and np.any(value <= 0):
            problems.append(f"{where} <{shape.tag}>: {attribute}={shape.get(attribute)!r} must be > 0")


def drop_bad_visuals(root: ET.Element) -> list[str]:
    """Remove each <visual> element that _check_shape faults, and say why: a visual is only
    drawn, never simulated, so its problems never refuse a robot (and never reach Pinocchio)."""
    notes = []
    for link in root.findall("link"):
        for i, item in enumerate(link.findall("visual")):
            problems = []
            _check_shape(item, f"link '{link.get('name')}' <visual> {i}", problems)
            if problems:
                link.remove(item)
                notes.append("; ".join(problems) + " (left out; it is only drawn)")
    return notes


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
        for attribute, largest in (("lower", POSITION_LIMIT), ("upper", POSITION_LIMIT), ("effort", EFFORT),
                                   ("velocity", VELOCITY)):
            if limit.get(attribute) is not None:
                numbers(limit, attribute, 1, f"{where} <limit>", problems, largest=largest)
    for tag, attributes in (("dynamics", ("damping", "friction")), ("mimic", ("multiplier", "offset")),
                            ("safety_controller", ("soft_lower_limit", "soft_upper_limit",
                                                   "k_position", "k_velocity")),
                            ("calibration", ("rising", "falling"))):
        element = joint.find(tag)
        for attribute in attributes:
            if element is not None and element.get(attribute) is not None:
                numbers(element, attribute, 1, f"{where} <{tag}>", problems, largest=JOINT_LAW)


NAME_RULE = f"must be 1 to {MAX_NAME} printable characters without spaces at either end"


def _good_name(name: str) -> bool:
    """A name every reader keeps as written: Pinocchio, the viewer, file and column names."""
    return 0 < len(name) <= MAX_NAME and name.isprintable() and name == name.strip()


def check_urdf(path: Path, root: ET.Element) -> None:
    """Raise URDFError listing every unreadable or unphysical number, name or reference."""
    problems: list[str] = []
    links: set[str] = set()
    if root.get("name") is not None and not _good_name(root.get("name")):
        problems.append(f"robot name={root.get('name')[:MAX_NAME]!r} {NAME_RULE}")
    for tag in ("link", "joint"):
        seen = set()
        for element in root.findall(tag):
            name = element.get("name")
            if not name:
                problems.append(f"a <{tag}> has no name")
            elif not _good_name(name):
                problems.append(f"{tag} name={name[:MAX_NAME]!r} {NAME_RULE}")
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
