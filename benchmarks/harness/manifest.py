"""A study's manifest.json: what ran (the study, its seed, the robot's sha256, the command line),
where and with what (the project's version, the versions of what the numbers depend on, the
commit, the CPU count, the solver revision) and each invocation's wall time. It names no host:
a published manifest says which code and CPU ran a study, not which machine. Manifests written
before hold a "host" key, and readers ignore it.
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from benchmarks.harness.paths import git_commit
from dynamics.state import SOLVER_REVISION

__all__ = ["invocations", "study_manifest"]


def invocations(out: Path, n_tasks: int) -> list:
    """The earlier invocations into `out` that manifest.json records: what each ran and how long
    it took, so that a study resumed over several runs still states its wall time."""
    try:
        old = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(old, dict):
        return []
    if isinstance(old.get("invocations"), list):
        return old["invocations"]
    if "execution_seconds" in old:   # written before manifests listed invocations
        workers = (old.get("execution") or {}).get("workers")
        return [{"started": old.get("started"), "execution_seconds": old["execution_seconds"],
                 "ran": n_tasks - int(old.get("skipped", 0)), "skipped": old.get("skipped", 0),
                 "where": f"{workers} local worker(s), {old.get('cpu_count')} cores"}]
    return []


def study_manifest(study, args, argv, wall: dict) -> dict:
    """The manifest of a study run by `python -m benchmarks.ablate argv` (args: its options; wall:
    timings and the machine's CPU)."""
    from evolution.trial.config import robot_hashes
    from evolution.io.files import versions
    from scope import __version__

    extra = {}
    for module in ("matplotlib", "tqdm", "ray", "PIL"):
        try:
            extra[module] = __import__(module).__version__
        except ImportError:
            extra[module] = None
    return {"study": study.to_dict(), "seed": study.seed, "robot_sha256": robot_hashes(study.settings["robot"]),
            "command": [sys.executable, "-m", "benchmarks.ablate", *argv],
            "execution": {"ray": args.ray, "workers": args.workers or os.cpu_count()},
            "version": __version__, "versions": versions() | extra, "git_commit": git_commit(),
            "cpu_count": os.cpu_count(), "solver_revision": SOLVER_REVISION, **wall}
