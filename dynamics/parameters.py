"""Contact and servo parameters as a trial names them in text: a base set, then changes.

    ""                                   the robot's default set (default_set): "webots" for the
                                         Mantis, "project" for any other robot
    "project"                            the project's own defaults, scaled for the robot (for_robot)
    "webots"                             the authors' Webots world (ContactParams/ServoParams.webots)
    "stiffness=6.25e5,damping=8e4"       the robot's default set with these fields changed
    "project,whole_body=false"           a base set, then changes

The trial's friction coefficient is its own setting (`friction`), so a contact text may not
set it. Every problem is a ValueError naming the text and the bad part.
"""
from __future__ import annotations

import dataclasses

from .contact import ContactParams
from .servo import ServoParams
from .urdf import NUMBER

__all__ = ["contact_params", "servo_params", "parse", "default_set"]

BASES = ("project", "webots")
# The robots whose default set is not "project", by URDF robot name: the Mantis is the authors'
# Webots robot, and docs/fidelity.md shows that their world's contact and motors, not the
# project's softer ones, give its random gaits the authors' distances and stability.
DEFAULT_SETS = {"mantis": "webots"}
_BOOLEANS = {"true": True, "false": False}


def parse(text: str, cls, what: str) -> tuple[str, dict]:
    """(base set or "", {field: value}) of a parameter text for dataclass `cls`."""
    if not isinstance(text, str):
        raise ValueError(f"{what} parameters must be text like 'stiffness=2e5,damping=4e3', got {text!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    base, changes = "", {}
    for k, item in enumerate(p.strip() for p in text.split(",") if p.strip()):
        if "=" not in item:
            if k or item not in BASES:
                raise ValueError(f"{what} parameters {text!r}: {item!r} is not NAME=VALUE"
                                 + (f" nor a base set ({', '.join(BASES)}, first)" if not k else ""))
            base = item
            continue
        name, value = (s.strip() for s in item.split("=", 1))
        if name in changes:
            raise ValueError(f"{what} parameters {text!r}: {name} is given twice")
        if name not in fields or (cls is ContactParams and name == "friction"):
            hint = " (friction is the trial's own setting)" if name == "friction" else ""
            raise ValueError(f"{what} parameters {text!r}: unknown field {name!r}{hint}; fields: "
                             f"{', '.join(n for n in fields if not (cls is ContactParams and n == 'friction'))}")
        if fields[name].type in ("bool", bool):
            if value.lower() not in _BOOLEANS:
                raise ValueError(f"{what} parameters {text!r}: {name}={value!r} is not true or false")
            changes[name] = _BOOLEANS[value.lower()]
        else:
            if not NUMBER.fullmatch(value):   # the URDF's grammar: no '1_0', no digits of other scripts
                raise ValueError(f"{what} parameters {text!r}: {name}={value!r} is not a number")
            changes[name] = float(value)
    return base, changes


def default_set(robot) -> str:
    """The base set a robot's contact and servo get when a text names none."""
    return DEFAULT_SETS.get(robot.name, "project")


def contact_params(robot, text: str = "", friction: float | None = None) -> ContactParams:
    base, changes = parse(text, ContactParams, "contact")
    if friction is not None:
        changes["friction"] = friction
    base = base or default_set(robot)
    return ContactParams.webots(**changes) if base == "webots" else ContactParams.for_robot(robot, **changes)


def servo_params(robot, text: str = "") -> ServoParams:
    base, changes = parse(text, ServoParams, "servo")
    base = base or default_set(robot)
    return ServoParams.webots(**changes) if base == "webots" else ServoParams.for_robot(robot, **changes)
