"""The robot's controller (the authors' Webots controller, batched): pose history, policy, CPG.

At the start of each sub-episode the policy reads the pose history and sets the gait for the
whole sub-episode (through the trial's gait space, dynamics.gait_space); every frame the
pattern generator turns it into joint targets.
"""
from __future__ import annotations

import numpy as np
import torch

from dynamics import PatternGenerator, Robot
from dynamics.arrays import NumpyArrays
from dynamics.gait_space import GaitSpace
from scope import PoseHistory
from scope.arms import build_policy

from .checkpoint import joined, per_trial
from .protocols import Protocol

HISTORY_LENGTH = 50  # method section 2


class GaitController:
    def __init__(self, robot: Robot, arm: str, protocol: Protocol, batch: int,
                 sensor_noise: float = 0.0, noise_seeds=None, arrays=None, timed=None,
                 gait_space: GaitSpace | None = None):
        """arrays: the array world of the simulator it drives (Simulator.arrays; default numpy,
        the native backend's): its joint readings and targets are of that world, and the pose
        history and the gait are tensors on its device.
        timed(stage, fn) -> callable: how a caller that measures the stages wraps the policy
        and the pattern generator ("policy", "cpg"; evolution.trial.loop.LoopObserver.timed).
        gait_space: how the policy's outputs become the gait (default: raw, the protocol's frequency)."""
        self.robot, self.protocol, self.batch = robot, protocol, batch
        self.arrays = arrays or NumpyArrays()
        device = self.arrays.device
        self.policy = build_policy(arm, robot.n_legs, robot.joints_per_leg, HISTORY_LENGTH,
                                   protocol.vec_order)
        self.space = gait_space or GaitSpace(robot, "raw")
        self.cpg = PatternGenerator(robot, self.space.frequency(protocol.frequency))
        self.history = PoseHistory(batch, robot.n_legs, robot.joints_per_leg, HISTORY_LENGTH, device=device)
        self.sensor_noise = float(sensor_noise)
        seeds = noise_seeds if noise_seeds is not None else range(batch)
        self.noise_rngs = [torch.Generator().manual_seed(int(s)) for s in seeds]
        self.gait = torch.zeros(batch, robot.n_joints, 3, dtype=torch.float64, device=device)
        self.targets = None
        self.pattern = self.arrays.pattern(self.cpg)   # the pattern generator's face for the world
        self.pattern.use(self.gait)
        timed = timed or (lambda stage, fn: fn)
        self._run_policy = timed("policy", self.policy)
        self._run_cpg = timed("cpg", self.pattern)

    def read(self, sim):
        """Joint readings (in the simulator's arrays), with the sensor noise of the study (one
        stream per trial)."""
        positions = sim.joint_positions(as_tensor=False)
        if self.sensor_noise > 0:
            noise = torch.stack([torch.randn(self.robot.n_joints, generator=g, dtype=torch.float64)
                                 for g in self.noise_rngs])
            positions = positions + self.sensor_noise * self.arrays.noise(noise, positions)
        return positions

    def control(self, sim, frame: int, genomes: torch.Tensor):
        """Targets (B, n_joints), in the simulator's arrays, for control frame number `frame`
        (counted since the start)."""
        if self.targets is None and sim.arrays != self.arrays:   # first frame
            raise ValueError(f"the controller's array world {self.arrays} is not the simulator's {sim.arrays}: "
                             "build it with arrays=sim.arrays")
        measured = self.read(sim)
        if self.targets is None:
            self.targets = self.arrays.copy(measured)   # motors hold their pose
        start = frame % self.protocol.subepisode_frames == 0
        if start:   # a diverged robot is reported as such before its readings reach the policy
            sim.check()
        if start or self.protocol.push_every_frame:
            self.history.push(self.arrays.tensor(measured), sim.time)
        if start:
            self.use_gait(self._run_policy(self.history.matrix(), genomes.to(self.history.dtype)))
            if self.protocol.hold_first_frame:
                return self.targets
        # unchecked (no host sync per frame): genomes come from the GA, the sim checks per evaluation
        self.targets = self._run_cpg(sim.time, measured)
        return self.targets

    def use_gait(self, gait: torch.Tensor) -> None:
        """Run the policy's outputs `gait` (B, n_joints, 3: phase, amplitude, offset), mapped by
        the gait space, from now on."""
        self.gait = self.space.map(gait)
        self.pattern.use(self.gait)

    def hold(self, robots, joints) -> None:
        """The motors of `robots` (indices into the batch) hold `joints` (n_joints,) from now:
        a robot righted in its stance does not jump back to the targets it had while down."""
        if self.targets is None:
            return
        self.targets[list(robots)] = self.arrays.like(np.asarray(joints, float), self.targets)

    def state_dict(self) -> dict:
        state = {f"history.{k}": v for k, v in self.history.state_dict().items()}
        state["gait"] = self.gait.clone()
        state["targets"] = (torch.as_tensor(self.targets).clone() if self.targets is not None
                            else torch.empty(0, dtype=torch.float64))
        state["noise_rng"] = torch.stack([g.get_state() for g in self.noise_rngs])
        return state

    def trial_state_dicts(self) -> list[dict]:
        """One state_dict per trial of the batch, each as a controller of batch 1 gives it."""
        return per_trial(self.state_dict(), self.batch)

    def load_trial_state_dicts(self, states: list[dict]) -> None:
        """Restore the batch from one batch-1 state_dict per trial, in order."""
        self.load_state_dict(joined(states))

    def load_state_dict(self, state: dict) -> None:
        self.history.load_state_dict({k[8:]: v for k, v in state.items() if k.startswith("history.")})
        self.gait = state["gait"].clone()
        self.targets = self.arrays.from_tensor(state["targets"]) if state["targets"].numel() else None
        self.pattern.use(self.gait)
        for g, s in zip(self.noise_rngs, state["noise_rng"]):
            g.set_state(s.clone())
