"""Damage to a robot, as a trial names it in text: what breaks, and when.

    KIND:PART[:FACTOR]@WHEN

    limp:LM@gen=1000        leg LM's motors off (zero torque): its joints swing free within their stops
    locked:RAF@t=300        joint RAF held at the angle it has when the damage strikes
    weak:RA:0.3@gen=1000    leg RA's torque limits times 0.3
    lost:LMF@gen=1000       leg LM gone below joint LMF (LMF included): those links no longer touch
                            the ground and their motors are off

PART is a leg or a joint as `python -m dynamics.robot URDF` names them; a leg means all its joints
(for `lost`, the whole leg below the body). WHEN is `gen=N` (once N generations, P + 2 N
evaluations of a population of P, are done: before the next evaluation starts) or `t=S` (at the
first control frame that starts at or after S seconds of the robot's life). FACTOR (weak only) is
a number in [0, 1], written as the URDF reader reads numbers (dynamics.urdf.NUMBER).

What each kind does to the physics, in both backends (method section 9): limp, weak and
lost change the motors' torque limits (a limit of 0 leaves only the joint stops, which are not
motors); lost also takes the links' contact spheres out of reach of the ground (their radius
becomes LOST_RADIUS, so no sphere centre is ever that far inside the ground), while the links keep
their mass and inertia: the leg dangles from the joint. locked holds the joint's servo target at
the angle each robot has when the damage strikes, whatever the controller asks.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

import numpy as np

from .urdf import NUMBER

KINDS = ("limp", "locked", "weak", "lost")
LOST_RADIUS = -1.0e3   # m: a lost sphere's radius; its depth r - z is below -1 km while z > -1 km
GRAMMAR = "KIND:PART[:FACTOR]@gen=N or @t=SECONDS (KIND one of limp, locked, weak, lost)"
_TEXT = re.compile(rf"(?P<kind>[a-z]+):(?P<part>[^:@\s]+)(?::(?P<factor>{NUMBER.pattern}))?"
                   rf"@(?P<unit>gen|t)=(?P<when>{NUMBER.pattern})")


@dataclass(frozen=True)
class Damage:
    """One damage: its kind, the leg or joint it strikes, its factor (weak) and when: after
    `generation` generations, or at `seconds` of the robot's life (exactly one is set)."""
    kind: str
    part: str
    factor: float = 0.0
    generation: int | None = None
    seconds: float | None = None
    text: str = ""

    def strike_frame(self, population: int, evaluation_frames: int, frame: float) -> int:
        """The control frame (counted from the trial's start) before which the damage strikes."""
        if self.generation is not None:
            return (population + 2 * self.generation) * evaluation_frames
        return int(np.ceil(round(self.seconds / frame, 9)))


def parse(text: str) -> Damage | None:
    """The damage a text names (None for ""); ValueError naming the text and what is wrong."""
    if not isinstance(text, str):
        raise ValueError(f"damage must be text like 'lost:LM@gen=1000', got {text!r}")
    if text == "":
        return None
    m = _TEXT.fullmatch(text)
    if m is None:
        raise ValueError(f"damage {text!r} is not {GRAMMAR}")
    kind, factor = m["kind"], m["factor"]
    if kind not in KINDS:
        raise ValueError(f"damage {text!r}: unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    if (kind == "weak") != (factor is not None):
        raise ValueError(f"damage {text!r}: " + ("weak needs its factor, as weak:PART:0.3@..." if kind == "weak"
                                                   else f"{kind} takes no factor"))
    value = float(factor) if factor is not None else 0.0
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"damage {text!r}: the factor {factor} must lie in [0, 1]")
    when = m["when"]
    if m["unit"] == "gen":
        if not when.isdigit():
            raise ValueError(f"damage {text!r}: gen={when} must be a whole number of generations")
        return Damage(kind, m["part"], value, generation=int(when), text=text)
    if float(when) < 0:
        raise ValueError(f"damage {text!r}: t={when} must be >= 0 seconds")
    return Damage(kind, m["part"], value, seconds=float(when), text=text)


@dataclass(frozen=True)
class Impairment:
    """A damage resolved on one robot: the torque limits after it, the joints it locks, the
    contact spheres it takes from the ground, and the legs and joints it strikes."""
    effort: np.ndarray          # (n_joints,) torque limits after the damage
    locked: np.ndarray          # (n_joints,) bool: joints held at their angle when it strikes
    lost: np.ndarray            # (P,) bool over the contact spheres (ContactPoints order)
    legs: tuple[str, ...]
    joints: tuple[str, ...]


def resolve(damage: Damage, robot, points) -> Impairment:
    """The damage on `robot` (a dynamics.Robot) with its contact spheres `points`
    (dynamics.collision.ContactPoints); ValueError in one line where PART names no leg or joint."""
    if damage.part in robot.leg_names:
        leg = robot.leg_names.index(damage.part)
        joints = robot.legs[leg]
    elif damage.part in robot.joint_names:
        leg = next(k for k, names in enumerate(robot.legs) if damage.part in names)
        names = robot.legs[leg]
        joints = names[names.index(damage.part):] if damage.kind == "lost" else (damage.part,)
    else:
        raise ValueError(f"damage {damage.text!r}: {damage.part!r} is no leg or joint of robot {robot.name} "
                         f"(legs {', '.join(robot.leg_names)}; joints {', '.join(robot.joint_names)})")
    index = np.array([robot.joint_names.index(j) for j in joints])
    effort = np.array(robot.effort, dtype=float)
    locked = np.zeros(robot.n_joints, dtype=bool)
    lost = np.zeros(len(points), dtype=bool)
    if damage.kind in ("limp", "lost"):
        effort[index] = 0.0
    elif damage.kind == "weak":
        effort[index] *= damage.factor
    else:
        locked[index] = True
    if damage.kind == "lost":
        below = set(robot.model.subtrees[robot.model.getJointId(joints[0])])
        lost = np.array([int(j) in below for j in points.joint], dtype=bool)
    return Impairment(effort, locked, lost, (robot.leg_names[leg],), tuple(joints))


def frames_below(robot, joints) -> frozenset:
    """The robot's model frames carried by the joints named, or by any joint below them."""
    model = robot.model
    below = {j for name in joints for j in model.subtrees[model.getJointId(name)]}
    return frozenset(f for f, frame in enumerate(model.frames) if frame.parentJoint in below)


def out_of_reach(points, lost):
    """The contact spheres with the `lost` ones (P,) bool out of the ground's reach (None: as they are)."""
    if lost is None or not np.any(lost):
        return points
    return dataclasses.replace(points, radius=np.where(np.asarray(lost, bool), LOST_RADIUS, points.radius))
