"""Where the published studies are (PUBLISHED), and paths as published files show them: relative
to the repository, never where one machine keeps it.

A report, a published manifest or a reference page that names `/home/someone/scope/urdf/mantis.urdf`
says nothing to a reader of another checkout; `urdf/mantis.urdf` does.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

# docs/results/, a folder per published study; evolution.files owns the name, as its guard keeps
# every run but the publisher's out of it
from evolution.files import PUBLISHED

__all__ = ["PUBLISHED", "REPOSITORY", "git_commit", "portable_path"]

REPOSITORY = Path(__file__).resolve().parents[2]


def portable_path(path) -> str:
    """`path` relative to the repository root where it lies inside it (POSIX separators), else
    its bare file name: a path outside the checkout is the machine's business, its name is not."""
    resolved = Path(path).resolve()
    if resolved.is_relative_to(REPOSITORY):
        return resolved.relative_to(REPOSITORY).as_posix()
    return resolved.name


def git_commit() -> str | None:
    """The checkout's commit (None outside a git checkout or without git)."""
    try:
        run = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, cwd=REPOSITORY)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return run.stdout.strip() or None
