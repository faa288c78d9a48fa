"""A study's batches on a Ray cluster whose nodes share no filesystem with the driver.

The driver owns --out. Each batch of trials runs as one Ray task in a temporary directory of
its node: it receives the trials' configurations and, where they resume, their files as bytes
(benchmarks.harness.transfer), and streams back what it makes (a Ray streaming generator: the driver
owns every value it yields): its progress, each checkpoint it takes and, at the end, each
finished trial's files. The driver writes them into the trial directories and checks them as
a resume would. Nothing on a worker node outlives its task: a batch whose node or worker dies
is submitted again, from the last checkpoints the driver holds, up to RETRIES times; a trial's
random streams depend on (study seed, trial index) alone, so it ends as it would have.

Every node runs the driver's installation of the project (Ray ships no code here: the native
backend is compiled, so each node has the project installed, e.g. the same checkout and
virtual environment): before any task, the driver asks each node for its project's version,
a hash of its Python sources and of its native module, the versions of what the numbers
depend on and the sha256 of the study's robot files, and refuses in one line if one differs.
Each batch reports its node's answer again first, so a node that joins later is held to it too.
"""
from __future__ import annotations

import hashlib
import importlib.util
import queue
import socket
import tempfile
import threading
import time
from collections import deque
from functools import lru_cache
from pathlib import Path
from typing import Callable

from dynamics.urdf import read_robot_file, robot_file

from .batch import ExecutionError, run_batch

__all__ = ["RETRIES", "installation", "differences", "connect", "check_ray", "check_nodes", "run"]

RETRIES = 3          # resubmissions of one batch whose node or worker died (Ray's own default max_retries)
CHECK_SECONDS = 120  # how long a node may take to answer the installation check (it starts a worker)
NO_CPU_SECONDS = 120  # how long the study waits for a node with a CPU when none is left
_POLL = 0.2          # seconds between progress messages of a batch, and between the driver's looks


# --- the installation every node must run ---------------------------------------------------
def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


@lru_cache(maxsize=1)   # once per process: the code it runs is the code it read then
def _project() -> dict:
    import benchmarks
    import dynamics
    import evolution
    import scope
    from evolution.io.files import versions

    sources = hashlib.sha256()
    for package in (scope, dynamics, evolution, benchmarks):
        root = Path(package.__file__).resolve().parent
        for path in sorted(root.rglob("*.py")):
            sources.update(path.relative_to(root.parent).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    native = importlib.util.find_spec("dynamics._native")
    out = {"project sources": sources.hexdigest(),
           "native module": _sha256(native.origin) if native and native.origin else None}
    return out | {f"version of {k}": v for k, v in versions().items()}


def installation(files: list) -> dict:
    """What this process's results depend on: the project's version, a hash of its Python
    sources (the four packages' .py files by relative path) and of its native module, the versions
    evolution.io.files.versions() records, and the sha256 of each of `files` (None where missing)."""
    return _project() | {f"file {f}": _file_sha256(f) for f in files}


def _file_sha256(path) -> str | None:
    """sha256 of one of a study's robot files, read as every reader of them reads (bounded)."""
    try:
        return hashlib.sha256(read_robot_file(path)).hexdigest()
    except (OSError, ValueError):
        return None


def differences(ours: dict, theirs: dict) -> list:
    """'what: X there, Y here' for each entry of two installation() answers that differs."""
    def short(value):
        return "missing" if value is None else value[:12] if isinstance(value, str) and len(value) == 64 else value

    return [f"{k}: {short(theirs.get(k))} there, {short(ours.get(k))} here"
            for k in sorted(set(ours) | set(theirs)) if ours.get(k) != theirs.get(k)]


def _files(configs) -> list:
    """The files a study's trials read, at the driver's paths: robots, and TOML limits or efforts."""
    named = {str(robot_file(c.physics.robot)) for c in configs} | {
        v for c in configs for v in (c.physics.joint_limits, c.physics.effort) if v and Path(v).is_file()}
    return sorted(str(Path(f).resolve()) for f in named)


# --- connecting -----------------------------------------------------------------------------
CONNECT_SECONDS = 10   # for the cluster's address to answer as a gRPC server does (a GCS answers in ms)
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])   # + empty SETTINGS


def _reachable(address: str) -> None:
    """ExecutionError unless a HOST:PORT address answers, within CONNECT_SECONDS, as the gRPC
    server that a Ray cluster's GCS is: an HTTP/2 SETTINGS frame in reply to the connection
    preface (ray.init, given a port that holds, closes or speaks HTTP/1, waits for minutes);
    'auto' and other forms are left to ray.init."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "/" in address:
        return
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_SECONDS) as s:
            s.settimeout(CONNECT_SECONDS)
            s.sendall(_HTTP2_PREFACE)
            header = b""
            deadline = time.monotonic() + CONNECT_SECONDS
            while len(header) < 9 and time.monotonic() < deadline:
                chunk = s.recv(9 - len(header))
                if not chunk:
                    break
                header += chunk
    except socket.timeout:
        raise ExecutionError(f"--ray {address}: no answer in {CONNECT_SECONDS} s; not a Ray cluster's address") from None
    except OSError as err:
        raise ExecutionError(f"--ray {address}: nothing answers there ({err.strerror or err})") from None
    if len(header) < 9 or header[3] != 4:   # frame type 4: SETTINGS
        raise ExecutionError(f"--ray {address}: what answers there is not a Ray cluster (no gRPC reply in "
                             f"{CONNECT_SECONDS} s: {header[:16]!r})")


def connect(address: str) -> None:
    """Join the Ray cluster at address as its driver (ExecutionError if none answers)."""
    import ray

    if ray.is_initialized():
        return
    _reachable(address)
    try:
        ray.init(address=address, log_to_driver=False)
    except (ConnectionError, ValueError, RuntimeError) as err:
        raise ExecutionError(f"--ray {address}: cannot connect to a Ray cluster ({' '.join(str(err).split())})") from None


def check_nodes(address: str, configs) -> dict:
    """ExecutionError, in one line, unless every alive node with a CPU answers installation()
    as the driver does; returns the driver's answer."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    files = _files(configs)
    ours = installation(files)
    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) >= 1]
    if not nodes:
        raise ExecutionError(f"--ray {address}: the cluster has no node with a CPU to run trials on")
    probe = ray.remote(num_cpus=0, max_retries=0)(installation)
    asked = [(n, probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(files))
             for n in nodes]
    for node, ref in asked:
        where = f"--ray {address}: node {node.get('NodeManagerAddress')} ({node['NodeID'][:8]})"
        try:
            theirs = ray.get(ref, timeout=CHECK_SECONDS)
        except ray.exceptions.GetTimeoutError:
            raise ExecutionError(f"{where} did not answer the installation check in {CHECK_SECONDS} s") from None
        except ray.exceptions.RayError as err:
            reason = (str(err).strip().splitlines() or [type(err).__name__])[-1]
            raise ExecutionError(f"{where}: the installation check failed there ({reason})") from None
        differ = differences(ours, theirs)
        if differ:
            more = f" (and {len(differ) - 1} more)" if len(differ) > 1 else ""
            raise ExecutionError(f"{where} does not run the driver's installation: {differ[0]}{more}; every node "
                                 "needs the driver's project and robot files at the same paths (README: On a Ray cluster)")
    return ours


def check_ray(address: str, configs=()) -> None:
    """ExecutionError unless a Ray cluster answers at address and each node runs the driver's
    installation (connects, checks, disconnects)."""
    import ray

    connect(address)
    try:
        check_nodes(address, configs)
    finally:
        ray.shutdown()


# --- a batch on a node ----------------------------------------------------------------------
def _batch_task(configs: list, files: list, index: int, device, checked: list):
    """A Ray task, one batch: its trials run in a thread (evolution.trial writes a temporary
    directory of this node), while this generator yields to the driver: this node's installation,
    evaluations done (at most every _POLL s), each checkpoint, then every trial's outcome."""
    import ray

    from benchmarks.harness.transfer import Outbox

    yield {"installation": installation(checked), "node": ray.get_runtime_context().get_node_id()}
    with tempfile.TemporaryDirectory(prefix="scope-batch-") as tmp:
        boxes = [Outbox(Path(tmp) / f"trial-{k}", f) for k, f in enumerate(files)]
        messages = queue.Queue()

        def report(_, n):   # in the trials' thread, between two of their writes
            messages.put(("evaluations", n))
            for k, box in enumerate(boxes):
                packed = box.checkpoint()
                if packed is not None:
                    messages.put(("checkpoint", (k, packed)))

        def work():
            try:
                outcome = run_batch(configs, [box.d for box in boxes], index, report, device)
            except BaseException as err:   # noqa: BLE001 - handed to the generator, which raises it
                outcome = err
            messages.put(("outcome", outcome))

        threading.Thread(target=work, daemon=True).start()
        counted, sent = 0, time.monotonic()
        while True:
            try:
                kind, value = messages.get(timeout=_POLL)
            except queue.Empty:
                kind, value = None, None
            if kind == "evaluations":
                counted += value
            if counted and (kind not in (None, "evaluations") or time.monotonic() - sent >= _POLL):
                yield {"evaluations": counted}
                counted, sent = 0, time.monotonic()
            if kind == "checkpoint":
                yield {"checkpoint": value[0], "packed": value[1]}
            elif kind == "outcome":
                if isinstance(value, BaseException):
                    raise value
                outcomes = []
                for k, (box, result) in enumerate(zip(boxes, value)):
                    if isinstance(result, BaseException):   # its last checkpoint, for a rerun
                        packed = box.checkpoint()
                        if packed is not None:
                            yield {"checkpoint": k, "packed": packed}
                        outcomes.append({"error": result})
                    else:
                        outcomes.append({"packed": box.finished()})
                yield {"finished": outcomes}
                return


# --- the driver -----------------------------------------------------------------------------
def _retryable():
    import ray.exceptions as rex

    return (rex.NodeDiedError, rex.WorkerCrashedError, rex.ObjectLostError, rex.OutOfMemoryError,
            rex.LocalRayletDiedError)


class _Driver:
    """The driver's side of a study's batches: each job's trials, what its current attempt has
    done, the checkpoints of it this process holds, and what came back from its node."""

    def __init__(self, jobs: list, address: str, progress: Callable, finished: Callable, device):
        import ray

        from evolution.trial.run import TrialConfig

        self.raw = {j: c for j, c, _ in jobs}
        self.configs = {j: [TrialConfig.from_dict(c) for c in cs] for j, cs, _ in jobs}
        self.dirs = {j: [Path(d) for d in ds] for j, _, ds in jobs}
        self.checked = _files([c for cs in self.configs.values() for c in cs])
        self.ours = check_nodes(address, [c for cs in self.configs.values() for c in cs])
        self.task = ray.remote(num_cpus=1, max_retries=0)(_batch_task)
        self.progress, self.finished, self.device = progress, finished, device
        self.running: dict = {}                 # generator -> job
        self.attempts = dict.fromkeys(self.raw, 0)
        self.base, self.shown = {}, {}          # evaluations the attempt has done, from its start; shown on the bar
        self.held = {j: {} for j in self.raw}   # trial -> evaluations its checkpoint in the driver's hands holds
        self.errors = {j: {} for j in self.raw}  # trial -> what went wrong writing its checkpoint
        self.nodes = set()

    def submit(self, j) -> None:
        from benchmarks.harness import transfer

        snaps = [transfer.snapshot(c, d) for c, d in zip(self.configs[j], self.dirs[j])]
        self.held[j] = dict(enumerate(s["done"] for s in snaps))
        self.base[j] = sum(self.held[j].values())
        self.shown.setdefault(j, self.base[j])   # as in the pool, what was done before shows at the end
        self.attempts[j] += 1
        gen = self.task.options(num_returns="streaming").remote(self.raw[j], [s["files"] for s in snaps], j,
                                                                self.device, self.checked)
        self.running[gen] = j

    def end(self, gen, j, outcomes) -> None:
        self.running.pop(gen, None)
        self.finished(j, outcomes)

    def handle(self, gen, j, message: dict) -> None:
        import ray

        from benchmarks.harness import transfer
        from evolution.trial.run import TrialError

        if "installation" in message:
            self.nodes.add(message["node"])
            differ = differences(self.ours, message["installation"])
            if differ:
                ray.cancel(gen, force=True)
                self.end(gen, j, ExecutionError(f"the node that ran this batch does not run the driver's "
                                                f"installation: {'; '.join(differ)}"))
        elif "evaluations" in message:
            self.base[j] += message["evaluations"]
            if self.base[j] > self.shown[j]:
                self.progress(j, self.base[j] - self.shown[j])
                self.shown[j] = self.base[j]
        elif "checkpoint" in message:
            k = message["checkpoint"]
            try:
                self.held[j][k] = transfer.receive_checkpoint(self.configs[j][k], self.dirs[j][k], message["packed"])
            except (TrialError, OSError) as err:
                self.errors[j][k] = err
        elif "finished" in message:
            self.end(gen, j, self._outcomes(j, message["finished"]))

    def _outcomes(self, j, sent_back: list) -> list:
        """A result or an exception per trial of job j, its finished files written and checked."""
        from benchmarks.harness import transfer
        from evolution.trial.run import TrialError

        outcomes = []
        for k, sent in enumerate(sent_back):
            if k in self.errors[j]:
                outcomes.append(self.errors[j][k])
            elif "error" in sent:
                outcomes.append(sent["error"])
            else:
                try:
                    outcomes.append(transfer.receive_finished(self.configs[j][k], self.dirs[j][k], sent["packed"]))
                except (TrialError, OSError) as err:
                    outcomes.append(err)
        return outcomes


def run(jobs: list, address: str, progress: Callable, finished: Callable, device=None,
        say: Callable = print) -> dict:
    """Run each job (index, configuration dicts, trial directories) as a batch on the cluster;
    progress(index, n) as evaluations are done, finished(index, outcomes) with a result or an
    exception per trial; say(line) tells of lost batches. Returns {"resubmitted": batches
    submitted again, "nodes": how many nodes ran batches}."""
    import ray

    connect(address)
    driver = _Driver(jobs, address, progress, finished, device)
    retryable = _retryable()
    waiting = deque(j for j, _, _ in jobs)
    resubmitted, no_cpu_since = 0, None
    try:
        while waiting or driver.running:
            cpus = int(ray.cluster_resources().get("CPU", 0))
            no_cpu_since = None if cpus else no_cpu_since or time.monotonic()
            if no_cpu_since and time.monotonic() - no_cpu_since > NO_CPU_SECONDS:
                raise ExecutionError(f"--ray {address}: no node with a CPU has been in the cluster for "
                                     f"{NO_CPU_SECONDS} s; rerun the same command to resume")
            room = max(1, cpus) - len(driver.running)
            while waiting and room > 0:
                driver.submit(waiting.popleft())
                room -= 1
            ready, _ = ray.wait(list(driver.running), num_returns=1, timeout=_POLL)
            for gen in ready:
                j = driver.running[gen]
                try:
                    message = ray.get(next(gen))
                except StopIteration:
                    driver.end(gen, j, ExecutionError("the batch ended without sending its trials back"))
                except retryable as err:
                    driver.running.pop(gen)
                    reason = (str(err).strip().splitlines() or [""])[0].split(". ")[0]   # Ray's first sentence
                    if driver.attempts[j] > RETRIES:
                        finished(j, err)
                        continue
                    say(f"lost     batch {j} ({type(err).__name__}: {reason}) after {driver.base[j]} evaluations; "
                        f"resubmitted from its last checkpoints, {sum(driver.held[j].values())} evaluations")
                    resubmitted += 1
                    waiting.appendleft(j)
                except ray.exceptions.RayError as err:
                    driver.end(gen, j, err)
                else:
                    driver.handle(gen, j, message)
    except BaseException:
        for gen in driver.running:
            ray.cancel(gen, force=True)
        raise
    return {"resubmitted": resubmitted, "nodes": len(driver.nodes)}
