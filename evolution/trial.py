"""One trial: the steady-state GA evolving a gait online on one robot that is never reset.

B compatible trials (same robot, arm and settings; their own seeds) step in lockstep on one
simulator of batch B. Each trial draws from its own generators, seeded from (study seed,
trial index), and steps its own robot, so its logs do not depend on B or on the process.

Per trial directory: log.csv (the authors' format, written as the run goes), best.npz,
manifest.json, checkpoint.pt (every few generations, atomically) and, at the end,
result.json. A killed trial resumes from its checkpoint and ends with the same logs.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from dynamics import MANTIS_URDF, ContactParams, Simulator, load_robot
from scope.arms import build_policy

from .controller import HISTORY_LENGTH, GaitController
from .files import read_torch, versions, write_json, write_npz, write_torch
from .presets import PRESETS, get_preset
from .ssga import SSGA
from .stability import inside_support

LOG_HEADER = "Generation,Individual,DistanceDifference,StabilityRatio,Fitness\n"
FITNESS_MODES = ("distance", "distance_x_stability")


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
    backend: str = "pinocchio"
    substep: float = 0.016
    friction: float = 12.0
    fitness: str = "distance"
    checkpoint_every: int = 10    # generations
    tournament: int = 5
    mutation_rate: float = 0.003
    mutation_scale: float = 0.5

    def validate(self) -> None:
        """Refuse a bad configuration before any simulation starts, with the reason."""
        get_preset(self.preset)
        checks = [
            (isinstance(self.generations, int) and self.generations >= 0, "generations", "must be an integer >= 0"),
            (isinstance(self.population, int) and self.population >= self.tournament, "population",
             f"must be an integer >= the tournament size {self.tournament}"),
            (isinstance(self.seed, int) and self.seed >= 0, "seed", "must be an integer >= 0"),
            (isinstance(self.trial, int) and self.trial >= 0, "trial", "must be an integer >= 0"),
            (np.isfinite(self.sensor_noise) and self.sensor_noise >= 0, "sensor_noise", "must be >= 0"),
            (self.backend in ("pinocchio", "torch"), "backend", "must be 'pinocchio' or 'torch'"),
            (np.isfinite(self.friction) and self.friction >= 0, "friction", "must be >= 0"),
            (self.fitness in FITNESS_MODES, "fitness", f"must be one of {FITNESS_MODES}"),
            (isinstance(self.checkpoint_every, int) and self.checkpoint_every >= 1, "checkpoint_every",
             "must be an integer >= 1"),
            (0 <= self.mutation_rate <= 1, "mutation_rate", "must lie in [0, 1]"),
            (np.isfinite(self.mutation_scale) and self.mutation_scale >= 0, "mutation_scale", "must be >= 0"),
        ]
        for ok, name, reason in checks:
            if not ok:
                raise ValueError(f"trial config: {name}={getattr(self, name)!r} {reason}")
        robot = load_robot(self.robot)
        build_policy(self.arm, robot.n_legs, robot.joints_per_leg, HISTORY_LENGTH,
                     get_preset(self.preset).vec_order)
        Simulator(robot, backend=self.backend, batch=1, substep=self.substep,
                  contact=ContactParams(friction=self.friction))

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


class _Batch:
    """B trials in lockstep, from a fresh start or from their checkpoints."""

    def __init__(self, configs: Sequence[TrialConfig], dirs: Sequence[Path], resume: bool):
        self.configs, self.dirs = list(configs), [Path(d) for d in dirs]
        cfg = _shared(self.configs)
        self.preset = get_preset(cfg.preset)
        self.robot = load_robot(cfg.robot)
        B = len(self.configs)
        self.sim = Simulator(self.robot, backend=cfg.backend, batch=B, substep=cfg.substep,
                             contact=ContactParams(friction=cfg.friction))
        seeds = [c.streams() for c in self.configs]
        self.controller = GaitController(self.robot, cfg.arm, self.preset, B, cfg.sensor_noise,
                                         [s[1] for s in seeds])
        size = self.controller.policy.genome_size
        self.gas = [SSGA(size, cfg.population, cfg.tournament, cfg.mutation_rate, cfg.mutation_scale,
                         seeds=[s[0]]) for s in seeds]
        self.total = cfg.population + 2 * cfg.generations
        self.cfg = cfg
        self._just_loaded = resume and all((d / "checkpoint.pt").exists() for d in self.dirs)
        if self._just_loaded:
            self._load()
        else:
            self._fresh()

    # --- state ---------------------------------------------------------------------------
    def _fresh(self):
        B = len(self.configs)
        self.frame, self.done, self.wall = 0, 0, 0.0
        self.active = torch.zeros(B, self.controller.policy.genome_size, dtype=torch.float64)
        self.window_start = np.zeros((B, 2))
        self.stable = np.zeros(B)
        self.best_distance = np.full(B, -np.inf)
        for c, d in zip(self.configs, self.dirs):
            d.mkdir(parents=True, exist_ok=True)
            (d / "result.json").unlink(missing_ok=True)
            (d / "log.csv").write_text(LOG_HEADER)
            write_json(d / "manifest.json", {"config": c.to_dict(), "preset": self.preset.to_dict(),
                                             "streams": c.streams(), "versions": versions(),
                                             "genome_size": self.controller.policy.genome_size})

    def _save(self):
        sim, ctrl = self.sim.state_dict(), self.controller.state_dict()
        for b, d in enumerate(self.dirs):
            state = {"frame": torch.tensor(self.frame), "done": torch.tensor(self.done),
                     "wall": torch.tensor(self.wall + time.perf_counter() - self.started),
                     "log_bytes": torch.tensor((d / "log.csv").stat().st_size),
                     "active": self.active[b:b + 1].clone(),
                     "window_start": torch.as_tensor(self.window_start[b:b + 1]),
                     "stable": torch.as_tensor(self.stable[b:b + 1]),
                     "best_distance": torch.as_tensor(self.best_distance[b:b + 1])}
            state.update({f"sim.{k}": v for k, v in _slice(sim, b).items()})
            state.update({f"controller.{k}": v for k, v in _slice(ctrl, b).items()})
            state.update({f"ga.{k}": _tensor(v) for k, v in self.gas[b].state_dict().items()})
            write_torch(d / "checkpoint.pt", state)
            self._write_best(b)

    def _load(self):
        states = [read_torch(d / "checkpoint.pt") for d in self.dirs]
        frames = {int(s["frame"]) for s in states}
        if len(frames) != 1:
            raise RuntimeError(f"checkpoints of this batch are at different frames {sorted(frames)}")
        first = states[0]
        self.frame, self.done, self.wall = int(first["frame"]), int(first["done"]), float(first["wall"])
        joined = _join(states)
        self.active = joined["active"]
        self.window_start, self.stable = joined["window_start"].numpy(), joined["stable"].numpy()
        self.best_distance = joined["best_distance"].numpy()
        self.sim.load_state_dict({k[4:]: v for k, v in joined.items() if k.startswith("sim.")})
        self.controller.load_state_dict({k[11:]: v for k, v in joined.items() if k.startswith("controller.")})
        for ga, s, d in zip(self.gas, states, self.dirs):
            ga.load_state_dict({k[3:]: (v.item() if v.ndim == 0 else v)
                                for k, v in s.items() if k.startswith("ga.")})
            with open(d / "log.csv", "r+b") as log:   # drop rows written after the checkpoint
                log.truncate(int(s["log_bytes"]))

    def _write_best(self, b: int):
        ga = self.gas[b]
        write_npz(self.dirs[b] / "best.npz", genome=ga.best_genome[0].numpy(),
                  fitness=np.float64(ga.best_fitness[0]), best_distance=self.best_distance[b],
                  generation=np.int64(ga.generation), config=np.array(json.dumps(self.configs[b].to_dict())))

    # --- the run -------------------------------------------------------------------------
    def _base_xy(self) -> np.ndarray:
        return self.sim.base_pose()[:, :2].detach().cpu().double().numpy().copy()

    def _finish_evaluation(self, progress):
        self.sim.check()   # the torch backend steps without host syncs: check once per evaluation
        distance = np.linalg.norm(self._base_xy() - self.window_start, axis=1)
        ratio = self.stable / self.preset.evaluation_frames
        fitness = distance * ratio if self.cfg.fitness == "distance_x_stability" else distance
        for b, (ga, d) in enumerate(zip(self.gas, self.dirs)):
            generation, slot = ga.generation, self._slot(ga)
            ga.tell(torch.tensor([fitness[b]], dtype=torch.float64))
            with open(d / "log.csv", "a") as log:
                log.write(f"{generation},{slot},{float(distance[b])!r},{float(ratio[b])!r},{float(fitness[b])!r}\n")
        self.best_distance = np.maximum(self.best_distance, distance)
        self.done += 1
        if progress:
            progress(len(self.gas))

    @staticmethod
    def _slot(ga: SSGA) -> int:
        """The authors' Individual column: the 1-based population slot evaluated."""
        return int(ga.slot[0]) + 1

    def _count_stability(self):
        forces = self.sim.contact_forces().detach().cpu().double().numpy()
        feet = self.sim.foot_positions().detach().cpu().double().numpy()
        self.stable += inside_support(self._base_xy(), feet[:, :, :2], forces[:, :, 2] > 0)

    def run(self, progress=None) -> list[dict]:
        self.started = time.perf_counter()
        E, S = self.preset.evaluation_frames, self.preset.subepisode_frames
        every = self.cfg.checkpoint_every
        while True:
            if self.frame % E == 0:
                if self.frame > 0 and not self._just_loaded:  # a checkpoint is taken after the tell
                    self._finish_evaluation(progress)
                    gen_done = self.done - self.cfg.population
                    if self.done == self.total:
                        break
                    if gen_done >= 0 and gen_done % (2 * every) == 0:
                        self._save()
                self._just_loaded = False
                self.pending = torch.cat([ga.ask() for ga in self.gas])
                self.window_start = self._base_xy()
                self.stable[:] = 0
            if self.frame % S == 0:
                self.active = self.pending   # the controller takes a new individual at a sub-episode start
            self.sim.step(self.controller.control(self.sim, self.frame, self.active))
            self.frame += 1
            self._count_stability()
        self.wall += time.perf_counter() - self.started
        return [self._result(b) for b in range(len(self.gas))]

    def _result(self, b: int) -> dict:
        self._write_best(b)
        ga, d = self.gas[b], self.dirs[b]
        result = {"final_best": float(self.best_distance[b]), "best_fitness": float(ga.best_fitness[0]),
                  "evaluations": self.done, "generations": self.cfg.generations,
                  "wall_seconds": self.wall, "seconds_per_evaluation": self.wall / max(self.done, 1) / len(self.gas),
                  "refined_frames": int(self.sim.refined_frames[b]),
                  "arm": self.cfg.arm, "trial": self.configs[b].trial, "seed": self.configs[b].seed,
                  "config": self.configs[b].to_dict()}
        write_json(d / "result.json", result)
        (d / "checkpoint.pt").unlink(missing_ok=True)
        return result


def run_trials(configs: Sequence[TrialConfig], out_dirs: Sequence[Path], resume: bool = True,
               progress: Callable[[int], None] | None = None) -> list[dict]:
    """Run compatible trials in lockstep; finished ones (result.json present) are not rerun."""
    if len(configs) != len(out_dirs) or not configs:
        raise ValueError(f"need one output directory per trial, got {len(configs)} configs, {len(out_dirs)} dirs")
    for c in configs:
        c.validate()
    results: list[dict | None] = []
    todo = []
    for i, d in enumerate(map(Path, out_dirs)):
        done = d / "result.json"
        results.append(json.loads(done.read_text()) if resume and done.exists() else None)
        if results[-1] is None:
            todo.append(i)
    if todo:
        batch = _Batch([configs[i] for i in todo], [Path(out_dirs[i]) for i in todo], resume)
        for i, r in zip(todo, batch.run(progress)):
            results[i] = r
    return results


def run_trial(config: TrialConfig, out_dir: Path, resume: bool = True,
              progress: Callable[[int], None] | None = None) -> dict:
    return run_trials([config], [out_dir], resume, progress)[0]


def main(argv=None) -> int:
    defaults = TrialConfig()
    p = argparse.ArgumentParser(prog="python -m evolution.trial", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--robot", default=defaults.robot, help="URDF of a legged robot")
    p.add_argument("--arm", default=defaults.arm, help="scope-K1xK2[-pP][-dense], first54, sum or current")
    p.add_argument("--preset", default=defaults.preset, choices=sorted(PRESETS))
    p.add_argument("--generations", type=int, default=defaults.generations)
    p.add_argument("--population", type=int, default=defaults.population)
    p.add_argument("--seed", type=int, default=defaults.seed, help="study seed")
    p.add_argument("--trial", type=int, default=defaults.trial, help="trial index (with --seed fixes the streams)")
    p.add_argument("--sensor-noise", type=float, default=defaults.sensor_noise, help="std (rad) on joint readings")
    p.add_argument("--backend", default=defaults.backend, choices=("pinocchio", "torch"))
    p.add_argument("--substep", type=float, default=defaults.substep, help="physics substep (s)")
    p.add_argument("--friction", type=float, default=defaults.friction)
    p.add_argument("--fitness", default=defaults.fitness, choices=FITNESS_MODES)
    p.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every, help="generations")
    p.add_argument("--tournament", type=int, default=defaults.tournament)
    p.add_argument("--mutation-rate", type=float, default=defaults.mutation_rate)
    p.add_argument("--mutation-scale", type=float, default=defaults.mutation_scale)
    p.add_argument("--out", type=Path, required=True, help="output directory of the trial")
    p.add_argument("--resume", action="store_true", help="continue a killed trial from its checkpoint")
    args = vars(p.parse_args(argv))
    out, resume = args.pop("out"), args.pop("resume")
    config = TrialConfig(**args)
    try:
        config.validate()
    except (ValueError, FileNotFoundError) as err:
        p.error(str(err))
    if not resume and (out / "log.csv").exists():
        p.error(f"{out} already holds a trial; pass --resume to continue it or choose another --out")
    result = run_trial(config, out, resume=resume)
    print(f"{config.arm} trial {config.trial}: best distance {result['final_best']:.3f} m "
          f"after {result['evaluations']} evaluations ({result['wall_seconds']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
