"""Every bad command-line input of issue 13, in every command: a one-line error on stderr, a
non-zero exit status and no traceback; valid inputs beside them are accepted.

The commands run in this process (their `main(argv)`, stdout and stderr captured), so that torch
is imported once; an exception escaping `main` is what would print a traceback. The table with
its figures: `python tests/test_bad_input.py`.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
import sys
import traceback
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks import ablate
from dynamics import MANTIS_URDF
from evolution import logs, replay, trial
from evolution.files import DirectoryLock
from evolution.trial import TrialConfig, run_trial

COMMANDS = {"trial": trial.main, "replay": replay.main, "ablate": ablate.main}
SMALL = dict(population=4, tournament=2, checkpoint_every=1)
FINISHED = TrialConfig(generations=1, **SMALL)     # 6 evaluations
UNFINISHED = TrialConfig(generations=3, **SMALL)   # 10 evaluations, stopped after 7: checkpoint at 6
ARGS = ["--population", "4", "--tournament", "2", "--checkpoint-every", "1"]
STUDY = """\
trials = 1
arms = ["scope-6x9", "first54"]
[settings]
generations = 3
population = 4
tournament = 2
checkpoint_every = 1
"""


class _Stop(Exception):
    pass


def make_fixtures(root: Path) -> dict:
    """A finished trial, an unfinished one (log 7 rows, checkpoint at 6), a study file, a genome."""
    root.mkdir(parents=True, exist_ok=True)
    finished, unfinished = root / "finished", root / "unfinished"
    run_trial(FINISHED, finished)

    def stop(_):
        if len(logs.read_log(unfinished / "log.csv")) == 7:
            raise _Stop

    with contextlib.suppress(_Stop):
        run_trial(UNFINISHED, unfinished, progress=stop)
    assert (unfinished / "checkpoint.pt").exists() and not (unfinished / "result.json").exists()
    (root / "study.toml").write_text(STUDY)
    return {"finished": finished, "unfinished": unfinished, "study": root / "study.toml"}


def _unwritable(tmp: Path) -> Path:
    if os.geteuid() == 0:   # root writes through permission bits; sysfs takes no new directories
        return Path("/sys/scope-hexapod-test/out")
    locked = tmp / "locked"
    locked.mkdir(0o500)
    return locked / "out"


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst


def _edit(path: Path, change) -> None:
    path.write_bytes(change(path.read_bytes()))


def _npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def _other_robot(tmp: Path) -> Path:
    copy = tmp / "mantis-copy.urdf"   # the same robot in a file that differs by one comment
    copy.write_bytes(MANTIS_URDF.read_bytes() + b"<!-- edited -->\n")
    return copy


def _study_out(tmp: Path, fx: dict, change=None) -> Path:
    """A study output holding the unfinished trial as its scope-6x9 trial 0 (edited by change)."""
    out = tmp / "study-out"
    (out / "trials" / "scope-6x9").mkdir(parents=True)
    d = _copy(fx["unfinished"], out / "trials" / "scope-6x9" / "trial-0")
    if change:
        change(d)
    return out


def _trial_cases():
    fin, unf = ["--generations", "1", *ARGS], ["--generations", "3", *ARGS]

    def resume(key, *extra, fixture="unfinished", change=None):
        def make(tmp, fx):
            d = _copy(fx[fixture], tmp / "d")
            if change:
                change(d)
            return [*(fin if fixture == "finished" else unf), *extra, "--out", str(d), "--resume"]
        return key, make

    def plain(key, *extra):
        return key, lambda tmp, fx: [*fin, *extra, "--out", str(tmp / "out")]

    refused = [
        ("--out is a file", lambda tmp, fx: [*fin, "--out", str(fx["study"])]),
        ("--out under a file", lambda tmp, fx: [*fin, "--out", str(fx["study"] / "out")]),
        ("--out unwritable", lambda tmp, fx: [*fin, "--out", str(_unwritable(tmp))]),
        ("--out holds a trial, no --resume", lambda tmp, fx: [*fin, "--out", str(fx["finished"])]),
        ("--out locked by another run", lambda tmp, fx: [*fin, "--out", str(fx["locked"]), "--resume"]),
        plain("--tournament 0", "--tournament", "0"), plain("--tournament 1", "--tournament", "1"),
        plain("--population below tournament", "--population", "1"),
        plain("--generations -1", "--generations", "-1"), plain("--generations x", "--generations", "x"),
        plain("--seed -1", "--seed", "-1"), plain("--trial -1", "--trial", "-1"),
        plain("--mutation-rate 2", "--mutation-rate", "2"), plain("--mutation-rate nan", "--mutation-rate", "nan"),
        plain("--mutation-scale -1", "--mutation-scale", "-1"), plain("--mutation-scale inf", "--mutation-scale", "inf"),
        plain("--sensor-noise -0.1", "--sensor-noise", "-0.1"), plain("--sensor-noise nan", "--sensor-noise", "nan"),
        plain("--friction -1", "--friction", "-1"), plain("--friction inf", "--friction", "inf"),
        plain("--substep 0", "--substep", "0"), plain("--substep -0.016", "--substep", "-0.016"),
        plain("--substep nan", "--substep", "nan"), plain("--substep 0.005", "--substep", "0.005"),
        plain("--checkpoint-every 0", "--checkpoint-every", "0"),
        plain("--arm bogus", "--arm", "bogus"), plain("--arm scope-7x9", "--arm", "scope-7x9"),
        plain("--arm scope-6x9-p100", "--arm", "scope-6x9-p100"), plain("--arm scope-6x8", "--arm", "scope-6x8"),
        plain("--preset fast", "--preset", "fast"), plain("--backend gpu", "--backend", "gpu"),
        plain("--fitness speed", "--fitness", "speed"), plain("unknown option", "--bogus", "1"),
        ("--out missing", lambda tmp, fx: [*fin]),
        plain("--robot missing", "--robot", "/nonexistent/robot.urdf"),
        ("--robot a directory", lambda tmp, fx: [*fin, "--robot", str(tmp), "--out", str(tmp / "out")]),
        ("--robot garbage", lambda tmp, fx: [*fin, "--robot", str(_write(tmp / "r.urdf", b"<robot")),
                                             "--out", str(tmp / "out")]),
        ("--robot binary", lambda tmp, fx: [*fin, "--robot", str(_write(tmp / "r.urdf", bytes(range(256)))),
                                            "--out", str(tmp / "out")]),
        ("--robot without legs", lambda tmp, fx: [*fin, "--robot", str(_write(
            tmp / "r.urdf", b'<robot name="r"><link name="base"/></robot>')), "--out", str(tmp / "out")]),
        resume("corrupt checkpoint.pt", change=lambda d: _write(d / "checkpoint.pt", b"{bad")),
        resume("truncated checkpoint.pt", change=lambda d: _edit(d / "checkpoint.pt", lambda b: b[:len(b) // 2])),
        resume("checkpoint.pt of something else", change=lambda d: torch.save({"x": torch.zeros(1)}, d / "checkpoint.pt")),
        resume("missing log.csv", change=lambda d: (d / "log.csv").unlink()),
        resume("log.csv shorter than its checkpoint", change=lambda d: _edit(d / "log.csv", lambda b: b[:-120])),
        resume("log.csv last row changed", change=lambda d: _edit(d / "log.csv", _change_row_6)),
        resume("corrupt manifest.json", change=lambda d: _write(d / "manifest.json", b"{bad")),
        resume("--resume another arm", "--arm", "first54"),
        resume("--resume another seed", "--seed", "9"),
        resume("--resume another trial", "--trial", "2"),
        resume("--resume another population", "--population", "6"),
        resume("--resume another mutation rate", "--mutation-rate", "0.01"),
        resume("--resume another mutation scale", "--mutation-scale", "0.1"),
        resume("--resume another tournament", "--tournament", "3"),
        resume("--resume another fitness", "--fitness", "distance_x_stability"),
        resume("--resume another preset", "--preset", "paper"),
        ("--resume another robot file", lambda tmp, fx: [*unf, "--robot", str(_other_robot(tmp)),
                                                         "--out", str(_copy(fx["unfinished"], tmp / "d")), "--resume"]),
        resume("--resume fewer generations than done", "--generations", "0"),
        resume("--resume finished, another arm", "--arm", "first54", fixture="finished"),
        resume("--resume finished, another seed", "--seed", "9", fixture="finished"),
        resume("--resume finished, other generations", "--generations", "2", fixture="finished"),
    ]
    accepted = [
        plain("--check, valid", "--check"),
        plain("--check, --tournament 2 = population", "--tournament", "2", "--population", "2", "--check"),
        plain("--check, mutation rate 0", "--mutation-rate", "0", "--check"),
        plain("--check, mutation rate 1", "--mutation-rate", "1", "--check"),
        resume("--resume more generations (--check)", "--generations", "50", "--check"),
        resume("--resume exactly the generations done: stops at once", "--generations", "1"),
        ("--resume moved robot file, same contents (--check)", lambda tmp, fx: [
            *unf, "--robot", str(shutil.copy(MANTIS_URDF, tmp / "moved.urdf")),
            "--out", str(_copy(fx["unfinished"], tmp / "d")), "--resume", "--check"]),
    ]
    return [("trial", *c) for c in refused], [("trial", *c) for c in accepted]


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _change_row_6(log: bytes) -> bytes:
    lines = log.splitlines(keepends=True)
    lines[6] = lines[6].replace(b",", b",9", 1)   # row 6 is the one the checkpoint counted last
    return b"".join(lines)


def _replay_cases():
    def genome(tmp, fx):
        return str(fx["finished"] / "best.npz")

    config = json.dumps(FINISHED.to_dict())
    refused = [
        ("missing file", lambda tmp, fx: [str(tmp / "none.npz")]),
        ("garbage .npz", lambda tmp, fx: [str(_write(tmp / "g.npz", b"{bad"))]),
        ("binary .npz", lambda tmp, fx: [str(_write(tmp / "g.npz", bytes(range(256)) * 4))]),
        ("truncated .npz", lambda tmp, fx: [str(_write(tmp / "g.npz", (fx["finished"] / "best.npz").read_bytes()[:300]))]),
        ("pickled object .npz", lambda tmp, fx: [str(_npz(tmp / "g.npz", genome=np.array([object()]), config=config))]),
        (".npz without config", lambda tmp, fx: [str(_npz(tmp / "g.npz", genome=np.zeros(54)))]),
        (".npz without genome", lambda tmp, fx: [str(_npz(tmp / "g.npz", config=config))]),
        (".npz config not JSON", lambda tmp, fx: [str(_npz(tmp / "g.npz", genome=np.zeros(54), config="{bad"))]),
        (".npz config unknown key", lambda tmp, fx: [str(_npz(tmp / "g.npz", genome=np.zeros(54),
                                                              config=json.dumps({"bogus": 1})))]),
        (".npz genome of the wrong size", lambda tmp, fx: [str(_npz(tmp / "g.npz", genome=np.zeros(7), config=config))]),
        ("directory without best.npz", lambda tmp, fx: [str(tmp)]),
        ("--seconds -1", lambda tmp, fx: [genome(tmp, fx), "--seconds", "-1"]),
        ("--seconds 0", lambda tmp, fx: [genome(tmp, fx), "--seconds", "0"]),
        ("--seconds nan", lambda tmp, fx: [genome(tmp, fx), "--seconds", "nan"]),
        ("--seconds inf", lambda tmp, fx: [genome(tmp, fx), "--seconds", "inf"]),
        ("--seconds x", lambda tmp, fx: [genome(tmp, fx), "--seconds", "x"]),
        ("study with a garbage results.csv", lambda tmp, fx: [str(_write(tmp / "results.csv", b"{bad\n1,2\n").parent)]),
        ("study with a binary results.csv", lambda tmp, fx: [str(_write(tmp / "results.csv", bytes(range(256))).parent)]),
    ]
    accepted = [("a trial's best.npz, --seconds 0.5", lambda tmp, fx: [genome(tmp, fx), "--seconds", "0.5"])]
    return [("replay", *c) for c in refused], [("replay", *c) for c in accepted]


def _ablate_cases():
    def study(*extra, out=None):
        return lambda tmp, fx: ["--config", str(fx["study"]), "--out", str(out(tmp, fx) if out else tmp / "o"),
                                *extra, "--check"]

    def config(text):
        return lambda tmp, fx: ["--config", str(_write(tmp / "s.toml", text)), "--out", str(tmp / "o"), "--check"]

    def rerun(change):
        def make(tmp, fx):
            out = _study_out(tmp, fx, change)
            _write(out / "study.toml", ablate.load_study(config=fx["study"]).to_toml().encode())
            return ["--config", str(fx["study"]), "--out", str(out), "--check"]
        return make

    refused = [
        ("--out is a file", study(out=lambda tmp, fx: fx["study"])),
        ("--out under a file", study(out=lambda tmp, fx: fx["study"] / "o")),
        ("--out unwritable", study(out=lambda tmp, fx: _unwritable(tmp))),
        ("--out locked by another run", lambda tmp, fx: ["--config", str(fx["study"]), "--out", str(fx["locked"])]),
        ("--trials 0", study("--trials", "0")), ("--trials -1", study("--trials", "-1")),
        ("--trials x", study("--trials", "x")),
        ("--generations -1", study("--generations", "-1")), ("--population 0", study("--population", "0")),
        ("--population 1 (below tournament)", study("--population", "1")),
        ("--seed -1", study("--seed", "-1")), ("--workers 0", study("--workers", "0")),
        ("--arms bogus", study("--arms", "bogus")), ("--arms empty", study("--arms", ",")),
        ("--arms twice", study("--arms", "first54,first54")),
        ("--sensor-noise x", study("--sensor-noise", "x")), ("--sensor-noise nan", study("--sensor-noise", "nan")),
        ("--sensor-noise -1", study("--sensor-noise", "-1")),
        ("--preset bogus", study("--preset", "bogus")), ("--trial-preset bogus", study("--trial-preset", "bogus")),
        ("--backend gpu", study("--backend", "gpu")),
        ("--robot missing", study("--robot", "/nonexistent/robot.urdf")),
        ("--robot garbage", lambda tmp, fx: study("--robot", str(_write(tmp / "r.urdf", b"<robot")))(tmp, fx)),
        ("--robot binary", lambda tmp, fx: study("--robot", str(_write(tmp / "r.urdf", bytes(range(256)))))(tmp, fx)),
        ("--robot a directory", lambda tmp, fx: study("--robot", str(tmp))(tmp, fx)),
        ("--robot without legs", lambda tmp, fx: study("--robot", str(_write(
            tmp / "r.urdf", b'<robot name="r"><link name="base"/></robot>')))(tmp, fx)),
        ("--ray nothing listening", study("--ray", "127.0.0.1:9")),
        ("--config missing", lambda tmp, fx: ["--config", str(tmp / "none.toml"), "--check"]),
        ("--config binary", config(bytes(range(256)))),
        ("--config not TOML", config(b"trials = [")),
        ("--config unknown key", config(b"trails = 2\n")),
        ("--config tournament 1", config(b"[settings]\ntournament = 1\n")),
        ("--config tournament 0", config(b"[settings]\ntournament = 0\n")),
        ("--config mutation_rate 2", config(b"[settings]\nmutation_rate = 2.0\n")),
        ("--config substep nan", config(b"[settings]\nsubstep = nan\n")),
        ("--config settings not a table", config(b"settings = 3\n")),
        ("--out holds a study with another seed", lambda tmp, fx: [
            "--config", str(fx["study"]), "--seed", "3", "--out", str(_study_with_toml(tmp, fx)), "--check"]),
        ("--out holds a study with another population", lambda tmp, fx: [
            "--config", str(fx["study"]), "--population", "6", "--out", str(_study_with_toml(tmp, fx)), "--check"]),
        ("--out holds a binary study.toml", lambda tmp, fx: [
            "--config", str(fx["study"]), "--out", str(_study_with_toml(tmp, fx, bytes(range(256))))]),
        ("trial with a corrupt checkpoint", rerun(lambda d: _write(d / "checkpoint.pt", b"{bad"))),
        ("trial with a log shorter than its checkpoint", rerun(lambda d: _edit(d / "log.csv", lambda b: b[:-120]))),
        ("trial dir of another trial", rerun(lambda d: _edit(d / "manifest.json", lambda b: b.replace(
            b'"seed": 0', b'"seed": 5')))),
    ]
    accepted = [
        ("garbage results.csv: rebuilt from the trials", lambda tmp, fx: _finished_study(tmp, fx, b"{bad\0")),
        ("--check, valid", study()),
        ("--check, resumable trial", rerun(None)),
        ("--check, --trials 1", study("--trials", "1")),
    ]
    return [("ablate", *c) for c in refused], [("ablate", *c) for c in accepted]


FINISHED_STUDY = STUDY.replace('arms = ["scope-6x9", "first54"]', 'arms = ["scope-6x9"]').replace(
    "generations = 3", "generations = 1")


def _finished_study(tmp: Path, fx: dict, results: bytes) -> list:
    """A study whose one trial is the finished fixture, with results.csv replaced by `results`."""
    out = tmp / "finished-study"
    (out / "trials" / "scope-6x9").mkdir(parents=True)
    _copy(fx["finished"], out / "trials" / "scope-6x9" / "trial-0")
    _write(out / "results.csv", results)
    return ["--config", str(_write(tmp / "f.toml", FINISHED_STUDY.encode())), "--out", str(out), "--no-report"]


def _study_with_toml(tmp: Path, fx: dict, text: bytes | None = None) -> Path:
    out = tmp / "prev"
    out.mkdir()
    _write(out / "study.toml", text if text is not None else ablate.load_study(config=fx["study"]).to_toml().encode())
    return out


REFUSED, ACCEPTED = (sum(parts, []) for parts in zip(_trial_cases(), _replay_cases(), _ablate_cases()))


def invoke(command: str, argv: list) -> tuple:
    """(exit status, stdout, stderr, traceback or None) of one command line, in this process."""
    out, err = io.StringIO(), io.StringIO()
    crash = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = COMMANDS[command](argv)
        except SystemExit as e:
            code = e.code
        except Exception:   # what would be a traceback on the command line
            code, crash = 1, traceback.format_exc()
    return code, out.getvalue(), err.getvalue(), crash


def refused_clearly(code, stderr, crash) -> bool:
    lines = [line for line in stderr.splitlines() if line.strip()]
    return crash is None and code not in (0, None) and len(lines) == 1 and "Traceback" not in stderr


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    fx = make_fixtures(tmp_path_factory.mktemp("fixtures"))
    fx["locked"] = tmp_path_factory.mktemp("locked")
    with DirectoryLock(fx["locked"]):   # held by this process: every run into it must be refused
        yield fx


@pytest.mark.parametrize("command, name, make", REFUSED, ids=[f"{c[0]}: {c[1]}" for c in REFUSED])
def test_bad_input_is_one_line_and_a_non_zero_exit(command, name, make, fixtures, tmp_path):
    code, _, stderr, crash = invoke(command, make(tmp_path, fixtures))
    assert crash is None, crash
    assert refused_clearly(code, stderr, crash), (code, stderr)


@pytest.mark.parametrize("command, name, make", ACCEPTED, ids=[f"{c[0]}: {c[1]}" for c in ACCEPTED])
def test_valid_input_beside_them_is_accepted(command, name, make, fixtures, tmp_path):
    code, _, stderr, crash = invoke(command, make(tmp_path, fixtures))
    assert crash is None and code in (0, None), (code, stderr, crash)


def test_locked_directory_error_names_the_holder(fixtures, tmp_path):
    _, _, stderr, _ = invoke("trial", ["--generations", "1", *ARGS, "--out", str(fixtures["locked"]), "--resume"])
    assert f"PID {os.getpid()}" in stderr


def test_resume_names_every_differing_field(fixtures, tmp_path):
    d = _copy(fixtures["unfinished"], tmp_path / "d")
    _, _, stderr, _ = invoke("trial", ["--generations", "3", *ARGS, "--arm", "first54", "--seed", "9",
                                       "--population", "6", "--out", str(d), "--resume"])
    for field in ("arm 'scope-6x9' (saved) != 'first54'", "seed 0 (saved) != 9", "population 4 (saved) != 6"):
        assert field in stderr
    assert (d / "checkpoint.pt").exists() and not (d / "result.json").exists()   # nothing was touched


def test_stop_at_once_gives_the_result_of_the_generations_done(fixtures, tmp_path):
    d = _copy(fixtures["unfinished"], tmp_path / "d")
    assert invoke("trial", ["--generations", "1", *ARGS, "--out", str(d), "--resume"])[0] in (0, None)
    result, log = json.loads((d / "result.json").read_text()), logs.read_log(d / "log.csv")
    assert result["evaluations"] == len(log) == 6 and result["final_best"] == log["DistanceDifference"].max()
    # The first 6 rows are those of the uninterrupted trial of 1 generation.
    assert (d / "log.csv").read_bytes() == (fixtures["finished"] / "log.csv").read_bytes()


def test_damaged_finished_trial_is_moved_aside_and_rerun(fixtures, tmp_path):
    d = _copy(fixtures["finished"], tmp_path / "d")
    (d / "result.json").write_text("{bad")
    (d / ".checkpoint.pt.abc.tmp").write_bytes(b"half")   # a killed writer's leftover
    code, _, stderr, crash = invoke("trial", ["--generations", "1", *ARGS, "--out", str(d), "--resume"])
    assert crash is None and code in (0, None) and "damaged finished trial" in stderr
    assert (d / "corrupt-1" / "result.json").read_text() == "{bad"
    assert (d / "log.csv").read_bytes() == (fixtures["finished"] / "log.csv").read_bytes()
    assert not list(d.glob(".*.tmp"))


def test_garbage_results_csv_is_rebuilt_from_the_trials(fixtures, tmp_path):
    argv = _finished_study(tmp_path, fixtures, b"{bad\0")
    assert invoke("ablate", argv)[0] in (0, None)
    with (tmp_path / "finished-study" / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    result = json.loads((fixtures["finished"] / "result.json").read_text())
    assert len(rows) == 1 and float(rows[0]["final_best"]) == result["final_best"]


@pytest.mark.parametrize("damage", [
    lambda d: _write(d / "result.json", b'{"config": {}}'),                   # missing keys
    lambda d: _edit(d / "log.csv", lambda b: b[:-40]),                       # truncated log
    lambda d: _edit(d / "result.json", lambda b: b.replace(b'"final_best": ', b'"final_best": 1')),
    lambda d: _write(d / "best.npz", b"PK\x03\x04"),
    lambda d: (d / "log.csv").unlink(),
])
def test_every_kind_of_damage_is_detected(damage, fixtures, tmp_path):
    d = _copy(fixtures["finished"], tmp_path / "d")
    assert trial.finished_result(FINISHED, d) is not None   # intact
    damage(d)
    assert trial.finished_result(FINISHED, d) is None and (d / "corrupt-1").is_dir()


if __name__ == "__main__":   # the table's figures
    import tempfile

    with tempfile.TemporaryDirectory() as root:
        fx = make_fixtures(Path(root) / "fx")
        fx["locked"] = Path(root) / "locked"
        fx["locked"].mkdir()
        lock = DirectoryLock(fx["locked"])
        counts = {"refused clearly": 0, "accepted valid": 0, "crashes": 0, "other": 0}
        for n, (command, name, make) in enumerate(REFUSED + ACCEPTED):
            tmp = Path(root) / f"case{n}"
            tmp.mkdir()
            code, _, stderr, crash = invoke(command, make(tmp, fx))
            bad = n < len(REFUSED)
            kind = ("crashes" if crash else "refused clearly" if bad and refused_clearly(code, stderr, crash)
                    else "accepted valid" if not bad and code in (0, None) else "other")
            counts[kind] += 1
            first = (crash or stderr).strip().splitlines()[-1:] or [""]
            print(f"{command:7s} {'bad ' if bad else 'good'} {kind:16s} {name}: {first[0][:150]}")
        print(f"tried {len(REFUSED) + len(ACCEPTED)} ({len(REFUSED)} bad, {len(ACCEPTED)} valid): "
              + ", ".join(f"{k} {v}" for k, v in counts.items()))
        sys.exit(counts["crashes"] + counts["other"] > 0)


def test_atomic_writes_get_the_mode_of_an_ordinary_new_file(tmp_path):
    from evolution.files import write_text
    (tmp_path / "plain").write_text("x")
    write_text(tmp_path / "atomic", "x")
    assert (tmp_path / "atomic").stat().st_mode & 0o777 == (tmp_path / "plain").stat().st_mode & 0o777
