"""Where the published studies are (PUBLISHED), and paths as published files show them: relative
to the repository, never where one machine keeps it.

A report, a published manifest or a reference page that names `/home/someone/scope/urdf/mantis.urdf`
says nothing to a reader of another checkout; `urdf/mantis.urdf` does.
"""
from __future__ import annotations

import filecmp
import subprocess
from pathlib import Path

# docs/results/, a folder per published study; evolution.io.files owns the name, as its guard keeps
# every run but the publisher's out of it
from evolution.io.files import PUBLISHED

__all__ = ["PUBLISHED", "REPOSITORY", "git_commit", "in_repository", "portable_path"]

REPOSITORY = Path(__file__).resolve().parents[2]


def in_repository(path) -> Path:
    """`path`, resolved, or its twin in this checkout: where it lies in another checkout of the
    project (a worktree that ran a study), the file at the same place in this one if it holds the
    same bytes, so that what one checkout ran is published as this one's file."""
    resolved = Path(path).resolve()
    if resolved.is_relative_to(REPOSITORY) or not resolved.is_file():
        return resolved
    for k in range(1, len(resolved.parts)):   # the longest tail first: urdf/mantis.urdf before mantis.urdf
        twin = REPOSITORY.joinpath(*resolved.parts[k:])
        if twin.is_file() and filecmp.cmp(twin, resolved, shallow=False):
            return twin
    return resolved


def portable_path(path) -> str:
    """`path` relative to the repository root where it lies inside it (POSIX separators; a twin in
    this checkout counts, in_repository), else its bare file name: a path outside the checkout is
    the machine's business, its name is not."""
    resolved = in_repository(path)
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
