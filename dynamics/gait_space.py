"""Gait spaces: how a policy's raw outputs become the pattern generator's gait (phase,
amplitude, offset per joint) and at what frequency it runs.

`raw`: the authors' mapping for the Mantis: the outputs are radians, used as they are, at the
protocol's frequency. `stance`: for any robot, the outputs move the joints relative to its
stance and ranges, and the frequency follows its leg length:

- offset = stance + tanh(o) * OFFSET_FRACTION * room, where room is the distance from the
  stance to the limit on that side (at most ROOM rad);
- amplitude = tanh(a) * swing, swing = SWING_SHARE of half the range, at most SWING rad, then cut
  to the distance from the offset to the nearer limit: the whole sinusoid lies within the limits;
- phase as it comes (a sinusoid's phase is periodic);
- frequency = the protocol's * sqrt(the Mantis' leg length / the robot's): dynamic similarity with
  the Mantis at its 0.5 Hz (the same Froude number, f^2 L / g).

ROOM and SWING bound what a joint of a wide range (a thigh of [-1.05, 4.19] rad, a continuous
knee of +-9.4 rad) may move: at most +-0.25 rad of swing about an offset within 0.15 rad of the
stance, a stride of about half a leg length per cycle at the hip; a joint of a narrow range (a
hip of +-0.46 rad) may swing over half of its half range. SWING trades reach against falls. In
python -m benchmarks.validation.swapin (5 trials of 220 evaluations, righted after a fall), anymal_c
walked 0.76 body lengths per evaluation at 0.2 rad (a fifth of half the range, at most 0.2 rad), 1.14
at these values and 1.38 at 0.3 rad, where 8.2 % of its evaluations fell (4.5 % here, 0.2 % at
0.2 rad); go1 fell in 4.4 % here.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch

from .body import leg_length
from .robot import MANTIS_URDF, Robot, load_robot

SPACES = ("raw", "stance")
OFFSET_FRACTION = 0.15
ROOM = 1.0                    # rad
SWING_SHARE = 0.5             # of half a joint's range
SWING = 0.25                  # rad


@lru_cache(maxsize=1)
def mantis_leg_length() -> float:
    """The Mantis' hip height at its stance (m), the length its 0.5 Hz belongs to."""
    return leg_length(load_robot(MANTIS_URDF))


class GaitSpace:
    """The gait space `name` of `robot`; `frequency(protocol_frequency)` and `map(gait)`."""

    def __init__(self, robot: Robot, name: str, frequency: float = 0.0):
        """frequency: the pattern generator's (Hz), or 0 for the space's own (see module)."""
        if name not in SPACES:
            raise ValueError(f"unknown gait space {name!r}; choose one of {', '.join(SPACES)}")
        if not (isinstance(frequency, (int, float)) and math.isfinite(frequency) and frequency >= 0):
            raise ValueError(f"CPG frequency must be >= 0 Hz (0: the gait space's own), got {frequency!r}")
        self.name, self.robot, self.given_frequency = name, robot, float(frequency)
        if name == "stance":
            lower, upper = np.asarray(robot.lower, float), np.asarray(robot.upper, float)
            stance = np.clip(np.asarray(robot.stance, float), lower, upper)
            self.stance = torch.as_tensor(stance)
            self.room_up = torch.as_tensor(OFFSET_FRACTION * np.minimum(upper - stance, ROOM))
            self.room_down = torch.as_tensor(OFFSET_FRACTION * np.minimum(stance - lower, ROOM))
            self.swing = torch.as_tensor(np.minimum(SWING_SHARE * 0.5 * (upper - lower), SWING))
            self.lower, self.upper = torch.as_tensor(lower), torch.as_tensor(upper)

    def frequency(self, protocol_frequency: float) -> float:
        """The pattern generator's frequency (Hz) under a protocol of `protocol_frequency`."""
        if self.given_frequency > 0:
            return self.given_frequency
        if self.name == "raw":
            return protocol_frequency
        return protocol_frequency * math.sqrt(mantis_leg_length() / leg_length(self.robot))

    def map(self, gait: torch.Tensor) -> torch.Tensor:
        """(..., n_joints, 3) raw outputs (phase, amplitude, offset) -> the gait the pattern
        generator runs. `raw` returns the same tensor."""
        if self.name == "raw":
            return gait
        phase, a, o = gait.unbind(-1)
        like = dict(dtype=gait.dtype, device=gait.device)
        stance, up, down, swing, lower, upper = (x.to(**like) for x in (
            self.stance, self.room_up, self.room_down, self.swing, self.lower, self.upper))
        t = torch.tanh(o)
        offset = stance + t * torch.where(t > 0, up, down)
        reach = torch.minimum(offset - lower, upper - offset)
        amplitude = torch.tanh(a) * swing
        amplitude = torch.maximum(torch.minimum(amplitude, reach), -reach)
        return torch.stack([phase, amplitude, offset], dim=-1)

    def describe(self, protocol_frequency: float) -> str:
        """One line naming the space and its frequency, for reports and printed summaries."""
        f = self.frequency(protocol_frequency)
        if self.name == "raw":
            return f"raw (the authors' mapping: outputs in radians) at {f:g} Hz"
        source = "given" if self.given_frequency > 0 else f"the Mantis' Froude number, leg length {leg_length(self.robot):.3f} m"
        return (f"stance (offsets within {OFFSET_FRACTION:g} of the room from the stance to each limit, at most "
                f"{ROOM:.3g} rad; amplitudes within {SWING_SHARE:g} of half the range, at most {SWING:g} rad) "
                f"at {f:.3g} Hz ({source})")
