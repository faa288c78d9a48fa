"""A trial directory: what it holds, the checks before a run reuses it, and its records.

DIR holds log.csv (the authors' format, written as the run goes), manifest.json (what runs
here, written at the start), checkpoint.pt (evolution.trial.checkpoint, every few generations),
best.npz and, at the end, result.json, which marks the trial finished. Under an optimizer with
figures per step (MAP-Elites), also steps.csv (evolution.trial.logs: one row per optimizer step),
which a checkpoint counts and a resume cuts exactly as it does the log.

Resuming checks what it resumes: the saved configuration field by field (config.diff), the
physics, the checkpoint (the trial it carries: seed, index, arm, streams, robot and settings) and
the log's length and last row; any mismatch is a TrialError naming the reason. A finished
trial whose files disagree with each other is reported, moved to DIR/corrupt-N/ and run again.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from . import checkpoint, consistency, logs
from .config import FREE_ON_RESUME, TrialConfig, diff
from ..io.files import append_text, check_output_dir, read_npz, read_regular, versions, write_json, write_npz, write_text
from .physics_record import physics_diff, physics_record, robot_hash

STEPS = "steps.csv"   # the steps log, where the optimizer has step figures
TRIAL_FILES = ("result.json", "log.csv", STEPS, "best.npz", "manifest.json", "checkpoint.pt")


class TrialError(ValueError):
    """A trial directory that cannot be used as asked; the message names it and the reason."""


class CorruptTrial(TrialError):
    """A finished trial whose files are unreadable or disagree with each other."""


# --- reading and checking -------------------------------------------------------------------

JSON_BYTES = 16 * 2**20   # a trial's result.json or manifest.json is a few kB


def _read_json(path: Path, what: str) -> dict:
    try:
        data = json.loads(read_regular(path, JSON_BYTES))
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise CorruptTrial(f"{path}: {what} is unreadable ({err})") from None
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise CorruptTrial(f"{path}: {what} holds no trial configuration")
    return data


def _check_same_trial(d: Path, saved: dict, config: TrialConfig, free=FREE_ON_RESUME) -> None:
    sha = saved.get("robot_sha256")
    differ = list(diff(saved["config"], config.to_dict(), free=free if sha else set(free) - {"robot"},
                       robot_sha256=sha).values())
    differ = differ or physics_diff(saved.get("physics"), config)
    if differ:
        raise TrialError(f"{d} holds another trial: {'; '.join(differ)}; use another output directory")


def read_log(path: Path) -> np.ndarray:
    """The trial's log (CorruptTrial where it is not a whole one)."""
    try:
        return logs.read_log(path)
    except (OSError, EOFError, UnicodeDecodeError, ValueError) as err:
        raise CorruptTrial(f"not a whole trial log: {err}") from None


def _read_finished(d: Path, config: TrialConfig) -> dict:
    """result.json once the trial's files agree with it; TrialError for another trial's files."""
    whole = _read_whole(d, config)
    _check_consistent([whole])
    return whole[2]


def _read_whole(d: Path, config: TrialConfig) -> tuple:
    """(d, config, result, log, best.npz, manifest) of a finished trial once each file is whole
    and records this trial, before they are checked against each other (_check_consistent)."""
    result = _read_json(d / "result.json", "result.json")
    missing = [k for k in ("final_best", "best_fitness", "evaluations", "wall_seconds") if k not in result]
    if missing:
        raise CorruptTrial(f"{d / 'result.json'}: lacks {missing}")
    _check_same_trial(d, result, config, free=("robot", "checkpoint_every"))
    try:
        consistency.check_result(d / "result.json", result, config)
    except consistency.Inconsistent as err:
        raise CorruptTrial(str(err)) from None
    log = read_log(d / "log.csv")
    expected = config.evaluations
    if not (len(log) == result["evaluations"] == expected):
        raise CorruptTrial(f"{d / 'log.csv'}: {len(log)} rows, result.json says {result['evaluations']!r}, "
                           f"the trial has {expected} evaluations")
    if logs.final_best(log) != result["final_best"]:
        raise CorruptTrial(f"{d / 'result.json'}: final_best {result['final_best']!r} is not the log's best distance")
    if result.get("falls", None) != logs.falls(log):
        raise CorruptTrial(f"{d / 'result.json'}: falls {result.get('falls')!r} is not the log's {logs.falls(log)!r}")
    try:
        best = read_npz(d / "best.npz")
        genome = best["genome"]
    except (OSError, ValueError, KeyError, EOFError) as err:
        raise CorruptTrial(f"{d / 'best.npz'}: unreadable ({err})") from None
    if not np.all(np.isfinite(genome)):
        raise CorruptTrial(f"{d / 'best.npz'}: the genome has non-finite genes")
    if (d / STEPS).exists():
        try:
            logs.read_steps(d / STEPS)
        except (OSError, UnicodeDecodeError, ValueError) as err:
            raise CorruptTrial(f"not a whole steps log: {err}") from None
    manifest = _check_records(d, result)
    genome_size = manifest.get("genome_size")
    if not (isinstance(genome_size, int) and genome_size == np.asarray(genome).size):
        raise CorruptTrial(f"{d / 'manifest.json'}: genome_size {genome_size!r} is not best.npz's {genome.size} genes")
    try:
        consistency.check_rows(config, log, d / "log.csv")
    except consistency.Inconsistent as err:
        raise CorruptTrial(str(err)) from None
    return d, config, result, log, best, manifest


def _check_consistent(trials: list) -> None:
    """CorruptTrial unless each trial's log (_read_whole's tuples), told to a fresh optimizer of the
    trial, gives its best genome, best fitness and steps log (evolution.trial.consistency). Trials alike
    but for seed and index are replayed in one batch."""
    groups: dict = {}
    for whole in trials:
        d, config, result, log, best, manifest = whole
        like = (config.replace(seed=0, trial=0).to_dict().items(), manifest["genome_size"], len(log), log.dtype)
        groups.setdefault(repr(like), []).append(whole)
    for group in groups.values():
        replayed = consistency.replay([w[1] for w in group], [w[3] for w in group], group[0][5]["genome_size"])
        for (d, _, result, _, best, _), one in zip(group, replayed):
            try:
                consistency.check_replay(d, one, result, best, STEPS)
            except consistency.Inconsistent as err:
                raise CorruptTrial(str(err)) from None


_VERSION = re.compile(r"[0-9]+(?:\.[0-9A-Za-z]+)*(?:[-+.][0-9A-Za-z.+-]*)?", re.ASCII)


def _check_records(d: Path, result: dict) -> dict:
    """CorruptTrial unless manifest.json and best.npz record the trial that result.json records:
    every setting but those free on a resume, the robot file's hash and the physics."""
    trial = TrialConfig.from_dict(result["config"])
    ran = trial.to_dict()
    manifest = _read_json(d / "manifest.json", "manifest.json")
    try:
        best = json.loads(str(read_npz(d / "best.npz")["config"]))
    except (OSError, ValueError, KeyError) as err:
        raise CorruptTrial(f"{d / 'best.npz'}: no readable configuration ({err})") from None
    for name, saved in (("manifest.json", manifest["config"]), ("best.npz", best)):
        if not isinstance(saved, dict):
            raise CorruptTrial(f"{d / name}: holds no trial configuration")
        differ = list(diff(saved, ran, free=FREE_ON_RESUME).values())
        if name == "manifest.json":
            differ += [f"{k} differs" for k in ("robot_sha256", "physics") if manifest.get(k) != result.get(k)]
        if differ:
            raise CorruptTrial(f"{d / name} records another trial than result.json: {'; '.join(differ)}")
    expected = {"streams": list(trial.streams()), "protocol": trial.protocol.rules().to_dict()}
    for key, value in expected.items():
        if key in manifest and manifest[key] != value:
            raise CorruptTrial(f"{d / 'manifest.json'}: {key} {manifest[key]!r} is not the trial's {value!r}")
    recorded = manifest.get("versions", {})
    if not (isinstance(recorded, dict) and all(isinstance(k, str) and (v is None or isinstance(v, str) and
                                                                        _VERSION.fullmatch(v)) for k, v in recorded.items())):
        raise CorruptTrial(f"{d / 'manifest.json'}: versions {recorded!r} is not a table of package versions")
    return manifest


def check_finished(config: TrialConfig, d: Path) -> dict:
    """result.json of the finished trial in d once its files are checked as a resume checks them;
    CorruptTrial for damaged files, TrialError for another trial's. Nothing is moved or written."""
    return _read_finished(Path(d), config)


def check_all_finished(configs, dirs, replay: bool = True) -> None:
    """check_finished of every trial, the replays of trials alike in one batch; without `replay`,
    every check but the log's replay through the optimizer (a few seconds per 10,000 rows)."""
    wholes = [_read_whole(Path(d), c) for c, d in zip(configs, dirs)]
    if replay:
        _check_consistent(wholes)


def finished_result(config: TrialConfig, d: Path) -> dict | None:
    """The result of the finished trial in d (call it holding d's lock), or None to run it.

    A finished trial whose files are damaged is reported on stderr, its files moved to
    d/corrupt-N/, and None returned; files of another trial raise TrialError.
    """
    d = Path(d)
    if not (d / "result.json").exists():
        return None
    try:
        return _read_finished(d, config)
    except CorruptTrial as err:
        n = 1
        while (d / f"corrupt-{n}").exists():
            n += 1
        aside = d / f"corrupt-{n}"
        aside.mkdir()
        for name in TRIAL_FILES:
            if (d / name).exists():
                os.replace(d / name, aside / name)
        print(f"warning: damaged finished trial: {err}; moved its files to {aside} and running it again",
              file=sys.stderr)
        return None


def identity(config: TrialConfig) -> dict:
    """What makes a trial the one it is, as its checkpoint carries it: seed, trial index, arm,
    random streams, the robot file's sha256, and every setting but those free on a resume, with
    the sha256 of those settings (so that a checkpoint's own record of them is whole)."""
    settings = {k: v for k, v in config.to_dict().items() if k not in FREE_ON_RESUME}
    return {"seed": config.seed, "trial": config.trial, "arm": config.arm, "streams": list(config.streams()),
            "robot_sha256": robot_hash(config.physics.robot), "config": settings,
            "config_sha256": _settings_hash(settings)}


def identity_bytes(config: TrialConfig) -> bytes:
    """identity(config) as a checkpoint keeps it (JSON text; _check_identity reads it)."""
    return json.dumps(identity(config), sort_keys=True).encode()


def _settings_hash(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()


def _check_identity(path: Path, state: dict, config: TrialConfig) -> None:
    """TrialError unless the checkpoint in `state` is of the trial `config` runs. A checkpoint
    written before checkpoints carried their trial's identity is checked by its manifest alone."""
    if "identity" not in state:
        return
    try:
        saved = json.loads(bytes(state["identity"].tolist()))
        settings = saved["config"]
        whole = isinstance(settings, dict) and saved["config_sha256"] == _settings_hash(settings)
    except (AttributeError, TypeError, ValueError, KeyError):
        whole = False
    if not whole:
        raise TrialError(f"{path}: its record of the trial it belongs to is damaged; cannot resume "
                         f"(delete {path.parent} to run the trial again)")
    now = identity(config)
    differ = [f"{k} {saved.get(k)!r} (checkpoint) != {now[k]!r} (this trial)"
              for k in ("seed", "trial", "arm", "streams") if saved.get(k) != now[k]]
    if saved.get("robot_sha256") != now["robot_sha256"]:
        differ.append("its robot file's sha256 is not this trial's")
    differ += list(diff(settings, now["config"]).values())
    if differ:
        raise TrialError(f"{path} is the checkpoint of another trial: {'; '.join(differ)}; cannot resume "
                         f"(delete {path.parent} to run the trial again)")


def read_checkpoint(config: TrialConfig, d: Path) -> dict:
    """The checkpoint of an unfinished trial, once it is checked to be this trial's (its identity)
    and it and the log are checked to belong together."""
    d, path = Path(d), Path(d) / "checkpoint.pt"
    try:
        state = checkpoint.read(path)
    except checkpoint.CheckpointError as err:
        raise TrialError(f"{path}: {err}; delete {d} to run the trial again") from None
    _check_identity(path, state, config)
    _check_counted(d, path, "log.csv", int(state["log_bytes"]), state.get("log_tail"), state.get("log_sha256"))
    if "steps_bytes" in state:
        _check_counted(d, path, STEPS, int(state["steps_bytes"]), state.get("steps_tail"), state.get("steps_sha256"))
    done, total = int(state["done"]), config.evaluations
    if done > total:
        ran = max(0, done - config.ga.population) // 2
        raise TrialError(f"generations={config.ga.generations}: {d} has already run {ran} generations "
                         f"({done} evaluations); ask for at least {ran}")
    return state


def digest(d: Path, name: str, size: int) -> bytes:
    """The sha256 of the first `size` bytes of d/name (what a checkpoint records of a log)."""
    sha = hashlib.sha256()
    with open(d / name, "rb") as log:
        while size > 0:
            chunk = log.read(min(size, 2**20))
            if not chunk:
                break
            sha.update(chunk)
            size -= len(chunk)
    return sha.digest()


def _check_counted(d: Path, path: Path, name: str, counted: int, tail, sha=None) -> None:
    """TrialError unless d/name holds at least the `counted` bytes that the checkpoint at path
    counts, the last of them `tail` (the row it saw last; None: not recorded), all of them of
    the sha256 `sha` (None: not recorded, a checkpoint of an earlier version)."""
    log = d / name
    if not log.is_file():
        raise TrialError(f"{log}: missing, but {path.name} counts {counted} bytes of it; cannot resume")
    size = log.stat().st_size
    if size < counted:
        raise TrialError(f"{log}: {size} bytes, but {path.name} counts {counted}: the log lost rows; "
                         f"cannot resume (delete {d} to run the trial again)")
    if tail is not None:
        tail = bytes(tail.tolist())
        with open(log, "rb") as f:
            f.seek(counted - len(tail))
            if f.read(len(tail)) != tail:
                raise TrialError(f"{log}: its row at byte {counted} is not the one {path.name} saw; cannot resume")
    if sha is not None and digest(d, name, counted) != bytes(sha.tolist()):
        raise TrialError(f"{log}: its first {counted} bytes are not the ones {path.name} saw (an earlier row "
                         f"changed); cannot resume (delete {d} to run the trial again)")


def resume_frame(config: TrialConfig, d: Path) -> int:
    """The frame an unfinished trial resumes from: its checkpoint's, else 0."""
    if not (Path(d) / "checkpoint.pt").exists():
        return 0
    return int(read_checkpoint(config, d)["frame"])


def check_manifest(d: Path, config: TrialConfig) -> None:
    """An unfinished trial resumes only as the trial its manifest records (TrialError)."""
    if (d / "manifest.json").exists():
        manifest = _read_json(d / "manifest.json", "manifest.json")
        _check_same_trial(d, manifest, config)
        if "streams" in manifest and manifest["streams"] != list(config.streams()):
            raise TrialError(f"{d / 'manifest.json'}: its streams {manifest['streams']!r} are not those of seed "
                             f"{config.seed} trial {config.trial} {list(config.streams())!r}; cannot resume "
                             f"(delete {d} to run the trial again)")
    elif (d / "checkpoint.pt").exists():
        raise TrialError(f"{d / 'checkpoint.pt'}: no manifest.json says which trial it belongs to; cannot "
                         f"resume (delete {d} to run the trial again)")


def preflight(config: TrialConfig, d: Path, resume: bool = True) -> None:
    """Every check of a run into d that needs no simulation (and changes nothing)."""
    d = Path(d)
    try:
        check_output_dir(d)
    except ValueError as err:
        raise TrialError(str(err)) from None
    if not resume or not d.is_dir():
        return
    if (d / "result.json").exists():
        try:
            _read_whole(d, config)   # the log's replay (seconds) is left to the run: it only finds damage
        except CorruptTrial:
            pass  # repaired when it runs
        return
    check_manifest(d, config)
    if (d / "checkpoint.pt").exists():
        read_checkpoint(config, d)


def preflight_all(configs, dirs) -> list[str]:
    """preflight of each trial (resuming), the problems' messages in order; a directory not yet
    made is checked once per nearest existing folder (the study's trials share a few)."""
    problems, probed = [], set()
    for config, d in zip(configs, dirs):
        d = Path(d)
        if not d.exists():
            existing = d
            while not existing.exists() and existing != existing.parent:
                existing = existing.parent
            if existing in probed:
                continue
            probed.add(existing)
        try:
            preflight(config, d)
        except ValueError as e:
            problems.append(str(e))
    return problems


def has_fell_column(d: Path) -> bool:
    """Whether d's log has the Fell column (a log begun before it recorded falls has none)."""
    return logs.FELL in logs.log_columns(d / "log.csv")


# --- writing --------------------------------------------------------------------------------

def start(d: Path, config: TrialConfig, protocol, genome_size: int, steps_header: str | None = None) -> None:
    """A fresh trial in d: no result, a log of its header alone (and, given `steps_header`, a
    steps log of it alone; else none), the manifest of what runs."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "result.json").unlink(missing_ok=True)
    write_text(d / "log.csv", logs.header(config.protocol.on_fall == "right"))
    if steps_header is None:
        (d / STEPS).unlink(missing_ok=True)
    else:
        write_text(d / STEPS, steps_header)
    write_json(d / "manifest.json", {"config": config.to_dict(), "robot_sha256": robot_hash(config.physics.robot),
                                     "physics": physics_record(config), "protocol": protocol.to_dict(),
                                     "streams": config.streams(), "versions": versions(),
                                     "genome_size": genome_size})


def append_row(d: Path, row: str) -> None:
    append_text(d / "log.csv", row)


def append_step(d: Path, row: str) -> None:
    append_text(d / STEPS, row)


def truncate_log(d: Path, size: int, name: str = "log.csv") -> None:
    """Drop the rows of d/name (the log, or STEPS) written after the checkpoint that counts
    `size` bytes of it (read_checkpoint checked that it only shrinks)."""
    with open(d / name, "r+b") as log:
        log.truncate(size)


def write_best(d: Path, config: TrialConfig, genome: np.ndarray, fitness: float, best_distance: float,
               generation: int) -> None:
    write_npz(d / "best.npz", genome=genome, fitness=np.float64(fitness), best_distance=best_distance,
              generation=np.int64(generation), config=np.array(json.dumps(config.to_dict())))


def finish(d: Path, config: TrialConfig, figures: dict) -> dict:
    """Write result.json from the run's figures, the configuration and its records, and drop the
    checkpoint: the trial is finished. Returns the result."""
    first = ("final_best", "best_fitness", "evaluations", "generations", "wall_seconds", "seconds_per_evaluation",
             "cpu_seconds_per_evaluation", "batch")
    result = {k: figures[k] for k in first} | {"robot_sha256": robot_hash(config.physics.robot)} | \
        {k: v for k, v in figures.items() if k not in first} | \
        {"arm": config.arm, "trial": config.trial, "seed": config.seed, "config": config.to_dict(),
         "physics": physics_record(config)}
    # fallen evaluations; None where the log was begun before it recorded falls
    log = read_log(d / "log.csv")
    result["falls"] = logs.falls(log)
    result["resets"] = logs.resets(log)   # robots righted after a fall (on_fall "right")
    write_json(d / "result.json", result)
    (d / "checkpoint.pt").unlink(missing_ok=True)
    return result
