"""One batch of compatible trials, run in lockstep in one worker (a pool process, this process or
a Ray task), and the error of trials that cannot run where asked. Both the pool
(benchmarks.harness.execute) and the cluster (benchmarks.harness.cluster) run batches with it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

__all__ = ["ExecutionError", "run_batch"]


class ExecutionError(RuntimeError):
    """The trials cannot be run where asked (e.g. no Ray cluster at the address)."""


def run_batch(configs: list, outs: list, index: int, report: Callable, device=None) -> list:
    """Run (or resume) a batch of compatible trials in lockstep; report(index, n) after every n
    evaluations. Returns a result or an exception per trial: a batch that fails (one robot
    diverging stops its batch) is run again trial by trial from its checkpoints, so that a
    failed trial does not take its neighbours with it.

    Each result holds cpu_seconds_per_evaluation: the process's CPU time per evaluation, a
    cost that, unlike wall time, other load on the machine leaves alone.
    """
    import torch

    from evolution.trial.run import TrialConfig, run_trials

    torch.set_num_threads(1)  # one worker per core: intra-op threads would only contend

    def progress(n):
        report(index, n)

    configs = [TrialConfig.from_dict(c) for c in configs]
    outs = [Path(o) for o in outs]
    try:
        return run_trials(configs, outs, resume=True, progress=progress, device=device)
    except Exception as error:  # noqa: BLE001 - reported per trial, like a failed task
        if len(configs) == 1:
            return [error]
    results = []
    for config, out in zip(configs, outs):
        try:
            results.extend(run_trials([config], [out], resume=True, progress=progress, device=device))
        except Exception as error:  # noqa: BLE001
            results.append(error)
    return results
