"""What a trial's physics means, as its manifest and result record it: the robot file's hash,
the contact and servo parameters its simulator runs, and the solve's revision and constants
(dynamics.state). A resume compares the record with what the configuration runs now, so a
trial continues only the physics it began with."""
from __future__ import annotations

import dataclasses
import hashlib
from functools import lru_cache

from dynamics.state import solver_record
from dynamics.urdf import read_robot_file


def robot_hash(path) -> str:
    """sha256 of a robot's file (dynamics.urdf.read_robot_file: a regular file of bounded size)."""
    return hashlib.sha256(read_robot_file(path)).hexdigest()


def physics_record(config) -> dict:
    """The contact and servo parameters the trial's simulator runs and the solve's revision and
    constants, as its manifest and result keep them: a resume must continue the same physics even
    where the settings' text is the same but means other numbers (contact "" is the robot's
    default set, which code may move), or the solve changed."""
    return _physics_record(config.physics, robot_hash(config.physics.robot))


@lru_cache(maxsize=16)   # a study checks hundreds of trials of one robot: load it once
def _physics_record(physics, sha: str) -> dict:
    record = {part: dataclasses.asdict(params) for part, params in physics.params(physics.load_robot()).items()}
    return {**record, "solver": solver_record()}


def physics_diff(saved: dict | None, config) -> list:
    """Why the physics a run recorded (physics_record) is not what `config` runs now ([] if it is)."""
    now = physics_record(config)
    if saved is None:
        return ["it was written before trials recorded their physics, so it may have run other "
                "contact or servo parameters"]
    return [f"{part} {k} {saved.get(part, {}).get(k)!r} (saved) != {v!r} (now)"
            for part, params in now.items() for k, v in params.items() if saved.get(part, {}).get(k) != v]
