"""Hostile input of the third round: nothing read without limit, nothing written through a link,
no trial continued as another, no script run from a replay page, nothing published lost.

Each refusal is one line on stderr and a non-zero exit (test_bad_input.refused_clearly),
run in this process as test_bad_input runs its table.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import lzma
import os
import re
import shutil
import signal
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from benchmarks.harness import records
from dynamics import MANTIS_URDF, load_robot
from evolution.trial import logs
from evolution.trial.config import ConfigError, TrialConfig, robot_hash
from evolution.io.files import PUBLISHED, check_output_dir, check_output_file, remove_temporaries
from evolution.trial.run import TrialError, run_trial
from evolution.replay.viewer import replay_html
from test_bad_input import ARGS, SMALL, invoke, refused_clearly
from test_viewer import CHROMIUM, _chromium, _status

STUDY = """\
trials = 1
arms = ["first54"]
[settings]
generations = 1
population = 4
tournament = 2
checkpoint_every = 1
"""
UNFINISHED = dict(generations=3, **SMALL)   # 10 evaluations, stopped after 7: checkpoint at 6


class _Stop(Exception):
    pass


def _unfinished(d: Path, seed: int) -> Path:
    """A trial of `seed` killed after 7 of its 10 evaluations (its checkpoint counts 6)."""
    def stop(_):
        if len(logs.read_log(d / "log.csv")) == 7:
            raise _Stop

    with contextlib.suppress(_Stop):
        run_trial(TrialConfig.of(seed=seed, **UNFINISHED), d, progress=stop)
    assert (d / "checkpoint.pt").is_file() and not (d / "result.json").exists()
    return d


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Two unfinished trials (seeds 0 and 5), and a one-trial study with its records published."""
    root = tmp_path_factory.mktemp("hostile")
    study = root / "study.toml"
    study.write_text(STUDY)
    run = root / "run"
    assert invoke("ablate", ["--config", str(study), "--out", str(run), "--no-report"])[0] == 0
    assert invoke("publish", [str(run), "--records", "--to", str(root / "rec")])[0] == 0
    return {"seed0": _unfinished(root / "seed0", 0), "seed5": _unfinished(root / "seed5", 5), "study": study,
            "run": run, "records": root / "rec"}


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".lock"))
    return dst


def _refused(command: str, argv: list, says: str) -> str:
    code, _, stderr, crash = invoke(command, argv)
    assert crash is None, crash
    assert refused_clearly(code, stderr, crash), (code, stderr)
    assert says in stderr, stderr
    return stderr


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != ".lock"}


# --- 1. a record's log is unpacked to its format's bound, no further --------------------------
def _zeros_xz(size: int) -> bytes:
    packer, chunk = lzma.LZMACompressor(format=lzma.FORMAT_XZ, preset=1), bytes(1 << 20)
    return b"".join([*(packer.compress(chunk) for _ in range(size >> 20)), packer.flush()])


def test_a_decompression_bomb_among_the_records_is_refused_before_it_is_written(made, tmp_path):
    rec = _copy(made["records"], tmp_path / "rec")
    folder = rec / "trials" / "first54" / "trial-0"
    config = TrialConfig.of(arm="first54", generations=1, **{k: v for k, v in SMALL.items()})
    bomb = _zeros_xz(64 << 20)   # 64 MB of zeros in about 10 kB; the trial's log holds 6 rows
    assert len(bomb) < 100_000 and logs.log_bytes(config.evaluations) < 1000
    (folder / records.PACKED_LOG).write_bytes(bomb)
    with pytest.raises(TrialError, match="unpacks to more than"):
        records.restore(folder, tmp_path / "restored", config.evaluations)
    assert not (tmp_path / "restored").exists()
    with pytest.raises(TrialError, match="unpacks to more than"):
        records.check(folder, config)
    out = tmp_path / "out"
    _refused("ablate", ["--config", str(made["study"]), "--records", str(rec), "--out", str(out), "--no-report"],
             "unpacks to more than")
    assert not list(out.rglob("log.csv*"))


def test_the_bound_holds_every_published_log():
    """logs.log_bytes is the most a log of that many rows can hold: every published record fits."""
    packed = sorted(PUBLISHED.rglob(records.PACKED_LOG))
    assert len(packed) >= 100
    for path in packed:
        evaluations = json.loads((path.parent / "result.json").read_text())["evaluations"]
        log = lzma.decompress(path.read_bytes())
        assert len(log) <= logs.log_bytes(evaluations), path
        assert max(map(len, log.splitlines(keepends=True)[1:])) <= logs.ROW_BYTES, path


# --- 2. a robot file is a regular file of bounded size, for every reader ------------------------
def _fifo(tmp: Path) -> Path:
    os.mkfifo(tmp / "robot.urdf")   # opened for reading without O_NONBLOCK, it blocks until a writer comes
    return tmp / "robot.urdf"


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _within(seconds: int):
    """Stop a blocked open() or read() (the FIFO) with SIGALRM, as test_bad_input.table does."""
    def alarm(*_):
        raise _Hang(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


ROBOTS = {"/dev/zero": lambda tmp: Path("/dev/zero"), "a FIFO": _fifo, "a directory": lambda tmp: tmp}


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("command", ["trial", "ablate --robot", "ablate study file"])
def test_a_robot_that_is_no_regular_file_is_refused_before_it_is_read(command, robot, made, tmp_path):
    path = ROBOTS[robot](tmp_path)
    argv = {"trial": ["--generations", "1", *ARGS, "--robot", str(path), "--out", str(tmp_path / "o")],
            "ablate --robot": ["--config", str(made["study"]), "--robot", str(path), "--out", str(tmp_path / "o"),
                               "--check"]}.get(command)
    if argv is None:
        study = tmp_path / "s.toml"
        study.write_text(STUDY + f'robot = "{path}"\n')
        argv = ["--config", str(study), "--out", str(tmp_path / "o"), "--check"]
    with _within(60):
        _refused(command.split()[0], argv, "not a regular file")


@pytest.mark.parametrize("robot", ROBOTS)
def test_every_reader_of_a_robot_file_refuses_it(robot, tmp_path):
    from benchmarks.harness.cluster import installation
    from benchmarks.validation.fidelity import sha8

    path = ROBOTS[robot](tmp_path)
    with _within(60):
        with pytest.raises(ConfigError, match="not a regular file") as refused:
            TrialConfig.of(robot=str(path)).validate()
        assert refused.value.field == "robot"
        for read in (robot_hash, sha8, load_robot):
            with pytest.raises(ValueError, match="not a regular file"):
                read(path)
        assert installation([str(path)])[f"file {path}"] is None
        for option in ("joint_limits", "effort"):
            with pytest.raises(ValueError, match="not a regular file"):
                load_robot(MANTIS_URDF, **{option: str(path)})


# --- 3. the replay page: filled in one pass, its data unable to end its script ------------------
class _Page(HTMLParser):
    """The elements of a page as a browser's tokenizer sees them outside scripts' text."""

    def __init__(self, html: str):
        super().__init__(convert_charrefs=True)
        self.tags, self.scripts, self.title_div, self._in, self._div = [], [], [], None, False
        self.feed(html)

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self._in = tag
        self._div = dict(attrs).get("id") == "title"
        if tag == "script":
            self.scripts.append([dict(attrs), ""])

    def handle_endtag(self, tag):
        self._in, self._div = None, False

    def handle_data(self, data):
        if self._in == "script":
            self.scripts[-1][1] += data
        elif self._div:
            self.title_div.append(data)


HOSTILE_LINKS = ("RP_coxa<img src=x onerror=document.body.setAttribute('data-ran','yes')>", "RP_coxa<!--<script>",
                 "RP_coxa@DATA@</script>")
HOSTILE_TITLE = "@DATA@ <b>title</b> @PLAYER@"


def _hostile_page(name: str, tmp: Path) -> str:
    """The replay page of a short walk of the Mantis whose link RP_coxa is called `name`."""
    escaped = name.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")
    path = tmp / "robot.urdf"
    path.write_text(MANTIS_URDF.read_text().replace('"RP_coxa"', f'"{escaped}"'))
    robot = load_robot(path)
    assert name in [f.name for f in robot.model.frames]
    T = 3
    recording = {"times": np.arange(T) * 0.032, "base_pose": np.tile([0, 0, 1.0, 0, 0, 0, 1], (T, 1)),
                 "joint_positions": np.tile(robot.middle_configuration(), (T, 1))}
    return replay_html(robot, recording, HOSTILE_TITLE)


@pytest.mark.parametrize("name", HOSTILE_LINKS)
def test_hostile_link_names_stay_data(name, tmp_path):
    title = HOSTILE_TITLE
    page = _Page(_hostile_page(name, tmp_path))
    # The page's own elements, nothing from the robot or the title: four scripts (error catcher,
    # meshcat's bundle, the data, the player) and no <img>, <b> or second title.
    assert page.tags.count("script") == 4 and "img" not in page.tags and "b" not in page.tags
    assert "".join(page.title_div) == title
    data = next(text for attrs, text in page.scripts if attrs.get("id") == "replay-data")
    assert not set("<>&") & set(data)   # nothing in it can end or change its <script>
    parsed = json.loads(data)
    assert name in parsed["links"] and parsed["title"] == title


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium); "
                                             ".ci/run installs it")
@pytest.mark.parametrize("name", HOSTILE_LINKS)
def test_hostile_link_names_run_no_script_in_a_browser(name, tmp_path):
    page = tmp_path / "page.html"
    page.write_text(_hostile_page(name, tmp_path))
    done = _chromium(page.as_uri() + "#t=0", "--dump-dom")
    body = re.search(r"<body[^>]*>", done.stdout)
    assert body and "data-ran" not in body[0]   # the <img>'s onerror never ran
    status = _status(page.as_uri() + "#t=0")   # and the player ran to its end, with no error
    assert status["errors"] == [] and status["frame"] == 0 and status["frames"] == 3


def test_a_recording_is_checked_as_a_trial_config_is(made, tmp_path, mantis):
    """A recording is shown as it ran, not replayed: nothing else would look at its arm."""
    saved = dict(np.load(made["seed0"] / "best.npz", allow_pickle=False))
    stored = json.loads(str(saved["config"])) | {"arm": "@DATA@"}
    T = 3
    recording = {"times": np.arange(T) * 0.032, "base_pose": np.tile([0, 0, 1.0, 0, 0, 0, 1], (T, 1)),
                 "joint_positions": np.tile(mantis.middle_configuration(), (T, 1)), "distance": np.float64(0)}
    np.savez(tmp_path / "rec.npz", **(saved | recording | {"config": np.array(json.dumps(stored))}))
    _refused("replay", [str(tmp_path / "rec.npz"), "--html", str(tmp_path / "page.html")], "'@DATA@'")
    assert not (tmp_path / "page.html").exists()


# --- 4. no link inside the folders a command reads or writes ------------------------------------
def test_a_linked_results_table_is_not_published(made, tmp_path):
    run = _copy(made["run"], tmp_path / "run")
    private = tmp_path / "private.csv"
    private.write_text("secret\n")
    (run / "results.csv").unlink()
    (run / "results.csv").symlink_to(private)
    _refused("publish", [str(run), "--records", "--to", str(tmp_path / "pub")], "is a symbolic link")
    assert not (tmp_path / "pub").exists()


def test_records_are_not_written_through_a_linked_trials_folder(made, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    target = tmp_path / "pub"
    target.mkdir()
    (target / records.TRIALS).symlink_to(elsewhere)
    _refused("publish", [str(made["run"]), "--records", "--to", str(target)], "is a symbolic link")
    assert not list(elsewhere.iterdir())


def test_a_study_does_not_write_through_a_linked_arm_folder(made, tmp_path):
    elsewhere, out = tmp_path / "elsewhere", tmp_path / "out"
    elsewhere.mkdir()
    (out / "trials").mkdir(parents=True)
    (out / "trials" / "first54").symlink_to(elsewhere)
    for extra in ([], ["--check"]):
        _refused("ablate", ["--config", str(made["study"]), "--out", str(out), "--no-report", *extra],
                 "is a symbolic link")
    assert not list(elsewhere.iterdir())


def test_records_are_not_read_through_a_link(made, tmp_path):
    rec = _copy(made["records"], tmp_path / "rec")
    log = rec / "trials" / "first54" / "trial-0" / records.PACKED_LOG
    os.replace(log, tmp_path / "private.xz")
    log.symlink_to(tmp_path / "private.xz")
    out = tmp_path / "out"
    _refused("ablate", ["--config", str(made["study"]), "--records", str(rec), "--out", str(out), "--no-report"],
             "is a symbolic link")
    assert not list(out.rglob("log.csv*"))


def test_a_trial_does_not_write_through_a_linked_file(made, tmp_path):
    d = _copy(made["seed0"], tmp_path / "d")
    elsewhere = tmp_path / "elsewhere.csv"
    os.replace(d / "log.csv", elsewhere)
    (d / "log.csv").symlink_to(elsewhere)
    before = elsewhere.read_bytes()
    _refused("trial", ["--generations", "3", *ARGS, "--out", str(d), "--resume"], "is a symbolic link")
    assert elsewhere.read_bytes() == before


# --- 5. a checkpoint resumes only the trial it belongs to ---------------------------------------
def test_another_seeds_checkpoint_and_log_are_refused(made, tmp_path):
    d = _copy(made["seed0"], tmp_path / "d")
    for name in ("checkpoint.pt", "log.csv"):
        shutil.copy(made["seed5"] / name, d / name)
    _refused("trial", ["--generations", "3", *ARGS, "--seed", "0", "--out", str(d), "--resume"],
             "is the checkpoint of another trial: seed 5 (checkpoint) != 0 (this trial)")
    assert not (d / "result.json").exists()


def test_a_manifest_edited_to_another_seed_is_refused(made, tmp_path):
    d = _copy(made["seed5"], tmp_path / "d")
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["config"]["seed"] = 7
    (d / "manifest.json").write_text(json.dumps(manifest))
    _refused("trial", ["--generations", "3", *ARGS, "--seed", "7", "--out", str(d), "--resume"],
             "are not those of seed 7 trial 0")
    manifest["streams"] = list(TrialConfig.of(seed=7).streams())   # the manifest's streams edited too
    (d / "manifest.json").write_text(json.dumps(manifest))
    _refused("trial", ["--generations", "3", *ARGS, "--seed", "7", "--out", str(d), "--resume"],
             "seed 5 (checkpoint) != 7 (this trial)")
    assert not (d / "result.json").exists()


def test_the_trials_own_checkpoint_still_resumes(made, tmp_path):
    d = _copy(made["seed5"], tmp_path / "d")
    code, _, stderr, crash = invoke("trial", ["--generations", "3", *ARGS, "--seed", "5", "--out", str(d), "--resume"])
    assert crash is None and code in (0, None), stderr
    fresh = tmp_path / "fresh"
    run_trial(TrialConfig.of(seed=5, **UNFINISHED), fresh)
    assert (d / "log.csv").read_bytes() == (fresh / "log.csv").read_bytes()   # as if never stopped


# --- 8. nothing published or the user's is lost --------------------------------------------------
def test_an_out_inside_the_published_studies_is_refused(made, tmp_path):
    before = _digest(PUBLISHED)
    _refused("ablate", ["--preset", "medium", "--arms", "first54", "--trials", "1", "--out",
                        str(PUBLISHED / "medium"), "--check"], "holds the published studies")
    _refused("trial", ["--generations", "1", *ARGS, "--out", str(PUBLISHED / "medium" / "t"), "--check"],
             "holds the published studies")
    linked = tmp_path / "linked"   # a link to it is inside it too
    linked.symlink_to(PUBLISHED)
    for path in (PUBLISHED, PUBLISHED / "new", linked / "medium"):
        with pytest.raises(ValueError, match="holds the published studies"):
            check_output_dir(path)
    with pytest.raises(ValueError, match="holds the published studies"):
        check_output_file(PUBLISHED / "page.html")
    check_output_dir(PUBLISHED / "new", published=True)   # the publisher's way in
    assert _digest(PUBLISHED) == before


def test_only_the_projects_temporaries_are_removed(tmp_path):
    killed = ("import os, sys; from pathlib import Path; from evolution.io import files; "
              "os.replace = lambda *a: os._exit(9); files.write_bytes(Path(sys.argv[1]) / 'log.csv', b'x')")
    assert subprocess.run([sys.executable, "-c", killed, str(tmp_path)], timeout=120).returncode == 9
    left = sorted(p.name for p in tmp_path.iterdir())
    assert len(left) == 1 and left[0].startswith(".log.csv.")   # what a killed writer leaves
    mine = [".notes.tmp", ".draft.tmp", "notes.tmp", ".a.bcdefghi.tmp"]
    for name in mine:
        (tmp_path / name).write_text("the user's\n")
    assert [p.name for p in remove_temporaries(tmp_path)] == left
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(mine)
