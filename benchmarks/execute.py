"""Run a study's trials: a local process pool, or a Ray cluster; resume, progress, summaries.

One trial per task. A trial whose directory holds result.json is finished and is read, not
run; an unfinished one resumes from its checkpoint (evolution.trial does both). Each trial's
random streams depend on (study seed, trial index) alone, so where it runs does not change
its result.

On a Ray cluster every node must see the output directory, the robot's URDF and the project
(installed, or this checkout) at the same paths: a shared filesystem.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import queue
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable

from tqdm import tqdm

__all__ = ["execute"]

_POLL = 0.2  # seconds between progress updates
_progress_queue = None  # in pool workers: where progress messages go


def _one_trial(config: dict, out: str, index: int, report: Callable) -> dict:
    """Run (or resume) one trial; report(index, n) after every n evaluations.

    Returns its result with cpu_seconds_per_evaluation added: this process's CPU time over the
    evaluations it ran, a cost that, unlike wall time, other load on the machine leaves alone.
    """
    import torch

    from evolution.trial import TrialConfig, run_trial

    torch.set_num_threads(1)  # one trial per core: intra-op threads would only contend
    ran, cpu = [0], time.process_time()

    def progress(n):
        ran[0] += n
        report(index, n)

    result = run_trial(TrialConfig.from_dict(config), Path(out), resume=True, progress=progress)
    spent = time.process_time() - cpu
    return result | {"cpu_seconds_per_evaluation": spent / ran[0] if ran[0] else None}


# --- process pool ----------------------------------------------------------------------------
def _pool_init(messages) -> None:
    global _progress_queue
    _progress_queue = messages


def _pool_task(config: dict, out: str, index: int) -> dict:
    return _one_trial(config, out, index, lambda i, n: _progress_queue.put((i, n)))


def _run_pool(jobs, workers: int, progress, finished) -> None:
    ctx = multiprocessing.get_context("spawn")  # no forked copies of torch or pinocchio state
    messages = ctx.Queue()
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                             initargs=(messages,)) as pool:
        pending = {pool.submit(_pool_task, config, out, i): i for i, config, out in jobs}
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
            raise
        _drain(messages, progress)


def _drain(messages, progress) -> None:
    while True:
        try:
            progress(*messages.get_nowait())
        except queue.Empty:
            return


# --- Ray -------------------------------------------------------------------------------------
class _Counter:
    """A Ray actor that collects progress messages from the tasks until the driver takes them."""

    def __init__(self):
        self.messages = []

    def add(self, index: int, n: int) -> None:
        self.messages.append((index, n))

    def take(self) -> list:
        out, self.messages = self.messages, []
        return out


def _ray_task(config: dict, out: str, index: int, counter) -> dict:
    return _one_trial(config, out, index, lambda i, n: counter.add.remote(i, n))


def _run_ray(jobs, address: str, progress, finished) -> None:
    import ray

    if not ray.is_initialized():
        # Tasks import the project: from an install, or else from this checkout's path.
        root = str(Path(__file__).resolve().parents[1])
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        ray.init(address=address, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": path}})
    counter = ray.remote(num_cpus=0)(_Counter).remote()
    task = ray.remote(num_cpus=1)(_ray_task)
    pending = {task.remote(config, out, i, counter): i for i, config, out in jobs}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=_POLL)
            for message in ray.get(counter.take.remote()):
                progress(*message)
            for ref in done:
                i = pending.pop(ref)
                try:
                    finished(i, ray.get(ref))
                except ray.exceptions.RayError as error:
                    finished(i, error)
        for message in ray.get(counter.take.remote()):
            progress(*message)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


# --- the study's trials ----------------------------------------------------------------------
def execute(tasks: list, workers: int | None = None, ray_address: str | None = None,
            on_result: Callable | None = None, show: bool = True) -> list:
    """Run every task (benchmarks.study.Trial); returns a result dict or an exception per task.

    on_result(index, result) is called in this process as each trial finishes (also for the
    ones found finished). A failed trial does not stop the others.
    """
    results = [None] * len(tasks)
    counted = [0] * len(tasks)
    bar = tqdm(total=sum(t.evaluations for t in tasks), unit="eval", desc="evaluations",
               disable=not show, dynamic_ncols=True, smoothing=0.05)

    def progress(i: int, n: int) -> None:
        counted[i] += n
        bar.update(n)

    def finished(i: int, result) -> None:
        task = tasks[i]
        bar.update(max(0, task.evaluations - counted[i]))  # evaluations done before a resume
        counted[i] = task.evaluations
        results[i] = result
        name = f"{task.setting + ' ' if task.setting else ''}{task.config.arm} trial {task.config.trial}"
        if isinstance(result, BaseException):
            bar.write(f"FAILED  {name}: {type(result).__name__}: {result}")
        else:
            bar.write(f"done    {name}: best distance {result['final_best']:.3f} m, "
                      f"{result['evaluations']} evaluations, {result['wall_seconds']:.1f} s")
        if on_result is not None:
            on_result(i, result)

    jobs = []
    for i, task in enumerate(tasks):
        done = task.out / "result.json"
        if done.exists():
            counted[i] = task.evaluations
            bar.update(task.evaluations)
            results[i] = json.loads(done.read_text())
            if on_result is not None:
                on_result(i, results[i])
        else:
            jobs.append((i, task.config.to_dict(), str(task.out)))
    if len(jobs) < len(tasks):
        bar.write(f"skipped {len(tasks) - len(jobs)} finished trial(s) found in their directories")
    started = time.perf_counter()
    try:
        if jobs and ray_address:
            _run_ray(jobs, ray_address, progress, finished)
        elif jobs:
            _run_pool(jobs, min(workers or os.cpu_count() or 1, len(jobs)), progress, finished)
    finally:
        bar.close()
    if jobs and show:
        print(f"{len(jobs)} trial(s) ran in {time.perf_counter() - started:.1f} s")
    return results
