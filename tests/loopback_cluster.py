"""A two-node Ray cluster on loopback alone, for tests and examples: run a study on it, and kill
the second node's raylet mid-study if asked.

    unshare --net --pid --fork --kill-child --mount-proc python tests/loopback_cluster.py SPEC.json

Run it in new network and PID namespaces: Ray's servers listen on every interface of their
network namespace (whatever --node-ip-address says), and this one has loopback alone; and every
process started here dies with this one, the namespace's first process, on success or failure.
SPEC.json holds "work" (a folder for the nodes' files), "hide" (a folder the second node sees as
an empty tmpfs, in its own mount namespace: the driver's, as on a cluster that shares no
filesystem; optional), "studies" (each {"args": python -m benchmarks.ablate's arguments but
--ray, "kill": kill the second node's raylet once one of its batches has taken a checkpoint}),
run one after another, and "report", the file it writes: per study its exit status, output and
seconds, when the node was killed and when each trial ended or a batch was lost; what the second node sees in "hide"; "cannot_start" where
the cluster did not come up.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PORT = 6390
ADDRESS = f"127.0.0.1:{PORT}"
RAY = str(Path(sys.executable).with_name("ray"))   # the ray command beside this Python
RAY_TEMP = Path(tempfile.mkdtemp(prefix="ray-loopback-", dir="/tmp"))


def _node(work: Path, name: str, args: list, env: dict, hide: str | None = None) -> subprocess.Popen:
    """`ray start --block` for one node, its own temp dir (RAY_TEMP/name: Ray's sockets need a
    short path), working directory and TMPDIR, in its own session; with hide, in its own mount
    namespace with a tmpfs over that folder."""
    for part in ("cwd", "tmp"):
        (work / name / part).mkdir(parents=True, exist_ok=True)
    command = [RAY, "start", "--block", "--num-cpus", "1", "--temp-dir", str(RAY_TEMP / name),
               "--disable-usage-stats", *args]
    if hide:
        command = ["unshare", "--mount", "sh", "-c", 'mount -t tmpfs tmpfs "$0" && exec "$@"', hide, *command]
    return subprocess.Popen(command, cwd=work / name / "cwd", env=env | {"TMPDIR": str(work / name / "tmp")},
                            stdout=open(work / name / "out.txt", "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _raylet(name: str) -> int | None:
    """The PID of a node's raylet (its command line names the node's temp dir)."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if cmd and cmd[0].endswith(b"/raylet") and str(RAY_TEMP / name).encode() in b" ".join(cmd):
                return int(proc.name)
    return None


def _wait_for(what: str, check, seconds: float, node: subprocess.Popen | None = None):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        if node is not None and node.poll() is not None:
            raise RuntimeError(f"{what}: `ray start` ended with status {node.returncode}")
        time.sleep(0.1)
    raise TimeoutError(f"{what}: not within {seconds} s")


def _listening() -> bool:
    try:
        socket.create_connection(("127.0.0.1", PORT), timeout=1).close()
        return True
    except OSError:
        return False


def _alive_nodes() -> int:
    import ray

    return sum(n["Alive"] for n in ray.nodes())


def _study(work: Path, n: int, study: dict, env: dict) -> dict:
    """Run one study on the cluster; with study["kill"], kill the second node's raylet once one of
    its batches has taken a checkpoint."""
    out, report = work / f"study-{n}.txt", {"events": []}
    began = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "benchmarks.ablate", *study["args"], "--ray", ADDRESS],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    def read():   # the output, and when each trial ended or batch was lost (seconds after the start)
        with open(out, "wb") as copy:
            for line in proc.stdout:
                copy.write(line)
                if line.startswith((b"done ", b"lost ")):
                    report["events"].append([round(time.monotonic() - began, 2), line.decode(errors="replace")[:160]])

    reader = threading.Thread(target=read)
    reader.start()
    if study.get("kill"):
        batches = work / "second" / "tmp"
        _wait_for("a checkpoint on the second node",
                  lambda: proc.poll() is not None or any(batches.glob("scope-batch-*/trial-*/checkpoint.pt")), 300)
        raylet = _raylet("second")
        if proc.poll() is None and raylet:
            time.sleep(0.3)   # the checkpoint on its way to the driver
            os.kill(raylet, signal.SIGKILL)
            report["killed_at"] = time.monotonic() - began
    try:
        report["returncode"] = proc.wait(timeout=study.get("timeout", 600))
    except subprocess.TimeoutExpired:
        proc.kill()
        report["returncode"] = "timed out"
    report["seconds"] = time.monotonic() - began
    reader.join(timeout=30)
    report["output"] = out.read_text(errors="replace")
    return report


def main(spec_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    work = Path(spec["work"])
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    # Token authentication on, with a token of this run only (the user's ~/.ray is left alone).
    env = dict(os.environ, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(32))
    os.environ.update(env)
    report = {"studies": []}
    started = time.monotonic()
    try:
        head = _node(work, "head", ["--head", "--port", str(PORT), "--include-dashboard", "false"], env)
        _wait_for("the head's GCS", _listening, 120, head)
        second = _node(work, "second", ["--address", ADDRESS], env, spec.get("hide"))
        import ray

        ray.init(address=ADDRESS, log_to_driver=False)
        _wait_for("two nodes", lambda: _alive_nodes() == 2, 120, second)
        ray.shutdown()
        if spec.get("hide"):   # what the second node sees there: /proc/PID/root is its mount namespace's root
            seen = Path(f"/proc/{_raylet('second')}/root{spec['hide']}")
            report["hidden_sees"] = sorted(p.name for p in seen.iterdir())
    except (TimeoutError, ConnectionError, RuntimeError) as err:
        last = [(work / n / "out.txt").read_text(errors="replace").strip().splitlines()[-1:] for n in ("head", "second")
                if (work / n / "out.txt").exists()]
        report["cannot_start"] = f"{type(err).__name__}: {err} ({'; '.join(l[0] for l in last if l)})"
    else:
        report["cluster_seconds"] = time.monotonic() - started
        report["studies"] = [_study(work, n, study, env) for n, study in enumerate(spec["studies"])]
    Path(spec["report"]).write_text(json.dumps(report, indent=2))
    subprocess.run([RAY, "stop", "--force"], env=env, capture_output=True)   # this PID namespace's alone
    shutil.rmtree(RAY_TEMP, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
