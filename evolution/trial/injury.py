"""A trial's damage in the frame loop (dynamics.damage names it): the frame it strikes at, what
the simulator and the controller's targets become then, and reactivity.

Reactivity: when the damage strikes, the best controller found so far (the optimizer's best
genome) runs on copies of the robots, from their state at that moment, for REACTIVITY
evaluations with no evolution: once as they are (intact) and once damaged. Each figure is the
median of its evaluations' distances; neither copy changes the trial, whose streams they copy.

What a checkpoint keeps of it (DAMAGE_FIELDS, from the strike on): the angles each robot's
locked joints are held at, and the two reactivity figures; a resume before the strike strikes
again at the same frame, one after it impairs the simulator again and reads those back.
"""
from __future__ import annotations

import numpy as np
import torch

from dynamics.damage import resolve

from .controller import GaitController
from .evaluation import Evaluation

REACTIVITY = 4   # evaluations of the best controller on each copy (one minute of the robot's life)
DAMAGE_FIELDS = ("damage_locked", "reactivity")


class Injury:
    """The damage of a batch's trials (they share it, and strike together: they run in lockstep)."""

    def __init__(self, cfg, robot, protocol, sim):
        self.cfg, self.robot, self.protocol, self.arrays = cfg, robot, protocol, sim.arrays
        self.damage = cfg.injury
        self.frame = self.damage.strike_frame(cfg.ga.population, protocol.evaluation_frames, sim.frame)
        self.impairment = resolve(self.damage, robot, sim.contact_points())
        self.locked = np.flatnonzero(self.impairment.locked)
        self.held = None          # (B, n_joints) joint angles when it struck; None before
        self.reactivity = None    # (B, 2) intact and damaged median distance

    @property
    def struck(self) -> bool:
        return self.held is not None

    def strike(self, batch) -> None:
        """The damage strikes the batch (evolution.trial.loop.Batch) now: reactivity first, on copies."""
        genomes = batch.optimizer.best_genome.to(batch.device)
        held = batch.sim.joint_positions().detach().cpu().double().numpy()
        self.reactivity = np.full((len(held), 2), np.nan)
        if bool(torch.isfinite(genomes).all()):   # a best controller exists (an evaluation ended)
            self.reactivity = np.stack([self._evaluate(batch, genomes, None), self._evaluate(batch, genomes, held)], 1)
        self._impair(batch, held)

    def _impair(self, batch, held: np.ndarray) -> None:
        self.held = np.array(held, dtype=np.float64)
        batch.sim.impair(self.impairment.effort, self.impairment.lost)
        batch.evaluation.follow_contact()

    def targets(self, targets):
        """The controller's targets with the locked joints held where they were when it struck."""
        return hold(self.arrays, targets, self.locked, self.held)

    def _evaluate(self, batch, genomes: torch.Tensor, held) -> np.ndarray:
        """(B,) median distance of REACTIVITY evaluations of `genomes` on copies of the batch's
        robots and controllers; held: the damage's joint angles (None: the robots intact)."""
        cfg, B = self.cfg, len(batch.configs)
        sim = cfg.simulator(B, batch.device, batch.sim.dtype, robot=self.robot)
        sim.load_state_dict(batch.sim.state_dict())
        controller = GaitController(self.robot, cfg.arm, self.protocol, B, cfg.protocol.sensor_noise,
                                    arrays=sim.arrays)
        controller.load_trial_state_dicts(batch.controller.trial_state_dicts())
        evaluation = Evaluation(sim, self.robot, self.protocol, cfg.protocol.fitness, cfg.protocol.fall_scores_zero)
        if held is not None:
            sim.impair(self.impairment.effort, self.impairment.lost)
            evaluation.follow_contact()
        frame, distances = batch.loop.frame, []
        for _ in range(REACTIVITY):
            evaluation.start()
            for _ in range(self.protocol.evaluation_frames):
                sim.step(hold(sim.arrays, controller.control(sim, frame, genomes), self.locked, held), check=False)
                frame += 1
                evaluation.record()
            distances.append(evaluation.figures()[0])
        return np.median(np.stack(distances), axis=0)

    # --- checkpoints ----------------------------------------------------------------------
    def fields(self, b: int) -> dict:
        """Trial b's checkpoint fields (none before the strike)."""
        if not self.struck:
            return {}
        return {"damage_locked": torch.as_tensor(self.held[b:b + 1]).clone(),
                "reactivity": torch.as_tensor(self.reactivity[b:b + 1]).clone()}

    def load(self, batch, fields: list, frame: int) -> None:
        """The state of the trials' checkpoints at `frame`: struck where the frame is past the strike."""
        if frame <= self.frame:
            return
        missing = [k for k in DAMAGE_FIELDS if k not in fields[0]]
        if missing:
            raise ValueError(f"it is past the damage but holds no {missing}")
        self.reactivity = torch.cat([f["reactivity"] for f in fields]).double().numpy()
        self._impair(batch, torch.cat([f["damage_locked"] for f in fields]).double().numpy())

    def result(self, b: int) -> dict:
        """Trial b's reactivity figures for result.json (None before the damage struck)."""
        if not self.struck or not np.all(np.isfinite(self.reactivity[b])):
            return {"reactivity_intact": None, "reactivity_damaged": None, "reactivity": None}
        intact, damaged = (float(x) for x in self.reactivity[b])
        return {"reactivity_intact": intact, "reactivity_damaged": damaged,
                "reactivity": damaged / intact if intact > 0 else None}


def hold(arrays, targets, locked: np.ndarray, held):
    """targets (B, n_joints) of the array world `arrays` (dynamics.arrays), with the joints
    `locked` at their angles in held (numpy; None: as they are)."""
    if held is None or not len(locked):
        return targets
    targets = arrays.copy(targets)
    targets[:, locked] = arrays.like(held[:, locked], targets)
    return targets
