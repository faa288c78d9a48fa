"""A trial's configuration, as one tree: a TrialConfig holds the trial's own fields (arm, seed,
trial index, checkpoint interval) and three parts, each the settings of one component:
`PhysicsConfig` (what the Simulator runs), `ProtocolConfig` (how evaluations run and score) and
`GAConfig` (the optimizer and its budget). Each part checks its own fields when it is made, so
a configuration that exists is well formed; `TrialConfig.validate` adds the checks that need
the robot (it loads, the arm fits it, the contact and servo text means parameters for it) and
runs once where a configuration is read (the command line, a study file). Components take
their part and check nothing again. `diff` is the one comparison of saved against asked.

The stored form (manifest.json, result.json, best.npz) is flat: one key per setting, in
STORED_KEYS' order (`to_dict`, `TrialConfig.of`). Stored configurations of any trial written so
far read through `TrialConfig.from_dict`, which takes the keys of earlier versions in today's
names: `preset` is now `protocol` (a study is what `preset` names), a directory without
`optimizer` ran the SSGA, and the backend `pinocchio` is now called `native`. OPTIONAL keys
(`damage`, `gait_space`, `cpg_frequency`, `on_fall`) are stored only where set otherwise, so a
trial without them stores what it stored before they existed; one without `gait_space` ran the
raw mapping and never righted a fallen robot.

The gait space `auto` is resolved where a configuration is made: `raw` (the authors' mapping)
on the Mantis (its URDF by content), `stance` on any other robot; the stored form names the
resolved one where it is not `raw`.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import torch

from dynamics import MANTIS_URDF, Simulator, load_robot
from dynamics.collision import contact_points
from dynamics.damage import parse as parse_damage, resolve as resolve_damage
from dynamics.gait_space import SPACES, GaitSpace
from dynamics.parameters import contact_params, servo_params
from dynamics.robot import parse_effort, parse_feet, parse_joint_limits
from dynamics.simulator import BACKENDS, substeps_per_frame
from scope.arms import build_policy

from ..io.bounds import BOUNDS
from .controller import HISTORY_LENGTH
from ..optimizers import NAMES as OPTIMIZERS
from ..optimizers.rules import finite_number, ga_rules, whole_number
from .physics_record import robot_hash
from .protocols import get_protocol

FITNESS_MODES = ("distance", "distance_x_stability")
# May differ on resume: where the robot file lies (its hash is compared instead), how often to
# checkpoint, and how far an unfinished trial runs.
FREE_ON_RESUME = ("robot", "generations", "checkpoint_every")
# Stored keys and values of earlier versions, in today's names.
FORMER_KEYS = {"preset": "protocol"}
FORMER_BACKENDS = {"pinocchio": "native"}
GAIT_AUTO = "auto"            # the gait space by robot: raw on the Mantis, stance elsewhere
GAIT_SPACE_BEFORE = "raw"     # what a stored configuration without `gait_space` ran
FALL_POLICIES = ("stay", "right")   # never reset (the authors'), or right a fallen robot in place


class ConfigError(ValueError):
    """A bad trial configuration: `field` names the setting at fault (a study reports where it
    was set), the message says why."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _check(owner, checks) -> None:
    """ConfigError for the first failed (ok, stored key, attribute, reason) of `checks`."""
    for ok, key, attribute, reason in checks:
        if not ok:
            raise ConfigError(key, f"trial config: {key}={getattr(owner, attribute)!r} {reason}")


@dataclass(frozen=True)
class PhysicsConfig:
    """What a trial's Simulator runs: the robot as read, the backend, the substep, and the
    contact and servo sets (dynamics.parameters) with the friction."""
    robot: str = str(MANTIS_URDF)
    backend: str = "native"
    substep: float = 0.016
    friction: float = 12.0
    feet: str = ""                # comma-separated foot links, when the robot's cannot be told apart
    joint_limits: str = ""        # limits for joints without any: R (rad) or a TOML file
    effort: str = ""              # efforts for leg joints without any: N (N m or N) or a TOML file
    contact: str = ""             # contact parameters: "" (the robot's default set), "project", "webots", NAME=VALUE,...
    servo: str = ""               # servo parameters, likewise (dynamics.parameters)

    def __post_init__(self):
        backend = (f"is now called {FORMER_BACKENDS[self.backend]!r}" if self.backend in FORMER_BACKENDS
                   else f"must be one of {', '.join(map(repr, BACKENDS))}")
        _check(self, [
            (self.backend in BACKENDS, "backend", "backend", backend),
            (finite_number(self.friction) and self.friction >= 0, "friction", "friction", "must be >= 0"),
            (finite_number(self.substep) and self.substep > 0, "substep", "substep", "must be > 0 seconds"),
        ])
        try:
            substeps_per_frame(self.substep)
        except ValueError as err:
            raise ConfigError("substep", str(err)) from None

    def load_robot(self):
        """The robot as this configuration reads it (feet, joint limits and efforts included)."""
        return load_robot(self.robot, feet=parse_feet(self.feet), joint_limits=parse_joint_limits(self.joint_limits),
                          effort=parse_effort(self.effort))

    @property
    def robot_reading(self) -> tuple:
        """What load_robot reads: two configurations with the same reading load the same robot."""
        return self.robot, self.feet, self.joint_limits, self.effort

    def params(self, robot) -> dict:
        """The Simulator's contact and servo parameters for `robot` (ConfigError for bad text)."""
        out = {}
        for key, build in (("contact", lambda: contact_params(robot, self.contact, self.friction)),
                           ("servo", lambda: servo_params(robot, self.servo))):
            try:
                out[key] = build()
            except ValueError as err:
                raise ConfigError(key, f"trial config: {err}") from None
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
        return Simulator(robot, backend=self.backend, batch=batch, substep=self.substep, **self.params(robot),
                         device=device if on_torch else None, dtype=dtype if on_torch else None, threads=threads)


@dataclass(frozen=True)
class ProtocolConfig:
    """How a trial's evaluations run and score: the protocol (evolution.trial.protocols, method
    section 8), the noise on the joint readings, the fitness, and what a fall scores."""
    name: str = "reference"       # stored as `protocol`
    sensor_noise: float = 0.0     # std (rad) of Gaussian noise on the joint readings
    fitness: str = "distance"
    fall_scores_zero: bool = False  # a fallen evaluation (docs/method.md, section 5) scores 0 distance and fitness
    on_fall: str = "stay"         # stay: never reset; right: a robot that fell is righted in place after the evaluation

    def __post_init__(self):
        try:
            get_protocol(self.name)
        except ValueError as err:
            raise ConfigError("protocol", f"trial config: protocol={self.name!r}: {err}") from None
        _check(self, [
            (finite_number(self.sensor_noise) and self.sensor_noise >= 0, "sensor_noise", "sensor_noise", "must be >= 0"),
            (self.fitness in FITNESS_MODES, "fitness", "fitness", f"must be one of {FITNESS_MODES}"),
            (isinstance(self.fall_scores_zero, bool), "fall_scores_zero", "fall_scores_zero", "must be true or false"),
            (self.on_fall in FALL_POLICIES, "on_fall", "on_fall", f"must be one of {', '.join(FALL_POLICIES)}"),
        ])

    def rules(self):
        """The protocol itself (evolution.trial.protocols.Protocol)."""
        return get_protocol(self.name)


@dataclass(frozen=True)
class GaitConfig:
    """How the policy's outputs become joint targets (dynamics.gait_space): the gait space and
    the pattern generator's frequency (0: the space's own)."""
    space: str = GAIT_AUTO        # stored as `gait_space`: raw, stance, or auto (resolved by robot)
    frequency: float = 0.0        # stored as `cpg_frequency` (Hz)

    def __post_init__(self):
        _check(self, [
            (self.space in (GAIT_AUTO, *SPACES), "gait_space", "space",
             f"must be one of {', '.join((GAIT_AUTO, *SPACES))}"),
            (finite_number(self.frequency) and self.frequency >= 0, "cpg_frequency", "frequency",
             "must be >= 0 Hz (0: the gait space's own)"),
        ])

    def resolved(self, robot_path) -> "GaitConfig":
        """`auto` made `raw` on the Mantis and `stance` on another robot (left as it is where
        the robot file cannot be read: loading it reports why)."""
        if self.space != GAIT_AUTO:
            return self
        try:
            mantis = _is_mantis(str(robot_path))
        except (OSError, ValueError):   # missing, or no regular file: validate() says so
            return self
        return dataclasses.replace(self, space="raw" if mantis else "stance")

    def build(self, robot) -> GaitSpace:
        return GaitSpace(robot, self.space, self.frequency)


@lru_cache(maxsize=64)
def _is_mantis(path: str) -> bool:
    return robot_hash(path) == robot_hash(MANTIS_URDF)


@dataclass(frozen=True)
class GAConfig:
    """The optimizer (evolution.optimizers) and its budget: the initial population, then two
    evaluations per generation. Tournament and mutation are the SSGA's (method section 6); the
    GA's rules are evolution.optimizers.rules', and the optimizers are built from this part."""
    optimizer: str = "ssga"
    generations: int = 5000
    population: int = 100
    tournament: int = 5
    mutation_rate: float = 0.003
    mutation_scale: float = 0.5

    def __post_init__(self):
        _check(self, [
            (self.optimizer in OPTIMIZERS, "optimizer", "optimizer", f"must be one of {', '.join(OPTIMIZERS)}"),
            (whole_number(self.generations) and 0 <= self.generations <= BOUNDS["generations"], "generations",
             "generations", f"must be an integer in [0, {BOUNDS['generations']:,}]"),
        ] + [(ok, setting, setting, why) for ok, setting, _, why in
             ga_rules(self.population, self.tournament, self.mutation_rate, self.mutation_scale)])

    @property
    def evaluations(self) -> int:
        """Evaluations of the whole trial: the initial population, then two per generation."""
        return self.population + 2 * self.generations


# Stored key -> (part, attribute): where each flat setting lives in the tree (None: TrialConfig's own).
_PLACES = {
    "robot": ("physics", "robot"), "arm": (None, "arm"), "protocol": ("protocol", "name"),
    "generations": ("ga", "generations"), "population": ("ga", "population"), "seed": (None, "seed"),
    "trial": (None, "trial"), "sensor_noise": ("protocol", "sensor_noise"), "backend": ("physics", "backend"),
    "substep": ("physics", "substep"), "friction": ("physics", "friction"), "fitness": ("protocol", "fitness"),
    "checkpoint_every": (None, "checkpoint_every"), "tournament": ("ga", "tournament"),
    "mutation_rate": ("ga", "mutation_rate"), "mutation_scale": ("ga", "mutation_scale"),
    "feet": ("physics", "feet"), "joint_limits": ("physics", "joint_limits"), "effort": ("physics", "effort"),
    "contact": ("physics", "contact"), "servo": ("physics", "servo"),
    "fall_scores_zero": ("protocol", "fall_scores_zero"), "optimizer": ("ga", "optimizer"),
    "damage": (None, "damage"),
    "gait_space": ("gait", "space"), "cpg_frequency": ("gait", "frequency"), "on_fall": ("protocol", "on_fall"),
}
# Keys stored only where set otherwise than here, so that a trial without them stores what it
# stored before they existed (and a stored configuration without them reads as these values).
OPTIONAL = {"damage": "", "gait_space": GAIT_SPACE_BEFORE, "cpg_frequency": 0.0, "on_fall": "stay"}
STORED_KEYS = tuple(_PLACES)   # the stored form's keys, in its order
_PARTS = {"physics": PhysicsConfig, "protocol": ProtocolConfig, "ga": GAConfig, "gait": GaitConfig}


@dataclass(frozen=True)
class TrialConfig:
    """One trial: its arm, the study seed and its index (which fix its random streams), how
    often it checkpoints, and its physics, protocol and GA. `TrialConfig.of(**settings)` makes
    one from flat settings (the stored keys), as a study file or the command line names them."""
    arm: str = "scope-6x9"
    seed: int = 0                 # study seed
    trial: int = 0                # trial index
    checkpoint_every: int = 10    # generations
    damage: str = ""              # what breaks and when (dynamics.damage), "" none
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    ga: GAConfig = field(default_factory=GAConfig)
    gait: GaitConfig = field(default_factory=GaitConfig)

    def __post_init__(self):
        object.__setattr__(self, "gait", self.gait.resolved(self.physics.robot))
        _check(self, [
            (isinstance(self.arm, str), "arm", "arm", "must be a string"),
            (whole_number(self.seed) and 0 <= self.seed <= BOUNDS["seed"], "seed", "seed",
             f"must be an integer in [0, {BOUNDS['seed']:,}]"),
            (whole_number(self.trial) and 0 <= self.trial <= BOUNDS["seed"], "trial", "trial",
             f"must be an integer in [0, {BOUNDS['seed']:,}]"),
            (whole_number(self.checkpoint_every) and self.checkpoint_every >= 1, "checkpoint_every", "checkpoint_every",
             "must be an integer >= 1"),
        ])
        try:
            parse_damage(self.damage)
        except ValueError as err:
            raise ConfigError("damage", f"trial config: {err}") from None

    @classmethod
    def of(cls, **settings) -> "TrialConfig":
        """A configuration from flat settings (any of STORED_KEYS; the rest default); ValueError
        for an unknown key, ConfigError for a bad value."""
        unknown = set(settings) - set(_PLACES)
        if unknown:
            raise ValueError(f"trial config: unknown keys {sorted(unknown)}")
        own, parts = {}, {name: {} for name in _PARTS}
        for key, value in settings.items():
            part, attribute = _PLACES[key]
            (own if part is None else parts[part])[attribute] = value
        return cls(**own, **{name: _PARTS[name](**kw) for name, kw in parts.items()})

    def replace(self, **settings) -> "TrialConfig":
        """This configuration with some flat settings changed (another robot without a gait
        space gets the `auto` one of that robot)."""
        if "robot" in settings:
            settings.setdefault("gait_space", GAIT_AUTO)
        return TrialConfig.of(**{**self.to_dict(), **settings})

    def gait_space(self, robot=None) -> GaitSpace:
        """The trial's gait space (dynamics.gait_space) on its robot (load_robot()'s, if given)."""
        return self.gait.build(self.load_robot() if robot is None else robot)

    @property
    def evaluations(self) -> int:
        return self.ga.evaluations

    def load_robot(self):
        """The trial's robot (PhysicsConfig.load_robot)."""
        return self.physics.load_robot()

    def simulator(self, batch: int = 1, device="cpu", dtype=torch.float64, robot=None, threads: int = 1) -> Simulator:
        """The one way to build a Simulator with a trial's physics (PhysicsConfig.simulator)."""
        return self.physics.simulator(batch, device, dtype, robot, threads)

    def validate(self) -> None:
        """The checks that need the robot, before any simulation starts: it loads, the arm fits
        it, the contact and servo text means parameters for it. ConfigError naming the field.
        Each physics, arm and protocol is checked once per process (its trials differ only in
        seed and index), so a second call, as run_trials makes after a reader's, costs nothing."""
        try:
            sha = robot_hash(self.physics.robot)
        except OSError:
            sha = None   # unreadable: load_robot says why
        except ValueError as err:   # a pipe, a device, a directory or too large: never read
            raise ConfigError("robot", f"trial config: robot: {err}") from None
        genes = _validate(self.physics, sha, self.arm, self.protocol.name, self.damage, self.gait)
        held = self.ga.population * genes * 8 * POPULATION_COPIES
        if held > POPULATION_BYTES:   # before the optimizer allocates it
            raise ConfigError("population", f"population {self.ga.population:,} x {genes:,} genes of arm {self.arm!r} "
                                            f"needs about {held / 1e9:,.0f} GB, above the limit of "
                                            f"{POPULATION_BYTES / 1e9:.0f} GB")

    @property
    def injury(self):
        """The trial's damage (dynamics.damage.Damage), or None."""
        return parse_damage(self.damage)

    def to_dict(self) -> dict:
        """The stored form: {key: value} in STORED_KEYS' order (OPTIONAL keys where set)."""
        out = {key: getattr(self if part is None else getattr(self, part), attribute)
               for key, (part, attribute) in _PLACES.items()}
        return {k: v for k, v in out.items() if not (k in OPTIONAL and v == OPTIONAL[k])}

    @classmethod
    def from_dict(cls, data: Mapping) -> "TrialConfig":
        """A configuration from its stored form, stored ones of earlier versions included (their
        keys and backend names read in today's: module docstring); ValueError for unknown keys."""
        data = stored(data)
        data.setdefault("gait_space", GAIT_SPACE_BEFORE)
        return cls.of(**data)

    def streams(self) -> tuple[int, int]:
        """(GA seed, sensor-noise seed): a function of (study seed, trial index) alone."""
        ga, noise = np.random.SeedSequence(self.seed, spawn_key=(self.trial,)).generate_state(2)
        return int(ga), int(noise)


DEFAULTS = TrialConfig().to_dict() | OPTIONAL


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
    # an OPTIONAL key the saved run set is compared even where the asked form leaves it out
    asked = dict(asked) | {k: asked.get(k, default) for k, default in OPTIONAL.items() if k in saved}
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


# What an optimizer's population may hold: the SSGA keeps it as float64 and a step makes a second
# copy (evolution.optimizers.ssga.tell); 16 GB is 100,000 individuals of 10,000 genes.
POPULATION_COPIES, POPULATION_BYTES = 2, 16e9


@lru_cache(maxsize=64)   # successes only: a refusal raises again at the next call
def _validate(physics: PhysicsConfig, sha: str, arm: str, protocol: str, damage: str = "",
              gait: GaitConfig = GaitConfig("raw")) -> int:
    """The arm's genome size on the physics' robot, once the robot loads, the arm fits it, the
    damage names its parts and the gait space has what it needs of the robot."""
    try:
        robot = physics.load_robot()
        legs, joints = robot.n_legs, robot.joints_per_leg   # one joint count on every leg
    except (OSError, ValueError) as err:
        raise ConfigError("robot", f"robot {physics.robot}: {err}") from None
    try:
        policy = build_policy(arm, legs, joints, HISTORY_LENGTH, get_protocol(protocol).vec_order)
    except ValueError as err:
        raise ConfigError("arm", f"{err} (robot {Path(physics.robot).name}: {legs} legs x {joints} joints)") from None
    params = physics.params(robot)
    if damage:
        try:
            resolve_damage(parse_damage(damage), robot, contact_points(robot, params["contact"].whole_body))
        except ValueError as err:
            raise ConfigError("damage", f"trial config: {err}") from None
    try:
        gait.build(robot).frequency(get_protocol(protocol).frequency)
    except ValueError as err:
        raise ConfigError("gait_space", f"trial config: gait_space={gait.space!r}: {err}") from None
    return policy.genome_size
