"""The cost of a study: wall-time estimates of a preset from a cost per evaluation, and the rows of
the report's cost table (this study's measured cost, execute's cost model, a cluster, a GPU)."""
from __future__ import annotations

import math

from benchmarks.harness.execute import BATCH_COST
from benchmarks.harness.presets import PRESETS

__all__ = ["GPU_MEASURED", "TRIAL_SPEED", "cost_rows", "duration", "estimates"]


def duration(seconds: float) -> str:
    """A wall time in words: seconds, minutes, hours or days."""
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


# Measured elsewhere than in the study at hand (the report marks where): the cost per evaluation per
# core of the native backend's trial loop at batch 8, the point of execute's cost model that
# `python -m benchmarks.speed.trial_speed` measured. No GPU figure has been measured yet:
# `python -m benchmarks.speed.gpu_check` on a GPU gives one.
TRIAL_SPEED = {"where": "benchmarks.speed.trial_speed, native backend, one core of a 2-core x86-64 machine (AMD EPYC), 2026-12-18",
               "batch": 8, "seconds_per_evaluation": BATCH_COST[8]}
GPU_MEASURED = None   # {"where": ..., "evaluations_per_s": ...} once gpu_check has run on a GPU


def estimates(seconds_per_evaluation: float, preset: str = "reference", batch: int = 1) -> dict:
    """Wall-time estimates of a study preset from a cost per evaluation per core at a batch size.

    Trials are indivisible chains of evaluations (one robot, never reset); a worker steps B of
    them in lockstep, so a pool of W cores runs ceil(ceil(trials / B) / W) rounds of one batch
    each, a round costing chain x B x the cost per evaluation.
    """
    p = PRESETS[preset]
    trials = len(p["arms"]) * p["trials"]
    chain = p["settings"]["population"] + 2 * p["settings"]["generations"]
    c, batches = seconds_per_evaluation, math.ceil(trials / batch)
    return {"trials": trials, "evaluations_per_trial": chain, "evaluations": trials * chain, "batch": batch,
            "two_cores": math.ceil(batches / 2) * chain * batch * c,
            "ray_64": math.ceil(batches / 64) * chain * batch * c}


def cost_rows(c: float, basis: str, batch: int) -> tuple:
    """(estimates at the measured cost, the cost table's rows)."""
    est = estimates(c, batch=batch)
    model = estimates(TRIAL_SPEED["seconds_per_evaluation"], batch=TRIAL_SPEED["batch"])
    here = f"measured here: this study's median {basis} time, batches of up to {batch}"
    elsewhere = f"measured by {TRIAL_SPEED['where']}, batch {TRIAL_SPEED['batch']}"
    rounds = lambda e, w: f"ceil(ceil({e['trials']} / {e['batch']}) / {w}) rounds x {e['evaluations_per_trial']:,} x {e['batch']}"
    rows = [("one 2-core machine (process pool)", duration(est["two_cores"]), f"{c:.4f} s ({here})",
             rounds(est, 2)),
            ("one 2-core machine (process pool)", duration(model["two_cores"]),
             f"{TRIAL_SPEED['seconds_per_evaluation']:.4f} s ({elsewhere})", rounds(model, 2)),
            ("64 cores through Ray", duration(est["ray_64"]), f"{c:.4f} s ({here}; estimate: no cluster measured)",
             rounds(est, 64))]
    if GPU_MEASURED:
        gpu = est["evaluations"] / GPU_MEASURED["evaluations_per_s"]
        rows.append(("one GPU, batched backend (`torch`)", duration(gpu),
                     f"{1 / GPU_MEASURED['evaluations_per_s']:.2e} s (measured by {GPU_MEASURED['where']})",
                     "all trials in lockstep batches on the device"))
    else:
        rows.append(("one GPU, batched backend (`torch`)", "not measured",
                     "not measured (`python -m benchmarks.speed.gpu_check` on a GPU measures it)", "-"))
    return est, rows
