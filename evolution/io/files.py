"""Writing results so that a crash never leaves a half-written file, and reading them safely.

Also: one writer per output directory (an OS lock that dies with its holder), and workers
that never outlive the process that started them (an orphan cannot write).
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import json
import os
import re
import signal
import stat
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import torch


class DirectoryBusy(RuntimeError):
    """Another live process holds the lock on an output directory."""


class DirectoryLock:
    """An exclusive flock on DIR/.lock, held until release() or the holder's death (the kernel
    drops it then, so a killed run never blocks the next one). The file names the holder's PID."""

    NAME = ".lock"

    def __init__(self, directory: Path):
        self.path = Path(directory) / self.NAME
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            holder = os.pread(self.fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(self.fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise DirectoryBusy(f"{directory} is in use by another run (PID {holder}); "
                                    "wait for it to end or choose another output directory") from None
            raise
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


# The studies published with the project: benchmarks.harness.publish alone writes there.
PUBLISHED = Path(__file__).resolve().parents[2] / "docs" / "results"


def check_output_dir(path: Path, published: bool = False) -> None:
    """ValueError unless path is a directory, or one can be made there, that this process may
    write, holding no symbolic link (check_no_links), and (unless `published`: the publisher)
    not inside PUBLISHED."""
    path = Path(path)
    if not published:
        _check_unpublished(path, "output directory")
    check_no_links(path)
    _check_writable(path)


def _check_unpublished(path: Path, what: str) -> None:
    resolved, inside = path.resolve(), PUBLISHED.resolve()
    if resolved == inside or inside in resolved.parents:
        raise ValueError(f"{what} {path} lies inside {PUBLISHED}, which holds the published studies; "
                         "write elsewhere and publish from there (python -m benchmarks.harness.publish)")


def _check_writable(path: Path) -> None:
    if path.exists() and not path.is_dir():
        raise ValueError(f"output directory {path} is a file")
    existing = path
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"output directory {path}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"output directory {path}: {existing} is not writable")
    try:  # permission bits do not tell everything (root, read-only or special filesystems)
        os.rmdir(tempfile.mkdtemp(dir=existing, prefix=".probe-"))
    except OSError as err:
        raise ValueError(f"output directory {path}: cannot create directories in {existing} ({err.strerror})") from None


def check_output_file(path: Path) -> None:
    """ValueError unless a file can be written at path (run before the work that makes it)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output file {path} is a directory")
    if path.exists() and not path.is_file():
        raise ValueError(f"output file {path} is not a regular file")
    _check_unpublished(path, "output file")
    _check_writable(path.parent)   # its folder may hold links: the file is all that is written


def check_no_links(directory: Path) -> None:
    """ValueError naming the first symbolic link found inside directory (itself not included):
    a command reads and writes the files of its folders, never where a link inside them points."""
    directory = Path(directory)
    if not directory.is_dir():
        return
    pending = [directory]
    while pending:
        with os.scandir(pending.pop()) as entries:
            for entry in sorted(entries, key=lambda e: e.name):
                if entry.is_symlink():
                    raise ValueError(f"{entry.path} is a symbolic link (to {os.readlink(entry.path)}); files are "
                                     f"read and written only inside {directory}: put the file or folder itself there")
                if entry.is_dir(follow_symlinks=False):
                    pending.append(Path(entry.path))


# What _atomic names its temporary files: ".NAME." + mkstemp's 8 characters + TEMPORARY_SUFFIX.
TEMPORARY_SUFFIX = ".scope.tmp"
_TEMPORARY = re.compile(r"\..+\.[a-z0-9_]{8}" + re.escape(TEMPORARY_SUFFIX))


def remove_temporaries(directory: Path) -> list:
    """Delete the temporary files a killed writer left in directory (call it holding the lock):
    those _atomic names, and no other file (a user's own `.notes.tmp` stays)."""
    stale = sorted(p for p in Path(directory).glob(".*" + TEMPORARY_SUFFIX) if _TEMPORARY.fullmatch(p.name))
    for path in stale:
        path.unlink(missing_ok=True)
    return stale


_parent: int | None = None  # in a worker: the PID of the process that started it


def die_with_parent(parent: int) -> None:
    """In a worker process: be killed when `parent` dies, and never write once it has."""
    global _parent
    _parent = parent
    try:  # Linux: the kernel sends SIGKILL when the parent exits
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass  # elsewhere the check before every write still stops an orphan
    _check_parent()


def _check_parent() -> None:
    if _parent is not None and os.getppid() != _parent:
        os._exit(70)  # an orphan: the run it belonged to is gone, so write nothing


def append_text(path: Path, text: str) -> None:
    """Append to a file (the trial log), in a process whose parent is still alive."""
    _check_parent()
    with open(path, "a") as handle:
        handle.write(text)


def fsync_file(path: Path) -> None:
    """Flush a file's data to disk (the log, before the checkpoint that counts its bytes)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# The mode an ordinary open() would give a new file under this process's umask.
_UMASK = os.umask(0o022)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK


def _atomic(path: Path, write) -> None:
    _check_parent()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMPORARY_SUFFIX)
    try:
        os.fchmod(fd, _FILE_MODE)   # mkstemp makes 0600; results are for others to read too
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: Path, data: bytes) -> None:
    _atomic(path, lambda h: h.write(data))


def write_text(path: Path, text: str) -> None:
    write_bytes(path, text.encode())


def write_json(path: Path, data) -> None:
    _atomic(path, lambda h: h.write((json.dumps(data, indent=2, sort_keys=True) + "\n").encode()))


def write_npz(path: Path, *, compress: bool = False, **arrays) -> None:
    save = np.savez_compressed if compress else np.savez
    _atomic(path, lambda h: save(h, **arrays))


def write_torch(path: Path, state: dict) -> None:
    _atomic(path, lambda h: torch.save(state, h))


def read_torch(path: Path) -> dict:
    return torch.load(path, weights_only=True)  # tensors and plain containers only: no code runs


def read_regular(path: Path, limit: int) -> bytes:
    """The bytes of a regular file of at most `limit` bytes. ValueError for a pipe, device or
    directory (reading one would block or never end: it is opened without blocking and looked
    at before anything is read) and for a larger file; OSError where it cannot be opened."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{path}: not a regular file")
        if info.st_size > limit:
            raise ValueError(f"{path}: {info.st_size} bytes, above the limit of {limit:,} for this input")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:   # it grew while being read
        raise ValueError(f"{path}: more than {limit:,} bytes, the limit for this input")
    return data


def read_npz(path: Path) -> dict:
    """Arrays of an .npz archive; ValueError for a file that is not one (never unpickles)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"{path}: not an .npz archive ({err})") from None


def versions() -> dict:
    """Versions of the project and of what its numbers depend on, for manifests."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version()}
    for dist in ("scope-hexapod", "numpy", "scipy", "torch", "pin", "pytorch-kinematics", "yourdfpy",
                 "cmaes", "ribs"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out
