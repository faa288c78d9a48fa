"""The pose history of method section 2: the last N pose frames, newest first, batched."""

import torch

__all__ = ["PoseHistory"]

_STATE = ("frames", "prev_position", "prev_velocity", "prev_time", "count", "head")


class PoseHistory:
    """Joint readings in, a (legs, 3 * joints_per_leg * length) pose matrix out, for B trials.

    push(positions, time): positions (B, legs * joints_per_leg) in joint order (leg-major;
    within a leg coxa, femur, tibia), time the simulation time of the reading, (B,) or a
    float. v = (p - p_prev) / dt and a = (v - v_prev) / dt, dt the time since the previous
    reading; the first reading has v = a = 0. Times must increase strictly (dt = 0 gives inf,
    unchecked: a check would cost a host sync). Each reading becomes one frame with a row per
    leg, [p_j0 v_j0 a_j0 p_j1 v_j1 a_j1 ...].

    matrix(): (B, legs, 3 * jpl * length), frame t readings ago in columns
    t * 3 * jpl ... (t + 1) * 3 * jpl - 1, slots not yet filled zero.

    Frames live in a ring buffer, so a push writes one slot instead of shifting the history.
    Times are kept in float64 whatever the dtype: over a 150 s run float32 would round the
    32 ms steps by ~1e-5 s.
    """

    def __init__(self, batch, legs, joints_per_leg, length=50, dtype=torch.float64, device=None):
        if min(batch, legs, joints_per_leg, length) < 1:
            raise ValueError(
                f"batch={batch}, legs={legs}, joints_per_leg={joints_per_leg}, length={length}: all must be >= 1"
            )
        self.batch, self.legs, self.joints_per_leg, self.length = batch, legs, joints_per_leg, length
        self.frame_width = 3 * joints_per_leg
        self.n_joints = legs * joints_per_leg
        self.dtype, self.device = dtype, torch.device(device if device is not None else "cpu")
        z = dict(device=self.device)
        self.frames = torch.zeros(batch, legs, length, self.frame_width, dtype=dtype, **z)
        self.prev_position = torch.zeros(batch, self.n_joints, dtype=dtype, **z)
        self.prev_velocity = torch.zeros(batch, self.n_joints, dtype=dtype, **z)
        self.prev_time = torch.zeros(batch, dtype=torch.float64, **z)
        self.count = torch.zeros(batch, dtype=torch.int64, **z)  # readings so far, per trial
        self.head = 0  # ring slot the next frame goes to (same for all trials: they push together)

    def push(self, positions: torch.Tensor, time) -> None:
        """Add one reading per trial."""
        expected = (self.batch, self.n_joints)
        if tuple(positions.shape) != expected:
            raise ValueError(f"positions must have shape {expected}, got {tuple(positions.shape)}")
        # Copies, so that a caller who updates its buffers in place cannot change our past.
        p = positions.to(dtype=self.dtype, device=self.device, copy=True)
        t = torch.as_tensor(time, dtype=torch.float64, device=self.device).expand(self.batch).clone()
        first = (self.count == 0)[:, None]
        dt = torch.where(first[:, 0], 1.0, t - self.prev_time).to(self.dtype)[:, None]
        v = torch.where(first, 0.0, (p - self.prev_position) / dt)
        a = torch.where(first, 0.0, (v - self.prev_velocity) / dt)
        frame = torch.stack((p, v, a), dim=-1).reshape(self.batch, self.legs, self.frame_width)
        self.frames[:, :, self.head] = frame
        self.head = (self.head + 1) % self.length
        self.prev_position, self.prev_velocity, self.prev_time = p, v, t
        self.count = self.count + 1

    def _newest_first(self) -> torch.Tensor:
        return (self.head - 1 - torch.arange(self.length, device=self.device)) % self.length

    def matrix(self) -> torch.Tensor:
        """(B, legs, 3 * jpl * length): the newest frame first, unfilled slots zero."""
        m = self.frames.index_select(2, self._newest_first())
        return m.reshape(self.batch, self.legs, self.length * self.frame_width)

    def newest(self) -> torch.Tensor:
        """(B, legs, 3 * jpl): the latest frame (zeros before the first push)."""
        return self.frames[:, :, (self.head - 1) % self.length].clone()

    def state_dict(self) -> dict:
        """The full state as tensors only (torch.load(weights_only=True) can read it back)."""
        state = {k: getattr(self, k).clone() for k in _STATE[:-1]}
        state["head"] = torch.tensor(self.head, dtype=torch.int64)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore a state_dict() of a history with the same batch, legs, joints and length."""
        missing = set(_STATE) - set(state)
        if missing:
            raise ValueError(f"history state lacks {sorted(missing)}")
        for key in _STATE[:-1]:
            mine = getattr(self, key)
            if tuple(state[key].shape) != tuple(mine.shape):
                raise ValueError(
                    f"history state {key!r} has shape {tuple(state[key].shape)}, this history needs {tuple(mine.shape)}"
                )
            setattr(self, key, state[key].to(dtype=mine.dtype, device=self.device, copy=True))
        head = int(state["head"])
        if not 0 <= head < self.length:
            raise ValueError(f"history state head={head} is outside 0..{self.length - 1}")
        self.head = head
