"""The frame loop of B trials in lockstep: each frame the controller sets the joint targets and the
simulator steps; each evaluation window the optimizer asks an individual per trial and is told
its fitness, and the log gets a row per trial.

The loop does no per-robot Python: the controller, the optimizer (evolution.optimizers) and the
evaluation's tests (evolution.trial.evaluation) work on the whole batch. Callers that watch the loop
(timing: benchmarks.speed.trial_speed; recording: evolution.trial.recording) do so through the hooks
of LoopObserver, which the loop calls; nothing of the loop is rebound.

An optimizer with figures per step (step_figures: MAP-Elites' coverage and QD score) gets a row
of them in each trial's steps log (evolution.trial.logs, directory.STEPS) whenever its generation
advances; a checkpoint counts that log's bytes as it counts the log's.

Under the fall policy "right" (TrialConfig on_fall) a robot that fell during an evaluation is
righted in place in its stance once the evaluation ends (Simulator.right), before the next one
starts, and the log's Reset column says so; the checkpoint after that evaluation holds the
righted state, so a resume continues exactly.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from . import checkpoint, directory, logs, recovery
from .. import optimizers
from .config import TrialConfig, shared
from .controller import GaitController
from .evaluation import Evaluation
from ..io.files import fsync_file
from .injury import Injury
from ..optimizers import GENE_RANGE
from .directory import TrialError, read_checkpoint


def _sha(d: Path, name: str) -> torch.Tensor:
    """The sha256 of d/name as a checkpoint keeps it (a resume checks that no row changed since)."""
    return torch.tensor(list(directory.digest(d, name, (d / name).stat().st_size)), dtype=torch.uint8)


class LoopObserver:
    """Hooks of the frame loop; the loop runs the same without any. Each hook does nothing here.

    timed(stage, fn): the callable the loop then uses for a stage ("physics", "policy", "cpg",
    "stability"), e.g. fn wrapped in a timer. evaluation_started(sim): a window begins at the
    simulator's present state. frame_done(sim): a frame was stepped and recorded.
    evaluation_done(improved, distance, genomes, where): a window ended, before the optimizer is
    told; improved (B,) bool: the distance beat the trial's best so far; genomes (B, G) numpy;
    where: {"generation": [...], "individual": [...]} per trial, as the log writes them.
    run_started(generation, resumed): the loop begins, its logs cut to the checkpoint it resumes
    from (resumed); generation: the optimizer's step it evaluates first. evaluation_logged(
    generation, measures, ended, step): the log rows of a window are written; measures:
    {"distance", "stability_ratio", "fitness", "fell"} (B,) numpy; ended: the tell ended the
    optimizer's step `generation`; step: its step figures, {name: (B,)} ({} if none or not ended).
    loop_done(wall, cpu): the frame loop's own wall and CPU seconds (the setup left out)."""

    def timed(self, stage: str, fn: Callable) -> Callable:
        return fn

    def evaluation_started(self, sim) -> None:
        pass

    def frame_done(self, sim) -> None:
        pass

    def evaluation_done(self, improved, distance, genomes, where: dict) -> None:
        pass

    def run_started(self, generation: int, resumed: bool) -> None:
        pass

    def evaluation_logged(self, generation: int, measures: dict, ended: bool, step: dict) -> None:
        pass

    def loop_done(self, wall: float, cpu: float) -> None:
        pass


@dataclass
class LoopState:
    """What the frame loop changes besides the simulator, controller, optimizer and evaluation,
    whose states they keep themselves: made whole by Batch._fresh or Batch._load."""
    frame: int                   # frames stepped since the trials started
    done: int                    # evaluations finished
    wall: float                  # seconds of frame loop, over every run of the trials
    cpu: float
    log_tail: list               # per trial, the last row written to its log (bytes)
    steps_tail: list             # per trial, the last row written to its steps log (bytes; b"" where none)
    active: torch.Tensor         # (B, genome) the individuals the controller runs
    best_distance: np.ndarray    # (B,) best DistanceDifference so far
    resumed: bool = False        # loaded from checkpoints taken between two evaluations
    pending: torch.Tensor | None = None        # (B, genome) the individuals under evaluation
    started: float = 0.0         # perf_counter and process_time when this run began
    cpu_started: float = 0.0


@dataclass
class Parts:
    """The collaborators of a batch of B trials, made by `assemble`: each keeps its own state
    (and its own checkpoint fields), the loop drives them."""
    robot: object
    protocol: object             # evolution.trial.protocols.Protocol
    sim: object                  # dynamics.Simulator of B robots
    controller: GaitController
    optimizer: object            # evolution.optimizers.Optimizer
    evaluation: Evaluation
    injury: Injury | None        # the trials' damage, or None


def assemble(cfg: TrialConfig, streams: Sequence[tuple[int, int]], device=None, dtype=None,
             timed: Callable[[str, Callable], Callable] | None = None) -> Parts:
    """The parts of a batch of trials of the settings `cfg` shares, one per (GA seed, noise seed)
    of `streams` (TrialConfig.streams). device, dtype: the torch backend's. timed(stage, fn): how
    the observers wrap each stage (LoopObserver.timed)."""
    protocol, robot = cfg.protocol.rules(), cfg.load_robot()
    B = len(streams)
    sim = cfg.simulator(B, device or "cpu", dtype or torch.float64, robot=robot)
    controller = GaitController(robot, cfg.arm, protocol, B, cfg.protocol.sensor_noise, [s[1] for s in streams],
                                arrays=sim.arrays, timed=timed, gait_space=cfg.gait_space(robot))
    optimizer = optimizers.make(cfg.ga, controller.policy.genome_size, seeds=[s[0] for s in streams],
                                init=GENE_RANGE, device=sim.arrays.device)
    evaluation = Evaluation(sim, robot, protocol, cfg.protocol.fitness, cfg.protocol.fall_scores_zero, timed=timed)
    injury = Injury(cfg, robot, protocol, sim) if cfg.damage else None
    return Parts(robot, protocol, sim, controller, optimizer, evaluation, injury)


def _timed(observers: Sequence[LoopObserver]) -> Callable[[str, Callable], Callable]:
    """timed(stage, fn): fn as the observers wrap it for `stage` (each in turn)."""
    def timed(stage: str, fn: Callable) -> Callable:
        for observer in observers:
            fn = observer.timed(stage, fn)
        return fn
    return timed


class Batch:
    """B trials in lockstep, from a fresh start or from their checkpoints (resume, where every
    directory has one), driving the parts it is given (`Batch.build` assembles them)."""

    def __init__(self, configs: Sequence[TrialConfig], dirs: Sequence[Path], parts: Parts, resume: bool,
                 observers: Sequence[LoopObserver] = ()):
        self.configs, self.dirs = list(configs), [Path(d) for d in dirs]
        self.observers = list(observers)
        self.cfg = cfg = shared(self.configs)
        self.robot, self.protocol, self.sim = parts.robot, parts.protocol, parts.sim
        self.controller, self.optimizer, self.evaluation = parts.controller, parts.optimizer, parts.evaluation
        self.injury = parts.injury
        self.device = self.sim.arrays.device   # where the genomes and the policy's tensors live
        self.timed = _timed(self.observers)
        self._step = self.timed("physics", self.sim.step)
        self.rights = cfg.protocol.on_fall == "right"   # the log then has the Reset column
        B = len(self.configs)
        self._fell_column = [True] * B   # the log has the Fell column (a log begun before it had none)
        self._step_figures = list(self.optimizer.step_figures())   # the steps log's figures (none: no log)
        self.total = cfg.evaluations
        self._identities = [directory.identity_bytes(c) for c in self.configs]   # each checkpoint carries its trial's
        if resume and all((d / "checkpoint.pt").exists() for d in self.dirs):
            self.loop = self._load()
        else:
            self.loop = self._fresh()

    @classmethod
    def build(cls, configs: Sequence[TrialConfig], dirs: Sequence[Path], resume: bool, device=None, dtype=None,
              observers: Sequence[LoopObserver] = ()) -> "Batch":
        """The batch of `configs` (alike but for seed and trial) with its parts assembled, their
        stages wrapped by the observers."""
        parts = assemble(shared(configs), [c.streams() for c in configs], device, dtype, _timed(list(observers)))
        return cls(configs, dirs, parts, resume, observers)

    def _parts(self) -> dict:
        """The parts whose states a checkpoint keeps, each giving one state dict per trial."""
        return {"sim": checkpoint.Batched(self.sim, len(self.dirs)), "controller": self.controller,
                "ga": self.optimizer}

    # --- state ---------------------------------------------------------------------------
    def _fresh(self) -> LoopState:
        B = len(self.configs)
        header = logs.step_header(self._step_figures) if self._step_figures else None
        loop = LoopState(frame=0, done=0, wall=0.0, cpu=0.0, log_tail=[logs.header(self.rights).encode()] * B,
                         steps_tail=[header.encode() if header else b""] * B,
                         active=torch.zeros(B, self.controller.policy.genome_size, dtype=torch.float64,
                                            device=self.device),
                         best_distance=np.full(B, -np.inf))
        for c, d in zip(self.configs, self.dirs):
            directory.start(d, c, self.protocol, self.controller.policy.genome_size, header)
        return loop

    def _save(self):
        """One checkpoint per trial, in the format of a trial run alone (evolution.trial.checkpoint)."""
        states = {name: part.trial_state_dicts() for name, part in self._parts().items()}
        best_genome, best_fitness = self.optimizer.best_genome.cpu(), self.optimizer.best_fitness.cpu()
        loop = self.loop
        for b, d in enumerate(self.dirs):
            fsync_file(d / "log.csv")  # on disk before the checkpoint that counts its bytes
            fields = {"frame": torch.tensor(loop.frame), "done": torch.tensor(loop.done),
                      "wall": torch.tensor(loop.wall + time.perf_counter() - loop.started),
                      "cpu": torch.tensor(loop.cpu + time.process_time() - loop.cpu_started),
                      "log_bytes": torch.tensor((d / "log.csv").stat().st_size),
                      "log_tail": torch.tensor(list(loop.log_tail[b]), dtype=torch.uint8),
                      "log_sha256": _sha(d, "log.csv"),
                      "active": loop.active[b:b + 1].cpu().clone(), **self.evaluation.checkpoint_fields(),
                      "best_distance": torch.as_tensor(loop.best_distance[b:b + 1]),
                      "identity": torch.tensor(list(self._identities[b]), dtype=torch.uint8)}
            if self._step_figures:
                fsync_file(d / directory.STEPS)
                fields |= {"steps_bytes": torch.tensor((d / directory.STEPS).stat().st_size),
                           "steps_tail": torch.tensor(list(loop.steps_tail[b]), dtype=torch.uint8),
                           "steps_sha256": _sha(d, directory.STEPS)}
            if self.injury is not None:
                fields |= self.injury.fields(b)
            checkpoint.write(d / "checkpoint.pt", fields, {name: s[b] for name, s in states.items()})
            self._write_best(b, best_genome, best_fitness)

    def _load(self) -> LoopState:
        states = [read_checkpoint(c, d) for c, d in zip(self.configs, self.dirs)]
        frames = {int(s["frame"]) for s in states}
        if len(frames) != 1:
            raise RuntimeError(f"checkpoints of this batch are at different frames {sorted(frames)}")
        try:
            fields = self._restore(states)
            if self.injury is not None:
                self.injury.load(self, fields, min(frames))
        except (KeyError, RuntimeError, ValueError, IndexError) as err:
            raise TrialError(f"{self.dirs[0] / 'checkpoint.pt'}: does not fit this trial ({err}); "
                             f"delete the directory to run the trial again") from None
        self._fell_column = [directory.has_fell_column(d) for d in self.dirs]
        first = fields[0]
        return LoopState(frame=int(first["frame"]), done=int(first["done"]), wall=float(first["wall"]),
                         cpu=float(first.get("cpu", 0.0)),
                         log_tail=[bytes(f["log_tail"].tolist()) if "log_tail" in f else b"" for f in fields],
                         steps_tail=[bytes(f["steps_tail"].tolist()) if "steps_tail" in f else b"" for f in fields],
                         active=torch.cat([f["active"] for f in fields]).to(self.device),
                         best_distance=torch.cat([f["best_distance"] for f in fields]).numpy(), resumed=True)

    def _restore(self, states: list) -> list[dict]:
        """The parts from the checkpoints, and the logs cut to what they count; returns the loop's
        fields of each checkpoint."""
        unpacked = [checkpoint.unpack(s) for s in states]
        for name, part in self._parts().items():
            part.load_trial_state_dicts([parts[name] for _, parts in unpacked])
        for s, d in zip(states, self.dirs):
            directory.truncate_log(d, int(s["log_bytes"]))
            if self._step_figures:
                if "steps_bytes" not in s:
                    raise ValueError(f"it counts no bytes of {directory.STEPS}, which this optimizer writes")
                directory.truncate_log(d, int(s["steps_bytes"]), directory.STEPS)
        return [fields for fields, _ in unpacked]

    def _write_best(self, b: int, best_genome: torch.Tensor, best_fitness: torch.Tensor):
        directory.write_best(self.dirs[b], self.configs[b], best_genome[b].numpy(), best_fitness[b],
                            self.loop.best_distance[b], self.optimizer.generation)

    # --- the run -------------------------------------------------------------------------
    def _finish_evaluation(self, progress):
        distance, ratio, fitness, fell = self.evaluation.figures()
        # before the tell: generation and slot of the evaluated individual (the authors' 1-based slot)
        generation, slots = self.optimizer.generation, (self.optimizer.slot + 1).tolist()
        genomes = self.loop.pending.detach().cpu().numpy()
        for observer in self.observers:
            observer.evaluation_done(distance > self.loop.best_distance, distance, genomes,
                                     {"generation": [generation] * len(slots), "individual": slots})
        self.optimizer.tell(torch.from_numpy(fitness), measures={"distance": distance, "stability_ratio": ratio,
                                                                 "fell": fell})
        if self.rights:
            self.sim.right(np.flatnonzero(fell))
            self.controller.hold(np.flatnonzero(fell), self.robot.stance)
        for b, (d, slot, dist, rat, fit, down) in enumerate(zip(self.dirs, slots, distance.tolist(), ratio.tolist(),
                                                                fitness.tolist(), fell.tolist())):
            row = logs.format_row(generation, slot, dist, rat, fit, down if self._fell_column[b] else None,
                                  down if self.rights else None)
            directory.append_row(d, row)
            self.loop.log_tail[b] = row.encode()
        ended, figures = self.optimizer.generation != generation, {}   # a step ended with this tell
        if self._step_figures and ended:
            figures = self.optimizer.step_figures()
            for b, d in enumerate(self.dirs):
                row = logs.format_step_row(generation, [figures[name][b] for name in self._step_figures])
                directory.append_step(d, row)
                self.loop.steps_tail[b] = row.encode()
        measures = {"distance": distance, "stability_ratio": ratio, "fitness": fitness, "fell": fell}
        for observer in self.observers:
            observer.evaluation_logged(generation, measures, ended,
                                       {name: np.asarray(figures[name]) for name in self._step_figures if figures})
        self.loop.best_distance = np.maximum(self.loop.best_distance, distance)
        self.loop.done += 1
        if progress:
            progress(len(self.dirs))

    def run(self, progress=None) -> list[dict]:
        """Run the trials to their end; each trial's result (result.json) in order."""
        loop = self.loop
        loop.started, loop.cpu_started = time.perf_counter(), time.process_time()
        E, S = self.protocol.evaluation_frames, self.protocol.subepisode_frames
        every = self.cfg.checkpoint_every
        for observer in self.observers:
            observer.run_started(self.optimizer.generation, loop.resumed)
        while loop.done < self.total:   # (a resume asking for exactly what is done stops at once)
            if loop.frame % E == 0:
                if loop.frame > 0 and not loop.resumed:  # a checkpoint is taken after the tell
                    self._finish_evaluation(progress)
                    gen_done = loop.done - self.cfg.ga.population
                    if loop.done == self.total:
                        break
                    if gen_done >= 0 and gen_done % (2 * every) == 0:
                        self._save()
                loop.resumed = False
                loop.pending = self.optimizer.ask()
                self.evaluation.start()
                for observer in self.observers:
                    observer.evaluation_started(self.sim)
            if loop.frame % S == 0:
                loop.active = loop.pending   # the controller takes a new individual at a sub-episode start
            if self.injury is not None and loop.frame == self.injury.frame and not self.injury.struck:
                self.injury.strike(self)
            targets = self.controller.control(self.sim, loop.frame, loop.active)
            if self.injury is not None:
                targets = self.injury.targets(targets)
            self._step(targets, check=False)
            loop.frame += 1
            self.evaluation.record()
            for observer in self.observers:
                observer.frame_done(self.sim)
        wall, cpu = time.perf_counter() - loop.started, time.process_time() - loop.cpu_started
        loop.wall += wall
        loop.cpu += cpu
        for observer in self.observers:
            observer.loop_done(wall, cpu)
        best_genome, best_fitness = self.optimizer.best_genome.cpu(), self.optimizer.best_fitness.cpu()
        return [self._result(b, best_genome, best_fitness) for b in range(len(self.dirs))]

    def _result(self, b: int, best_genome: torch.Tensor, best_fitness: torch.Tensor) -> dict:
        self._write_best(b, best_genome, best_fitness)
        loop, B = self.loop, len(self.dirs)
        return directory.finish(self.dirs[b], self.configs[b], {
            "final_best": float(loop.best_distance[b]), "best_fitness": float(best_fitness[b]),
            "evaluations": loop.done, "generations": self.cfg.ga.generations, "wall_seconds": loop.wall,
            "seconds_per_evaluation": loop.wall / max(loop.done, 1) / B,
            "cpu_seconds_per_evaluation": loop.cpu / max(loop.done, 1) / B, "batch": B,
            "refined_frames": int(self.sim.refined_frames[b]), "step_name": self.optimizer.step_name}
            | ({"damage": self._damage_figures(b)} if self.injury is not None else {}))

    def _damage_figures(self, b: int) -> dict:
        """Trial b's damage figures (method section 9): where it struck, recovery, reactivity."""
        injury, E = self.injury, self.protocol.evaluation_frames
        log = directory.read_log(self.dirs[b] / "log.csv")
        return {"strike_frame": injury.frame, "strike_evaluation": recovery.strike_evaluation(injury.frame, E),
                "struck": injury.struck, "legs": list(injury.impairment.legs), "joints": list(injury.impairment.joints),
                **recovery.figures(log["DistanceDifference"], injury.frame, E, self.sim.frame), **injury.result(b)}
