"""A study in parts: part 1 runs some trials and publishes them as records, part 2 starts from
an empty directory, restores them, runs the rest, and ends with the tables of the study run in
one go; a damaged or foreign record is caught as a resume catches a damaged trial."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks import ablate
from benchmarks.harness import publish, records
from dynamics import MANTIS_URDF
from test_ablate import read_table, without_timing

STUDY = """\
trials = 2
arms = ["scope-6x9", "first54"]
[settings]
generations = 2
population = 4
tournament = 2
"""


def _table(path: Path) -> list:
    """results.csv or stats.csv without the columns that time a run."""
    return without_timing(read_table(path))


def _run(tmp_path: Path, out: str, *extra: str) -> int:
    return ablate.main(["--config", str(tmp_path / "study.toml"), "--out", str(tmp_path / out),
                        "--workers", "1", "--no-report", *extra])


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("parts")
    (tmp / "study.toml").write_text(STUDY)
    assert _run(tmp, "whole") == 0
    assert _run(tmp, "part1", "--trials", "1") == 0                      # a part that ran trial 0 only
    assert publish.main([str(tmp / "part1"), "--to", str(tmp / "published"), "--records"]) == 0
    return tmp


def test_a_study_in_two_parts_ends_with_the_tables_of_one_run(parts, capsys):
    assert _run(parts, "part2", "--records", str(parts / "published")) == 0   # a fresh directory
    assert "restored 2 finished trial(s)" in capsys.readouterr().out
    for table in ("results.csv", "stats.csv"):
        assert _table(parts / "part2" / table) == _table(parts / "whole" / table)
    for arm in ("scope-6x9", "first54"):   # the restored trials' files are the published ones
        for name in ("log.csv", "best.npz"):
            assert (parts / "part2/trials" / arm / "trial-0" / name).read_bytes() == \
                   (parts / "part1/trials" / arm / "trial-0" / name).read_bytes()
        # result.json as recorded: the same but for the robot's path (records.PORTABLE)
        assert (parts / "part2/trials" / arm / "trial-0/result.json").read_bytes() == \
               (parts / "published/trials" / arm / "trial-0/result.json").read_bytes()
    logged = [p["trials"] for p in records.parts(parts / "published")]
    assert logged == [["trials/first54/trial-0", "trials/scope-6x9/trial-0"]]
    # part 2 publishes into the same folder: only its new trials form the second part
    assert publish.main([str(parts / "part2"), "--to", str(parts / "published"), "--records"]) == 0
    logged = [p["trials"] for p in records.parts(parts / "published")]
    assert logged[1] == ["trials/first54/trial-1", "trials/scope-6x9/trial-1"]
    assert all(p["machine"]["cpu"] for p in records.parts(parts / "published"))


@pytest.mark.slow
def test_a_damaged_record_is_run_again_and_the_tables_still_agree(parts, tmp_path, capsys):
    damaged = tmp_path / "published"
    damaged.mkdir()
    for f in (parts / "published").rglob("*"):
        if f.is_file():
            (damaged / f.relative_to(parts / "published")).parent.mkdir(parents=True, exist_ok=True)
            (damaged / f.relative_to(parts / "published")).write_bytes(f.read_bytes())
    result = damaged / "trials/first54/trial-0/result.json"
    data = json.loads(result.read_text())
    data["final_best"] += 1.0    # a record whose result its log does not give
    result.write_text(json.dumps(data))
    (tmp_path / "study.toml").write_text(STUDY)
    assert _run(tmp_path, "again", "--records", str(damaged)) == 0
    assert "damaged finished trial" in capsys.readouterr().err
    assert _table(tmp_path / "again" / "results.csv") == _table(parts / "whole" / "results.csv")


def test_records_of_another_study_are_refused_in_one_line(parts, tmp_path, capsys):
    (tmp_path / "study.toml").write_text(STUDY.replace("generations = 2", "generations = 3"))
    assert _run(tmp_path, "other", "--records", str(parts / "published")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "settings.generations" in err and "Traceback" not in err


# Part 1's --out continued as it is (every trial finished), or with one more trial to run (a
# trial's worth of physics, about 7 CPU seconds: slow).
@pytest.mark.parametrize("ask, ran, skipped, rows", [
    pytest.param(("--trials", "1"), 0, 2, lambda r: r["trial"] == "0", id="finished"),
    pytest.param(("--arms", "first54"), 1, 1, lambda r: r["arm"] == "first54", marks=pytest.mark.slow,
                 id="one-more-trial")])
def test_a_moved_checkout_continues_its_out_and_refuses_an_edited_robot(parts, tmp_path, monkeypatch, capsys,
                                                                         ask, ran, skipped, rows):
    """An --out written from one checkout (part 1's) continues from another, whose study file
    names a copy of the robot beside it, run from another directory: the finished trials are
    kept, not rerun, and the study gives the whole run's rows. An edited robot is refused in one
    line."""
    out = tmp_path / "out"
    shutil.copytree(parts / "part1", out)
    kept = out / "trials/first54/trial-0/result.json"
    before = kept.read_bytes(), kept.stat().st_mtime_ns
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.copy(MANTIS_URDF, moved / "mantis.urdf")
    (moved / "study.toml").write_text(STUDY + 'robot = "mantis.urdf"\n')   # beside the study file
    monkeypatch.chdir(tmp_path)
    assert _run(moved, str(out), *ask) == 0
    assert (kept.read_bytes(), kept.stat().st_mtime_ns) == before
    last = json.loads((out / "manifest.json").read_text())["invocations"][-1]
    assert (last["ran"], last["skipped"]) == (ran, skipped)
    assert _table(out / "results.csv") == [r for r in _table(parts / "whole" / "results.csv") if rows(r)]
    capsys.readouterr()
    (moved / "mantis.urdf").write_bytes((moved / "mantis.urdf").read_bytes() + b"\n<!-- edited -->\n")
    assert _run(moved, str(out), *ask) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a study with other settings.robot" in err and "Traceback" not in err


def test_publishing_a_damaged_trial_as_a_record_is_refused(parts, tmp_path, capsys):
    run = tmp_path / "run"
    for f in (parts / "part1").rglob("*"):
        if f.is_file() and "corrupt-" not in str(f):
            (run / f.relative_to(parts / "part1")).parent.mkdir(parents=True, exist_ok=True)
            (run / f.relative_to(parts / "part1")).write_bytes(f.read_bytes())
    log = run / "trials/scope-6x9/trial-0/log.csv"
    log.write_text("".join(log.read_text().splitlines(keepends=True)[:-1]))   # a row lost
    assert publish.main([str(run), "--to", str(tmp_path / "pub"), "--records"]) == 2
    err = capsys.readouterr().err
    assert "trials/scope-6x9/trial-0" in err and "Traceback" not in err


def test_a_study_stopped_part_way_publishes_its_records_not_its_tables(parts, tmp_path):
    """The tables and report of a run stopped before its end are of some trials only: the part
    publishes the finished trials' records, study.toml and manifest.json, and no table."""
    run = tmp_path / "run"
    shutil.copytree(parts / "whole", run)
    (run / "trials/first54/trial-1/result.json").unlink()     # a trial that had not finished
    manifest = json.loads((run / "manifest.json").read_text())   # as if another commit and machine ran it
    machine = {"cpu": "Another CPU", "machine": "x86_64", "kernel_features": ["fma"]}
    (run / "manifest.json").write_text(json.dumps(manifest | {"git_commit": "f" * 40, "cpu": machine}))
    assert publish.main([str(run), "--to", str(tmp_path / "pub"), "--records"]) == 0
    published = tmp_path / "pub"
    part = records.parts(published)[0]
    assert part["commit"] == "f" * 40 and part["machine"] == machine and part["published_from"] != "f" * 40
    assert sorted(p["trials"] for p in records.parts(published))[0] == [
        "trials/first54/trial-0", "trials/scope-6x9/trial-0", "trials/scope-6x9/trial-1"]
    assert (published / "study.toml").is_file() and (published / "manifest.json").is_file()
    assert not any((published / name).exists() for name in ("results.csv", "stats.csv", "report.md"))
    for name in records.PORTABLE:   # no path of the machine that ran it
        saved = json.loads((published / "trials/scope-6x9/trial-0" / name).read_text())
        assert not Path(saved["config"]["robot"]).is_absolute(), saved["config"]["robot"]


def test_the_advantage_table_reads_the_authors_ratios_and_ours():
    """The long study's table of SCOPE over the baseline: the authors' ratios are those their
    mean curves give (1.16 at generation 200, 1.25 at 500 and 1,000, 1.21 at 2,000, 1.17 at
    5,000, read off their mean curves to two decimals), ours the ratio of our arms' mean curves."""
    from benchmarks.analysis.curves import advantage
    from benchmarks.analysis import authors

    webots = authors.mean_curves(authors.MEAN_CURVES)
    g = np.arange(5001, dtype=float)
    ours = {"scope-6x9": [2 + g / 1000, 2 + g / 500], "first54": [1 + g / 1000, 1 + g / 1000]}
    columns, rows = advantage(ours, "scope-6x9", ["first54", "current"], webots, 5000)
    assert columns == [200, 500, 1000, 2000, 3000, 5000]
    # (two decimals; 3,000 is not among those read)
    assert rows["authors"][:4] + rows["authors"][5:] == pytest.approx([1.16, 1.25, 1.25, 1.21, 1.17], abs=0.008)
    assert rows["scope-6x9/first54"] == pytest.approx([(4 + 3 * x / 1000) / (2 + 2 * x / 1000) for x in columns])
    assert "scope-6x9/current" not in rows        # an arm the study did not run
    assert advantage(ours, "scope-6x9", ["first54"], webots, 199) == ([], {})


def test_the_timing_of_a_study_in_parts_counts_only_the_trials_run_here():
    """A study finished from records times only the trials its own invocations ran; the others'
    CPU figures are their own parts' (the optimizers study's report once said its 180 trials took
    the 41 minutes that its last 60 did)."""
    from types import SimpleNamespace

    from benchmarks.analysis.report import _timing_section

    tasks = [SimpleNamespace(evaluations=2100)] * 6
    table = [{"seconds_per_evaluation": "0.07", "cpu_seconds_per_evaluation": "0.06"}] * 6
    part = {"trials": ["a", "b", "c", "d"], "commit": "46aca1e", "published": "2026-12-18",
            "machine": {"cpu": "AMD EPYC", "kernel_features": ["fma", "avx2"]}}
    info = {"started": 0.0, "load_average": (1.0, 1.0, 1.0), "execution_seconds": 120.0, "skipped": 4, "ran": 2,
            "where": "2 local worker(s)", "batch": 2, "parts": [part],
            "invocations": [{"ran": 2, "execution_seconds": 120.0, "where": "2 local worker(s), 2 cores"}]}
    text = "\n".join(_timing_section(table, tasks, {"backend": "native"}, info))
    assert "The 2 of the study's 6 trials that ran in this output directory" in text
    assert "study's 6 trials (12,600 evaluations) took" not in text
    assert "over 6 trials (each as its own run timed it" in text
    whole = "\n".join(_timing_section(table, tasks, {"backend": "native"},
                                      info | {"parts": [], "skipped": 0, "invocations": [
                                          {"ran": 6, "execution_seconds": 300.0, "where": "2 local worker(s)"}]}))
    assert "The study's 6 trials (12,600 evaluations) took 300 s wall" in whole and "trials run here" in whole
    stopped = "\n".join(_timing_section(table, tasks, {"backend": "native"},
                                        info | {"parts": [], "skipped": 0, "invocations": [
                                            {"ran": 1, "execution_seconds": 50.0, "where": "2 local worker(s)"},
                                            {"ran": 2, "execution_seconds": 70.0, "where": "2 local worker(s)"}]}))
    assert ("3 of the 6 trials that ran in this output directory (the others ran in invocations stopped before "
            "their end, which record no time) took 120 s wall") in stopped
    assert "study's 6 trials (12,600 evaluations) took" not in stopped


def test_an_invocation_counts_the_trials_it_finished_not_those_it_started(tmp_path):
    """A study whose trial fails records, in manifest.json's invocations, the trials it finished
    (a stopped run once recorded all 180 trials of the study as run in it)."""
    import json

    from benchmarks import ablate

    study = tmp_path / "study.toml"
    study.write_text('arms = ["current"]\ntrials = 2\n[settings]\ngenerations = 1\npopulation = 4\ntournament = 2\n')
    out = tmp_path / "run"
    assert ablate.main(["--config", str(study), "--out", str(out), "--workers", "1", "--no-report"]) == 0
    broken = out / "trials" / "current" / "trial-1"
    (broken / "result.json").unlink()   # unfinished now, and its checkpoint unreadable: it fails
    (broken / "checkpoint.pt").write_bytes(b"not a checkpoint")
    assert ablate.main(["--config", str(study), "--out", str(out), "--workers", "1", "--no-report"]) == 1
    last = json.loads((out / "manifest.json").read_text())["invocations"][-1]
    assert (last["ran"], last["skipped"]) == (0, 1)
