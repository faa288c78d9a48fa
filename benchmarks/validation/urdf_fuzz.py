"""Seeded URDF mutation fuzzer for `dynamics.load_robot`; prints its table.

    python -m benchmarks.validation.urdf_fuzz --mutants 2000 --seed 0

Each mutant is one real description (the Mantis and robots of example-robot-data) with one
random change: a number made unreadable, non-finite, negative or zero, an attribute or element
removed, a joint's type or parent changed, a name duplicated, a deep chain added, the text cut.
Every mutant must either be refused with a URDFError that names its file, or load a model that
passes the physics checks below (made on what Pinocchio built, against the XML's own numbers).
Anything else (another exception, an unphysical model, text left on stderr) is a failure.
"""
from __future__ import annotations

import importlib.metadata
import os
import re
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin

from dynamics import MANTIS_URDF, URDFError, load_robot
from dynamics import urdf
from dynamics.urdf import captured_stderr
from evolution.io.cli import Parser, run_main, summary

_ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file("")) \
    / "cmeel.prefix/share/example-robot-data/robots"
BASES = [MANTIS_URDF] + [_ROBOTS / p for p in (
    "solo_description/robots/solo12.urdf", "go2_description/urdf/go2.urdf",
    "a1_description/urdf/a1.urdf", "anymal_b_simple_description/robots/anymal.urdf")]
NUMERIC = {  # element tag -> numeric attributes
    "origin": ("xyz", "rpy"), "mass": ("value",), "inertia": ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"),
    "limit": ("lower", "upper", "effort", "velocity"), "sphere": ("radius",), "box": ("size",),
    "cylinder": ("radius", "length"), "axis": ("xyz",),
}
BAD_NUMBERS = ("abc", "nan", "inf", "-inf", "", "1 2", "x", "-1", "0", "-0.5", "1e308", "-1e-3", "1e400", "0x10")
REMOVABLE = ("parent", "child", "limit", "inertial", "mass", "inertia", "origin", "axis", "geometry",
             "sphere", "collision")
JOINT_TYPES = ("continuous", "prismatic", "fixed", "floating", "planar", "bogus", "")
# The hostile families: files made to hurt a reader, not just broken ones.
HOSTILE_KINDS = ("many-attributes", "magnitude", "number-text", "encoding", "whitespace", "xml-bounds", "not-a-file")
NUMBER_TEXTS = (" 1 ", "1 ", " 1", "\u0661", "\u0663.\u0665", "\uff11", "\U0001d7cf", "\u00b9", "1\u00a0", "1e",
                "1.2.3", "--1", ".", "+", "1_000", "0x1p3", "1\t", "\t1", "1,5", "1d2", "+.5e-3", "5.", "-0")
BOUND = {"rpy": urdf.ANGLE, "value": urdf.MASS, "effort": urdf.EFFORT, "velocity": urdf.VELOCITY,
         "lower": urdf.POSITION_LIMIT, "upper": urdf.POSITION_LIMIT} | dict.fromkeys(urdf.INERTIA, urdf.MOMENT)


def _pick(rng, items):
    return items[int(rng.integers(len(items)))]


def _write_utf8(path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8")


def hostile(root: ET.Element, rng, kind: str):
    """The hostile families: change `root` in place, or say how to write its text; (what, write)."""
    sites = [(e, a) for e in root.iter() if e.tag in NUMERIC for a in NUMERIC[e.tag] if e.get(a) is not None]
    element, attribute = _pick(rng, sites)
    if kind == "many-attributes":   # tinyxml2 looks attributes up in quadratic time
        n = int(_pick(rng, (8, 60, 65, 5_000, 300_000)))
        for i in range(n):
            element.set(f"x{i}", "1")
        return f"{n} attributes more on <{element.tag}>", _write_utf8
    if kind == "magnitude":   # at, just past or far past the bound for the quantity
        bound = BOUND.get(attribute, urdf.LENGTH)
        value = float(_pick(rng, (bound, bound * 1.01, 10.0 ** rng.uniform(0, 13)))) * _pick(rng, (1, -1))
        parts = element.get(attribute).split()
        parts[int(rng.integers(len(parts)))] = repr(value)
        element.set(attribute, " ".join(parts))
        return f"<{element.tag} {attribute}={element.get(attribute)!r}>", _write_utf8
    if kind == "number-text":   # float() reads these; urdfdom does not, or reads them otherwise
        parts = element.get(attribute).split()
        text = _pick(rng, NUMBER_TEXTS)
        parts[int(rng.integers(len(parts)))] = text
        element.set(attribute, " ".join(parts))
        return f"<{element.tag} {attribute}={element.get(attribute)!r}>", _write_utf8
    if kind == "encoding":
        form = _pick(rng, ("latin-1 name", "latin-1 declared", "utf-16", "utf-8 bom", "bad byte", "utf-8 name", "nul"))
        link = _pick(rng, root.findall("link"))
        if form in ("latin-1 name", "utf-8 name"):
            old = link.get("name")
            for e in root.iter():
                if e.tag in ("link", "parent", "child"):
                    for key in ("name", "link"):
                        if e.get(key) == old:
                            e.set(key, old + "_\u00e9")
        encodings = {"latin-1 name": "latin-1", "latin-1 declared": "latin-1", "utf-16": "utf-16"}

        def write(path: Path, text: str) -> None:
            head = ('<?xml version="1.0" encoding="ISO-8859-1"?>\n' if form.startswith("latin-1") else
                    "\ufeff" if form == "utf-8 bom" else "")
            data = (head + text).encode(encodings.get(form, "utf-8"))
            if form in ("bad byte", "nul"):
                at = data.index(b">") + 1
                data = data[:at] + (b"<!-- \xff -->" if form == "bad byte" else b"\0") + data[at:]
            path.write_bytes(data)
        return f"written as {form}", write
    if kind == "whitespace":   # a literal tab or newline: expat folds it into a space, tinyxml2 does not
        separator = _pick(rng, ("\t", "\n", "\r\n"))

        def write(path: Path, text: str) -> None:
            path.write_bytes(re.sub(r'(xyz|rpy|size)="([^"]*) ', lambda m: f'{m[1]}="{m[2]}{separator}', text,
                                    count=int(rng.integers(1, 50))).encode())
        return f"lists separated by {separator!r}", write
    if kind == "xml-bounds":
        form = _pick(rng, ("deep", "shallow", "many elements", "some elements", "many attributes"))
        link = _pick(rng, root.findall("link"))
        if form in ("deep", "shallow"):
            below = link
            for _ in range(40 if form == "deep" else 20):
                below = ET.SubElement(below, "nested")
        else:
            for _ in range({"many elements": 60_000, "some elements": 2_000, "many attributes": 4_000}[form]):
                ET.SubElement(root, "extra", {f"a{i}": "1" for i in range(60 if form == "many attributes" else 0)})
        return f"{form} (XML bounds)", _write_utf8

    def not_a_file(path: Path, text: str) -> None:
        (os.mkfifo if rng.integers(2) else os.mkdir)(path)
    return "a FIFO or a directory", not_a_file


def mutate(root: ET.Element, rng, kinds=None) -> tuple[str, str, object]:
    """Change `root` in place in one random way (one of `kinds`, default all);
    (kind, what, write) of the change, write(path, text) writing the file."""
    links, joints = root.findall("link"), root.findall("joint")
    kind = _pick(rng, kinds or ("number", "number", "number", "remove-attribute", "remove-element",
                                "joint-type", "reparent", "duplicate", "rename-link", "deep-chain") + HOSTILE_KINDS)
    if kind in HOSTILE_KINDS:
        return (kind, *hostile(root, rng, kind))
    return (*_broken(root, rng, kind, links, joints), _write_utf8)


def _broken(root: ET.Element, rng, kind: str, links, joints) -> tuple[str, str]:
    """The broken families' changes: a broken file, not a hostile one."""
    if kind in ("number", "remove-attribute"):
        sites = [(e, a) for e in root.iter() if e.tag in NUMERIC for a in NUMERIC[e.tag] if e.get(a) is not None]
        element, attribute = _pick(rng, sites)
        if kind == "number":
            value = _pick(rng, BAD_NUMBERS)
            element.set(attribute, value)
            return kind, f"<{element.tag} {attribute}={value!r}>"
        del element.attrib[attribute]
        return kind, f"<{element.tag}> without {attribute}"
    if kind == "remove-element":
        tag = _pick(rng, REMOVABLE)
        parents = [(p, c) for p in root.iter() for c in p if c.tag == tag]
        if not parents:
            return kind, f"no <{tag}> to remove"
        parent, child = _pick(rng, parents)
        parent.remove(child)
        return kind, f"<{tag}> removed"
    if kind == "joint-type":
        joint, value = _pick(rng, joints), _pick(rng, JOINT_TYPES)
        joint.set("type", value)
        return kind, f"joint type {value!r}"
    if kind == "reparent":
        joint, link = _pick(rng, joints), _pick(rng, links)
        joint.find("parent").set("link", link.get("name"))
        return kind, "joint given another parent (maybe a loop)"
    if kind == "duplicate":
        element = _pick(rng, links + joints)
        root.append(ET.fromstring(ET.tostring(element)))
        return kind, f"<{element.tag}> name used twice"
    if kind == "rename-link":
        _pick(rng, links).set("name", "renamed")
        return kind, "a link renamed, its joints dangling"
    # A chain of fixed links below a random link, far deeper than Python's recursion limit.
    depth, top = int(rng.integers(1200, 2400)), _pick(rng, links).get("name")
    for k in range(depth):
        link = ET.SubElement(root, "link", name=f"chain{k}")
        inertial = ET.SubElement(link, "inertial")
        ET.SubElement(inertial, "mass", value="0.001")
        ET.SubElement(inertial, "inertia", ixx="1e-6", ixy="0", ixz="0", iyy="1e-6", iyz="0", izz="1e-6")
        joint = ET.SubElement(root, "joint", name=f"chain{k}_joint", type="fixed")
        ET.SubElement(joint, "parent", link=top if k == 0 else f"chain{k - 1}")
        ET.SubElement(joint, "child", link=f"chain{k}")
    return "deep-chain", f"{depth} fixed links in a chain"


def _xml_mass(root: ET.Element) -> float:
    return sum(float(m.get("value")) for m in root.iter("mass"))


def physics_problems(robot, root: ET.Element) -> list[str]:
    """What would make a loaded model wrong: checked on Pinocchio's numbers."""
    model, problems = robot.model, []
    for i in range(1, model.njoints):
        inertia = model.inertias[i]
        I = np.array(inertia.inertia)
        if not (np.isfinite(inertia.mass) and inertia.mass > 0):
            problems.append(f"body {model.names[i]}: mass {inertia.mass}")
        elif not np.all(np.isfinite(I)):
            problems.append(f"body {model.names[i]}: inertia not finite")
        else:
            moments = np.linalg.eigvalsh(I)
            if not np.allclose(I, I.T) or moments[0] <= 0 or moments[2] > (moments[0] + moments[1]) * (1 + 1e-6):
                problems.append(f"body {model.names[i]}: inertia moments {moments}")
    # Pinocchio read every mass of the file (none replaced by a default).
    if not np.isclose(robot.mass, _xml_mass(root), rtol=1e-9, atol=1e-12):
        problems.append(f"mass {robot.mass} but the file's masses sum to {_xml_mass(root)}")
    for placement in model.jointPlacements:
        if not np.all(np.isfinite(placement.homogeneous)):
            problems.append("a joint placement is not finite")
    if not (np.all(np.isfinite(robot.lower)) and np.all(np.isfinite(robot.upper)) and np.all(robot.lower < robot.upper)):
        problems.append("joint limits not finite with lower < upper")
    if not np.all(robot.effort > 0) or not np.all(robot.velocity > 0):
        problems.append("an effort or velocity limit is not > 0")
    if not np.all(robot.foot_radius >= 0) or not np.all(np.isfinite(robot.foot_radius)):
        problems.append(f"foot radii {robot.foot_radius}")
    if not np.all(np.isfinite(robot.stance)):
        problems.append("stance not finite")
    return problems


def _placement_problems(robot, root: ET.Element) -> list[str]:
    """Where Pinocchio put each moving joint at the zero pose, against the XML's origins as the
    screen read them: a file read two ways shows here (and in the masses)."""
    if robot.locked:   # a reduced model holds the locked joints at the stance, not at zero
        return []
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    model = robot.model
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    problems = []
    for i in range(2, model.njoints):   # 1 is the free flyer at the identity
        joint = root.find(f"joint[@name='{model.names[i]}']") if "'" not in model.names[i] else None
        if joint is None:
            continue
        placement, j = pin.SE3.Identity(), joint
        while j is not None:
            origin = j.find("origin")
            xyz, rpy = ((origin.get(k) if origin is not None else None) or "0 0 0" for k in ("xyz", "rpy"))
            placement = pin.SE3(pin.rpy.rpyToMatrix(*map(float, rpy.split())),
                                np.array([float(t) for t in xyz.split()])) * placement
            j = joints.get(j.find("parent").get("link"))
        if not np.allclose(placement.homogeneous, data.oMi[i].homogeneous, rtol=1e-9, atol=1e-9):
            problems.append(f"joint {model.names[i]} at {data.oMi[i].translation} in Pinocchio, "
                            f"{placement.translation} in the file")
    return problems


def run(n: int, seed: int, folder: Path, progress=None, kinds=None) -> dict:
    """Try n mutants (of `kinds`, default all); {kind: Counter(outcome)} plus the failures'
    descriptions."""
    rng = np.random.default_rng(seed)
    table: dict[str, Counter] = defaultdict(Counter)
    failures = []
    texts = {base: base.read_text(encoding="utf-8") for base in BASES}
    for k in range(n):
        base = BASES[k % len(BASES)]
        root = ET.fromstring(texts[base])
        kind, what, write = mutate(root, rng, kinds)
        path = folder / f"mutant{k}_{base.stem}.urdf"
        write(path, ET.tostring(root, encoding="unicode"))
        start = time.perf_counter()
        try:
            with captured_stderr() as err:
                robot = load_robot(path)
            problems = physics_problems(robot, root) + _placement_problems(robot, root)
            outcome = "accepted, invalid" if problems else "accepted valid"
            if problems:
                failures.append(f"{path.name} ({what}): {problems[0]}")
        except URDFError as e:
            outcome = "refused clearly" if str(path) in str(e) and "\n" not in str(e) else "refused, file not named"
            if outcome != "refused clearly":
                failures.append(f"{path.name} ({what}): {e}")
        except Exception as e:  # the fuzzer's whole point: anything else is a crash
            outcome = "crashed"
            failures.append(f"{path.name} ({what}): {type(e).__name__}: {e}")
        if err.text:
            table[kind]["stderr left"] += 1
            failures.append(f"{path.name} ({what}): wrote to stderr: {err.text[:200]}")
        table[kind][outcome] += 1
        if time.perf_counter() - start > HANG:
            table[kind]["hung (> 10 s)"] += 1
            failures.append(f"{path.name} ({what}): {time.perf_counter() - start:.0f} s")
        path.rmdir() if path.is_dir() else path.unlink()
        if progress:
            progress(k)
    return {"table": table, "failures": failures}


COLUMNS = ("refused clearly", "accepted valid", "refused, file not named", "accepted, invalid", "crashed", "stderr left",
           "hung (> 10 s)")
HANG = 10.0   # seconds: a load that takes longer is a failure (a real robot loads in well under 1 s)


def format_table(table: dict) -> str:
    rows = [("mutation", "tried") + COLUMNS]
    total = Counter()
    for kind in sorted(table):
        counts = table[kind]
        tried = sum(counts[c] for c in COLUMNS[:5])
        total.update(counts)
        total["tried"] += tried
        rows.append((kind, str(tried)) + tuple(str(counts[c]) for c in COLUMNS))
    rows.append(("total", str(total["tried"])) + tuple(str(total[c]) for c in COLUMNS))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in rows)


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.validation.urdf_fuzz", description=summary(__doc__))
    p.add_argument("--mutants", type=int, default=2000, help="mutated URDFs to load")
    p.add_argument("--seed", type=int, default=0, help="seed of the mutations")
    args = p.parse_args(argv)
    if args.mutants < 1:
        p.error(f"--mutants must be >= 1, got {args.mutants}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        result = run(args.mutants, args.seed, Path(folder))
    print(format_table(result["table"]))
    print(f"{args.mutants} mutants of {len(BASES)} robots (seed {args.seed}) in {time.perf_counter() - start:.1f} s")
    for line in result["failures"][:20]:
        print("FAIL", line)
    return 1 if result["failures"] else 0


if __name__ == "__main__":
    run_main(main)
