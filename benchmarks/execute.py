"""Run a study's trials: a local process pool, or a Ray cluster; resume, progress, summaries.

One trial per task. A trial whose directory holds result.json is finished and is read (and
checked: a damaged one is moved aside and run again), not run; an unfinished one resumes from
its checkpoint (evolution.trial does both). Pool workers die with this process, so a killed
study leaves no process behind that could still write. Each trial's
random streams depend on (study seed, trial index) alone, so where it runs does not change
its result.

On a Ray cluster every node must see the output directory, the robot's URDF and the project
(installed, or this checkout) at the same paths: a shared filesystem.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import socket
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable

from tqdm import tqdm

__all__ = ["execute", "check_ray", "ExecutionError"]


class ExecutionError(RuntimeError):
    """The trials cannot be run where asked (e.g. no Ray cluster at the address)."""

_POLL = 0.2  # seconds between progress updates
_progress_queue = None  # in pool workers: where progress messages go


def _one_trial(config: dict, out: str, index: int, report: Callable) -> dict:
    """Run (or resume) one trial; report(index, n) after every n evaluations.

    Its result holds cpu_seconds_per_evaluation: the trial process's CPU time per evaluation,
    a cost that, unlike wall time, other load on the machine leaves alone.
    """
    import torch

    from evolution.trial import TrialConfig, run_trial

    torch.set_num_threads(1)  # one trial per core: intra-op threads would only contend

    def progress(n):
        report(index, n)

    return run_trial(TrialConfig.from_dict(config), Path(out), resume=True, progress=progress)


# --- process pool ----------------------------------------------------------------------------
def _pool_init(messages, parent: int) -> None:
    from evolution.files import die_with_parent

    global _progress_queue
    _progress_queue = messages
    die_with_parent(parent)


def _pool_task(config: dict, out: str, index: int) -> dict:
    return _one_trial(config, out, index, lambda i, n: _progress_queue.put((i, n)))


def _run_pool(jobs, workers: int, progress, finished) -> None:
    ctx = multiprocessing.get_context("spawn")  # no forked copies of torch or pinocchio state
    messages = ctx.Queue()
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_pool_init,
                             initargs=(messages, os.getpid())) as pool:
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


def _reachable(address: str) -> None:
    """ExecutionError unless something listens at a HOST:PORT address (ray.init would wait for
    minutes); 'auto' and other forms are left to ray.init."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "/" in address:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
    except OSError as err:
        raise ExecutionError(f"--ray {address}: nothing answers there ({err.strerror or err})") from None


def _run_ray(jobs, address: str, progress, finished) -> None:
    import ray

    if not ray.is_initialized():
        _reachable(address)
        # Tasks import the project: from an install, or else from this checkout's path.
        root = str(Path(__file__).resolve().parents[1])
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        try:
            ray.init(address=address, log_to_driver=False,
                     runtime_env={"env_vars": {"PYTHONPATH": path}})
        except (ConnectionError, ValueError, RuntimeError) as err:
            raise ExecutionError(f"--ray {address}: cannot connect to a Ray cluster ({err})") from None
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


def check_ray(address: str) -> None:
    """ExecutionError unless a Ray cluster answers at address (connects, then disconnects)."""
    import ray

    _reachable(address)
    try:
        ray.init(address=address, log_to_driver=False)
    except (ConnectionError, ValueError, RuntimeError) as err:
        raise ExecutionError(f"--ray {address}: cannot connect to a Ray cluster ({err})") from None
    ray.shutdown()


def _finished(task):
    """The task's result if finished and intact, None to run it, or the TrialError that refuses it."""
    from evolution.files import DirectoryBusy, DirectoryLock
    from evolution.trial import TrialError, finished_result

    if not (task.out / "result.json").exists():
        return None
    try:
        with DirectoryLock(task.out):
            return finished_result(task.config, task.out)
    except (TrialError, DirectoryBusy) as err:
        return err


# --- the study's trials ----------------------------------------------------------------------
def execute(tasks: list, workers: int | None = None, ray_address: str | None = None,
            on_result: Callable | None = None, show: bool = True, on_scanned: Callable | None = None) -> list:
    """Run every task (benchmarks.study.Trial); returns a result dict or an exception per task.

    on_result(index, result) is called in this process as each trial finishes (also for the
    ones found finished); on_scanned() once every finished one has been found, before any
    trial runs. A failed trial does not stop the others.
    """
    results = [None] * len(tasks)
    counted = [0] * len(tasks)
    bar = tqdm(total=sum(t.evaluations for t in tasks), unit="eval", desc="evaluations",
               disable=None if show else True, dynamic_ncols=True, smoothing=0.05)  # None: a terminal only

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
        found = _finished(task)
        if found is None:
            jobs.append((i, task.config.to_dict(), str(task.out)))
        elif isinstance(found, BaseException):
            finished(i, found)
        else:
            counted[i] = task.evaluations
            bar.update(task.evaluations)
            results[i] = found
            if on_result is not None:
                on_result(i, found)
    found = sum(isinstance(r, dict) for r in results)
    if found:
        bar.write(f"skipped {found} finished trial(s) found in their directories")
    if on_scanned is not None:
        on_scanned()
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
