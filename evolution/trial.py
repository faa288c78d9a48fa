"""One trial: the steady-state GA evolving a gait online on one robot that is never reset.

B compatible trials (same robot, arm and settings; their own seeds) step in lockstep on one
simulator of batch B. Each trial draws from its own generators, seeded from (study seed,
trial index), and steps its own robot, so its logs do not depend on B or on the process.

Per trial directory: log.csv (the authors' format, written as the run goes), best.npz,
manifest.json, checkpoint.pt (every few generations, atomically) and, at the end,
result.json. A killed trial resumes from its checkpoint and ends with the same logs.

One process at a time writes a trial directory (an OS lock). Resuming checks what it
resumes: the saved configuration field by field, the checkpoint, and the log's length and
last row; any mismatch is refused with the reason. A finished trial whose files disagree
with each other is reported, moved to DIR/corrupt-N/ and run again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from dynamics import MANTIS_URDF, SimulationDiverged, Simulator, load_robot
from dynamics.parameters import contact_params, servo_params
from dynamics.state import solver_record
from dynamics.simulator import BACKENDS, substeps_per_frame
from dynamics.robot import parse_effort, parse_feet, parse_joint_limits, warn
from scope.arms import build_policy, default_arm

from .bounds import BOUNDS
from .cli import Parser, nonempty_path, summary
from . import logs
from .controller import HISTORY_LENGTH, GaitController
from .files import (DirectoryBusy, DirectoryLock, append_text, check_output_dir, fsync_file, read_npz,
                    read_torch, remove_temporaries, versions, write_json, write_npz, write_text, write_torch)
from .protocols import PROTOCOLS, get_protocol
from .recording import EvaluationRecorder
from .ssga import SSGA
from .stability import inside_support, inside_support_torch

FITNESS_MODES = ("distance", "distance_x_stability")
TRIAL_FILES = ("result.json", "log.csv", "best.npz", "manifest.json", "checkpoint.pt")
# May differ on resume: where the robot file lies (its hash is compared instead), how often to
# checkpoint, and how far an unfinished trial runs.
FREE_ON_RESUME = ("robot", "generations", "checkpoint_every")


class ConfigError(ValueError):
    """A bad trial configuration: `field` names the setting at fault (a study reports where it
    was set), the message says why."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


class TrialError(ValueError):
    """A trial directory that cannot be used as asked; the message names it and the reason."""


class CorruptTrial(TrialError):
    """A finished trial whose files are unreadable or disagree with each other."""


@dataclass(frozen=True)
class TrialConfig:
    robot: str = str(MANTIS_URDF)
    arm: str = "scope-6x9"
    preset: str = "reference"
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
            get_protocol(self.preset)
        except ValueError as err:
            raise ConfigError("preset", f"trial config: preset={self.preset!r}: {err}") from None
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
            (self.backend in ("native", "pinocchio", "torch"), "backend",
             "must be 'native' (formerly 'pinocchio') or 'torch'"),
            (np.isfinite(self.friction) and self.friction >= 0, "friction", "must be >= 0"),
            (self.fitness in FITNESS_MODES, "fitness", f"must be one of {FITNESS_MODES}"),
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
                build_policy(self.arm, legs, joints, HISTORY_LENGTH, get_protocol(self.preset).vec_order)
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
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"trial config: unknown keys {sorted(unknown)}")
        return cls(**data)

    def streams(self) -> tuple[int, int]:
        """(GA seed, sensor-noise seed): a function of (study seed, trial index) alone."""
        ga, noise = np.random.SeedSequence(self.seed, spawn_key=(self.trial,)).generate_state(2)
        return int(ga), int(noise)


def _shared(configs: Sequence[TrialConfig]) -> TrialConfig:
    first = configs[0]
    for c in configs[1:]:
        differ = [k for k, v in c.to_dict().items() if k not in ("seed", "trial") and v != getattr(first, k)]
        if differ:
            raise ValueError(f"trials in one batch must share every setting but seed and trial; differ: {differ}")
    return first


def robot_hash(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _differences(saved: dict, config: TrialConfig, saved_hash: str | None, free=FREE_ON_RESUME) -> list:
    """'field saved != asked' for every setting of a saved run that differs from config."""
    free = tuple(k for k in free if not (k == "robot" and saved_hash is None))
    default = TrialConfig().to_dict()   # a field added since the run was saved has its default
    out = [f"{k} {saved.get(k, default[k])!r} (saved) != {v!r} (asked)" for k, v in config.to_dict().items()
           if k not in free and saved.get(k, default[k]) != v]
    if saved_hash is not None and saved_hash != robot_hash(config.robot):
        out.append(f"robot file {config.robot} is not the one the trial ran (its sha256 differs)")
    return out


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


def _physics_differences(saved: dict | None, config: TrialConfig) -> list:
    now = physics_record(config)
    if saved is None:
        return ["it was written before trials recorded their physics, so it may have run other "
                "contact or servo parameters"]
    return [f"{part} {k} {saved.get(part, {}).get(k)!r} (saved) != {v!r} (now)"
            for part, params in now.items() for k, v in params.items() if saved.get(part, {}).get(k) != v]


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CorruptTrial(f"{path}: {what} is unreadable ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise CorruptTrial(f"{path}: {what} holds no trial configuration")
    return data


def _check_same_trial(d: Path, saved: dict, config: TrialConfig, free=FREE_ON_RESUME) -> None:
    differ = _differences(saved["config"], config, saved.get("robot_sha256"), free)
    differ = differ or _physics_differences(saved.get("physics"), config)
    if differ:
        raise TrialError(f"{d} holds another trial: {'; '.join(differ)}; use another output directory")


def _read_log(path: Path) -> np.ndarray:
    try:
        return logs.read_log(path)
    except (OSError, EOFError, UnicodeDecodeError, ValueError) as err:
        raise CorruptTrial(f"not a whole trial log: {err}") from None


def _read_finished(d: Path, config: TrialConfig) -> dict:
    """result.json once the trial's files agree with it; TrialError for another trial's files."""
    result = _read_json(d / "result.json", "result.json")
    missing = [k for k in ("final_best", "best_fitness", "evaluations", "wall_seconds") if k not in result]
    if missing:
        raise CorruptTrial(f"{d / 'result.json'}: lacks {missing}")
    _check_same_trial(d, result, config, free=("robot", "checkpoint_every"))
    log = _read_log(d / "log.csv")
    expected = config.population + 2 * config.generations
    if not (len(log) == result["evaluations"] == expected):
        raise CorruptTrial(f"{d / 'log.csv'}: {len(log)} rows, result.json says {result['evaluations']!r}, "
                           f"the trial has {expected} evaluations")
    if logs.final_best(log) != result["final_best"]:
        raise CorruptTrial(f"{d / 'result.json'}: final_best {result['final_best']!r} is not the log's best distance")
    try:
        genome = read_npz(d / "best.npz")["genome"]
    except (OSError, ValueError, KeyError, EOFError) as err:
        raise CorruptTrial(f"{d / 'best.npz'}: unreadable ({err})") from None
    if not np.all(np.isfinite(genome)):
        raise CorruptTrial(f"{d / 'best.npz'}: the genome has non-finite genes")
    _check_records(d, result)
    return result


def _check_records(d: Path, result: dict) -> None:
    """CorruptTrial unless manifest.json and best.npz record the trial that result.json records:
    every setting but those free on a resume, the robot file's hash and the physics."""
    default = TrialConfig().to_dict()
    ran = {k: result["config"].get(k, v) for k, v in default.items()}
    manifest = _read_json(d / "manifest.json", "manifest.json")
    try:
        best = json.loads(str(read_npz(d / "best.npz")["config"]))
    except (OSError, ValueError, KeyError) as err:
        raise CorruptTrial(f"{d / 'best.npz'}: no readable configuration ({err})") from None
    for name, saved in (("manifest.json", manifest["config"]), ("best.npz", best)):
        if not isinstance(saved, dict):
            raise CorruptTrial(f"{d / name}: holds no trial configuration")
        differ = [f"{k} {saved.get(k, default[k])!r} != {v!r}" for k, v in ran.items()
                  if k not in FREE_ON_RESUME and saved.get(k, default[k]) != v]
        if name == "manifest.json":
            differ += [f"{k} differs" for k in ("robot_sha256", "physics") if manifest.get(k) != result.get(k)]
        if differ:
            raise CorruptTrial(f"{d / name} records another trial than result.json: {'; '.join(differ)}")


def check_finished(config: TrialConfig, d: Path) -> dict:
    """result.json of the finished trial in d once its files are checked as a resume checks them;
    CorruptTrial for damaged files, TrialError for another trial's. Nothing is moved or written."""
    return _read_finished(Path(d), config)


def finished_result(config: TrialConfig, d: Path) -> dict | None:
    """The result of the finished trial in d (call it holding d's lock), or None to run it.

    A finished trial whose files are damaged is reported on stderr, its files moved to
    d/corrupt-N/, and None returned; files of another trial raise TrialError.
    """
    d = Path(d)
    if not (d / "result.json").exists():
        return None
    try:
        return _read_finished(d, config)
    except CorruptTrial as err:
        n = 1
        while (d / f"corrupt-{n}").exists():
            n += 1
        aside = d / f"corrupt-{n}"
        aside.mkdir()
        for name in TRIAL_FILES:
            if (d / name).exists():
                os.replace(d / name, aside / name)
        print(f"warning: damaged finished trial: {err}; moved its files to {aside} and running it again",
              file=sys.stderr)
        return None


_CHECKPOINT_KEYS = ("frame", "done", "wall", "log_bytes", "active", "window_start", "stable", "best_distance")


def read_checkpoint(config: TrialConfig, d: Path) -> dict:
    """The checkpoint of an unfinished trial, once it and the log are checked to belong together."""
    d, path = Path(d), Path(d) / "checkpoint.pt"
    try:
        state = read_torch(path)
    except Exception as err:  # torch.load reports a damaged file with many exception types
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise TrialError(f"{path}: unreadable checkpoint ({reason}); delete {d} to run the trial again") from None
    missing = [k for k in _CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise TrialError(f"{path}: not a trial checkpoint (lacks {missing}); delete {d} to run the trial again")
    log, counted = d / "log.csv", int(state["log_bytes"])
    if not log.is_file():
        raise TrialError(f"{log}: missing, but {path.name} counts {counted} bytes of it; cannot resume")
    size = log.stat().st_size
    if size < counted:
        raise TrialError(f"{log}: {size} bytes, but {path.name} counts {counted}: the log lost rows; "
                         f"cannot resume (delete {d} to run the trial again)")
    if "log_tail" in state:
        tail = bytes(state["log_tail"].tolist())
        with open(log, "rb") as f:
            f.seek(counted - len(tail))
            if f.read(len(tail)) != tail:
                raise TrialError(f"{log}: its row at byte {counted} is not the one {path.name} saw; cannot resume")
    done, total = int(state["done"]), config.population + 2 * config.generations
    if done > total:
        ran = max(0, done - config.population) // 2
        raise TrialError(f"generations={config.generations}: {d} has already run {ran} generations "
                         f"({done} evaluations); ask for at least {ran}")
    return state


def preflight(config: TrialConfig, d: Path, resume: bool = True) -> None:
    """Every check of a run into d that needs no simulation (and changes nothing)."""
    d = Path(d)
    try:
        check_output_dir(d)
    except ValueError as err:
        raise TrialError(str(err)) from None
    if not resume or not d.is_dir():
        return
    if (d / "result.json").exists():
        try:
            _read_finished(d, config)
        except CorruptTrial:
            pass  # repaired when it runs
        return
    _check_manifest(d, config)
    if (d / "checkpoint.pt").exists():
        read_checkpoint(config, d)


def _check_manifest(d: Path, config: TrialConfig) -> None:
    """An unfinished trial resumes only as the trial its manifest records (TrialError)."""
    if (d / "manifest.json").exists():
        _check_same_trial(d, _read_json(d / "manifest.json", "manifest.json"), config)
    elif (d / "checkpoint.pt").exists():
        raise TrialError(f"{d / 'checkpoint.pt'}: no manifest.json says which trial it belongs to; cannot "
                         f"resume (delete {d} to run the trial again)")


def _tensor(value) -> torch.Tensor:
    """Python numbers as 0-d tensors that give the same number back (floats in float64)."""
    if isinstance(value, torch.Tensor):
        return value
    dtype = torch.bool if isinstance(value, bool) else torch.int64 if isinstance(value, int) else torch.float64
    return torch.tensor(value, dtype=dtype)


def _slice(state: dict, b: int) -> dict:
    return {k: (v[b:b + 1].clone() if v.ndim else v) for k, v in state.items()}


def _join(states: list[dict]) -> dict:
    return {k: (torch.cat([s[k] for s in states]) if v.ndim else v) for k, v in states[0].items()}


def _split(checkpoint: dict) -> tuple[dict, dict]:
    """(the loop's fields, {part: its state dict}) of a checkpoint's "part.key" entries."""
    fields, parts = {}, {"sim": {}, "controller": {}, "ga": {}}
    for key, value in checkpoint.items():
        part, dot, name = key.partition(".")
        if dot:
            parts[part][name] = value
        else:
            fields[key] = value
    return fields, parts


class LoopObserver:
    """Hooks for a caller that measures the trial loop (benchmarks.speed.trial_speed); the loop runs
    the same without one. `timed(stage, fn)` returns the callable the loop then uses for that
    stage (physics, policy, cpg or stability); `loop_done(wall, cpu)` gets the frame loop's own
    wall and CPU seconds (the batch's setup left out) when a run ends."""

    def timed(self, stage: str, fn: Callable) -> Callable:
        return fn

    def loop_done(self, wall: float, cpu: float) -> None:
        pass


@dataclass
class LoopState:
    """What a batch's frame loop changes besides the simulator, controller and GA, whose states
    they keep themselves: one object, made whole by _Batch._fresh or _Batch._load."""
    frame: int                   # frames stepped since the trials started
    done: int                    # evaluations finished
    wall: float                  # seconds of frame loop, over every run of the trials
    cpu: float
    log_tail: list               # per trial, the last row written to its log (bytes)
    active: torch.Tensor         # (B, genome) the individuals the controller runs
    best_distance: np.ndarray    # (B,) best DistanceDifference so far
    resumed: bool = False        # loaded from checkpoints taken between two evaluations
    pending: torch.Tensor | None = None        # (B, genome) the individuals under evaluation
    window_start: object = None  # (B, 2) base position where the evaluation window began
    window_frames: int = 0       # frames of the window recorded for the support test
    started: float = 0.0         # perf_counter and process_time when this run began
    cpu_started: float = 0.0


class _Batch:
    """B trials in lockstep, from a fresh start or from their checkpoints.

    The frame loop does no per-robot Python: the controller, one batched SSGA and the
    support-polygon inputs (recorded per frame, tested once per evaluation over all its
    frames) work on the whole batch. On the native backend the loop's arrays are numpy; on
    the torch backend they are tensors on its device, and each evaluation ends with one host
    synchronisation (its distances, ratios and divergence flags together).
    """

    def __init__(self, configs: Sequence[TrialConfig], dirs: Sequence[Path], resume: bool, record: bool = False,
                 device=None, dtype=None, observer: LoopObserver | None = None):
        self.configs, self.dirs = list(configs), [Path(d) for d in dirs]
        self.recorder = EvaluationRecorder(self.dirs, self.configs) if record else None
        cfg = _shared(self.configs)
        self.preset = get_protocol(cfg.preset)
        self.robot = cfg.load_robot()
        B = len(self.configs)
        self.sim = cfg.simulator(B, device or "cpu", dtype or torch.float64, robot=self.robot)
        self.on_numpy = isinstance(self.sim.state.q, np.ndarray)
        self.device = torch.device("cpu") if self.on_numpy else self.sim.device
        # Each stage of a frame runs through the observer's timed callable (none: the plain one).
        self.observer = observer
        timed = observer.timed if observer is not None else (lambda stage, fn: fn)
        self._step = timed("physics", self.sim.step)
        self._support_inputs = timed("stability", self._record_support)
        self._support_test = timed("stability", self._stable_frames)
        seeds = [c.streams() for c in self.configs]
        self.controller = GaitController(self.robot, cfg.arm, self.preset, B, cfg.sensor_noise,
                                         [s[1] for s in seeds], device=self.device,
                                         timed=observer.timed if observer is not None else None)
        size = self.controller.policy.genome_size
        self.ga = SSGA(size, cfg.population, cfg.tournament, cfg.mutation_rate, cfg.mutation_scale,
                       seeds=[s[0] for s in seeds], batch=B, device=self.device)
        # The support test's inputs, frame by frame over the evaluation window; the stability
        # ratio uses the feet only (the first n_feet contact points).
        E, F = self.preset.evaluation_frames, len(self.robot.foot_frames)
        self.n_feet = F
        radius = self.sim.contact_points().radius[:F]
        self._foot_radius = radius.copy() if self.on_numpy else torch.as_tensor(radius, dtype=self.sim.dtype,
                                                                                 device=self.device)
        # The fall test's inputs (docs/method.md, section 5): the base quaternion's x and y, and
        # whether a contact sphere of the body (any not on a foot's own moving link) touches.
        points = self.sim.contact_points()
        foot_joints = set(points.joint[:F].tolist())
        body = [i for i in range(F, len(points)) if int(points.joint[i]) not in foot_joints]
        if self.on_numpy:
            self._base = np.zeros((E, B, 2))
            self._feet = np.zeros((E, B, F, 2))
            self._down = np.zeros((E, B, F), dtype=bool)
            self._tilt, self._resting = np.zeros((E, B, 2)), np.zeros((E, B), dtype=bool)
            self._body_points = np.array(body, dtype=np.int64)
        else:
            z = dict(device=self.device, dtype=self.sim.dtype)
            self._base, self._feet = torch.zeros(E, B, 2, **z), torch.zeros(E, B, F, 2, **z)
            self._down = torch.zeros(E, B, F, dtype=torch.bool, device=self.device)
            self._tilt = torch.zeros(E, B, 2, **z)
            self._resting = torch.zeros(E, B, dtype=torch.bool, device=self.device)
            self._body_points = torch.as_tensor(body, dtype=torch.int64, device=self.device)
        self._fell_column = [True] * B   # the log has the Fell column (a log begun before it had none)
        self.total = cfg.population + 2 * cfg.generations
        self.cfg = cfg
        if resume and all((d / "checkpoint.pt").exists() for d in self.dirs):
            self.loop = self._load()
        else:
            self.loop = self._fresh()

    # --- state ---------------------------------------------------------------------------
    def _fresh(self) -> LoopState:
        B = len(self.configs)
        loop = LoopState(frame=0, done=0, wall=0.0, cpu=0.0, log_tail=[logs.HEADER.encode()] * B,
                         active=torch.zeros(B, self.controller.policy.genome_size, dtype=torch.float64,
                                            device=self.device),
                         best_distance=np.full(B, -np.inf))
        for c, d in zip(self.configs, self.dirs):
            d.mkdir(parents=True, exist_ok=True)
            (d / "result.json").unlink(missing_ok=True)
            write_text(d / "log.csv", logs.HEADER)
            write_json(d / "manifest.json", {"config": c.to_dict(), "robot_sha256": robot_hash(c.robot),
                                             "physics": physics_record(c),
                                             "preset": self.preset.to_dict(),
                                             "streams": c.streams(), "versions": versions(),
                                             "genome_size": self.controller.policy.genome_size})
        return loop

    def _save(self):
        """One checkpoint per trial, in the format of a trial run alone (batch 1): the loop's
        fields, then each part's state dict under its name ("sim.q", "ga.population", ...)."""
        sim, ctrl, ga = self.sim.state_dict(), self.controller.state_dict(), self.ga.trial_state_dicts()
        best_genome, best_fitness = self.ga.best_genome.cpu(), self.ga.best_fitness.cpu()
        loop = self.loop
        for b, d in enumerate(self.dirs):
            fsync_file(d / "log.csv")  # on disk before the checkpoint that counts its bytes
            fields = {"frame": torch.tensor(loop.frame), "done": torch.tensor(loop.done),
                      "wall": torch.tensor(loop.wall + time.perf_counter() - loop.started),
                      "cpu": torch.tensor(loop.cpu + time.process_time() - loop.cpu_started),
                      "log_bytes": torch.tensor((d / "log.csv").stat().st_size),
                      "log_tail": torch.tensor(list(loop.log_tail[b]), dtype=torch.uint8),
                      "active": loop.active[b:b + 1].cpu().clone(),
                      "window_start": torch.zeros(1, 2, dtype=torch.float64),   # a window starts here
                      "stable": torch.zeros(1, dtype=torch.float64),
                      "best_distance": torch.as_tensor(loop.best_distance[b:b + 1])}
            parts = {"sim": _slice(sim, b), "controller": _slice(ctrl, b), "ga": {k: _tensor(v) for k, v in ga[b].items()}}
            write_torch(d / "checkpoint.pt", fields | {f"{part}.{k}": v for part, state in parts.items()
                                                       for k, v in state.items()})
            self._write_best(b, best_genome, best_fitness)

    def _load(self) -> LoopState:
        states = [read_checkpoint(c, d) for c, d in zip(self.configs, self.dirs)]
        frames = {int(s["frame"]) for s in states}
        if len(frames) != 1:
            raise RuntimeError(f"checkpoints of this batch are at different frames {sorted(frames)}")
        try:
            joined = self._restore(states)
        except (KeyError, RuntimeError, ValueError, IndexError) as err:
            raise TrialError(f"{self.dirs[0] / 'checkpoint.pt'}: does not fit this trial ({err}); "
                             f"delete the directory to run the trial again") from None
        self._fell_column = [logs.FELL in logs.log_columns(d / "log.csv") for d in self.dirs]
        first = states[0]
        return LoopState(frame=int(first["frame"]), done=int(first["done"]), wall=float(first["wall"]),
                         cpu=float(first.get("cpu", 0.0)),
                         log_tail=[bytes(s["log_tail"].tolist()) if "log_tail" in s else b"" for s in states],
                         active=joined["active"].to(self.device), best_distance=joined["best_distance"].numpy(),
                         resumed=True)

    def _restore(self, states: list) -> dict:
        """The simulator, controller and GA from the checkpoints; returns the loop's joined fields."""
        joined, parts = _split(_join(states))
        self.sim.load_state_dict(parts["sim"])
        self.controller.load_state_dict(parts["controller"])
        # each trial's GA state as it saved it (0-d tensors: its numbers)
        self.ga.load_trial_state_dicts([{k[3:]: (v.item() if v.ndim == 0 else v) for k, v in s.items()
                                         if k.startswith("ga.")} for s in states])
        for s, d in zip(states, self.dirs):
            with open(d / "log.csv", "r+b") as log:   # drop rows written after the checkpoint
                log.truncate(int(s["log_bytes"]))   # (read_checkpoint checked it only shrinks)
        return joined

    def _write_best(self, b: int, best_genome: torch.Tensor, best_fitness: torch.Tensor):
        write_npz(self.dirs[b] / "best.npz", genome=best_genome[b].numpy(),
                  fitness=np.float64(best_fitness[b]), best_distance=self.loop.best_distance[b],
                  generation=np.int64(self.ga.generation), config=np.array(json.dumps(self.configs[b].to_dict())))

    # --- the run -------------------------------------------------------------------------
    def _base_xy(self):
        """(B, 2) base position: a numpy copy, or a tensor on the device."""
        q = self.sim.state.q
        return q[:, :2].copy() if self.on_numpy else q[:, :2].clone()

    def _record_support(self):
        """The support test's inputs of this frame, read from the physics state."""
        state, k = self.sim.state, self.loop.window_frames
        self._base[k] = state.q[:, :2]
        feet = self.sim.foot_positions(as_tensor=False)
        self._feet[k] = feet[..., :2]
        # A foot is down when its sphere reaches the ground, pushing or not: the authors' feet
        # carry Webots TouchSensors of the default type "bumper", which report a collision, not a
        # force (a stiff, damped contact leaves a lifting foot in the ground without force).
        if self.on_numpy:
            np.less(feet[..., 2], self._foot_radius, out=self._down[k])
        else:
            self._down[k] = feet[..., 2] < self._foot_radius
        self._tilt[k] = state.q[:, 3:5]
        if len(self._body_points):
            self._resting[k] = state.touching[:, self._body_points].any(1)
        self.loop.window_frames = k + 1

    def _stable_frames(self):
        """(B,) frames of this window with the base above the support polygon: one vectorised
        test over all its frames and robots."""
        k, B, F = self.loop.window_frames, len(self.configs), self.n_feet
        if self.on_numpy:
            inside = inside_support(self._base[:k].reshape(-1, 2), self._feet[:k].reshape(-1, F, 2),
                                    self._down[:k].reshape(-1, F))
            return inside.reshape(k, B).sum(axis=0).astype(np.float64)
        inside = inside_support_torch(self._base[:k].reshape(-1, 2).double(), self._feet[:k].reshape(-1, F, 2).double(),
                                      self._down[:k].reshape(-1, F))
        return inside.reshape(k, B).sum(dim=0).double()

    def _fallen(self):
        """(B,) bool: the robot fell during this window (docs/method.md, section 5): the base's
        up axis pointed below the horizon at some frame (its world z, 1 - 2 (x^2 + y^2) from
        the quaternion, below 0), or the body touched the ground in more than half the frames
        of an evaluation."""
        k, tilt = self.loop.window_frames, self._tilt[:self.loop.window_frames]
        upside = (tilt * tilt).sum(-1) > 0.5
        resting = self._resting[:k].sum(0) > self.preset.evaluation_frames / 2
        return upside.any(0) | resting

    def _evaluation_figures(self):
        """(distance, ratio, fitness, fell) as numpy (B,): one host sync on the torch backend."""
        stable = self._support_test()
        ratio = stable / self.preset.evaluation_frames
        fell = self._fallen()
        if self.on_numpy:
            self.sim.check()
            distance = np.linalg.norm(self._base_xy() - self.loop.window_start, axis=1)
        else:   # the divergence test on the device, fetched with the figures
            bad = self.sim.diverged()
            distance = torch.linalg.vector_norm((self._base_xy() - self.loop.window_start).double(), dim=1)
            packed = torch.stack([distance, ratio, bad.double(), fell.double()]).cpu().numpy()
            if packed[2].any():
                self.sim.check()   # raises, naming the robots and the cause
            distance, ratio, fell = packed[0], packed[1], packed[3] > 0
        if self.cfg.fall_scores_zero:
            distance = np.where(fell, 0.0, distance)
        fitness = distance * ratio if self.cfg.fitness == "distance_x_stability" else distance
        return distance, ratio, fitness, fell

    def _finish_evaluation(self, progress):
        distance, ratio, fitness, fell = self._evaluation_figures()
        generation, slots = self.ga.generation, (self.ga.slot + 1).tolist()   # the authors' 1-based slot
        if self.recorder:   # before the tell: generation and slot of the evaluated individual
            self.recorder.finish(distance > self.loop.best_distance, distance, self.loop.pending.detach().cpu().numpy(),
                                 {"generation": [generation] * len(slots), "individual": slots})
        self.ga.tell(torch.from_numpy(fitness))
        for b, (d, slot, dist, rat, fit, down) in enumerate(zip(self.dirs, slots, distance.tolist(), ratio.tolist(),
                                                                fitness.tolist(), fell.tolist())):
            row = logs.format_row(generation, slot, dist, rat, fit, down if self._fell_column[b] else None)
            append_text(d / "log.csv", row)
            self.loop.log_tail[b] = row.encode()
        self.loop.best_distance = np.maximum(self.loop.best_distance, distance)
        self.loop.done += 1
        if progress:
            progress(len(self.dirs))

    def run(self, progress=None) -> list[dict]:
        self.loop.started, self.loop.cpu_started = time.perf_counter(), time.process_time()
        E, S = self.preset.evaluation_frames, self.preset.subepisode_frames
        every = self.cfg.checkpoint_every
        while self.loop.done < self.total:   # (a resume asking for exactly what is done stops at once)
            if self.loop.frame % E == 0:
                if self.loop.frame > 0 and not self.loop.resumed:  # a checkpoint is taken after the tell
                    self._finish_evaluation(progress)
                    gen_done = self.loop.done - self.cfg.population
                    if self.loop.done == self.total:
                        break
                    if gen_done >= 0 and gen_done % (2 * every) == 0:
                        self._save()
                self.loop.resumed = False
                self.loop.pending = self.ga.ask()
                self.loop.window_start = self._base_xy()
                self.loop.window_frames = 0
                if self.recorder:
                    self.recorder.start(self.sim)
            if self.loop.frame % S == 0:
                self.loop.active = self.loop.pending   # the controller takes a new individual at a sub-episode start
            self._step(self.controller.control(self.sim, self.loop.frame, self.loop.active), check=False)
            self.loop.frame += 1
            self._support_inputs()
            if self.recorder:
                self.recorder.add(self.sim)
        wall, cpu = time.perf_counter() - self.loop.started, time.process_time() - self.loop.cpu_started
        self.loop.wall += wall
        self.loop.cpu += cpu
        if self.observer is not None:
            self.observer.loop_done(wall, cpu)
        best_genome, best_fitness = self.ga.best_genome.cpu(), self.ga.best_fitness.cpu()
        return [self._result(b, best_genome, best_fitness) for b in range(len(self.dirs))]

    def _result(self, b: int, best_genome: torch.Tensor, best_fitness: torch.Tensor) -> dict:
        self._write_best(b, best_genome, best_fitness)
        d = self.dirs[b]
        result = {"final_best": float(self.loop.best_distance[b]), "best_fitness": float(best_fitness[b]),
                  "evaluations": self.loop.done, "generations": self.cfg.generations,
                  "wall_seconds": self.loop.wall, "seconds_per_evaluation": self.loop.wall / max(self.loop.done, 1) / len(self.dirs),
                  "cpu_seconds_per_evaluation": self.loop.cpu / max(self.loop.done, 1) / len(self.dirs),
                  "batch": len(self.dirs),
                  "robot_sha256": robot_hash(self.configs[b].robot),
                  "refined_frames": int(self.sim.refined_frames[b]),
                  "arm": self.cfg.arm, "trial": self.configs[b].trial, "seed": self.configs[b].seed,
                  "config": self.configs[b].to_dict(), "physics": physics_record(self.configs[b])}
        # fallen evaluations; None where the log was begun before it recorded falls
        result["falls"] = logs.falls(_read_log(d / "log.csv"))
        write_json(d / "result.json", result)
        (d / "checkpoint.pt").unlink(missing_ok=True)
        return result


def run_trials(configs: Sequence[TrialConfig], out_dirs: Sequence[Path], resume: bool = True,
               progress: Callable[[int], None] | None = None, record: bool = False, device=None,
               dtype=None, observer: LoopObserver | None = None) -> list[dict]:
    """Run compatible trials in lockstep; finished ones (result.json present) are not rerun.

    Each directory is locked for the run (DirectoryBusy if another process holds it) and
    cleared of temporary files a killed writer left; what a resume would reuse is checked
    first (TrialError). record: keep each trial's best evaluation frame by frame
    (evolution.recording). device, dtype: the torch backend's device (e.g. "cuda") and
    physics dtype (default float64); the native backend runs on the CPU in float64.
    observer: a LoopObserver that times the loop's stages (each batch reports to it).
    """
    if len(configs) != len(out_dirs) or not configs:
        raise ValueError(f"need one output directory per trial, got {len(configs)} configs, {len(out_dirs)} dirs")
    for c in configs:
        c.validate()
    dirs = [Path(d) for d in out_dirs]
    with ExitStack() as locks:
        for d in dirs:
            check_output_dir(d)
            d.mkdir(parents=True, exist_ok=True)
            locks.enter_context(DirectoryLock(d))
            remove_temporaries(d)
        results = [finished_result(c, d) if resume else None for c, d in zip(configs, dirs)]
        todo = [i for i, r in enumerate(results) if r is None]
        for i in todo:
            if resume:
                _check_manifest(dirs[i], configs[i])
        # Trials that resume together must be at the same frame: a batch killed while it wrote
        # its checkpoints can leave some a checkpoint behind. Each group runs as one batch.
        groups = {}
        for i in todo:
            groups.setdefault(_resume_frame(configs[i], dirs[i]) if resume else 0, []).append(i)
        for group in groups.values():
            batch = _Batch([configs[i] for i in group], [dirs[i] for i in group], resume, record, device, dtype,
                           observer)
            for i, r in zip(group, batch.run(progress)):
                results[i] = r
    return results


def _resume_frame(config: TrialConfig, d: Path) -> int:
    """The frame an unfinished trial resumes from: its checkpoint's, else 0."""
    if not (d / "checkpoint.pt").exists():
        return 0
    return int(read_checkpoint(config, d)["frame"])


def run_trial(config: TrialConfig, out_dir: Path, resume: bool = True,
              progress: Callable[[int], None] | None = None, record: bool = False) -> dict:
    return run_trials([config], [out_dir], resume, progress, record)[0]


def main(argv=None) -> int:
    defaults = TrialConfig()
    p = Parser(prog="python -m evolution.trial", description=summary(__doc__))
    p.add_argument("--robot", default=defaults.robot, help="URDF of a legged robot")
    p.add_argument("--arm", help="scope-K1xK2[-pP][-dense], first54, sum or current (default: the robot's "
                   "scope-LEGSx(3 x joints per leg), scope-6x9 on the Mantis)")
    p.add_argument("--protocol", "--preset", dest="preset", default=defaults.preset, choices=sorted(PROTOCOLS),
                   help="protocol of method section 8 (--preset: its former name)")
    p.add_argument("--generations", type=int, default=defaults.generations,
                   help="generations after the initial population, two evaluations each (the paper's 5000: "
                   "10,100 evaluations with a population of 100)")
    p.add_argument("--population", type=int, default=defaults.population, help="the GA's population")
    p.add_argument("--seed", type=int, default=defaults.seed, help="study seed")
    p.add_argument("--trial", type=int, default=defaults.trial, help="trial index (with --seed fixes the streams)")
    p.add_argument("--sensor-noise", type=float, default=defaults.sensor_noise, help="std (rad) on joint readings")
    p.add_argument("--backend", default=defaults.backend, choices=BACKENDS, help="physics backend")
    p.add_argument("--substep", type=float, default=defaults.substep, help="physics substep (s)")
    p.add_argument("--friction", type=float, default=defaults.friction, help="Coulomb friction coefficient")
    p.add_argument("--fitness", default=defaults.fitness, choices=FITNESS_MODES,
                   help="distance walked per evaluation, or times the share of frames above the support polygon")
    p.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every, help="generations between checkpoints")
    p.add_argument("--tournament", type=int, default=defaults.tournament, help="tournament size of the GA")
    p.add_argument("--mutation-rate", type=float, default=defaults.mutation_rate,
                   help="probability that a gene of a child mutates")
    p.add_argument("--mutation-scale", type=float, default=defaults.mutation_scale,
                   help="standard deviation of a mutation's Gaussian step")
    p.add_argument("--feet", default=defaults.feet, help="comma-separated foot links (python -m dynamics.robot "
                   "URDF lists what is found)")
    p.add_argument("--joint-limits", default=defaults.joint_limits,
                   help="limits for joints that have none: R (every one gets [-R, R] rad) or a TOML file")
    p.add_argument("--effort", default=defaults.effort, help="efforts for leg joints that have none: N "
                   "(every one gets N, in N m or N) or a TOML file (default = N, [joints] name = N)")
    p.add_argument("--contact", default=defaults.contact, help="contact parameters: webots, or NAME=VALUE,... "
                   "changes of the robot's defaults (dynamics.parameters)")
    p.add_argument("--servo", default=defaults.servo, help="servo parameters, likewise")
    p.add_argument("--fall-scores-zero", action="store_true", help="an evaluation in which the robot fell "
                   "(its base upside down, or its body on the ground most of the time: docs/method.md, "
                   "section 5) scores distance and fitness 0; falls are logged either way (log.csv's Fell)")
    p.add_argument("--out", type=nonempty_path, required=True, help="output directory of the trial")
    p.add_argument("--resume", action="store_true", help="continue a killed trial from its checkpoint "
                   "(refused if the directory holds another configuration; --generations may grow)")
    p.add_argument("--check", action="store_true", help="check the configuration and --out, run nothing")
    p.add_argument("--record", action="store_true", help="keep the best evaluation frame by frame "
                   "(best_evaluation.npz; evolution.replay DIR --recorded --html OUT.html shows it)")
    args = vars(p.parse_args(argv))
    record = args.pop("record")
    out, resume, check = args.pop("out"), args.pop("resume"), args.pop("check")
    arm = args.pop("arm")
    config = TrialConfig(**args)
    try:
        if arm is None:
            robot = config.load_robot()
            arm = default_arm(robot.n_legs, robot.joints_per_leg)
        config = dataclasses.replace(config, arm=arm)
        config.validate()
        warn(config.load_robot())
        if not resume and (out / "log.csv").exists():
            raise TrialError(f"{out} already holds a trial; pass --resume to continue it or choose another --out")
        preflight(config, out, resume)
        if check:
            print(f"ok: {config.arm} trial {config.trial} into {out}")
            return 0
        total = config.population + 2 * config.generations
        done = _resume_frame(config, out) // get_protocol(config.preset).evaluation_frames if resume else 0
        # A trial of the default 5,000 generations runs for hours: a terminal sees it move
        # (disable=None: no bar where stderr is not a terminal, as in the study's workers' logs).
        with tqdm(total=total, initial=min(done, total), unit="eval", desc=f"{config.arm} trial {config.trial}",
                  disable=None, file=sys.stderr, dynamic_ncols=True, smoothing=0.05) as bar:
            result = run_trial(config, out, resume=resume, record=record, progress=bar.update)
    except (ValueError, DirectoryBusy, OSError, SimulationDiverged) as err:  # bad input, busy or unusable --out
        p.error(str(err))
    print(f"{config.arm} trial {config.trial}: best distance {result['final_best']:.3f} m "
          f"after {result['evaluations']} evaluations ({result['wall_seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
