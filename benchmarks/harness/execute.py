"""Run a study's trials: a local process pool, or a Ray cluster; resume, progress, summaries.

Compatible trials (every setting alike but seed and trial index) run B at a time in lockstep
as one task (evolution.trial.run_trials); a trial's logs do not depend on B. A trial whose directory holds result.json is finished and is read (and
checked: a damaged one is moved aside and run again), not run; an unfinished one resumes from
its checkpoint (evolution.trial does both). Pool workers die with this process, so a killed
study leaves no process behind that could still write; one worker's batches run in this process. Each trial's
random streams depend on (study seed, trial index) alone, so where it runs does not change
its result.

On a Ray cluster (benchmarks.harness.cluster) the driver owns the output directory: the nodes
share no filesystem with it, but each runs the driver's installation of the project.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import queue
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable

from tqdm import tqdm

from .batch import run_batch

__all__ = ["execute", "default_batch", "batches", "study_batch", "BATCH_COST", "batch_cost", "modelled_seconds"]

_POLL = 0.2  # seconds between progress updates
_progress_queue = None  # in pool workers: where progress messages go


# --- process pool ----------------------------------------------------------------------------
def _pool_init(messages, parent: int) -> None:
    from evolution.io.files import die_with_parent

    global _progress_queue
    _progress_queue = messages
    die_with_parent(parent)


def _pool_task(configs: list, outs: list, index: int, device) -> list:
    return run_batch(configs, outs, index, lambda i, n: _progress_queue.put((i, n)), device)


def _run_pool(jobs, workers: int, progress, finished, device=None) -> None:
    ctx = multiprocessing.get_context("spawn")  # no forked copies of torch or pinocchio state
    messages = ctx.Queue()
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                             initargs=(messages, os.getpid())) as pool:
        pending = {pool.submit(_pool_task, configs, outs, i, device): i for i, configs, outs in jobs}
        try:
            while pending:
                done, _ = wait(pending, timeout=_POLL, return_when=FIRST_COMPLETED)
                _drain(messages, progress)
                for future in done:
                    i = pending.pop(future)
                    error = future.exception()
                    finished(i, error if error is not None else future.result())
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            # A running batch would go on to its end (minutes) while this process waits for it at
            # exit: stop the workers now. Their trials resume from their last checkpoints (atomic).
            for worker in multiprocessing.active_children():
                worker.terminate()
            raise
        _drain(messages, progress)


def _run_here(jobs, progress, finished, device=None) -> None:
    """The jobs one after another in this process: one worker needs no pool, and starting a
    process that imports torch and Pinocchio again costs seconds."""
    import torch

    threads = torch.get_num_threads()   # run_batch sets one; this process gets its own back
    try:
        for i, configs, outs in jobs:
            try:
                outcome = run_batch(configs, outs, i, progress, device)
            except Exception as error:  # noqa: BLE001 - as a pool task's exception is reported
                outcome = error
            finished(i, outcome)
    finally:
        torch.set_num_threads(threads)


def _drain(messages, progress) -> None:
    while True:
        try:
            progress(*messages.get_nowait())
        except queue.Empty:
            return


def _finished(task):
    """The task's result if finished and intact, None to run it, or the TrialError that refuses it."""
    from evolution.io.files import DirectoryBusy, DirectoryLock
    from evolution.trial.run import TrialError, finished_result

    if not (task.out / "result.json").exists():
        return None
    try:
        with DirectoryLock(task.out):
            return finished_result(task.config, task.out)
    except (TrialError, DirectoryBusy) as err:
        return err


def _scan(tasks: list, results: list, bar, finished: Callable, on_result: Callable | None) -> list:
    """The indices of the tasks to run; a finished one's result goes into `results` (and to
    on_result), a refused one's TrialError to finished()."""
    todo = []
    for i, task in enumerate(tasks):
        found = _finished(task)
        if found is None:
            todo.append(i)
        elif isinstance(found, BaseException):
            bar.update(task.evaluations)
            finished(i, found)
        else:
            bar.update(task.evaluations)
            results[i] = found
            if on_result is not None:
                on_result(i, found)
    found = sum(isinstance(r, dict) for r in results)
    if found:
        bar.write(f"skipped {found} finished trial(s) found in their directories")
    return todo


# --- the study's trials ----------------------------------------------------------------------
# Measured seconds per evaluation on one core against the batch size (native backend, the
# reference preset's scope-6x9 arm; `python -m benchmarks.speed.trial_speed`): the cost model of the
# default batch size. Between the points the cost is interpolated in log B.
BATCH_COST = {1: 1 / 18.6, 8: 1 / 35.3, 32: 1 / 38.9}   # 2026-12-18, one core of a 2-core x86-64 machine (AMD EPYC), the trials' 16 ms substep


def batch_cost(batch: int) -> float:
    """Modelled seconds per evaluation per core at a batch size (BATCH_COST)."""
    import numpy as np

    sizes = sorted(BATCH_COST)
    return float(np.interp(math.log(batch), [math.log(b) for b in sizes], [BATCH_COST[b] for b in sizes]))


def modelled_seconds(jobs: list, workers: int) -> float:
    """Modelled wall time of batches, (trials, evaluations per trial) each, on `workers` cores:
    longest first onto the least loaded core, a batch of s trials costing s * chain * c(s)."""
    load = [0.0] * max(1, workers)
    for cost in sorted((s * chain * batch_cost(s) for s, chain in jobs), reverse=True):
        load[load.index(min(load))] += cost
    return max(load)


def default_batch(groups: list, workers: int, largest: int = 32) -> int:
    """The batch size with the least modelled wall time for groups of compatible trials,
    (trials, evaluations per trial) each, on `workers` cores: bigger batches cost less per
    evaluation, but fewer batches than cores leave cores idle. Ties go to the smaller batch."""
    def wall(b):
        return modelled_seconds([(min(b, n - k), chain) for n, chain in groups for k in range(0, n, b)], workers)

    return min(range(1, largest + 1), key=lambda b: (round(wall(b), 12), b))


def _compatible(config) -> tuple:
    """What trials of one batch share: every setting but the seed and the trial index."""
    return tuple(sorted((k, repr(v)) for k, v in config.to_dict().items() if k not in ("seed", "trial")))


def batches(tasks: list, indices: list, batch: int) -> list:
    """The indices of the tasks, grouped into batches of up to `batch` compatible trials, in
    the study's order within each group."""
    groups: dict = {}
    for i in indices:
        groups.setdefault(_compatible(tasks[i].config), []).append(i)
    return [g[k:k + batch] for g in groups.values() for k in range(0, len(g), batch)]


def study_batch(tasks: list, workers: int) -> int:
    """default_batch() for a whole study (finished trials counted too, so that a rerun batches
    as the first run did)."""
    groups = [(len(g), tasks[g[0]].evaluations) for g in batches(tasks, list(range(len(tasks))), len(tasks) or 1)]
    return default_batch(groups, workers) if groups else 1


def execute(tasks: list, workers: int | None = None, ray_address: str | None = None,
            on_result: Callable | None = None, show: bool = True, on_scanned: Callable | None = None,
            batch: int | None = None, device: str | None = None) -> list:
    """Run every task (benchmarks.harness.study.Trial); returns a result dict or an exception per task.

    batch: trials per lockstep batch (default: default_batch() for these trials and cores);
    device: the torch backend's device. on_result(index, result) is called in this process as
    each trial finishes (also for the ones found finished); on_scanned() once every finished
    one has been found, before any trial runs. A failed trial does not stop the others.
    """
    results = [None] * len(tasks)
    bar = tqdm(total=sum(t.evaluations for t in tasks), unit="eval", desc="evaluations",
               disable=None if show else True, dynamic_ncols=True, smoothing=0.05)  # None: a terminal only

    def finished(i: int, result) -> None:
        task = tasks[i]
        results[i] = result
        name = f"{task.setting + ' ' if task.setting else ''}{task.config.arm} trial {task.config.trial}"
        if isinstance(result, BaseException):
            bar.write(f"FAILED  {name}: {type(result).__name__}: {result}")
        else:
            bar.write(f"done    {name}: best distance {result['final_best']:.3f} m, "
                      f"{result['evaluations']} evaluations, {result['wall_seconds']:.1f} s")
        if on_result is not None:
            on_result(i, result)

    todo = _scan(tasks, results, bar, finished, on_result)
    if on_scanned is not None:
        on_scanned()
    cores = workers or os.cpu_count() or 1
    batch = batch or study_batch(tasks, cores)
    groups = batches(tasks, todo, batch)
    counted = [0] * len(groups)

    def progress(j: int, n: int) -> None:
        counted[j] += n
        bar.update(n)

    def batch_finished(j: int, outcome) -> None:
        members = groups[j]
        bar.update(max(0, sum(tasks[i].evaluations for i in members) - counted[j]))  # done before a resume
        counted[j] = sum(tasks[i].evaluations for i in members)
        outcomes = outcome if isinstance(outcome, list) else [outcome] * len(members)
        for i, result in zip(members, outcomes):
            finished(i, result)

    jobs = [(j, [tasks[i].config.to_dict() for i in g], [str(tasks[i].out) for i in g])
            for j, g in enumerate(groups)]
    started, where = time.perf_counter(), ""
    try:
        if jobs and ray_address:
            from .cluster import run as run_on_ray

            ran = run_on_ray(jobs, ray_address, progress, batch_finished, device, say=bar.write)
            where = f" on {ran['nodes']} Ray node(s)" + (
                f", {ran['resubmitted']} batch(es) resubmitted after their node or worker was lost"
                if ran["resubmitted"] else "")
        elif jobs and min(cores, len(jobs)) == 1:
            _run_here(jobs, progress, batch_finished, device)
        elif jobs:
            _run_pool(jobs, min(cores, len(jobs)), progress, batch_finished, device)
    finally:
        bar.close()
    if jobs and show:
        print(f"{len(todo)} trial(s) ran in {len(jobs)} batch(es) of up to {batch} in "
              f"{time.perf_counter() - started:.1f} s{where}")
    return results
