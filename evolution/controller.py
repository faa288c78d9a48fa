"""The robot's controller (the authors' Webots controller, batched): pose history, policy, CPG.

At the start of each sub-episode the policy reads the pose history and sets the gait for the
whole sub-episode; every frame the pattern generator turns it into joint targets.
"""
from __future__ import annotations

import torch

from dynamics import PatternGenerator, Robot
from scope import PoseHistory
from scope.arms import build_policy

from .presets import Preset

HISTORY_LENGTH = 50  # SPEC section 2


class GaitController:
    def __init__(self, robot: Robot, arm: str, preset: Preset, batch: int,
                 sensor_noise: float = 0.0, noise_seeds=None):
        self.robot, self.preset, self.batch = robot, preset, batch
        self.policy = build_policy(arm, robot.n_legs, robot.joints_per_leg, HISTORY_LENGTH,
                                   preset.vec_order)
        self.cpg = PatternGenerator(robot, preset.frequency)
        self.history = PoseHistory(batch, robot.n_legs, robot.joints_per_leg, HISTORY_LENGTH)
        self.sensor_noise = float(sensor_noise)
        seeds = noise_seeds if noise_seeds is not None else range(batch)
        self.noise_rngs = [torch.Generator().manual_seed(int(s)) for s in seeds]
        self.gait = torch.zeros(batch, robot.n_joints, 3, dtype=torch.float64)
        self.targets = None

    def read(self, sim) -> torch.Tensor:
        """Joint readings, with the sensor noise of the study (one stream per trial)."""
        positions = sim.joint_positions()
        if self.sensor_noise > 0:
            noise = torch.stack([torch.randn(self.robot.n_joints, generator=g, dtype=torch.float64)
                                 for g in self.noise_rngs])
            positions = positions + self.sensor_noise * noise.to(positions)
        return positions

    def control(self, sim, frame: int, genomes: torch.Tensor) -> torch.Tensor:
        """Targets (B, n_joints) for control frame number `frame` (counted since the start)."""
        measured = self.read(sim)
        if self.targets is None:
            self.targets = measured.clone()  # before any command the motors hold their pose
        start = frame % self.preset.subepisode_frames == 0
        if start or self.preset.push_every_frame:
            self.history.push(measured, sim.time)
        if start:
            self.gait = self.policy(self.history.matrix(), genomes.to(self.history.dtype))
            if self.preset.hold_first_frame:
                return self.targets
        # Unchecked (no host sync per frame): genomes come from the GA and the simulator
        # checks its state once per evaluation.
        self.targets = self.cpg(self.gait, sim.time, measured, check=False)
        return self.targets

    def state_dict(self) -> dict:
        state = {f"history.{k}": v for k, v in self.history.state_dict().items()}
        state["gait"] = self.gait.clone()
        state["targets"] = self.targets.clone() if self.targets is not None else torch.empty(0)
        state["noise_rng"] = torch.stack([g.get_state() for g in self.noise_rngs])
        return state

    def load_state_dict(self, state: dict) -> None:
        self.history.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("history.")})
        self.gait = state["gait"].clone()
        self.targets = state["targets"].clone() if state["targets"].numel() else None
        for g, s in zip(self.noise_rngs, state["noise_rng"]):
            g.set_state(s.clone())
