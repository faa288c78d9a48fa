"""The checkpoint of one trial (checkpoint.pt): the frame loop's fields and each part's state.

A checkpoint is one flat dict that torch.save writes and torch.load reads back with
weights_only=True (no code runs on reading): the loop's fields under their names ("frame",
"done", ...), then each part's state under "part.key" ("sim.q", "controller.gait",
"ga.population", ...). Every trial's checkpoint is in the format of the trial run alone
(batch 1), so it resumes alone or in any batch.

Each part gives and takes its own state, one dict per trial of the batch (trial_state_dicts /
load_trial_state_dicts): the optimizer (evolution.optimizers) and the controller do so
themselves; the simulator, whose state_dict is batched along its first axis, through Batched.
The optimizer's dicts hold numpy arrays and numbers (its protocol's); they are kept as tensors
(numbers as 0-d tensors) and given back as numpy arrays and numbers.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..io.files import read_torch, write_torch

# The fields every checkpoint holds: the loop's, and the evaluation's "window_start" and "stable"
# (Evaluation.checkpoint_fields: zeros, as a checkpoint is taken between two evaluation windows;
# kept so that older readers read newer files).
FIELDS = ("frame", "done", "wall", "log_bytes", "active", "window_start", "stable", "best_distance")
# The parts, and whether a part's state is tensors (kept as they are) or arrays and numbers.
PARTS = {"sim": "tensors", "controller": "tensors", "ga": "arrays"}


class CheckpointError(ValueError):
    """Not a readable trial checkpoint; the message says why in a line."""


def per_trial(state: dict, batch: int) -> list[dict]:
    """A state_dict batched along the first axis of its tensors (0-d ones are shared), as one
    dict per trial of batch 1."""
    return [{k: (v[b:b + 1].clone() if v.ndim else v) for k, v in state.items()} for b in range(batch)]


def joined(states: list[dict]) -> dict:
    """The batched state_dict of per-trial dicts (per_trial's inverse)."""
    return {k: (torch.cat([s[k] for s in states]) if v.ndim else v) for k, v in states[0].items()}


class Batched:
    """trial_state_dicts / load_trial_state_dicts of a part whose state_dict is batched along
    the first axis (the Simulator's)."""

    def __init__(self, part, batch: int):
        self.part, self.batch = part, batch

    def trial_state_dicts(self) -> list[dict]:
        return per_trial(self.part.state_dict(), self.batch)

    def load_trial_state_dicts(self, states: list[dict]) -> None:
        self.part.load_state_dict(joined(states))


def _encode(value):
    """What torch.save keeps of a state's value: tensors, numbers as 0-d tensors that give the
    same number back (floats in float64), numpy arrays as tensors."""
    if isinstance(value, torch.Tensor):
        return value
    if isinstance(value, np.ndarray):
        return torch.from_numpy(value.copy())
    dtype = torch.bool if isinstance(value, bool) else torch.int64 if isinstance(value, int) else torch.float64
    return torch.tensor(value, dtype=dtype)


def _decode(value, kind: str):
    if kind == "tensors" or not isinstance(value, torch.Tensor):
        return value
    return value.item() if value.ndim == 0 else value.numpy()


def pack(fields: dict, parts: dict[str, dict]) -> dict:
    """One trial's checkpoint dict: the loop's fields, then {part: its state} as "part.key"."""
    unknown = set(parts) - set(PARTS)
    if unknown or set(FIELDS) - set(fields):
        raise ValueError(f"checkpoint: unknown parts {sorted(unknown)} or missing fields "
                         f"{sorted(set(FIELDS) - set(fields))}")
    return {k: _encode(v) for k, v in fields.items()} | {f"{part}.{k}": _encode(v) for part, state in parts.items()
                                                          for k, v in state.items()}


def unpack(state: dict) -> tuple[dict, dict[str, dict]]:
    """(the loop's fields, {part: its state}) of a checkpoint dict (pack's inverse)."""
    fields, parts = {}, {part: {} for part in PARTS}
    for key, value in state.items():
        part, dot, name = key.partition(".")
        if dot:
            if part not in PARTS:
                raise CheckpointError(f"unknown part {part!r} (key {key!r})")
            parts[part][name] = _decode(value, PARTS[part])
        else:
            fields[key] = value
    return fields, parts


def write(path: Path, fields: dict, parts: dict[str, dict]) -> None:
    """Write one trial's checkpoint atomically."""
    write_torch(path, pack(fields, parts))


def read(path: Path) -> dict:
    """One trial's checkpoint dict, checked to hold the loop's fields (CheckpointError: unreadable,
    or not a trial checkpoint)."""
    try:
        state = read_torch(path)
    except Exception as err:  # torch.load reports a damaged file with many exception types
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise CheckpointError(f"unreadable checkpoint ({reason})") from None
    missing = [k for k in FIELDS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"not a trial checkpoint (lacks {missing})")
    return state
