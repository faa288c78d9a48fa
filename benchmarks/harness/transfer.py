"""A trial directory carried between machines as bytes: what a run elsewhere needs to continue a
trial, and what it sends back, written into the trial directory that the sending side owns.

The owning side (a study's driver) packs an unfinished trial with snapshot(); the run elsewhere
unpacks it into a directory of its own (Outbox) and runs the trial there as usual. After each
checkpoint it takes, Outbox.checkpoint() packs that checkpoint with the log rows written since
the last one; at the end, Outbox.finished() packs the finished trial. The owner writes them with
receive_checkpoint() and receive_finished(), in the order a trial writes its own directory: the
log's rows first (flushed to disk), then the checkpoint that counts them, atomically; and it
checks what it wrote as a resume checks a trial (the checkpoint against the log; a finished trial
by its files' cross-checks). Only bytes and numbers travel. A trial's steps log (directory.STEPS,
a row per optimizer step, where its optimizer writes one) is small and travels whole, cut to the
bytes its checkpoint counts.
"""
from __future__ import annotations

import io
import os
from pathlib import Path

import torch

from evolution.io.files import DirectoryLock, fsync_file, read_regular, remove_temporaries, write_bytes
from evolution.trial.run import TrialConfig, TrialError, check_finished, read_checkpoint
from evolution.trial.directory import STEPS

__all__ = ["snapshot", "Outbox", "receive_checkpoint", "receive_finished"]

# What a finished trial's directory holds (result.json last: it marks the trial finished).
_FINISHED = ("best.npz", "manifest.json", "result.json")
_LIMIT = 1 << 31   # bytes of one trial file: far above a 5,000-generation trial's log (~0.7 MB)


def _read(path: Path) -> bytes:
    return read_regular(path, _LIMIT)


def snapshot(config: TrialConfig, d: Path) -> dict:
    """The files that continuing the unfinished trial in d elsewhere needs, as bytes: its
    manifest.json (a run checks it is the same trial), and with a checkpoint, checkpoint.pt,
    best.npz, log.csv and the steps log up to the rows the checkpoint counts. Also the number of evaluations the
    checkpoint holds ("done"). A checkpoint that cannot be read is sent as it is: the run elsewhere
    refuses it as a run here would."""
    d = Path(d)
    files, done = {}, 0
    if not d.is_dir():
        return {"files": files, "done": done}
    with DirectoryLock(d):
        remove_temporaries(d)
        for name in ("manifest.json", "checkpoint.pt", "best.npz", "log.csv", STEPS):
            if (d / name).is_file() and (name == "manifest.json" or (d / "checkpoint.pt").is_file()):
                files[name] = _read(d / name)
        if "checkpoint.pt" in files:
            try:
                state = read_checkpoint(config, d)
            except TrialError:
                pass
            else:
                files["log.csv"] = files["log.csv"][:int(state["log_bytes"])]
                _cut_steps(files, state)
                done = int(state["done"])
    return {"files": files, "done": done}


def _cut_steps(files: dict, state: dict) -> None:
    """The steps log in files cut to the bytes the checkpoint `state` counts (none: dropped)."""
    if STEPS in files:
        if "steps_bytes" in state:
            files[STEPS] = files[STEPS][:int(state["steps_bytes"])]
        else:
            del files[STEPS]


class Outbox:
    """A trial directory on the running side: made from a snapshot's files; packs each new
    checkpoint, and the finished trial, with the log rows the owner does not have yet."""

    def __init__(self, d: Path, files: dict):
        self.d = Path(d)
        self.d.mkdir(parents=True, exist_ok=True)
        for name, data in files.items():
            (self.d / name).write_bytes(data)
        self.sent = len(files.get("log.csv", b""))   # bytes of the log the owner holds
        self.seen = self._stamp()

    def _stamp(self):
        """Which checkpoint.pt is there: each is a new file (written aside, then renamed)."""
        try:
            info = os.stat(self.d / "checkpoint.pt")
        except FileNotFoundError:
            return None
        return info.st_ino, info.st_mtime_ns, info.st_size

    def checkpoint(self) -> dict | None:
        """The checkpoint taken since the last call, packed; None if there is none. Call it
        between two of the trial's writes (its progress callback), never during one."""
        stamp = self._stamp()
        if stamp is None or stamp == self.seen:
            return None
        self.seen = stamp
        data = _read(self.d / "checkpoint.pt")
        state = torch.load(io.BytesIO(data), weights_only=True)
        files = {"checkpoint.pt": data}
        if (self.d / STEPS).is_file():
            files[STEPS] = _read(self.d / STEPS)
            _cut_steps(files, state)
        return self._pack(int(state["log_bytes"]), files)

    def finished(self) -> dict:
        """The finished trial, packed: its remaining log rows, best.npz, manifest.json, result.json
        and the steps log where it has one."""
        files = {name: _read(self.d / name) for name in _FINISHED}
        if (self.d / STEPS).is_file():
            files[STEPS] = _read(self.d / STEPS)
        return self._pack((self.d / "log.csv").stat().st_size, files)

    def _pack(self, upto: int, files: dict) -> dict:
        if upto < self.sent:
            raise TrialError(f"{self.d / 'log.csv'}: counts {upto} bytes, {self.sent} were already sent")
        with open(self.d / "log.csv", "rb") as log:
            log.seek(self.sent)
            rows = log.read(upto - self.sent)
        packed = {"offset": self.sent, "rows": rows, "files": files}
        for name in ("manifest.json", "best.npz"):
            if name not in files and (self.d / name).is_file():
                files[name] = _read(self.d / name)
        self.sent = upto
        return packed


def _append_rows(d: Path, packed: dict) -> None:
    """The log as the sender has it: the owner's first `offset` bytes, then the rows sent."""
    log, offset = d / "log.csv", packed["offset"]
    size = log.stat().st_size if log.exists() else 0
    if size < offset:
        raise TrialError(f"{log}: {size} bytes, but the trial was continued from byte {offset} of it")
    with open(log, "r+b" if log.exists() else "wb") as handle:
        handle.truncate(offset)
        handle.seek(offset)
        handle.write(packed["rows"])
    fsync_file(log)   # on disk before the checkpoint that counts these bytes


def receive_checkpoint(config: TrialConfig, d: Path, packed: dict) -> int:
    """Write a packed checkpoint into the trial directory d; returns the evaluations it holds.
    TrialError if the written checkpoint and log do not belong together."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    with DirectoryLock(d):
        _append_rows(d, packed)
        files = packed["files"]
        for name in ("manifest.json", "best.npz", STEPS, "checkpoint.pt"):   # the checkpoint last
            if name in files:
                write_bytes(d / name, files[name])
        return int(read_checkpoint(config, d)["done"])


def receive_finished(config: TrialConfig, d: Path, packed: dict) -> dict:
    """Write a packed finished trial into d and return its result, once its files pass the checks
    of a finished trial found in its directory (TrialError, naming what disagrees, otherwise: a
    rerun then moves the files aside and runs the trial again, as for any damaged trial)."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    with DirectoryLock(d):
        _append_rows(d, packed)
        if STEPS in packed["files"]:
            write_bytes(d / STEPS, packed["files"][STEPS])
        else:
            (d / STEPS).unlink(missing_ok=True)
        for name in _FINISHED:   # result.json last: from there on the trial counts as finished
            write_bytes(d / name, packed["files"][name])
        (d / "checkpoint.pt").unlink(missing_ok=True)
        return check_finished(config, d)
