"""A study on a real two-node Ray cluster on loopback (tests/loopback_cluster.py): a head and a
second node, one CPU each, started with `ray start` as separate processes with their own temp
dirs and working directories, in a network namespace with loopback alone. The second node runs
in its own mount namespace, where the driver's folder is an empty tmpfs: the cluster shares no
filesystem with the driver. Two studies run on it: one whole, one with the second node's raylet
killed mid-study. Each ends with the tables and the trial files of the process pool's run.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from dynamics import MANTIS_URDF
from test_ablate import ROOT, read_table, run_ablate, without_timing

# One arm, two trials of 6 + 2 x 3 evaluations, a batch each: one batch per node. A checkpoint
# every generation, so that the killed batch has one to resume from.
# Eight generations with a checkpoint after each: the second node is killed just after its first
# checkpoint, and 14 of a trial's 22 evaluations are then still to run (with 3 generations an idle
# machine finished the batch between the checkpoint and the kill, and no batch was lost).
TINY = """\
trials = 2
arms = ["scope-6x9"]
[settings]
generations = 8
population = 6
checkpoint_every = 1
"""
NAMESPACES = ["unshare", "--net", "--pid", "--fork", "--kill-child", "--mount-proc"]   # + --map-root-user, not root
TIMING = ("wall_seconds", "seconds_per_evaluation", "cpu_seconds_per_evaluation")


def _refused(command: list) -> str | None:
    """Why command cannot run here (its first line of error), or None."""
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as err:
        return str(err)
    return None if done.returncode == 0 else (done.stderr.strip().splitlines() or ["refused"])[-1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The pool's run, and the cluster's report (tests/loopback_cluster.py) of two studies: one
    whole, one with the second node's raylet killed."""
    pytest.importorskip("ray")
    folder = tmp_path_factory.mktemp("cluster")
    namespaces = NAMESPACES
    why = _refused([*namespaces, "true"])
    if why:
        namespaces = [*NAMESPACES, "--map-root-user"]
        why = _refused([*namespaces, "true"]) and why
    if why:
        pytest.skip(f"no network and PID namespaces for a loopback cluster here: {why}")
    driver = folder / "driver"   # the driver's folder: hidden from the second node
    driver.mkdir()
    (driver / "seen-by-the-driver").write_text("")
    hidden = _refused([*namespaces, "unshare", "--mount", "mount", "-t", "tmpfs", "tmpfs", str(driver)]) is None
    (folder / "tiny.toml").write_text(TINY)
    shutil.copy(MANTIS_URDF, driver / "mantis.urdf")   # a robot file the second node cannot see
    study = ["--config", str(folder / "tiny.toml"), "--batch", "1", "--no-report"]
    pool = folder / "pool"
    run_ablate(*study, "--out", pool, "--workers", 2)
    spec = {"work": str(folder / "nodes"), "hide": str(driver) if hidden else None,
            "report": str(folder / "report.json"),
            "studies": [{"args": [*study, "--out", str(driver / "whole")]},
                        {"args": [*study, "--robot", str(driver / "mantis.urdf"), "--out", str(driver / "refused"),
                                  "--check"]},
                        {"args": [*study, "--out", str(driver / "killed")], "kill": True}]}
    (folder / "spec.json").write_text(json.dumps(spec))
    subprocess.run([*namespaces, sys.executable, str(ROOT / "tests" / "loopback_cluster.py"), str(folder / "spec.json")],
                   cwd=ROOT, check=True, timeout=1200)
    report = json.loads((folder / "report.json").read_text())
    if "cannot_start" in report:
        pytest.skip(f"Ray cannot start a cluster here: {report['cannot_start']}")
    return {"pool": pool, "driver": driver, "hidden": hidden, **report}


def _ran(study: dict) -> str:
    assert study["returncode"] == 0, study["output"][-3000:]
    return study["output"]


@pytest.mark.ray
def test_a_killed_node_is_survived(cluster):
    killed = cluster["studies"][2]
    output = _ran(killed)
    assert "killed_at" in killed, "the study ended before the second node could be killed"
    lost = [line for line in output.splitlines() if line.startswith("lost     batch")]
    assert len(lost) == 1 and "NodeDiedError" in lost[0] and "1 batch(es) resubmitted" in output, output[-3000:]
    out, pool = cluster["driver"] / "killed", cluster["pool"]
    assert without_timing(read_table(out / "results.csv")) == without_timing(read_table(pool / "results.csv"))
    assert (out / "stats.csv").read_bytes() == (pool / "stats.csv").read_bytes()
    assert not list(out.glob("trials/*/trial-*/checkpoint.pt"))


@pytest.mark.ray
def test_every_trial_file_reaches_the_driver(cluster):
    if not cluster["hidden"]:
        pytest.skip("no mount namespace with a tmpfs for the second node here")
    assert cluster["hidden_sees"] == [], "the second node sees the driver's folder"
    output = _ran(cluster["studies"][0])
    assert "on 2 Ray node(s)" in output, output[-3000:]
    out, pool = cluster["driver"] / "whole", cluster["pool"]
    assert without_timing(read_table(out / "results.csv")) == without_timing(read_table(pool / "results.csv"))
    trials = sorted(d.relative_to(pool) for d in pool.glob("trials/*/trial-*"))
    assert len(trials) == 2
    for trial in trials:
        for name in ("log.csv", "best.npz"):
            assert (out / trial / name).read_bytes() == (pool / trial / name).read_bytes(), trial / name
        ours, theirs = (json.loads((d / trial / "result.json").read_text()) for d in (out, pool))
        assert {k: v for k, v in ours.items() if k not in TIMING} == {k: v for k, v in theirs.items() if k not in TIMING}
        assert not (out / trial / "checkpoint.pt").exists()


@pytest.mark.ray
def test_a_node_without_the_studys_robot_file_is_refused_in_one_line(cluster):
    if not cluster["hidden"]:
        pytest.skip("no mount namespace with a tmpfs for the second node here")
    refused = cluster["studies"][1]
    errors = [line for line in refused["output"].splitlines() if "error:" in line]
    assert refused["returncode"] == 2 and len(errors) == 1, refused["output"][-3000:]
    robot = cluster["driver"] / "mantis.urdf"
    assert errors[0].startswith("python -m benchmarks.ablate: error: --ray 127.0.0.1:6390: node 127.0.0.1 (")
    assert f"does not run the driver's installation: file {robot}: missing there, " in errors[0]
    assert "Traceback" not in refused["output"]


def test_what_a_node_runs_is_compared_entry_by_entry():
    """The installation check's answer: the project's sources and native module, the versions,
    and each study file by its sha256; a node that differs is told in a line per entry."""
    from benchmarks.harness.cluster import differences, installation
    from dynamics import MANTIS_URDF

    ours = installation([str(MANTIS_URDF)])
    assert {"project sources", "native module", "version of scope-hexapod", "version of torch",
            f"file {MANTIS_URDF}"} <= set(ours) and ours["native module"] and ours[f"file {MANTIS_URDF}"]
    assert installation([str(MANTIS_URDF)]) == ours and differences(ours, dict(ours)) == []
    theirs = dict(ours, **{"native module": "0" * 64, f"file {MANTIS_URDF}": None, "version of torch": "0.1"})
    assert differences(ours, theirs) == [
        f"file {MANTIS_URDF}: missing there, {ours[f'file {MANTIS_URDF}'][:12]} here",
        f"native module: 000000000000 there, {ours['native module'][:12]} here",
        f"version of torch: 0.1 there, {ours['version of torch']} here"]
