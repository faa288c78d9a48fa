"""A study's finished trials as compact records, so that a study runs in parts on any machines.

A record is what a resume checks of a finished trial, without its checkpoint: result.json,
manifest.json, best.npz, the steps log where the trial has one (evolution.trial.directory.STEPS: a row
per optimizer step, a few kB) and the log, xz-compressed (log.csv.xz; the format holds no timestamp,
so the same trial gives the same bytes). xz rather than gzip: a 10,100-evaluation log is about
0.66 MB of text, 250 kB gzipped and 205 kB in xz (measured on a synthetic log of that length:
evolution.trial.logs rows, gamma-distributed distances, stability ratios k/470), which keeps 90 such trials and their genomes under the 25 MB a
published folder may hold. Records keep the study's own layout, trials/[SETTING/]ARM/trial-K/,
under a published folder (docs/results/NAME/trials/). A later run of the study restores each
record into its --out before anything runs, and the trial loop then checks it exactly as it
checks a finished trial it finds on a resume: configuration, robot sha256, physics record, the
log's rows against result.json and the best genome. So only the trials not yet recorded run.
"""
from __future__ import annotations

import lzma
import json
import tempfile
import time
from pathlib import Path

from benchmarks.harness.machine import describe
from benchmarks.harness.paths import git_commit, portable_path
from benchmarks.harness.study import StudyError
from evolution.trial import logs
from evolution.io.files import check_no_links, read_regular, write_bytes, write_json
from evolution.trial.run import TrialError
from evolution.trial.directory import check_all_finished
from evolution.trial.directory import STEPS

__all__ = ["FILES", "OPTIONAL", "LOG", "PACKED_LOG", "LIMIT_BYTES", "PARTS", "TRIALS", "add_part", "check", "check_all", "parts", "record",
           "recorded", "restore", "restore_all"]

FILES = ("result.json", "manifest.json", "best.npz")
OPTIONAL = (STEPS,)        # recorded where the trial has them
LOG = "log.csv"
PACKED_LOG = LOG + ".xz"
LIMIT_BYTES = 50_000_000   # one record's file
TRIALS = "trials"          # the records' folder within a published study's
PARTS = "parts.json"       # beside trials/: which commit and machine published which trials


def recorded(folder: Path) -> bool:
    """Whether folder holds a trial's record."""
    return all((Path(folder) / n).is_file() for n in (*FILES, PACKED_LOG))


PORTABLE = ("result.json", "manifest.json")   # their config names the robot by a path of one machine


def _portable(data: bytes) -> bytes:
    """A trial's JSON with its config's robot as paths.portable_path names it. A resume compares
    the robot by the sha256 the file records, not by where a machine keeps it."""
    document = json.loads(data)
    config = document.get("config") if isinstance(document, dict) else None
    if not (isinstance(config, dict) and isinstance(config.get("robot"), str) and Path(config["robot"]).is_absolute()):
        return data
    config["robot"] = portable_path(config["robot"])
    return (json.dumps(document, indent=2) + "\n").encode()


def record(trial_dir: Path, target: Path) -> int:
    """Write the finished trial in trial_dir as a record in target; returns the bytes written."""
    trial_dir, target = Path(trial_dir), Path(target)
    target.mkdir(parents=True, exist_ok=True)
    written = 0
    for name in (*FILES, *(n for n in OPTIONAL if (trial_dir / n).is_file())):
        data = read_regular(trial_dir / name, LIMIT_BYTES)
        if name in PORTABLE:
            data = _portable(data)
        write_bytes(target / name, data)
        written += len(data)
    packed = lzma.compress(read_regular(trial_dir / LOG, LIMIT_BYTES), preset=9 | lzma.PRESET_EXTREME)
    write_bytes(target / PACKED_LOG, packed)
    return written + len(packed)


def _unpacked_log(path: Path, evaluations: int | None) -> bytes:
    """The log packed in path, unpacked to at most the bytes a log of `evaluations` rows holds
    (logs.log_bytes; None: the most a log reader reads, logs.TABLE_BYTES): TrialError for more,
    so a small file that unpacks to gigabytes is refused after the bound, not written."""
    limit = logs.TABLE_BYTES if evaluations is None else logs.log_bytes(evaluations)
    unpacker = lzma.LZMADecompressor(format=lzma.FORMAT_XZ)
    try:
        log = unpacker.decompress(read_regular(path, LIMIT_BYTES), max_length=limit + 1)
    except (OSError, ValueError, EOFError, lzma.LZMAError) as e:
        raise TrialError(f"{path}: not an xz-compressed log ({e})") from None
    if len(log) > limit:
        rows = "" if evaluations is None else f" (a log of {evaluations:,} evaluations)"
        raise TrialError(f"{path}: unpacks to more than {limit:,} bytes, the most its trial's log holds{rows}")
    if not unpacker.eof or unpacker.unused_data:
        raise TrialError(f"{path}: not one whole xz-compressed log (cut short, or followed by other data)")
    return log


def restore(folder: Path, trial_dir: Path, evaluations: int | None = None) -> None:
    """Write the record in folder into trial_dir as the finished trial it records, in place of
    whatever part of it ran there (its checkpoint is removed: the record is further along).
    evaluations: the trial's, which bound its log (_unpacked_log)."""
    folder, trial_dir = Path(folder), Path(trial_dir)
    log = _unpacked_log(folder / PACKED_LOG, evaluations)
    trial_dir.mkdir(parents=True, exist_ok=True)
    (trial_dir / "checkpoint.pt").unlink(missing_ok=True)   # first: it never meets the record's log
    write_bytes(trial_dir / LOG, log)
    for name in OPTIONAL:   # the record's, or none (not one left from a run of the trial there)
        if (folder / name).is_file():
            write_bytes(trial_dir / name, read_regular(folder / name, LIMIT_BYTES))
        else:
            (trial_dir / name).unlink(missing_ok=True)
    for name in ("manifest.json", "best.npz", "result.json"):   # result.json last: it marks the trial finished
        write_bytes(trial_dir / name, read_regular(folder / name, LIMIT_BYTES))


def check(folder: Path, config) -> None:
    """TrialError unless the record in folder is a whole, finished trial of `config`, checked
    as a resume checks one (in a scratch directory: nothing is moved or written beside it)."""
    check_all([folder], [config])


def check_all(folders: list, configs: list, replay: bool = True) -> None:
    """check of every record (folders[i] of configs[i]); the logs of trials alike are replayed
    in one batch, or, without `replay`, not (evolution.trial.directory.check_all_finished)."""
    with tempfile.TemporaryDirectory() as scratch:
        copies = {Path(scratch) / f"trial-{i}": Path(folder) for i, folder in enumerate(folders)}
        for (copy, folder), config in zip(copies.items(), configs):
            restore(folder, copy, config.evaluations)
        try:
            check_all_finished(configs, list(copies), replay)
        except TrialError as e:   # named by the record, not by the scratch copy
            message = str(e)
            for copy, folder in sorted(copies.items(), key=lambda c: -len(str(c[0]))):
                message = message.replace(str(copy), str(folder))
            raise TrialError(message) from None


def parts(folder: Path) -> list:
    """The parts that published records into folder, oldest first ([] before any)."""
    try:
        found = json.loads(read_regular(Path(folder) / PARTS, LIMIT_BYTES))["parts"]
    except FileNotFoundError:
        return []
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise TrialError(f"{Path(folder) / PARTS}: unreadable ({e})") from None
    if not (isinstance(found, list) and all(isinstance(p, dict) and isinstance(p.get("trials"), list) and
                                            all(isinstance(t, str) for t in p["trials"]) for p in found)):
        raise TrialError(f"{Path(folder) / PARTS}: its parts are not a list of tables that name their trials")
    return found


def add_part(folder: Path, trials: list, commit: str | None = None, machine: dict | None = None) -> None:
    """Note in folder/parts.json that `trials` (relative trial directories) ran on `commit` and
    `machine` (default: this checkout's and this machine's) and were published from this checkout;
    nothing is noted for none."""
    if trials:
        entry = {"commit": commit or git_commit(), "machine": machine or describe(),
                 "published_from": git_commit(), "published": time.strftime("%Y-%m-%d"), "trials": sorted(trials)}
        write_json(Path(folder) / PARTS, {"parts": parts(folder) + [entry]})


def restore_all(records: Path, tasks, out: Path) -> int:
    """Restore into out every task's record found in the published folder `records` (the
    study's layout, trials/ within both) whose
    trial out does not already hold finished; returns how many were restored. The trial loop
    checks each one when it reaches it; StudyError for a record that cannot be restored."""
    records, out, restored = Path(records), Path(out), 0
    try:
        check_no_links(records)   # a record is read from the folder, not from where a link points
    except ValueError as e:
        raise StudyError(f"--records: {e}") from None
    for task in tasks:
        folder = records / task.out.relative_to(out)   # out/trials/... <- records/trials/...
        if recorded(folder) and not (task.out / "result.json").exists():
            try:
                restore(folder, task.out, task.config.evaluations)
            except TrialError as e:
                raise StudyError(f"--records: {e}") from None
            restored += 1
    return restored
