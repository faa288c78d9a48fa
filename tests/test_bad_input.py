"""Every bad command-line input, in every command: a one-line error on stderr, a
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

from benchmarks.validation import fidelity, reference

from benchmarks.analysis import findings

from benchmarks.harness import publish
from benchmarks.harness.study import load_study
from dynamics import MANTIS_URDF
from evolution.trial import logs, run as trial
from evolution.replay import walk as replay
from evolution.io.files import DirectoryLock
from evolution.trial.run import TrialConfig, run_trial

COMMANDS = {"trial": trial.main, "replay": replay.main, "ablate": ablate.main, "findings": findings.main,
            "reference": reference.main, "fidelity": fidelity.main, "publish": publish.main}
SMALL = dict(population=4, tournament=2, checkpoint_every=1)
FINISHED = TrialConfig.of(generations=1, **SMALL)     # 6 evaluations
UNFINISHED = TrialConfig.of(generations=3, **SMALL)   # 10 evaluations, stopped after 7: checkpoint at 6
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
        plain("--protocol fast", "--protocol", "fast"), plain("--preset paper (a study's word)", "--preset", "paper"),
        plain("--backend pinocchio", "--backend", "pinocchio"), plain("--optimizer bogus", "--optimizer", "bogus"),
        plain("--backend gpu", "--backend", "gpu"),
        plain("--fitness speed", "--fitness", "speed"), plain("unknown option", "--bogus", "1"),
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
        resume("--resume another protocol", "--protocol", "paper"),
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
            _write(out / "study.toml", load_study(config=fx["study"]).to_toml().encode())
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
    _write(out / "study.toml", text if text is not None else load_study(config=fx["study"]).to_toml().encode())
    return out


# --- hostile input (traversal, hangs, huge counts, FIFOs, two readings) ------------------------
HUGE = str(2**70)


def _fifo(tmp: Path, name: str) -> Path:
    os.mkfifo(tmp / name)   # opened for reading it would block until a writer came
    return tmp / name


def _mantis_with(tmp: Path, old: str, new: str, encoding: str = "utf-8") -> Path:
    text = MANTIS_URDF.read_text()
    assert old in text
    return _write(tmp / "r.urdf", text.replace(old, new, 1).encode(encoding))


ROBOT_MUTANTS = {   # hostile URDFs: each refused by the screen before Pinocchio reads it
    "600,000 attributes on one element": ('<robot name="mantis">', '<robot name="mantis" '
                                          + " ".join(f'a{i}="1"' for i in range(600_000)) + ">"),
    "a joint origin of 0 0 -9e8": ('<origin xyz="0.3 0 0" rpy="0 0 0"/>', '<origin xyz="0 0 -9e8" rpy="0 0 0"/>'),
    "a joint origin of 1e8 0 0": ('<origin xyz="0.3 0 0" rpy="0 0 0"/>', '<origin xyz="1e8 0 0" rpy="0 0 0"/>'),
    "a mass of ' 1 '": ('<mass value="2.0"/>', '<mass value=" 1 "/>'),
    "an Arabic-Indic digit as a mass": ('<mass value="2.0"/>', '<mass value="\u0661"/>'),
    "a mass of 9.9e8 kg": ('<mass value="2.0"/>', '<mass value="9.9e8"/>'),
}


def _robot_case(command: str, what: str):
    old, new = ROBOT_MUTANTS[what]
    if command == "trial":
        return lambda tmp, fx: ["--generations", "1", *ARGS, "--robot", str(_mantis_with(tmp, old, new)),
                                "--out", str(tmp / "out")]
    return lambda tmp, fx: ["--config", str(fx["study"]), "--robot", str(_mantis_with(tmp, old, new)),
                            "--out", str(tmp / "o"), "--check"]


def _latin1_robot(tmp: Path) -> Path:
    text = MANTIS_URDF.read_text().replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="ISO-8859-1"?>')
    return _write(tmp / "r.urdf", text.replace("RP_femur", "RP_f\u00e9mur").encode("latin-1"))


def _publishable(tmp: Path, first_line: str) -> Path:
    """A finished study's output with every file publish copies, and study.toml's first line."""
    from benchmarks.analysis.report import FIGURES
    from benchmarks.analysis.rliable_stats import FILES

    run = tmp / "run"
    run.mkdir()
    for name in ("results.csv", "stats.csv", *FILES, *FIGURES):
        _write(run / name, b"x\n")
    _write(run / "report.md", b"# report\n")
    _write(run / "manifest.json", b"{}\n")
    _write(run / "study.toml", f'{first_line}\nseed = 0\ntrials = 1\narms = ["scope-6x9"]\n\n[settings]\n'
                               f'robot = "{MANTIS_URDF}"\n'.encode())
    return run


def _escape(tmp: Path) -> str:
    """A study name that climbs from docs/results/ to tmp/escaped."""
    from benchmarks.harness.paths import PUBLISHED

    return os.path.relpath(tmp / "escaped", PUBLISHED)


def _nested_toml(depth: int) -> bytes:
    return ("trials = 1\nx = " + "{a = " * depth + "1" + "}" * depth + "\n").encode()


def _stats(tmp: Path, change=None) -> Path:
    text = (Path(__file__).resolve().parent.parent / "docs" / "results" / "medium" / "stats.csv").read_text()
    return _write(tmp / "stats.csv", (change(text) if change else text).encode())


def _round_two_cases():
    trial_refused = [
        ("--feet ,,,", lambda tmp, fx: ["--generations", "1", *ARGS, "--feet", ",,,", "--out", str(tmp / "out")]),
        ("--out ''", lambda tmp, fx: ["--generations", "1", *ARGS, "--out", ""]),
        ("--seed 2**70", lambda tmp, fx: ["--generations", "1", *ARGS, "--seed", HUGE, "--out", str(tmp / "out")]),
        ("--trial 2**70", lambda tmp, fx: ["--generations", "1", *ARGS, "--trial", HUGE, "--out", str(tmp / "out")]),
        ("--generations 10**9", lambda tmp, fx: ["--generations", "1000000000", *ARGS, "--out", str(tmp / "out")]),
        ("--population 10**12", lambda tmp, fx: ["--generations", "1", "--population", "1000000000000",
                                                 "--out", str(tmp / "out")]),
        ("--robot a FIFO", lambda tmp, fx: ["--generations", "1", *ARGS, "--robot", str(_fifo(tmp, "r.urdf")),
                                            "--out", str(tmp / "out")]),
        ("--joint-limits a FIFO", lambda tmp, fx: ["--generations", "1", *ARGS, "--joint-limits",
                                                   str(_fifo(tmp, "limits.toml")), "--out", str(tmp / "out")]),
        ("--joint-limits 400 nested tables", lambda tmp, fx: [
            "--generations", "1", *ARGS, "--joint-limits", str(_write(tmp / "l.toml", _nested_toml(400))),
            "--out", str(tmp / "out")]),
        ("--robot latin-1 with a non-ASCII name", lambda tmp, fx: [
            "--generations", "1", *ARGS, "--robot", str(_latin1_robot(tmp)), "--out", str(tmp / "out")]),
        ("--resume a checkpoint without its manifest", lambda tmp, fx: [
            "--generations", "3", *ARGS, "--out", str(_unlink(_copy(fx["unfinished"], tmp / "d"), "manifest.json")),
            "--resume"]),
        *((f"--robot with {what}", _robot_case("trial", what)) for what in ROBOT_MUTANTS),
    ]
    replay_refused = [
        ("--seconds 1e9", lambda tmp, fx: [str(fx["finished"] / "best.npz"), "--seconds", "1e9"]),
        ("--html unwritable", lambda tmp, fx: [str(fx["finished"] / "best.npz"), "--html", str(_unwritable(tmp) / "w.html")]),
        ("--html a directory", lambda tmp, fx: [str(fx["finished"] / "best.npz"), "--html", str(tmp)]),
        ("source a FIFO", lambda tmp, fx: [str(_fifo(tmp, "best.npz"))]),
        ("source ''", lambda tmp, fx: [""]),
    ]

    def study(*extra):
        return lambda tmp, fx: ["--config", str(fx["study"]), "--out", str(tmp / "o"), *extra, "--check"]

    def config(text: bytes, name="s.toml"):
        return lambda tmp, fx: ["--config", str(_write(tmp / name, text)), "--out", str(tmp / "o"), "--check"]

    ablate_refused = [
        ("--trials 2**63", study("--trials", str(2**63))), ("--batch 10**9", study("--batch", str(10**9))),
        ("--workers 100000", study("--workers", "100000")), ("--population 10**12", study("--population", str(10**12))),
        ("--generations 10**9", study("--generations", str(10**9))), ("--seed 2**70", study("--seed", HUGE)),
        ("--config trials = 10**20", config(b"trials = 99999999999999999999\n")),
        ("--config population = 10**20", config(b"[settings]\npopulation = 99999999999999999999\n")),
        ("--config friction = 10**400", config(b"[settings]\nfriction = 1" + b"0" * 400 + b"\n")),
        ("--config 400 nested inline tables", config(_nested_toml(400))),
        ("--config a FIFO", lambda tmp, fx: ["--config", str(_fifo(tmp, "s.toml")), "--check"]),
        ("--config a name that is no identifier", config(b"trials = 1\n", "my study.toml")),
        ("--out ''", lambda tmp, fx: ["--config", str(fx["study"]), "--out", "", "--check"]),
        ("--robot latin-1 with a non-ASCII name", lambda tmp, fx: study("--robot", str(_latin1_robot(tmp)))(tmp, fx)),
        *((f"--robot with {what}", _robot_case("ablate", what)) for what in ROBOT_MUTANTS),
    ]
    findings_refused = [
        ("--generations -1", lambda tmp, fx: [str(_stats(tmp)), "--generations", "-1"]),
        ("--generations 10**9", lambda tmp, fx: [str(_stats(tmp)), "--generations", str(10**9)]),
        ("a stats.csv of NaN", lambda tmp, fx: [str(_stats(tmp, lambda t: "\n".join(
            ",".join("nan" if i > 5 and c not in ("", "greater", "two-sided") else c for i, c in enumerate(line.split(",")))
            if n else line for n, line in enumerate(t.splitlines())) + "\n")), "--generations", "200"]),
        ("an empty stats.csv", lambda tmp, fx: [str(_write(tmp / "stats.csv", b"")), "--generations", "200"]),
        ("a header-only stats.csv", lambda tmp, fx: [str(_stats(tmp, lambda t: t.splitlines()[0] + "\n")),
                                                     "--generations", "200"]),
        ("a FIFO", lambda tmp, fx: [str(_fifo(tmp, "stats.csv")), "--generations", "200"]),
        ("a missing file", lambda tmp, fx: [str(tmp / "none.csv"), "--generations", "200"]),
        ("a binary file", lambda tmp, fx: [str(_write(tmp / "stats.csv", bytes(range(256)))), "--generations", "200"]),
        ("--generations missing (argparse)", lambda tmp, fx: [str(_stats(tmp))]),
    ]
    reference_refused = [
        ("-n 10**30", lambda tmp, fx: ["-n", str(10**30)]), ("-n 0", lambda tmp, fx: ["-n", "0"]),
        ("-n x (argparse)", lambda tmp, fx: ["-n", "x"]),
        ("a FIFO", lambda tmp, fx: [str(_fifo(tmp, "runs.csv"))]),
        ("a folder holding a FIFO log", lambda tmp, fx: [str(_fifo(tmp, "DCT-1_SC_DF_250524_110939.csv").parent)]),
    ]
    fidelity_refused = [
        ("--quick --seeds -1", lambda tmp, fx: ["--quick", "--seeds", "-1", "--runs", str(tmp / "runs")]),
        ("--quick --population 0", lambda tmp, fx: ["--quick", "--population", "0", "--runs", str(tmp / "runs")]),
        ("--seeds 2**70", lambda tmp, fx: ["--quick", "--seeds", HUGE, "--runs", str(tmp / "runs")]),
        ("--population 10**12", lambda tmp, fx: ["--quick", "--population", str(10**12), "--runs", str(tmp / "runs")]),
        ("--report unwritable", lambda tmp, fx: ["--quick", "--runs", str(tmp / "runs"),
                                                 "--report", str(_unwritable(tmp) / "r.md")]),
        ("--report a directory", lambda tmp, fx: ["--quick", "--runs", str(tmp / "runs"), "--report", str(tmp)]),
        ("--runs unwritable", lambda tmp, fx: ["--quick", "--runs", str(_unwritable(tmp))]),
    ]
    publish_refused = [
        ("a study name that climbs out of docs/results", lambda tmp, fx: [
            str(_publishable(tmp, f"# study {_escape(tmp)}, every value explicit"))]),
        ("--to the study itself", lambda tmp, fx: [str(run := _publishable(tmp, "# study tiny, every value explicit")),
                                                    "--to", str(run)]),
        ("--to inside the study", lambda tmp, fx: [str(run := _publishable(tmp, "# study tiny, every value explicit")),
                                                    "--to", str(run / "pub")]),
        ("--to unwritable", lambda tmp, fx: [str(_publishable(tmp, "# study tiny, every value explicit")),
                                             "--to", str(_unwritable(tmp))]),
        ("an empty study.toml", lambda tmp, fx: [str(_write(tmp / "study.toml", b"").parent)]),
    ]
    accepted = [
        ("publish", "--to a folder beside the study", lambda tmp, fx: [
            str(_publishable(tmp, "# study tiny, every value explicit")), "--to", str(tmp / "pub")]),
        ("findings", "the medium study's stats.csv", lambda tmp, fx: [str(_stats(tmp)), "--generations", "200"]),
        ("reference", "-n 500", lambda tmp, fx: ["-n", "500"]),
        ("ablate", "--check, --batch and --workers at their bounds", study("--batch", "100000", "--workers", "4096")),
        ("replay", "--seconds 0.1, --html beside it", lambda tmp, fx: [
            str(fx["finished"] / "best.npz"), "--seconds", "0.1", "--html", str(tmp / "w.html")]),
    ]
    refused = ([("trial", *c) for c in trial_refused] + [("replay", *c) for c in replay_refused]
               + [("ablate", *c) for c in ablate_refused] + [("findings", *c) for c in findings_refused]
               + [("reference", *c) for c in reference_refused] + [("fidelity", *c) for c in fidelity_refused]
               + [("publish", *c) for c in publish_refused])
    return refused, accepted


def _unlink(d: Path, name: str) -> Path:
    (d / name).unlink()
    return d


REFUSED, ACCEPTED = (sum(parts, []) for parts in zip(_trial_cases(), _replay_cases(), _ablate_cases(),
                                                        _round_two_cases()))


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
    root = tmp_path_factory.mktemp("fixtures")
    fx = make_fixtures(root)
    fx["locked"] = tmp_path_factory.mktemp("locked")
    before, outside = _digest(root), _outside()
    with DirectoryLock(fx["locked"]):   # held by this process: every run into it must be refused
        yield fx
    # No case lost or changed the trials it read, nor wrote outside its own folder.
    assert _digest(root) == before and _outside() == outside


@pytest.mark.parametrize("command, name, make", REFUSED, ids=[f"{c[0]}: {c[1]}" for c in REFUSED])
def test_bad_input_is_one_line_and_a_non_zero_exit(command, name, make, fixtures, tmp_path):
    code, _, stderr, crash = invoke(command, make(tmp_path, fixtures))
    assert crash is None, crash
    assert refused_clearly(code, stderr, crash), (code, stderr)


def _checked(out: str) -> bool:
    return out.startswith("ok: scope-6x9 trial 0 into ")


def _study_checked(out: str) -> bool:
    return "= 2 trials, 20 evaluations" in out and "# study study, every value explicit" in out


# What each valid input must have done, beyond exiting 0: (command, name) -> test of (tmp, stdout).
DID = {
    **{("trial", name): lambda tmp, out: _checked(out) for name in (
        "--check, valid", "--check, --tournament 2 = population", "--check, mutation rate 0",
        "--check, mutation rate 1", "--resume more generations (--check)",
        "--resume moved robot file, same contents (--check)")},
    ("trial", "--resume exactly the generations done: stops at once"): lambda tmp, out: (
        "best distance" in out and json.loads((tmp / "d" / "result.json").read_text())["evaluations"] == 6),
    ("replay", "a trial's best.npz, --seconds 0.5"): lambda tmp, out: "walked" in out and "in 0.5 s" in out,
    ("ablate", "garbage results.csv: rebuilt from the trials"): lambda tmp, out: (
        "skipped 1 finished trial(s)" in out
        and [row["arm"] for row in csv.DictReader(io.StringIO((tmp / "finished-study" / "results.csv").read_text()))]
        == ["scope-6x9"]),
    **{("ablate", name): lambda tmp, out: _study_checked(out) for name in (
        "--check, valid", "--check, resumable trial", "--check, --trials 1", "--check, --batch and --workers at their bounds")},
    ("publish", "--to a folder beside the study"): lambda tmp, out: (
        (tmp / "pub" / "report.md").is_file() and (tmp / "pub" / "results.csv").is_file()),
    ("findings", "the medium study's stats.csv"): lambda tmp, out: "reaches a median best distance of 7.11 m" in out,
    ("reference", "-n 500"): lambda tmp, out: "scope     n =  500" in out and "baseline  n =  500" in out,
    ("replay", "--seconds 0.1, --html beside it"): lambda tmp, out: (
        "in 0.1 s" in out and "<html" in (tmp / "w.html").read_text()),
}


@pytest.mark.parametrize("command, name, make", ACCEPTED, ids=[f"{c[0]}: {c[1]}" for c in ACCEPTED])
def test_valid_input_beside_them_is_accepted(command, name, make, fixtures, tmp_path):
    code, stdout, stderr, crash = invoke(command, make(tmp_path, fixtures))
    assert crash is None and code in (0, None), (code, stderr, crash)
    assert DID[command, name](tmp_path, stdout), stdout[-2000:]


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
    (d / ".checkpoint.pt.k3x9q0ab.scope.tmp").write_bytes(b"half")   # a killed writer's leftover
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


def _digest(root: Path) -> dict:
    """sha256 of every file below root (the fixtures), to tell whether a case changed one."""
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != DirectoryLock.NAME}


def _outside() -> tuple:
    """What a case could write outside its own folder: the working directory and docs/results."""
    from benchmarks.harness.paths import PUBLISHED

    return tuple(sorted(os.listdir("."))), tuple(sorted(p.name for p in PUBLISHED.iterdir()))


COLUMNS = ("refused cleanly", "accepted valid", "accepted invalid", "refused, not in one line",
           "valid refused", "crashes", "hangs (> 10 s)", "tracebacks", "data lost", "written outside")


def table(root: Path, cases=None, hang: float = 10.0, limit: int = 120) -> tuple:
    """Run every case of the table (or `cases`, (command, name, make, bad)) in this process:
    (counts per column, one line per case). A case still running after `limit` s is stopped
    by SIGALRM (a blocked open() of a FIFO returns to Python for it)."""
    import signal
    import time

    class _Hang(Exception):
        pass

    def alarm(*_):
        raise _Hang

    fx = make_fixtures(root / "fx")
    fx["locked"] = root / "locked"
    fx["locked"].mkdir()
    lock = DirectoryLock(fx["locked"])
    cases = cases or [(*c, True) for c in REFUSED] + [(*c, False) for c in ACCEPTED]
    counts, lines = dict.fromkeys(COLUMNS, 0), []
    before, outside = _digest(root / "fx"), _outside()
    previous = signal.signal(signal.SIGALRM, alarm)
    try:
        for n, (command, name, make, bad) in enumerate(cases):
            tmp = root / f"case{n}"
            tmp.mkdir()
            argv = make(tmp, fx)   # writing an 8 MB URDF is not the command's time
            start = time.perf_counter()
            signal.alarm(limit)
            try:
                code, _, stderr, crash = invoke(command, argv)
                hung = time.perf_counter() - start > hang
            except _Hang:
                code, stderr, crash, hung = None, "", f"stopped after {limit} s", True
            finally:
                signal.alarm(0)
            kinds = [k for k, happened in (
                ("hangs (> 10 s)", hung), ("crashes", crash is not None), ("tracebacks", "Traceback" in stderr),
                ("data lost", _digest(root / "fx") != before),
                ("written outside", _outside() != outside or (tmp / "escaped").exists())) if happened]
            if not kinds:
                ok = code in (0, None)
                kinds = (["accepted invalid" if ok else "refused cleanly" if refused_clearly(code, stderr, crash)
                          else "refused, not in one line"] if bad else ["accepted valid" if ok else "valid refused"])
            for k in kinds:
                counts[k] += 1
            before, outside = _digest(root / "fx"), _outside()
            said = ((crash or stderr).strip().splitlines() or [""])[-1]
            lines.append(f"{command:9s} {'bad ' if bad else 'good'} {', '.join(kinds):24s} {name}: {said[:140]}")
    finally:
        signal.signal(signal.SIGALRM, previous)
        lock.release()
    return counts, lines


if __name__ == "__main__":   # the table's figures
    import tempfile

    with tempfile.TemporaryDirectory() as root:
        counts, lines = table(Path(root))
    print("\n".join(lines))
    print(f"tried {len(REFUSED) + len(ACCEPTED)} ({len(REFUSED)} bad, {len(ACCEPTED)} valid): "
          + ", ".join(f"{k} {v}" for k, v in counts.items()))
    sys.exit(sum(counts[k] for k in COLUMNS[2:]) > 0)


def test_publish_writes_nothing_outside_its_folder_nor_over_its_study(tmp_path):
    """study.toml's first line named the published folder, so
    '# study ../../../../tmp/x, every value explicit' wrote outside docs/results/; and
    --to the study itself rewrote its own report.md."""
    run = _publishable(tmp_path, f"# study {_escape(tmp_path)}, every value explicit")
    code, _, stderr, _ = invoke("publish", [str(run)])
    assert code == 2 and "the study's name" in stderr and not (tmp_path / "escaped").exists()
    _write(run / "study.toml", (run / "study.toml").read_bytes().replace(_escape(tmp_path).encode(), b"tiny"))
    report = (run / "report.md").read_bytes()
    for target in (run, run / "published"):
        code, _, stderr, _ = invoke("publish", [str(run), "--to", str(target)])
        assert code == 2 and "inside the study it publishes" in stderr
    assert (run / "report.md").read_bytes() == report and not (run / "published").exists()
    assert invoke("publish", [str(run), "--to", str(tmp_path / "published")])[0] == 0


def test_a_finished_trial_whose_records_disagree_is_moved_aside_and_rerun(fixtures, tmp_path):
    """A finished trial whose manifest.json said mutation_rate 0.5 (its result.json and
    the command 0.003) passed --resume with no word."""
    for name, edit in (("manifest.json", lambda b: b.replace(b'"mutation_rate": 0.003', b'"mutation_rate": 0.5')),
                       ("manifest.json", lambda b: b.replace(b'"robot_sha256": "', b'"robot_sha256": "0')),
                       ("best.npz", None)):
        d = _copy(fixtures["finished"], tmp_path / f"d{name}{id(edit)}")
        if edit:
            _edit(d / name, edit)
            assert (d / name).read_bytes() != (fixtures["finished"] / name).read_bytes()
        else:   # a best.npz of another trial (seed 9)
            saved = dict(np.load(d / "best.npz"))
            config = json.loads(str(saved["config"])) | {"seed": 9}
            _npz(d / "best.npz", **(saved | {"config": np.array(json.dumps(config))}))
        code, _, stderr, crash = invoke("trial", ["--generations", "1", *ARGS, "--out", str(d), "--resume"])
        assert crash is None and code in (0, None), stderr
        assert f"{name} records another trial than result.json" in stderr and (d / "corrupt-1" / name).is_file()
        assert (d / "log.csv").read_bytes() == (fixtures["finished"] / "log.csv").read_bytes()   # rerun alike


def test_atomic_writes_get_the_mode_of_an_ordinary_new_file(tmp_path):
    from evolution.io.files import write_text
    (tmp_path / "plain").write_text("x")
    write_text(tmp_path / "atomic", "x")
    assert (tmp_path / "atomic").stat().st_mode & 0o777 == (tmp_path / "plain").stat().st_mode & 0o777
