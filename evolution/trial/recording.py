"""What a trial's best evaluation did, frame by frame (`evolution.trial --record`).

During each evaluation window the recorder keeps every frame's base pose, joint angles and foot
forces for all robots of the batch; when an evaluation beats its trial's best distance so far,
that window is written, compressed, to DIR/best_evaluation.npz (replacing the previous best),
with the genome, where in the run it happened and the trial's configuration, so that
`python -m evolution.replay DIR --recorded --html OUT.html` shows what the robot actually did.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.files import write_npz
from .loop import LoopObserver

FILE = "best_evaluation.npz"


class EvaluationRecorder(LoopObserver):
    """Watches the frame loop through its hooks (evolution.trial.loop.LoopObserver)."""

    def __init__(self, dirs, configs):
        self.dirs, self.configs = [Path(d) for d in dirs], list(configs)
        self.frames: list[tuple] = []

    def evaluation_started(self, sim) -> None:
        """A new evaluation window begins at the simulator's present state."""
        self.frames = []
        self.frame_done(sim)

    def frame_done(self, sim) -> None:
        """Keep the present frame (after a step)."""
        read = lambda x: x.detach().cpu().double().numpy().copy()  # noqa: E731
        self.frames.append((sim.time, read(sim.base_pose()), read(sim.joint_positions()),
                            read(sim.contact_forces())))

    def evaluation_done(self, improved, distance, genomes, where: dict) -> None:
        """Write the window for each trial b whose evaluation improved its best distance."""
        if not self.frames:
            return
        times = np.array([f[0] for f in self.frames])
        pose, joints, forces = (np.stack([f[k] for f in self.frames], axis=1) for k in (1, 2, 3))
        for b in np.flatnonzero(improved):
            arrays = {"times": times, "base_pose": pose[b], "joint_positions": joints[b],
                      "contact_forces": forces[b], "genome": np.asarray(genomes[b], dtype=np.float64),
                      "distance": np.float64(distance[b]),
                      "config": np.array(json.dumps(self.configs[b].to_dict())),
                      **{k: np.int64(v[b]) for k, v in where.items()}}
            write_npz(self.dirs[b] / FILE, compress=True, **arrays)


_SHAPES = {"distance": "()", "times": "(T,)", "base_pose": "(T, 7)", "joint_positions": "(T, n_joints)",
           "contact_forces": "(T, ...)"}
LARGEST = 1e6   # |m|, |rad|, |N| and |s| of a recorded frame; a walk of 15 s spans metres


def check(saved: dict) -> None:
    """ValueError, naming the array, unless `saved` (a recording's arrays) holds a distance, times
    (T,) in order, base_pose (T, 7), joint_positions (T, n) and, where kept, contact_forces (T, ...),
    every number finite and at most LARGEST in size."""
    missing = [k for k in ("distance", "times", "base_pose", "joint_positions") if k not in saved]
    if missing:
        raise ValueError(f"the recording lacks {', '.join(missing)}")
    arrays = {k: np.asarray(saved[k]) for k in ("distance", "times", "base_pose", "joint_positions", "contact_forces")
              if k in saved}
    T = arrays["times"].shape[0] if arrays["times"].ndim == 1 else -1
    shapes = {"distance": arrays["distance"].shape == (), "times": T >= 1,
              "base_pose": arrays["base_pose"].shape == (T, 7),
              "joint_positions": arrays["joint_positions"].ndim == 2 and arrays["joint_positions"].shape[0] == T,
              "contact_forces": "contact_forces" not in arrays or arrays["contact_forces"].shape[:1] == (T,)}
    for name, array in arrays.items():
        if not shapes[name]:
            raise ValueError(f"the recording's {name} has shape {array.shape}; expected {_SHAPES[name]} "
                             f"(T = {T} frames)")
        if array.dtype.kind not in "iuf":
            raise ValueError(f"the recording's {name} holds {array.dtype} values, not real numbers")
        bad = ~np.isfinite(array) | (np.abs(array) > LARGEST)
        if bad.any():
            raise ValueError(f"the recording's {name} holds {array[bad].flat[0]!r}, not a finite number of at "
                             f"most {LARGEST:g} in size")
    if np.any(np.diff(arrays["times"]) < 0):
        raise ValueError("the recording's times are not in order")
