"""What a damaged trial measures (method section 9): its walking before the damage, the
drop, the recovery, and the best after it, from the log's distances alone.

The evaluation the damage falls in is `strike_evaluation` (the damage strikes before its first
frame, or within it for a damage at a time of the robot's life); it and every later one are
"after". level_before is the median distance of the LEVEL evaluations before it; the rolling
median is that of the last WINDOW evaluations after it, first defined once WINDOW are done
(first_after); the trial has recovered at the first evaluation whose rolling median reaches
SHARE of level_before. recovery_evaluations counts the evaluations from the damage to that one,
it included; recovery_minutes is the robot's own time from the damage to that evaluation's end.
A figure that a trial cannot give (no damage reached, no recovery) is None.
"""
from __future__ import annotations

import numpy as np

LEVEL = 100      # evaluations before the damage in its level (50 generations of two)
WINDOW = 20      # evaluations in the rolling median after it
SHARE = 0.8      # of the level before: what counts as recovered
FIGURES = ("level_before", "best_before", "first_after", "best_after", "recovery_evaluations",
           "recovery_minutes")


def strike_evaluation(strike_frame: int, evaluation_frames: int) -> int:
    """The index of the evaluation the damage falls in (0 for the first)."""
    return strike_frame // evaluation_frames


def figures(distance, strike_frame: int, evaluation_frames: int, frame_seconds: float) -> dict:
    """FIGURES of a log's distances (one per evaluation, in order) for a damage before control
    frame `strike_frame` (frames of `frame_seconds`; `evaluation_frames` per evaluation)."""
    distance = np.asarray(distance, dtype=float)
    d = strike_evaluation(strike_frame, evaluation_frames)
    out = dict.fromkeys(FIGURES)
    if 0 < d:
        before = distance[:d]
        out["level_before"] = float(np.median(before[-LEVEL:]))
        out["best_before"] = float(before.max())
    after = distance[d:]
    if len(after):
        out["best_after"] = float(after.max())
    if len(after) < WINDOW:
        return out
    rolling = np.median(np.lib.stride_tricks.sliding_window_view(after, WINDOW), axis=1)
    out["first_after"] = float(rolling[0])
    if out["level_before"] is None:
        return out
    reached = np.flatnonzero(rolling >= SHARE * out["level_before"])
    if len(reached):
        last = d + int(reached[0]) + WINDOW - 1          # the evaluation that completes the window
        out["recovery_evaluations"] = last - d + 1
        out["recovery_minutes"] = ((last + 1) * evaluation_frames - strike_frame) * frame_seconds / 60.0
    return out
