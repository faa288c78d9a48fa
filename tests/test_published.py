"""The published studies (docs/results/medium, optimizers, long, robots and damage): their
files are the presets, their statistics follow from their results, their records are their
trials, and the README's headlines are what benchmarks.analysis.findings says of them."""

import csv
import re
import shutil
from pathlib import Path

import pytest

from benchmarks import ablate

from benchmarks.analysis import findings
from benchmarks.analysis.tables import csv_text, stats_columns, stats_rows
from benchmarks.harness.checking import check_published
from benchmarks.harness.paths import PUBLISHED, REPOSITORY, in_repository, portable_path
from benchmarks.harness import records
from benchmarks.harness.study import StudyError, load_study

MEDIUM = PUBLISHED / "medium"
OPTIMIZERS = PUBLISHED / "optimizers"
README = Path(__file__).resolve().parent.parent / "README.md"


def _rows(path: Path) -> list:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_medium_check_validates_the_published_study(capsys):
    assert ablate.main(["--preset", "medium", "--check"]) == 0
    assert "the published study" in capsys.readouterr().out


def test_a_study_published_from_a_worktree_checks_from_this_checkout(capsys):
    """The damage study, published in parts from a worktree that ran it: its study.toml names
    this checkout's robot, so --check finds the file and restores its records."""
    listed = [trial for part in records.parts(PUBLISHED / "damage") for trial in part["trials"]]
    assert ablate.main(["--preset", "damage", "--check"]) == 0
    assert listed and f"restores {len(listed)} finished trial(s)" in capsys.readouterr().out
    assert 'robot = "../../../urdf/mantis.urdf"' in (PUBLISHED / "damage" / "study.toml").read_text()


@pytest.mark.parametrize("report", sorted(PUBLISHED.glob("*/report.md")), ids=lambda p: p.parent.name)
def test_every_image_a_published_report_shows_is_published_beside_it(report):
    shown = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report.read_text())
    assert shown and [name for name in shown if not (report.parent / name).is_file()] == []

def test_a_robot_of_another_checkout_is_published_as_this_checkouts_file(tmp_path):
    worktree = tmp_path / "worktree"
    (worktree / "urdf").mkdir(parents=True)
    robot = worktree / "urdf" / "mantis.urdf"
    shutil.copy(REPOSITORY / "urdf" / "mantis.urdf", robot)
    assert in_repository(robot) == REPOSITORY / "urdf" / "mantis.urdf"
    assert portable_path(robot) == "urdf/mantis.urdf"
    robot.write_bytes(robot.read_bytes() + b"<!-- edited -->\n")   # another robot: not this checkout's
    assert in_repository(robot) == robot.resolve() and portable_path(robot) == "mantis.urdf"


def test_a_published_study_that_differs_is_refused(tmp_path):
    copy = tmp_path / "medium"
    shutil.copytree(MEDIUM, copy)
    text = (copy / "study.toml").read_text()
    (copy / "study.toml").write_text(re.sub(r"(?m)^trials = \d+", "trials = 7", text))
    with pytest.raises(StudyError, match="not the published study, which differs from preset 'medium' as asked in trials"):
        check_published(load_study("medium"), copy)


def test_a_partial_rerun_is_the_published_study_and_a_whole_one_must_match_it(tmp_path):
    # one value of the published grid axis sensor_noise and fewer trials: a partial rerun's study
    part = load_study("medium", overrides={"trials": (2, "--trials"), "settings.sensor_noise": (0.035, "--sensor-noise")})
    check_published(part, MEDIUM, subset=True)
    with pytest.raises(StudyError, match=r"differs from preset 'medium' as asked in trials, settings\.sensor_noise$"):
        check_published(part, MEDIUM)
    other = load_study("medium", overrides={"settings.sensor_noise": (0.02, "--sensor-noise")})
    with pytest.raises(StudyError, match=r"in settings\.sensor_noise$"):
        check_published(other, MEDIUM, subset=True)
    # the robot by content: a copy elsewhere is the published robot, an edited copy is not
    robot = tmp_path / "mantis.urdf"
    shutil.copy(part.settings["robot"], robot)
    check_published(load_study("medium", overrides={"settings.robot": (str(robot), "--robot")}), MEDIUM)
    robot.write_bytes(robot.read_bytes() + b"\n<!-- edited -->\n")
    edited = load_study("medium", overrides={"settings.robot": (str(robot), "--robot")})
    with pytest.raises(StudyError, match=r"in settings\.robot \(its URDF's sha256 is not the one manifest.json records\)$"):
        check_published(edited, MEDIUM)


def _assert_stats_and_readme_block(published: Path, study, block: str):
    """stats.csv is regenerated from results.csv byte for byte, and the README's block between
    `<!-- {block}: start -->` and `<!-- {block}: end -->` is its findings' headline, which its
    report states too."""
    rows = _rows(published / "results.csv")
    assert csv_text(stats_columns(study), stats_rows(rows, study.seed)) == (published / "stats.csv").read_text()
    text = re.search(rf"<!-- {block}: start -->\n(.*?)\n<!-- {block}: end -->", README.read_text(), re.S)
    assert text, f"README.md has no {block} block"
    stats = _rows(published / "stats.csv")
    headline = " ".join(findings.headline(stats, study.settings["generations"]))
    assert " ".join(text[1].split()) == " ".join(headline.split())
    assert headline in (published / "report.md").read_text()


def test_the_medium_study_is_whole_and_the_readme_headline_is_its_stats():
    """Every trial of the medium preset is in results.csv, stats.csv is regenerated from it, and
    the README's headline is its findings' headline."""
    study = load_study("medium")
    assert len(_rows(MEDIUM / "results.csv")) == len(study.tasks(Path("x")))
    _assert_stats_and_readme_block(MEDIUM, study, "headline")


def test_the_optimizers_study_is_whole_and_its_readme_block_is_its_stats():
    """All 180 trials of the optimizers preset are published (records and results.csv), stats.csv
    is regenerated from results.csv, and the README's optimizers block is its findings' headline."""
    study = load_study("optimizers")
    assert len(_rows(OPTIMIZERS / "results.csv")) == len(study.tasks(Path("x"))) == 180
    assert len(list((OPTIMIZERS / "trials").glob("optimizer=*/*/trial-*"))) == 180
    _assert_stats_and_readme_block(OPTIMIZERS, study, "optimizers headline")


@pytest.mark.parametrize("name, trials, replayed", [
    ("long", 90, ("trials/scope-6x9/trial-0", "trials/first54/trial-29", "trials/current/trial-17")),
    ("robots", 240, ("trials/robot=mantis/scope/trial-0", "trials/robot=a1/current/trial-19")),
    ("damage", 180, ("trials/damage=lost_LM_gen_1000/scope-6x9/trial-0",
                     "trials/damage=weak_RA_0.3_gen_1000/current/trial-19")),
])
def test_a_study_in_records_is_whole_its_records_are_its_trials_and_its_readme_block_is_its_stats(
        name, trials, replayed, capsys):
    """Every trial of the preset is published: every record is a trial that parts.json lists once
    and passes the checks a resume makes of a finished trial (configuration, robot sha256, physics
    record, log rows against result.json and the best genome), a few also replayed from their logs;
    results.csv has a row for each, stats.csv is regenerated from it, and the README's block is
    its headline."""
    published = PUBLISHED / name
    assert ablate.main(["--preset", name, "--check"]) == 0
    assert "the published study" in capsys.readouterr().out
    study = load_study(name)
    tasks = {str(t.out.relative_to("run")): t for t in study.tasks(Path("run"))}
    listed = [trial for part in records.parts(published) for trial in part["trials"]]
    on_disk = [str(p.relative_to(published).parent) for p in (published / records.TRIALS).rglob("trial-*/result.json")]
    assert len(listed) == len(set(listed)) and sorted(listed) == sorted(on_disk) == sorted(tasks)
    records.check_all([published / trial for trial in listed], [tasks[trial].config for trial in listed], replay=False)
    for trial in replayed:
        records.check(published / trial, tasks[trial].config)   # and the log replays into it
    assert len(_rows(published / "results.csv")) == len(tasks) == trials
    _assert_stats_and_readme_block(published, study, f"{name} headline")


def _row(setting, arm, baseline, diff, p_holm, alternative="greater"):
    return {"setting": setting, "arm": arm, "baseline": baseline, "alternative": alternative,
            "n_arm": 30, "n_baseline": 30, "median_arm": 10 + diff, "median_baseline": 10.0,
            "median_diff": diff, "ci_low": diff - 1, "ci_high": diff + 1, "cliffs_delta": 0.3,
            "p": p_holm / 3, "p_holm": p_holm, "note": ""}


@pytest.mark.parametrize("holm, verdict", [
    ((0.001, 0.01, 0.02), "beats all 3 baselines"),
    ((0.001, 0.3, 0.02), "beats `first54`, `current` but not `sum`, so the answer depends on the baseline"),
    ((0.2, 0.3, 0.5), "beats none of the baselines"),
])
def test_the_headline_says_which_baselines_scope_beats(holm, verdict):
    rows = [_row("", "scope-6x9", b, 1.0, p) for b, p in zip(("first54", "sum", "current"), holm)]
    text = " ".join(findings.headline(rows, 200))
    assert verdict in text and "fter 200 generations `scope-6x9` reaches a median best distance of 11.00 m" in text


def test_the_noise_sentence_compares_sparse_with_dense_arms():
    rows = []
    for setting, diff, p in (("sensor_noise=0.0", -0.5, 0.9), ("sensor_noise=0.035", 2.0, 0.01)):
        rows += [_row(setting, "scope-6x9", "first54", 1.0, 0.04),
                 _row(setting, "scope-6x9-p90", "scope-6x9", diff, p, "two-sided")]
    text = " ".join(findings.headline(rows, 200))
    assert "With sensor noise 0.035, sparsifying against `scope-6x9` gives `scope-6x9-p90` +2.00 m" in text
    assert "(without noise -0.50 m)" in text and "sparsification helps significantly" in text
    assert [r["arm"] for r in findings.significant(rows)] == ["scope-6x9", "scope-6x9", "scope-6x9-p90"]


@pytest.mark.parametrize("name", sorted(p.parent.name for p in PUBLISHED.glob("*/parts.json")))
def test_the_readme_gives_a_study_in_records_its_headline_once_whole_and_its_count_until_then(name):
    """A study published as records has, once every trial of its preset is in, its headline block
    in the README (the whole-study tests hold it to its stats) and no line in the parts block;
    until then, a line there that gives its records' count (parts.json) and its preset's trials."""
    text = README.read_text()
    listed = [trial for part in records.parts(PUBLISHED / name) for trial in part["trials"]]
    total = len(load_study(name).tasks(Path("x")))
    assert listed and len(listed) == len(set(listed)) <= total
    block = re.search(r"<!-- parts: start -->\n(.*?)\n<!-- parts: end -->", text, re.S)
    lines = [" ".join(item.split()) for item in block[1].split("\n- ")] if block else []
    line = next((item for item in lines if item.lstrip("- ").startswith(f"`{name}`")), None)
    if len(listed) == total:
        assert f"<!-- {name} headline: start -->" in text and line is None
    else:
        assert line, f"README.md's parts block has no line for `{name}`"
        counts = re.search(r"(\d+) of (\d+) trials published", line)
        assert counts and counts.groups() == (str(len(listed)), str(total)), line
