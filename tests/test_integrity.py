"""A study's output survives a second writer, a kill of its main process alone, and damaged
files: the second run is refused, no process outlives the killed one, a rerun ends
byte-identical, damaged trials are rerun and no row of results.csv is lost."""
from __future__ import annotations

import contextlib
import csv
import io
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from benchmarks import ablate
from benchmarks.analysis.tables import TIMING_COLUMNS
from benchmarks.analysis.stats import NOT_ENOUGH

ROOT = Path(__file__).resolve().parents[1]
# 2 arms x 1 trial of 4 + 2 x 1 evaluations; a checkpoint after 4.
STUDY = """\
trials = 1
arms = ["scope-6x9", "first54"]
[settings]
generations = 1
population = 4
tournament = 2
checkpoint_every = 1
"""
MARK = "SCOPE_INTEGRITY_TEST"


def start(study: Path, out: Path, *extra, mark: str = "") -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
               OMP_NUM_THREADS="1", **{MARK: mark})
    return subprocess.Popen([sys.executable, "-m", "benchmarks.ablate", "--config", str(study), "--out", str(out),
                             "--workers", "2", "--no-report", *extra], cwd=ROOT, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def finish(proc: subprocess.Popen, timeout=300) -> tuple:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def table(out: Path) -> list:
    with (out / "results.csv").open(newline="") as f:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(f)]


def logs(out: Path) -> dict:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.glob("trials/*/trial-*/log.csv"))}


def marked(mark: str) -> list:
    """PIDs of live processes whose environment carries the mark (children inherit it)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and f"{MARK}={mark}".encode() in (proc / "environ").read_bytes().split(b"\0"):
                pids.append(int(proc.name))
        except OSError:
            pass
    return pids


def wait_for(condition, timeout=120, what=""):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """The study run once, uninterrupted, while a second run into its --out is tried."""
    root = tmp_path_factory.mktemp("integrity")
    (root / "study.toml").write_text(STUDY)
    out = root / "first"
    a = start(root / "study.toml", out)
    try:
        wait_for(lambda: (out / ".lock").exists() and (out / ".lock").read_text().strip() == str(a.pid),
                 what="the first run to lock its --out")
        b = finish(start(root / "study.toml", out))
    finally:
        code_a = finish(a)
    return root, out, code_a, b


def test_second_writer_is_refused_and_the_first_finishes_intact(first):
    root, out, (code, _, err), (code_b, _, err_b) = first
    assert code == 0, err[-2000:]
    assert code_b != 0 and len(err_b.strip().splitlines()) == 1 and "PID" in err_b and "Traceback" not in err_b
    rows = table(out)
    assert [(r["arm"], r["trial"], r["evaluations"]) for r in rows] == [("scope-6x9", "0", "6"), ("first54", "0", "6")]
    for log in logs(out).values():
        assert len(log.splitlines()) == 1 + 6   # header + evaluations: no second writer's rows


def test_statistics_over_one_trial_say_not_enough_trials(first):
    _, out, _, _ = first
    with (out / "stats.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["note"] == NOT_ENOUGH and rows[0]["p"] == "nan"
    assert (out / "manifest.json").is_file()


def test_kill_of_the_main_process_leaves_no_process_and_resumes_identically(first):
    root, reference, _, _ = first
    out, mark = root / "killed", uuid.uuid4().hex
    proc = start(root / "study.toml", out, mark=mark)
    try:
        wait_for(lambda: any(out.glob("trials/*/trial-*/checkpoint.pt")), what="a checkpoint")
        assert len(marked(mark)) >= 3, "expected the main process and its pool workers"
        proc.send_signal(signal.SIGKILL)   # the main process alone
        proc.wait()
        wait_for(lambda: not marked(mark), timeout=10, what="the workers to die with their parent")
    finally:
        for pid in marked(mark):   # never leave one behind, whatever failed
            os.kill(pid, signal.SIGKILL)
        proc.communicate()
    assert not all((d / "result.json").exists() for d in out.glob("trials/*/trial-*")), "finished before the kill"
    code, _, err = finish(start(root / "study.toml", out))
    assert code == 0, err[-2000:]
    assert logs(out) == logs(reference) and table(out) == table(reference)
    assert not list(out.rglob("*.tmp")) and not list(out.glob("trials/*/trial-*/checkpoint.pt"))


def test_damaged_trials_are_rerun_and_no_row_is_lost(first, tmp_path):
    root, reference, _, _ = first
    out = tmp_path / "damaged"
    shutil.copytree(reference, out, ignore=shutil.ignore_patterns(".lock"))
    (out / "trials/scope-6x9/trial-0/result.json").write_text("{bad")
    log = out / "trials/first54/trial-0/log.csv"
    log.write_bytes(log.read_bytes()[:-50])
    code, _, err = finish(start(root / "study.toml", out))
    assert code == 0, err[-2000:]
    assert err.count("damaged finished trial") == 2
    assert (out / "trials/scope-6x9/trial-0/corrupt-1/result.json").read_text() == "{bad"
    assert table(out) == table(reference) and logs(out) == logs(reference)

    before = (out / "results.csv").read_bytes()
    for flag, value, named in (("--seed", "9", "seed"), ("--population", "6", "settings.population")):
        err = io.StringIO()   # refused before anything runs: in this process
        with contextlib.redirect_stderr(err):
            code = ablate.main(["--config", str(root / "study.toml"), "--out", str(out), flag, value])
        assert code == 2 and named in err.getvalue() and len(err.getvalue().strip().splitlines()) == 1
    assert (out / "results.csv").read_bytes() == before
