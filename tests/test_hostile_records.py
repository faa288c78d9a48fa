"""Hostile input, third round: tampered records and trials, hangs where a refusal was due, one
name per arm and robot folder, malformed publish folders, and smaller silent accepts.

Every refusal is one line naming the bad value, a non-zero exit (or one exception) and no
traceback; the commands run in this process (tests/test_bad_input.py's `invoke`).
"""
from __future__ import annotations

import contextlib
import json
import lzma
import os
import re
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from benchmarks import ablate
from benchmarks.analysis import report
from benchmarks.harness.paths import PUBLISHED
from benchmarks.harness import cluster, records
from benchmarks.harness.batch import ExecutionError
from benchmarks.harness.study import StudyError, load_study
from dynamics import MANTIS_URDF
from dynamics.collision import mesh_file
from evolution.trial import logs
from evolution.io.files import read_npz
from evolution.trial.run import TrialConfig, TrialError, run_trial
from test_bad_input import invoke, refused_clearly

LONG = PUBLISHED / "long"
RECORD = "trials/scope-6x9/trial-0"        # a long-study record with falls (8)
MAP_ELITES = PUBLISHED / "optimizers" / "trials/optimizer=map-elites/first54/trial-0"


def _task_config(study: str, trial: str) -> TrialConfig:
    tasks = {str(t.out.relative_to("run")): t for t in load_study(study).tasks(Path("run"))}
    return tasks[trial].config


# --- a record and a finished trial as one consistent whole --------------------------------------
def _log_edit(change):
    """An edit of the record's log: change(lines) -> lines (the header is line 0)."""
    def edit(d: Path):
        lines = lzma.decompress((d / "log.csv.xz").read_bytes()).decode().splitlines(keepends=True)
        (d / "log.csv.xz").write_bytes(lzma.compress("".join(change(lines)).encode(), format=lzma.FORMAT_XZ))
    return edit


def _json_edit(name: str, change):
    def edit(d: Path):
        data = json.loads((d / name).read_text())
        change(data)
        (d / name).write_text(json.dumps(data, indent=2))
    return edit


def _npz_edit(change):
    def edit(d: Path):
        arrays = read_npz(d / "best.npz")
        change(arrays)
        np.savez(d / "best.npz", **arrays)
    return edit


def _field(lines, row: int, column: int, value) -> list:
    fields = lines[row].rstrip("\n").split(",")
    fields[column] = value(fields[column]) if callable(value) else value
    return lines[:row] + [",".join(fields) + "\n"] + lines[row + 1:]


def _best_row(lines) -> int:
    return 1 + int(np.argmax([float(line.split(",")[2]) for line in lines[1:]]))


def _other_row(lines) -> int:   # a row of generation 2,000 that is not the best one
    return next(i for i, line in enumerate(lines) if line.startswith("2000,") and i != _best_row(lines))


def _set(key, value):
    return lambda data: data.__setitem__(key, value)


def _nudge(text: str) -> str:
    return repr(float(text) + 0.001)


TAMPERS = {
    # the log
    "a non-best distance changed": _log_edit(lambda ls: _field(ls, _other_row(ls), 2, _nudge)),
    "a non-best fitness changed": _log_edit(lambda ls: _field(ls, _other_row(ls), 4, _nudge)),
    "the best distance changed": _log_edit(lambda ls: _field(ls, _best_row(ls), 2, _nudge)),
    "a stability ratio that is no count of frames": _log_edit(lambda ls: _field(ls, 5, 3, "0.123456")),
    "every Fell flipped": _log_edit(lambda ls: ls[:1] + [line[:-2] + ("0" if line[-2] == "1" else "1") + "\n"
                                                         for line in ls[1:]]),
    "one Fell flipped": _log_edit(lambda ls: _field(ls, 7, 5, lambda v: "1" if v == "0" else "0")),
    "Generation spelled 0_0": _log_edit(lambda ls: _field(ls, 3, 0, "0_0")),
    "Generation in Arabic-Indic digits": _log_edit(lambda ls: _field(ls, 3, 0, "\u0660")),
    "a distance in fullwidth digits": _log_edit(lambda ls: _field(ls, 3, 2, "\uff11.5")),
    "an Individual changed": _log_edit(lambda ls: _field(ls, 400, 1, lambda v: "2" if v == "1" else "1")),
    "two rows swapped": _log_edit(lambda ls: ls[:300] + [ls[301], ls[300]] + ls[302:]),
    "a row deleted": _log_edit(lambda ls: ls[:300] + ls[301:]),
    "a row duplicated": _log_edit(lambda ls: ls[:300] + [ls[300]] + ls[300:]),
    "the Fell column dropped": _log_edit(lambda ls: [line.rsplit(",", 1)[0] + "\n" for line in ls]),
    # the genome
    "one gene changed by 1e-9": _npz_edit(lambda a: a.__setitem__("genome", a["genome"] + np.eye(1, a["genome"].size)[0] * 1e-9)),
    "the genome zeroed": _npz_edit(lambda a: a.__setitem__("genome", np.zeros_like(a["genome"]))),
    "the genome cut to 3 genes": _npz_edit(lambda a: a.__setitem__("genome", a["genome"][:3])),
    "a NaN gene": _npz_edit(lambda a: a.__setitem__("genome", np.where(np.arange(a["genome"].size) == 4, np.nan,
                                                                         a["genome"]))),
    "best.npz fitness changed": _npz_edit(lambda a: a.__setitem__("fitness", a["fitness"] + 1)),
    "best.npz best_distance changed": _npz_edit(lambda a: a.__setitem__("best_distance", a["best_distance"] + 1)),
    "best.npz generation changed": _npz_edit(lambda a: a.__setitem__("generation", a["generation"] - 1)),
    "best.npz of another seed": _npz_edit(lambda a: a.__setitem__("config", np.array(
        json.dumps(json.loads(str(a["config"])) | {"seed": 5})))),
    # result.json
    "best_fitness = -1": _json_edit("result.json", _set("best_fitness", -1.0)),
    "best_fitness = 'lots'": _json_edit("result.json", _set("best_fitness", "lots")),
    "falls = -1": _json_edit("result.json", _set("falls", -1)),
    "falls = 'lots'": _json_edit("result.json", _set("falls", "lots")),
    "falls off by one": _json_edit("result.json", lambda r: r.__setitem__("falls", r["falls"] + 1)),
    "falls = null": _json_edit("result.json", _set("falls", None)),
    "wall_seconds = -1": _json_edit("result.json", _set("wall_seconds", -1.0)),
    "wall_seconds = NaN": _json_edit("result.json", _set("wall_seconds", float("nan"))),
    "final_best changed": _json_edit("result.json", lambda r: r.__setitem__("final_best", r["final_best"] + 1)),
    "evaluations changed": _json_edit("result.json", lambda r: r.__setitem__("evaluations", r["evaluations"] - 2)),
    "evaluations as a float": _json_edit("result.json", lambda r: r.__setitem__("evaluations", 10100.0)),
    "generations changed": _json_edit("result.json", _set("generations", 4999)),
    "seed changed": _json_edit("result.json", _set("seed", 7)),
    "trial changed": _json_edit("result.json", _set("trial", 3)),
    "arm changed": _json_edit("result.json", _set("arm", "first54")),
    "batch = 0": _json_edit("result.json", _set("batch", 0)),
    "the config's seed changed": _json_edit("result.json", lambda r: r["config"].__setitem__("seed", 7)),
    "robot_sha256 changed": _json_edit("result.json", _set("robot_sha256", "0" * 64)),
    "the physics' friction changed": _json_edit("result.json", lambda r: r["physics"]["contact"].__setitem__(
        "friction", 11.0)),
    # manifest.json
    "the manifest's versions not versions": _json_edit("manifest.json", lambda m: m["versions"].__setitem__(
        "numpy", "lots")),
    "the manifest's versions a list": _json_edit("manifest.json", _set("versions", ["numpy"])),
    "the manifest's streams": _json_edit("manifest.json", _set("streams", [1, 2])),
    "the manifest's genome_size": _json_edit("manifest.json", _set("genome_size", 55)),
    "the manifest's genome_size as text": _json_edit("manifest.json", _set("genome_size", "54")),
    "the manifest's protocol": _json_edit("manifest.json", lambda m: m["protocol"].__setitem__(
        "evaluation_frames", 471)),
    "the manifest's config": _json_edit("manifest.json", lambda m: m["config"].__setitem__("population", 99)),
    "the manifest's physics": _json_edit("manifest.json", lambda m: m["physics"]["servo"].__setitem__(
        "position_gain", 9.0)),
}


@pytest.fixture(scope="module")
def long_record(tmp_path_factory):
    copy = tmp_path_factory.mktemp("record") / "trial-0"
    shutil.copytree(LONG / RECORD, copy)
    return copy, _task_config("long", RECORD)


def test_the_published_record_checks_and_its_log_replays_into_its_genome(long_record):
    record, config = long_record
    records.check(record, config)


def _refused(record: Path, config, tmp: Path, edit) -> str:
    d = tmp / "tampered"
    shutil.copytree(record, d)
    edit(d)
    with pytest.raises(TrialError) as caught:
        records.check(d, config)
    message = str(caught.value)
    assert "\n" not in message and str(d) in message, message
    return message


@pytest.mark.parametrize("what", list(TAMPERS))
def test_every_tampering_of_a_long_study_record_is_refused(what, long_record, tmp_path):
    record, config = long_record
    _refused(record, config, tmp_path, TAMPERS[what])


@pytest.mark.parametrize("what, edit", [
    ("steps.csv edited", lambda d: (d / "steps.csv").write_text(
        (d / "steps.csv").read_text().replace(",0.", ",1.", 1))),
    ("steps.csv deleted", lambda d: (d / "steps.csv").unlink()),
    ("steps.csv cut", lambda d: (d / "steps.csv").write_text(
        "".join((d / "steps.csv").read_text().splitlines(keepends=True)[:-3]))),
])
def test_map_elites_steps_log_edits_are_refused(what, edit, tmp_path):
    config = _task_config("optimizers", str(MAP_ELITES.relative_to(PUBLISHED / "optimizers")))
    records.check(MAP_ELITES, config)
    message = _refused(MAP_ELITES, config, tmp_path, edit)
    assert "steps" in message


class _Stop(Exception):
    pass


def test_an_earlier_row_of_an_unfinished_trial_edited_is_refused_on_resume(tmp_path):
    config = TrialConfig.of(generations=3, population=4, tournament=2, checkpoint_every=1)
    d = tmp_path / "unfinished"

    def stop(_):
        if len(logs.read_log(d / "log.csv")) == 7:
            raise _Stop

    with contextlib.suppress(_Stop):
        run_trial(config, d, progress=stop)
    lines = (d / "log.csv").read_text().splitlines(keepends=True)
    fields = lines[2].split(",")
    fields[2] = fields[2][:-1] + ("1" if fields[2][-1] != "1" else "2")   # one digit of row 2's distance
    lines[2] = ",".join(fields)
    (d / "log.csv").write_text("".join(lines))
    with pytest.raises(TrialError, match="an earlier row changed"):
        run_trial(config, d)


def test_the_long_check_recomputes_the_published_tables_from_the_records(tmp_path, monkeypatch, capsys):
    published = tmp_path / "docs" / "results"   # its study.toml names the robot ../../../urdf/mantis.urdf
    shutil.copytree(LONG, published / "long")
    (tmp_path / "urdf").mkdir()
    shutil.copy(MANTIS_URDF, tmp_path / "urdf" / "mantis.urdf")
    monkeypatch.setattr(ablate, "PUBLISHED", published)
    assert ablate.main(["--preset", "long", "--check", "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    table = published / "long" / "results.csv"
    table.write_text(table.read_text().replace("17.03300231875255", "99.0", 1))
    code, _, stderr, crash = invoke("ablate", ["--preset", "long", "--check", "--out", str(tmp_path / "out")])
    assert refused_clearly(code, stderr, crash) and "results.csv:2" in stderr, stderr


# --- hangs where a refusal was due ----------------------------------------------------------------
def _within(seconds: float, fn):
    """fn's outcome (its exception, if any), or a failure if it has not returned in `seconds`."""
    outcome = []

    def run():
        try:
            outcome.append(fn())
        except Exception as e:   # the outcome under test
            outcome.append(e)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"still waiting after {seconds} s"
    return outcome[0]


def test_a_fifo_as_the_steps_log_is_refused_not_waited_on(tmp_path):
    os.mkfifo(tmp_path / "steps.csv")
    error = _within(10, lambda: logs.log_columns(tmp_path / "steps.csv"))
    assert isinstance(error, ValueError) and "not a regular file" in str(error)


def _study(tmp: Path, text: str, name: str = "s.toml") -> list:
    (tmp / name).write_text(text)
    return ["--config", str(tmp / name), "--out", str(tmp / "o"), "--check"]


SMALL = "[settings]\ngenerations = 1\npopulation = 4\ntournament = 2\n"


@pytest.mark.parametrize("name, text, says", [
    ("1,000 keeps x 1,000 sparsities", "trials = 1\nkeeps = [" + ", ".join(f'"{k}x9"' for k in range(1, 1001))
     + "]\nsparsities = [" + ", ".join(str(p / 10) for p in range(1000)) + "]\n", "1,000,000 arms"),
    ("10^6 trials", "trials = 10000\narms = [" + ", ".join(f'"scope-6x9-p{p}"' for p in range(1, 100))
     + ', "first54"]\n' + SMALL, "1,000,000 trials"),
    ("a substep of 3.2e-9 s", "trials = 1\n" + SMALL + "substep = 3.2e-9\n", "substeps per control frame"),
    ("a substep of 1e-300 s", "trials = 1\n" + SMALL + "substep = 1e-300\n", "substeps per control frame"),
    ("a substep of 5e-324 s", "trials = 1\n" + SMALL + "substep = 5e-324\n", "substeps per control frame"),
    ("the torch backend at a substep of 1e-300 s", "trials = 1\n" + SMALL + 'substep = 1e-300\nbackend = "torch"\n',
     "substeps per control frame"),
])
def test_a_study_that_would_not_end_is_refused_at_once(name, text, says, tmp_path):
    started = time.monotonic()
    code, _, stderr, crash = invoke("ablate", _study(tmp_path, text))
    assert refused_clearly(code, stderr, crash) and says in stderr, (stderr, crash)
    assert time.monotonic() - started < 60


@pytest.mark.parametrize("substep", ["3.2e-9", "1e-300", "5e-324"])
def test_a_trial_and_fidelity_refuse_a_substep_that_makes_a_frame_endless(substep, tmp_path):
    code, _, stderr, crash = invoke("trial", ["--generations", "1", "--population", "4", "--tournament", "2",
                                              "--substep", substep, "--out", str(tmp_path / "t")])
    assert refused_clearly(code, stderr, crash) and "substeps per control frame" in stderr, (stderr, crash)
    code, _, stderr, crash = invoke("fidelity", ["--quick", "--substep", substep, "--runs", str(tmp_path / "runs")])
    assert refused_clearly(code, stderr, crash) and "substeps per control frame" in stderr, (stderr, crash)


def _server(behaviour: str):
    """A server on 127.0.0.1 that answers HTTP/1, holds the connection, or closes it at once."""
    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(30)

    def serve():
        with contextlib.suppress(OSError):
            conn, _ = listener.accept()
            if behaviour == "http":
                conn.recv(1024)
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
                time.sleep(20)
            elif behaviour == "holds":
                time.sleep(20)
            conn.close()

    threading.Thread(target=serve, daemon=True).start()
    return listener


@pytest.mark.parametrize("behaviour", ["http", "holds", "closes"])
def test_a_ray_address_that_is_no_cluster_is_refused_within_the_deadline(behaviour, tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    monkeypatch.setenv("RAY_AUTH_TOKEN", os.urandom(16).hex())
    monkeypatch.setattr(cluster, "CONNECT_SECONDS", 3)
    listener = _server(behaviour)
    address = f"127.0.0.1:{listener.getsockname()[1]}"
    started = time.monotonic()
    with pytest.raises(ExecutionError, match=r"^--ray 127\.0\.0\.1:\d+: ") as caught:
        cluster._reachable(address)
    assert time.monotonic() - started < 10 and "\n" not in str(caught.value)
    listener.close()


# --- one name per arm, one folder per robot -----------------------------------------------------
@pytest.mark.parametrize("alias, canonical", [
    ("scope-06x09", "scope-6x9"), ("scope-6x9-p0", "scope-6x9"), ("scope-6x9-p00.000", "scope-6x9"),
    ("scope-6x9-p50.0", "scope-6x9-p50"), ("scope-6x018-dense", "scope-6x18-dense"),
])
def test_an_arm_under_another_name_is_refused_naming_its_name(alias, canonical, tmp_path):
    code, _, stderr, crash = invoke("ablate", _study(tmp_path, f'trials = 1\narms = ["{alias}"]\n' + SMALL))
    assert refused_clearly(code, stderr, crash) and repr(canonical) in stderr, stderr


def test_fullwidth_digits_in_an_arm_are_refused(tmp_path):
    code, _, stderr, crash = invoke("ablate", _study(tmp_path, 'trials = 1\narms = ["scope-\uff16x\uff19"]\n' + SMALL))
    assert refused_clearly(code, stderr, crash) and "unknown arm" in stderr, stderr


def test_two_robot_files_of_one_name_do_not_share_a_folder(tmp_path):
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "mantis.urdf").write_text(MANTIS_URDF.read_text() + f"<!-- {folder} -->\n")
    text = f'trials = 1\narms = ["first54"]\n{SMALL}robot = ["{tmp_path}/a/mantis.urdf", "{tmp_path}/b/mantis.urdf"]\n'
    code, _, stderr, crash = invoke("ablate", _study(tmp_path, text))
    assert refused_clearly(code, stderr, crash) and "trials/robot=mantis/" in stderr, stderr


# --- tracebacks ------------------------------------------------------------------------------------
def _run_folder(tmp: Path, study: str | None = None, manifest: str = "{}") -> Path:
    from benchmarks.analysis.report import FIGURES

    run = tmp / "run"
    run.mkdir()
    for name in ("results.csv", "stats.csv", *FIGURES):
        (run / name).write_text("x\n")
    (run / "report.md").write_text("# report\n")
    (run / "manifest.json").write_text(manifest)
    (run / "study.toml").write_text(study if study is not None else (
        f'# study tiny, every value explicit\nseed = 0\ntrials = 1\narms = ["scope-6x9"]\n\n[settings]\n'
        f'robot = "{MANTIS_URDF}"\n'))
    return run


HEAD = '# study tiny, every value explicit\nseed = 0\ntrials = 1\narms = ["scope-6x9"]\n'
MALFORMED = {
    "a study.toml without robot": dict(study=HEAD + "\n[settings]\ngenerations = 1\n"),
    "a study.toml without [settings]": dict(study=HEAD),
    "robot = 5": dict(study=HEAD + "\n[settings]\nrobot = 5\n"),
    "robot = []": dict(study=HEAD + "\n[settings]\nrobot = []\n"),
    "settings as a string": dict(study=HEAD + 'settings = "x"\n'),
    "a study.toml that is not TOML": dict(study=HEAD + "[settings\n"),
    "a manifest of []": dict(manifest="[]"),
    "a manifest whose study is a list": dict(manifest='{"study": []}'),
    "a manifest whose settings are a string": dict(manifest='{"study": {"settings": "x"}}'),
    "a manifest whose command is a string": dict(manifest='{"command": "python -m benchmarks.ablate"}'),
    "a manifest that is not JSON": dict(manifest="{"),
}


@pytest.mark.parametrize("what", list(MALFORMED))
def test_publish_of_a_malformed_run_folder_is_refused_and_writes_nothing(what, tmp_path):
    run = _run_folder(tmp_path, **MALFORMED[what])
    for extra in ([], ["--records"]):
        code, _, stderr, crash = invoke("publish", [str(run), "--to", str(tmp_path / "pub"), *extra])
        assert refused_clearly(code, stderr, crash), (stderr, crash)
        assert not (tmp_path / "pub").exists()


@pytest.mark.parametrize("parts", ["{", '{"parts": 5}', '{"parts": [1, 2]}', '{"parts": [{"trials": 5}]}'])
def test_a_malformed_parts_json_is_refused_in_one_line(parts, tmp_path):
    folder = tmp_path / "records"
    shutil.copytree(LONG, folder, ignore=shutil.ignore_patterns("trials"))
    (folder / "trials").mkdir()
    (folder / "parts.json").write_text(parts)
    with pytest.raises(TrialError, match="parts.json"):
        records.parts(folder)
    code, _, stderr, crash = invoke("ablate", ["--preset", "long", "--records", str(folder), "--arms", "current",
                                               "--trials", "1", "--out", str(tmp_path / "out")])
    assert refused_clearly(code, stderr, crash) and "parts.json" in stderr, (stderr, crash)


def _recording(tmp: Path, **change) -> Path:
    config = TrialConfig.of()
    T = 5
    arrays = {"times": np.arange(T) * 0.032, "base_pose": np.tile([0, 0, 0.2, 0, 0, 0, 1.0], (T, 1)),
              "joint_positions": np.zeros((T, 18)), "contact_forces": np.zeros((T, 6, 3)),
              "genome": np.zeros(54), "distance": np.float64(0.1), "config": np.array(json.dumps(config.to_dict()))}
    for key, value in change.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(tmp / "best_evaluation.npz", **arrays)
    return tmp / "best_evaluation.npz"


@pytest.mark.parametrize("what, change", [
    ("no distance", dict(distance=None)), ("no times", dict(times=None)),
    ("a distance of shape (3,)", dict(distance=np.zeros(3))), ("times of shape (5, 2)", dict(times=np.zeros((5, 2)))),
    ("a base pose of shape (5, 6)", dict(base_pose=np.zeros((5, 6)))),
    ("a NaN pose", dict(base_pose=np.tile([0, 0, np.nan, 0, 0, 0, 1.0], (5, 1)))),
    ("a pose of 1e308", dict(base_pose=np.tile([1e308, 0, 0.2, 0, 0, 0, 1.0], (5, 1)))),
    ("a NaN distance", dict(distance=np.float64(np.nan))),
    ("complex joints", dict(joint_positions=np.zeros((5, 18), complex))),
    ("times out of order", dict(times=np.array([0, 0.064, 0.032, 0.096, 0.128]))),
])
def test_a_bad_recording_is_refused_in_one_line(what, change, tmp_path):
    code, _, stderr, crash = invoke("replay", [str(_recording(tmp_path, **change))])
    assert refused_clearly(code, stderr, crash), (stderr, crash)
    assert invoke("replay", [str(_recording(tmp_path))])[0] in (0, None)   # the same recording, whole


def test_a_population_that_cannot_fit_is_refused_before_allocating_with_the_figure(tmp_path):
    code, _, stderr, crash = invoke("ablate", ["--arms", "scope-6x450-dense", "--population", "100000",
                                               "--out", str(tmp_path / "o"), "--check"])
    assert refused_clearly(code, stderr, crash) and "233 GB" in stderr, stderr


# --- smaller silent accepts ----------------------------------------------------------------------
@pytest.mark.parametrize("flag, text", [
    ("--contact", "stiffness=1_0"), ("--contact", "stiffness=\uff11"), ("--contact", "stiffness=1,stiffness=2"),
    ("--servo", "position_gain=1_0"), ("--servo", "position_gain=\u0661"), ("--servo", "position_gain=1,position_gain=1"),
])
def test_contact_and_servo_settings_read_one_number_grammar_and_each_key_once(flag, text, tmp_path):
    code, _, stderr, crash = invoke("trial", ["--generations", "1", "--population", "4", "--tournament", "2",
                                              flag, text, "--out", str(tmp_path / "t"), "--check"])
    assert refused_clearly(code, stderr, crash) and repr(text) in stderr, stderr


def _stats_with(tmp: Path, column: str, value: str) -> Path:
    lines = (PUBLISHED / "medium" / "stats.csv").read_text().splitlines()
    header = lines[0].split(",")
    row = lines[1].split(",")
    row[header.index(column)] = value
    (tmp / "stats.csv").write_text("\n".join([lines[0], ",".join(row), *lines[2:]]) + "\n")
    return tmp / "stats.csv"


@pytest.mark.parametrize("column, value", [
    ("p_holm", "7"), ("p_holm", "-0.1"), ("cliffs_delta", "1.5"), ("median_arm", "1" + "0" * 300),
    ("median_diff", "1e300"), ("ci_low", "1_0"), ("alternative", "sideways"),
])
def test_findings_refuses_figures_no_test_gives(column, value, tmp_path):
    code, _, stderr, crash = invoke("findings", [str(_stats_with(tmp_path, column, value)), "--generations", "200"])
    assert refused_clearly(code, stderr, crash) and column in stderr, stderr


def test_meshes_are_read_only_under_the_robot_folder(tmp_path):
    robot = tmp_path / "robot" / "r.urdf"
    robot.parent.mkdir()
    robot.write_text("<robot/>")
    (tmp_path / "robot" / "inside.stl").write_text("solid x\nendsolid x\n")
    secret = tmp_path / "secret.stl"
    secret.write_text("solid x\nendsolid x\n")
    assert mesh_file("inside.stl", robot) == robot.parent / "inside.stl"
    for name in (str(secret), f"file://{secret}", "../secret.stl", "package://robot/../secret.stl"):
        assert mesh_file(name, robot) is None, name


def test_replay_of_a_study_refuses_a_trial_dir_outside_it(tmp_path):
    study = tmp_path / "study"
    study.mkdir()
    (study / "results.csv").write_text("arm,final_best,dir\nscope-6x9,1.0,../elsewhere\n")
    code, _, stderr, crash = invoke("replay", [str(study)])
    assert refused_clearly(code, stderr, crash) and "outside the study" in stderr, stderr


@pytest.mark.parametrize("name", ["a|b", "<script>alert(1)</script>", "[x](javascript:alert(1))", "a`b"])
def test_robot_names_are_text_in_the_report(name):
    shown = report._plain(name) + report._name(name)
    assert "<script" not in shown and "`b" not in shown
    assert not re.search(r"(?<!\\)\]\(|(?<!\\)\|", shown), shown   # no link, no cell break unescaped
    assert report._name("RP_foot") == "`RP_foot`"   # a plain name is shown as before


def test_complex_targets_are_refused():
    sim = TrialConfig.of().simulator()
    targets = np.zeros((1, 18), complex) + 1e-3j
    with pytest.raises(ValueError, match="real numbers"):
        sim.step(targets)
    with pytest.raises(ValueError, match="real numbers"):
        sim.step(torch.zeros(1, 18, dtype=torch.complex128))
