"""The central pattern generator of method section 4: gait parameters to joint targets.

theta_i(t) = mu_i + A_i sin(2 pi f t + phi_i), then clamped to within `rate_limit` of the
joint's measured position (the authors' controller does this every frame), then to the joint
limits. Batched torch, differentiable almost everywhere. Non-finite gait, time or joint
readings raise ValueError; that check costs a host sync per call, so a caller whose inputs
are already checked (the trial loop) passes check=False and then has no host sync.

The trial loop runs it through a face of its simulator's array world (dynamics.arrays):
`TorchPattern` calls the generator on tensors; `NumpyPattern` is the same formula and clamps,
in the same order, on numpy float64 arrays (the native backend's), in a few numpy operations.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .robot import Robot


class PatternGenerator:
    def __init__(self, robot: Robot, frequency: float = 0.5, rate_limit: float = math.radians(5.0)):
        if not (math.isfinite(frequency) and frequency > 0):
            raise ValueError(f"CPG frequency must be > 0 Hz, got {frequency!r}")
        if not (math.isfinite(rate_limit) and rate_limit > 0):
            raise ValueError(f"CPG rate limit must be > 0 rad, got {rate_limit!r}")
        self.frequency, self.rate_limit = frequency, rate_limit
        self.lower = torch.as_tensor(robot.lower)
        self.upper = torch.as_tensor(robot.upper)
        self.limits = np.asarray(robot.lower, float), np.asarray(robot.upper, float)   # the numpy face's
        self.n_joints = robot.n_joints

    def raw(self, gait: torch.Tensor, time, check: bool = True) -> torch.Tensor:
        """Unclamped targets. gait: (B, n_joints, 3) as (phase, amplitude, offset); time: float or (B,)."""
        if not isinstance(gait, torch.Tensor) or gait.shape[-2:] != (self.n_joints, 3):
            raise ValueError(f"gait must have shape (B, {self.n_joints}, 3) (a tensor), got "
                             f"{tuple(gait.shape) if hasattr(gait, 'shape') else type(gait).__name__}")
        t = torch.as_tensor(time, dtype=gait.dtype, device=gait.device)
        if check:
            _refuse_non_finite(gait, "gait")
            _refuse_non_finite(t, "time")
        t = t.reshape(-1, 1) if t.ndim else t
        phase, amplitude, offset = gait.unbind(-1)
        return offset + amplitude * torch.sin(2.0 * math.pi * self.frequency * t + phase)

    def __call__(self, gait: torch.Tensor, time, measured: torch.Tensor, check: bool = True) -> torch.Tensor:
        """Targets (B, n_joints) for the frame at `time` given the measured joint positions."""
        target = self.raw(gait, time, check)
        measured = torch.as_tensor(measured).to(target.dtype)
        if check:
            _refuse_non_finite(measured, "measured joint positions")
        target = torch.minimum(torch.maximum(target, measured - self.rate_limit), measured + self.rate_limit)
        lower = self.lower.to(target.device, target.dtype)
        upper = self.upper.to(target.device, target.dtype)
        return torch.minimum(torch.maximum(target, lower), upper)


class TorchPattern:
    """The generator on the torch world's tensors: `use(gait)` once per gait, then a call per
    frame gives the targets (unchecked: the trial's gait comes from its optimizer, and its
    simulator checks the state once per evaluation)."""

    def __init__(self, generator: PatternGenerator):
        self.generator, self.gait = generator, None

    def use(self, gait: torch.Tensor) -> None:
        self.gait = gait

    def __call__(self, time: float, measured: torch.Tensor) -> torch.Tensor:
        return self.generator(self.gait, time, measured, check=False)


class NumpyPattern:
    """The generator on numpy float64 joint readings (B, n_joints): its formula and clamps, in
    that order, in a few numpy operations (at batch 1 torch's per-call overhead would cost more
    than the arithmetic). tests/test_cpg.py holds it to the torch face."""

    def __init__(self, generator: PatternGenerator):
        self.generator, self.gait, self._split = generator, None, None
        self._omega = 2.0 * math.pi * generator.frequency
        self._lower, self._upper = generator.limits

    def use(self, gait: torch.Tensor) -> None:
        self.gait, self._split = gait, None

    def __call__(self, time: float, measured: np.ndarray) -> np.ndarray:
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
        rate = self.generator.rate_limit   # clamps in the torch face's order (np.clip costs more per call)
        np.minimum(np.maximum(target, measured - rate, out=target), measured + rate, out=target)
        return np.minimum(np.maximum(target, self._lower, out=target), self._upper, out=target)


def _refuse_non_finite(x: torch.Tensor, what: str) -> None:
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        where = tuple((~torch.isfinite(x)).nonzero()[0].tolist())
        raise ValueError(f"pattern generator: {what} not finite (at index {where}: {x[where].item()})")
