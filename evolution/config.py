"""A trial's configuration: the settings, validated once where they are read, and the one
comparison of a saved run's settings against the asked ones (`diff`).

Stored configurations (manifest.json, result.json, best.npz of any trial written so far) read
through `TrialConfig.from_dict`, which takes the keys of earlier versions in today's names:
`preset` is now `protocol` (a study is what `preset` names), a directory without `optimizer`
ran the SSGA, and the backend `pinocchio` is now called `native`.
"""
from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch

from dynamics import MANTIS_URDF, Simulator, load_robot
from dynamics.parameters import contact_params, servo_params
from dynamics.robot import parse_effort, parse_feet, parse_joint_limits
from dynamics.simulator import BACKENDS, substeps_per_frame
from dynamics.state import solver_record
from scope.arms import build_policy

from .bounds import BOUNDS
from .controller import HISTORY_LENGTH
from .optimizers import NAMES as OPTIMIZERS
from .protocols import get_protocol

FITNESS_MODES = ("distance", "distance_x_stability")
# May differ on resume: where the robot file lies (its hash is compared instead), how often to
# checkpoint, and how far an unfinished trial runs.
FREE_ON_RESUME = ("robot", "generations", "checkpoint_every")
# Stored keys and values of earlier versions, in today's names.
FORMER_KEYS = {"preset": "protocol"}
FORMER_BACKENDS = {"pinocchio": "native"}


class ConfigError(ValueError):
    """A bad trial configuration: `field` names the setting at fault (a study reports where it
    was set), the message says why."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class TrialConfig:
    robot: str = str(MANTIS_URDF)
    arm: str = "scope-6x9"
    protocol: str = "reference"   # evolution.protocols (method section 8)
    generations: int = 5000
    population: int = 100
    seed: int = 0                 # study seed
    trial: int = 0                # trial index
    sensor_noise: float = 0.0     # std (rad) of Gaussian noise on the joint readings
    backend: str = "native"
    substep: float = 0.016
    friction: float = 12.0
    fitness: str = "distance"
    checkpoint_every: int = 10    # generations
    tournament: int = 5
    mutation_rate: float = 0.003
    mutation_scale: float = 0.5
    feet: str = ""                # comma-separated foot links, when the robot's cannot be told apart
    joint_limits: str = ""        # limits for joints without any: R (rad) or a TOML file
    effort: str = ""              # efforts for leg joints without any: N (N m or N) or a TOML file
    contact: str = ""             # contact parameters: "" (the robot's default set), "project", "webots", NAME=VALUE,...
    servo: str = ""               # servo parameters, likewise (dynamics.parameters)
    fall_scores_zero: bool = False  # a fallen evaluation (docs/method.md, section 5) scores 0 distance and fitness
    optimizer: str = "ssga"       # evolution.optimizers

    @property
    def evaluations(self) -> int:
        """Evaluations of the whole trial: the initial population, then two per generation."""
        return self.population + 2 * self.generations

    def load_robot(self):
        """The robot as this configuration reads it (feet, joint limits and efforts included)."""
        return load_robot(self.robot, feet=parse_feet(self.feet), joint_limits=parse_joint_limits(self.joint_limits),
                          effort=parse_effort(self.effort))

    def physics(self, robot) -> dict:
        """The Simulator's contact and servo parameters for `robot` (ConfigError for bad text)."""
        out = {}
        for field, build in (("contact", lambda: contact_params(robot, self.contact, self.friction)),
                             ("servo", lambda: servo_params(robot, self.servo))):
            try:
                out[field] = build()
            except ValueError as err:
                raise ConfigError(field, f"trial config: {err}") from None
        return out

    def simulator(self, batch: int = 1, device="cpu", dtype=torch.float64, robot=None, threads: int = 1) -> Simulator:
        """A Simulator of `batch` robots with exactly the physics a trial of this configuration
        runs: its robot, backend, substep, contact and servo sets and friction. robot: the robot as
        load_robot() gives it, to skip reading it again. device, dtype: the torch backend's; the
        native backend runs on the CPU in float64 and refuses others. threads: the native backend's."""
        robot = self.load_robot() if robot is None else robot
        on_torch = self.backend == "torch"
        if not on_torch and (torch.device(device).type != "cpu" or dtype != torch.float64):
            raise ValueError(f"the {self.backend} backend runs on the CPU in float64, not on {device} in {dtype}")
        return Simulator(robot, backend=self.backend, batch=batch, substep=self.substep, **self.physics(robot),
                         device=device if on_torch else None, dtype=dtype if on_torch else None, threads=threads)

    def validate(self) -> None:
        """Refuse a bad configuration before any simulation starts: ConfigError naming the field."""
        try:
            get_protocol(self.protocol)
        except ValueError as err:
            raise ConfigError("protocol", f"trial config: protocol={self.protocol!r}: {err}") from None
        backend = (f"is now called {FORMER_BACKENDS[self.backend]!r}" if self.backend in FORMER_BACKENDS
                   else f"must be one of {', '.join(map(repr, BACKENDS))}")
        checks = [
            (isinstance(self.generations, int) and 0 <= self.generations <= BOUNDS["generations"], "generations",
             f"must be an integer in [0, {BOUNDS['generations']:,}]"),
            (isinstance(self.tournament, int) and self.tournament >= 2, "tournament",
             "must be an integer >= 2 (two parents are drawn)"),
            (isinstance(self.population, int) and self.tournament <= self.population <= BOUNDS["population"],
             "population", f"must be an integer from the tournament size {self.tournament} to "
             f"{BOUNDS['population']:,}"),
            (isinstance(self.seed, int) and 0 <= self.seed <= BOUNDS["seed"], "seed",
             f"must be an integer in [0, {BOUNDS['seed']:,}]"),
            (isinstance(self.trial, int) and 0 <= self.trial <= BOUNDS["seed"], "trial",
             f"must be an integer in [0, {BOUNDS['seed']:,}]"),
            (np.isfinite(self.sensor_noise) and self.sensor_noise >= 0, "sensor_noise", "must be >= 0"),
            (self.backend in BACKENDS, "backend", backend),
            (np.isfinite(self.friction) and self.friction >= 0, "friction", "must be >= 0"),
            (self.fitness in FITNESS_MODES, "fitness", f"must be one of {FITNESS_MODES}"),
            (self.optimizer in OPTIMIZERS, "optimizer", f"must be one of {', '.join(OPTIMIZERS)}"),
            (isinstance(self.checkpoint_every, int) and self.checkpoint_every >= 1, "checkpoint_every",
             "must be an integer >= 1"),
            (0 <= self.mutation_rate <= 1, "mutation_rate", "must lie in [0, 1]"),
            (np.isfinite(self.substep) and self.substep > 0, "substep", "must be > 0 seconds"),
            (np.isfinite(self.mutation_scale) and self.mutation_scale >= 0, "mutation_scale", "must be >= 0"),
            (isinstance(self.fall_scores_zero, bool), "fall_scores_zero", "must be true or false"),
        ]
        for ok, name, reason in checks:
            if not ok:
                raise ConfigError(name, f"trial config: {name}={getattr(self, name)!r} {reason}")
        stage = "robot"
        try:
            try:
                robot = self.load_robot()
                legs, joints = robot.n_legs, robot.joints_per_leg   # one joint count on every leg
            except (OSError, ValueError) as err:
                raise ConfigError("robot", f"robot {self.robot}: {err}") from None
            stage = "arm"
            try:
                build_policy(self.arm, legs, joints, HISTORY_LENGTH, get_protocol(self.protocol).vec_order)
            except ValueError as err:
                raise ConfigError("arm", f"{err} (robot {Path(self.robot).name}: {legs} legs x {joints} joints)") from None
            self.physics(robot)
            stage = "substep"
            substeps_per_frame(self.substep)
        except ConfigError:
            raise
        except ValueError as err:
            raise ConfigError(stage, str(err)) from None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrialConfig":
        """A configuration from its dict, stored ones of earlier versions included (their keys and
        backend names read in today's: module docstring); ValueError for unknown keys."""
        data = stored(data)
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"trial config: unknown keys {sorted(unknown)}")
        return cls(**data)

    def streams(self) -> tuple[int, int]:
        """(GA seed, sensor-noise seed): a function of (study seed, trial index) alone."""
        ga, noise = np.random.SeedSequence(self.seed, spawn_key=(self.trial,)).generate_state(2)
        return int(ga), int(noise)


DEFAULTS = TrialConfig().to_dict()


def stored(data: Mapping) -> dict:
    """A stored configuration's dict in today's names: FORMER_KEYS renamed, FORMER_BACKENDS' names
    replaced (ValueError where a dict holds a key under both names)."""
    out = dict(data)
    for old, new in FORMER_KEYS.items():
        if old in out:
            if new in out:
                raise ValueError(f"trial config: both {old!r} and {new!r} (its former name) are set")
            out[new] = out.pop(old)
    if isinstance(out.get("backend"), str):
        out["backend"] = FORMER_BACKENDS.get(out["backend"], out["backend"])
    return out


def robot_hash(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def robot_hashes(robot):
    """sha256 of a robot's file, or a list of them where robot is a list (a study's grid axis)."""
    return [robot_hash(r) for r in robot] if isinstance(robot, (list, tuple)) else robot_hash(robot)


def diff(saved: Mapping, asked: Mapping, defaults: Mapping = DEFAULTS, free: Iterable[str] = (),
         robot_sha256=None, partial: bool = False) -> dict[str, str]:
    """{field: why} for every setting of `asked` that the saved run had otherwise, in asked's order.

    A field `saved` lacks has its default (`defaults`: one added since the run was saved); saved is
    read in today's names (stored()). `free` fields may differ. The robot is compared by content
    (even where it is free) where robot_sha256 is given (what the saved run's file hashed to: one hash, or a list for a
    list of robots), so a moved checkout or another worktree still matches; else by path.
    partial: a saved list (a study's grid axis) also matches an asked value among its values, or
    an asked list of some of them, as a partial rerun of the study asks.
    """
    saved, free = stored(saved), set(free)
    out = {}
    for k, v in asked.items():
        if k == "robot" and robot_sha256 is not None:   # by content, free or not by path
            if robot_sha256 != robot_hashes(v):
                out[k] = f"robot file {v} is not the one the run used (its sha256 differs)"
            continue
        if k in free:
            continue
        was = saved.get(k, defaults.get(k))
        if partial and isinstance(was, list):
            if not all(a in was for a in (v if isinstance(v, list) else [v])):
                out[k] = f"{k} {v!r} (asked) is not among {was!r} (saved)"
        elif was != v:
            out[k] = f"{k} {was!r} (saved) != {v!r} (asked)"
    return out


def shared(configs: Sequence[TrialConfig]) -> TrialConfig:
    """The settings trials of one batch share (every one but seed and trial); ValueError otherwise."""
    first = configs[0]
    for c in configs[1:]:
        differ = list(diff(first.to_dict(), c.to_dict(), free=("seed", "trial")))
        if differ:
            raise ValueError(f"trials in one batch must share every setting but seed and trial; differ: {differ}")
    return first


def physics_record(config: TrialConfig) -> dict:
    """The contact and servo parameters the trial's simulator runs and the solve's revision and
    constants, as its manifest and result keep them: a resume must continue the same physics even
    where the settings' text is the same but means other numbers (contact "" is the robot's
    default set, which code may move), or the solve changed."""
    return _physics_record(config.robot, robot_hash(config.robot), config.feet, config.joint_limits,
                           config.contact, config.servo, config.friction, config.effort)


@lru_cache(maxsize=16)   # a study checks hundreds of trials of one robot: load it once
def _physics_record(robot: str, sha: str, feet: str, joint_limits: str, contact: str, servo: str,
                    friction: float, effort: str) -> dict:
    config = TrialConfig(robot=robot, feet=feet, joint_limits=joint_limits, contact=contact, servo=servo,
                         friction=friction, effort=effort)
    record = {part: dataclasses.asdict(params) for part, params in config.physics(config.load_robot()).items()}
    return {**record, "solver": solver_record()}


def physics_diff(saved: dict | None, config: TrialConfig) -> list:
    """Why the physics a run recorded (physics_record) is not what `config` runs now ([] if it is)."""
    now = physics_record(config)
    if saved is None:
        return ["it was written before trials recorded their physics, so it may have run other "
                "contact or servo parameters"]
    return [f"{part} {k} {saved.get(part, {}).get(k)!r} (saved) != {v!r} (now)"
            for part, params in now.items() for k, v in params.items() if saved.get(part, {}).get(k) != v]
