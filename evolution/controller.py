"""The robot's controller (the authors' Webots controller, batched): pose history, policy, CPG.

At the start of each sub-episode the policy reads the pose history and sets the gait for the
whole sub-episode (through the trial's gait space, dynamics.gait_space); every frame the
pattern generator turns it into joint targets.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from dynamics import PatternGenerator, Robot
from dynamics.gait_space import GaitSpace
from scope import PoseHistory
from scope.arms import build_policy

from .checkpoint import joined, per_trial
from .protocols import Protocol

HISTORY_LENGTH = 50  # method section 2


class GaitController:
    def __init__(self, robot: Robot, arm: str, protocol: Protocol, batch: int,
                 sensor_noise: float = 0.0, noise_seeds=None, device=None, timed=None,
                 gait_space: GaitSpace | None = None):
        """timed(stage, fn) -> callable: how a caller that measures the stages wraps the policy
        and the pattern generator ("policy", "cpg"; evolution.loop.LoopObserver.timed).
        gait_space: how the policy's outputs become the gait (default: raw, the protocol's frequency)."""
        self.robot, self.protocol, self.batch = robot, protocol, batch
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
        self._split = None   # the gait as numpy (phase, amplitude, offset), for cpg_numpy
        self._omega = 2.0 * math.pi * self.cpg.frequency
        self._lower, self._upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
        timed = timed or (lambda stage, fn: fn)
        self._run_policy = timed("policy", self.policy)
        self._run_cpg, self._run_cpg_numpy = timed("cpg", self.cpg), timed("cpg", self.cpg_numpy)

    def read(self, sim):
        """Joint readings, with the sensor noise of the study (one stream per trial): a float64
        numpy array on a backend with numpy state (native), else a tensor on the sim's device."""
        state_q = sim.state.q
        on_numpy = isinstance(state_q, np.ndarray)
        positions = state_q[:, self.robot.q_index] if on_numpy else sim.joint_positions()
        if self.sensor_noise > 0:
            noise = torch.stack([torch.randn(self.robot.n_joints, generator=g, dtype=torch.float64)
                                 for g in self.noise_rngs])
            positions = (positions + self.sensor_noise * noise.numpy() if on_numpy else
                         positions + self.sensor_noise * noise.to(positions))
        return positions

    def control(self, sim, frame: int, genomes: torch.Tensor):
        """Targets (B, n_joints) for control frame number `frame` (counted since the start):
        numpy float64 on a numpy-state backend, else a tensor on the sim's device."""
        measured = self.read(sim)
        on_numpy = isinstance(measured, np.ndarray)
        if on_numpy and isinstance(self.targets, torch.Tensor):   # as restored from a checkpoint
            self.targets = self.targets.numpy().copy()
        if self.targets is None:
            self.targets = measured.copy() if on_numpy else measured.clone()  # motors hold their pose
        start = frame % self.protocol.subepisode_frames == 0
        if start:   # a diverged robot is reported as such before its readings reach the policy
            sim.check()
        if start or self.protocol.push_every_frame:
            self.history.push(torch.from_numpy(measured) if on_numpy else measured, sim.time)
        if start:
            self.use_gait(self._run_policy(self.history.matrix(), genomes.to(self.history.dtype)))
            if self.protocol.hold_first_frame:
                return self.targets
        if on_numpy:
            self.targets = self._run_cpg_numpy(sim.time, measured)
        else:   # unchecked (no host sync per frame): genomes come from the GA, the sim checks per evaluation
            self.targets = self._run_cpg(self.gait, sim.time, measured, check=False)
        return self.targets

    def use_gait(self, gait: torch.Tensor) -> None:
        """Run the policy's outputs `gait` (B, n_joints, 3: phase, amplitude, offset), mapped by
        the gait space, from now on."""
        self.gait = self.space.map(gait)
        self._split = None

    def cpg_numpy(self, time: float, measured: np.ndarray) -> np.ndarray:
        """The pattern generator's fast path for numpy joint readings: dynamics.cpg's formula and
        clamps, in that order, in a few numpy ops (at batch 1 torch's per-op overhead would cost
        more than the arithmetic). tests/test_trial_parts.py holds it to dynamics.cpg."""
        if self._split is None:   # per gait (once per sub-episode): phase, amplitude, offset
            gait = self.gait.detach().cpu().double().numpy()
            self._split = tuple(np.ascontiguousarray(gait[..., k]) for k in range(3))
        phase, amplitude, offset = self._split
        # libm's sine, element by element: numpy's own float64 sine (its AVX-512 kernel) gives
        # other bits than libm's on some CPUs, and a chaotic trial would then go elsewhere
        angle = self._omega * time + phase
        target = np.fromiter(map(math.sin, angle.ravel()), float, angle.size).reshape(angle.shape)
        target *= amplitude
        target += offset
        rate = self.cpg.rate_limit   # clamps in the order of dynamics.cpg (np.clip costs more per call)
        np.minimum(np.maximum(target, measured - rate, out=target), measured + rate, out=target)
        return np.minimum(np.maximum(target, self._lower, out=target), self._upper, out=target)

    def hold(self, robots, joints) -> None:
        """The motors of `robots` (indices into the batch) hold `joints` (n_joints,) from now:
        a robot righted in its stance does not jump back to the targets it had while down."""
        if self.targets is None:
            return
        rows = list(robots)
        if isinstance(self.targets, np.ndarray):
            self.targets[rows] = np.asarray(joints, float)
        else:
            self.targets[rows] = torch.as_tensor(np.asarray(joints, float)).to(self.targets)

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
        self.targets = state["targets"].to(self.history.device).clone() if state["targets"].numel() else None
        self._split = None
        for g, s in zip(self.noise_rngs, state["noise_rng"]):
            g.set_state(s.clone())
