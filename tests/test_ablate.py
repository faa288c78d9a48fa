"""The study end to end: outputs, statistics, kill and resume (Ray: tests/test_ray_cluster.py)."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from benchmarks import ablate
from benchmarks.analysis import tables

from benchmarks.analysis import findings, plots, rliable_stats, stats
from benchmarks.analysis.animation import GIF_SIZE
from benchmarks.harness.publish import publish
from benchmarks.analysis.report import FIGURES
from benchmarks.harness.study import StudyError, load_study
from evolution.trial.logs import read_log

ROOT = Path(__file__).resolve().parents[1]
# 2 arms x 2 trials of 6 + 2 x 3 evaluations; a checkpoint every generation, so a kill
# mid-trial leaves something to resume from.
TINY = """\
trials = 2
arms = ["scope-6x9", "first54"]
[settings]
generations = 3
population = 6
checkpoint_every = 1
"""


def ablate_command(*args) -> list:
    return [sys.executable, "-m", "benchmarks.ablate", *map(str, args)]


def environment() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    return env


def run_ablate(*args, timeout=600) -> subprocess.CompletedProcess:
    done = subprocess.run(ablate_command(*args), cwd=ROOT, env=environment(), capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def read_table(path: Path) -> list:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def without_timing(rows: list) -> list:
    return [{k: v for k, v in r.items() if k not in tables.TIMING_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("tiny")
    (folder / "tiny.toml").write_text(TINY)
    return folder / "tiny.toml"


@pytest.fixture(scope="module")
def pool_run(tiny, tmp_path_factory) -> Path:
    """The tiny study, uninterrupted, on a local pool of 2 workers."""
    out = tmp_path_factory.mktemp("pool") / "out"
    run_ablate("--config", tiny, "--out", out, "--workers", 2, "--no-report")
    return out


def test_results_table_has_one_row_per_trial(pool_run, tiny):
    rows = read_table(pool_run / "results.csv")
    tasks = load_study(config=tiny).tasks(pool_run)
    assert [(r["arm"], int(r["trial"])) for r in rows] == [(t.config.arm, t.config.trial) for t in tasks]
    assert set(rows[0]) == set(tables.RESULT_COLUMNS)
    for r, t in zip(rows, tasks):
        assert int(r["evaluations"]) == t.evaluations == 12
        result = json.loads((t.out / "result.json").read_text())
        # the table's figure is the trial's, and that is the farthest evaluation its log holds
        log = read_log(t.out / "log.csv")
        assert float(r["final_best"]) == result["final_best"] == log["DistanceDifference"].max()
        assert r["dir"] == t.out.relative_to(pool_run).as_posix()


def test_stats_csv_equals_benchmarks_stats_on_the_results_table(pool_run):
    rows = read_table(pool_run / "results.csv")
    arms = {}
    for r in rows:
        arms.setdefault(r["arm"], []).append(float(r["final_best"]))
    expected = stats.compare(arms, ["first54"])
    written = read_table(pool_run / "stats.csv")
    assert len(written) == len(expected) == 1
    for got, want in zip(written, expected):
        assert (got["arm"], got["baseline"]) == (want["arm"], want["baseline"])
        for key in ("n_arm", "n_baseline", "median_arm", "median_baseline", "U", "p", "p_holm",
                    "cliffs_delta", "median_diff", "ci_low", "ci_high"):
            assert float(got[key]) == want[key], key


def test_holm_runs_across_every_setting():
    rows = [{"setting": s, "arm": a, "final_best": v}
            for s in ("noise=0", "noise=0.1")
            for a, values in (("scope-6x9", [3.0, 4.0, 5.0]), ("sum", [1.0, 2.0, 3.5]))
            for v in values]
    out = tables.stats_rows(rows)
    assert [r["setting"] for r in out] == ["noise=0", "noise=0.1"]
    np.testing.assert_array_equal([r["p_holm"] for r in out], stats.holm([r["p"] for r in out]))
    assert out[0]["p_holm"] == min(1.0, 2 * out[0]["p"])


def _state(out: Path) -> tuple:
    trials = [d for d in (out / "trials").glob("*/trial-*")]
    finished = [d for d in trials if (d / "result.json").exists()]
    resumable = [d for d in trials if (d / "checkpoint.pt").exists() and not (d / "result.json").exists()]
    return finished, resumable


def test_killed_study_resumes_to_the_same_results(pool_run, tiny, tmp_path):
    out = tmp_path / "out"
    # One trial per task: four tasks on two workers, so that some finish while others still run
    # (with one batch per arm the two arms finished together and the moment could be missed).
    args = ("--config", tiny, "--out", out, "--workers", 2, "--batch", 1, "--no-report")
    # Its own session, so that the kill takes the pool's workers with it.
    proc = subprocess.Popen(ablate_command(*args), cwd=ROOT, env=environment(), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            finished, resumable = _state(out) if (out / "trials").exists() else ([], [])
            if finished and resumable:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the study ended before it could be killed mid-way"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    finished, resumable = _state(out)
    assert finished and resumable and len(finished) < 4

    run_ablate(*args)
    assert without_timing(read_table(out / "results.csv")) == without_timing(read_table(pool_run / "results.csv"))
    for log in pool_run.glob("trials/*/trial-*/log.csv"):
        assert (out / log.relative_to(pool_run)).read_text() == log.read_text()
    assert not list(out.glob("trials/*/trial-*/checkpoint.pt"))


def test_an_interrupt_of_the_driver_alone_stops_its_workers(tmp_path):
    """SIGINT to the driver only (`kill -INT`, a scheduler, `timeout -s INT`), not to its
    workers as a terminal's Ctrl-C is: it says so in one line and exits at once, its workers
    with it, instead of waiting for their batches to end."""
    (tmp_path / "long.toml").write_text('trials = 2\narms = ["scope-6x9"]\n[settings]\ngenerations = 500\n'
                                        'population = 6\n')
    out = tmp_path / "out"
    proc = subprocess.Popen(ablate_command("--config", tmp_path / "long.toml", "--out", out, "--workers", 2),
                            cwd=ROOT, env=environment(), start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not any(
                log.read_text().count("\n") > 2 for log in out.glob("trials/*/trial-*/log.csv")):
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130 and "interrupted; rerun the same command" in err and "Traceback" not in err, err
        time.sleep(1)
        group = subprocess.run(["ps", "-o", "stat=,args=", "-g", str(proc.pid)], capture_output=True, text=True)
        alive = [line for line in group.stdout.splitlines() if not line.strip().startswith("Z")]
        assert not alive, alive      # no worker of its process group is left (zombies aside: reaped by init)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.mark.slow
def test_quick_preset_end_to_end(tmp_path):
    out = tmp_path / "quick"
    started = time.monotonic()
    done = run_ablate("--out", out, "--workers", 2)
    wall = time.monotonic() - started
    assert wall < 600, f"the quick preset took {wall:.0f} s"
    study = load_study("quick")
    tasks = study.tasks(out)

    for name in ("results.csv", "stats.csv", "report.md", "manifest.json", "study.toml", *FIGURES):
        assert (out / name).is_file(), name
    for task in tasks:
        for name in ("log.csv", "best.npz", "manifest.json", "result.json"):
            assert (task.out / name).is_file(), task.out / name
    assert len(read_table(out / "results.csv")) == len(tasks)
    scope = len(study.arms) - len(study.baselines)   # each against every baseline, and against the first
    assert len(read_table(out / "stats.csv")) == scope * len(study.baselines) + scope - 1
    assert sum("done " in line for line in done.stdout.splitlines()) == len(tasks)

    for name, size in (("curves.png", plots.pixel_size("curves", 2)), ("ratios.png", plots.pixel_size("ratios")), ("heatmap.png", plots.pixel_size("heatmap", 1)),
                       ("dct.png", plots.pixel_size("dct"))):
        with Image.open(out / name) as image:
            assert image.format == "PNG" and image.size == size, name
            assert np.asarray(image.convert("L")).std() > 5, f"{name} is blank"
    with Image.open(out / "walk.gif") as gif:
        assert gif.format == "GIF" and gif.size == GIF_SIZE and gif.n_frames > 10

    report = (out / "report.md").read_text()
    assert "smoke-scale study, too small for conclusions" in report.lower()
    assert "The published studies (docs/results/) have 20 to 30 trials per arm" in report
    redone = [json.loads(f.read_text())["refined_frames"] for f in out.glob("trials/**/result.json")]
    assert f"at most {max(redone)} (" in report and f"{sum(redone):,} in all the trials" in report
    # The robot as the study read it: legs, feet and where its stance came from.
    assert "mantis: 6 legs x 3 joints, 236.0 kg; feet `RP_foot`" in report and "stance: mid-range" in report
    for name in FIGURES:
        assert f"![{name}]({name})" in report and f"*{name}*" in report
    assert "Webots (authors), different simulator" in report or "Webots, a different simulator" in report
    for arm in study.arms:
        assert f"`{arm}`" in report
    assert "64 cores through Ray" in report and "one GPU, batched backend" in report
    # walk.gif is the replay table's farthest standing-start replay, its trial's best beside it
    replays = re.findall(r"^\| `([^`]+)` \| (\d+)[^|]* \| \[replay-[^|]*\| ([-\d.]+) \| ([-\d.]+) \|$", report, re.M)
    assert len(replays) == len(study.arms) and "standing start" in report
    arm, trial, walked, best = max(replays, key=lambda r: float(r[2]))
    assert re.search(rf"\*walk\.gif\*: .* {arm} trial {trial}, [\d.]+ s from a standing start, in which it walks "
                     rf"[\d.]+ m; its trial's best evaluation, {float(best):.2f} m", report)

    assert "## Findings" in report and " ".join(findings.headline(read_table(out / "stats.csv"), 6)) in report
    # where it ran and what a rerun gives: the machine from manifest.json, the project's statement
    from benchmarks.harness.machine import cpu_model
    from benchmarks.analysis.reproduce import STATEMENT
    assert f"This run's CPU: {cpu_model()}" in report and STATEMENT in report

    published = publish(out, tmp_path / "published")   # without trials or replay pages, portable
    assert sorted(p.name for p in published.iterdir()) == sorted(
        ["report.md", "results.csv", "stats.csv", "manifest.json", "study.toml", *rliable_stats.FILES,
         *(set(FIGURES) - {"walk.gif"})])
    assert "](replay-" not in (published / "report.md").read_text()
    assert "](walk.gif)" not in (published / "report.md").read_text()
    assert run_ablate("--config", published / "study.toml", "--check").returncode == 0
    assert (published / "stats.csv").read_bytes() == (out / "stats.csv").read_bytes()

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["seed"] == study.seed and manifest["study"] == study.to_dict()
    assert [i["ran"] for i in manifest["invocations"]] == [len(tasks)]
    for package in ("python", "numpy", "scipy", "torch", "pin"):
        assert manifest["versions"][package]


@pytest.mark.parametrize("shared", [True, False])
def test_the_curves_share_one_scale_only_for_one_body(monkeypatch, tmp_path, shared):
    """Settings of one robot are drawn on one scale; different robots (a Mantis walking 12 m,
    a quadruped 1.5 m) each on its own, so that the small one's curves are not flat."""
    limits = []
    monkeypatch.setattr("matplotlib.figure.Figure.savefig",
                        lambda fig, *args, **kwargs: limits.extend(ax.get_ylim() for ax in fig.axes))
    rng = np.random.default_rng(0)
    runs = lambda top: np.linspace(top / 10, top, 51) * rng.uniform(0.9, 1.1, (5, 1))
    plots.curves({"robot=mantis": {"scope": runs(12.0)}, "robot=go1": {"scope": runs(1.5)}}, None,
                 tmp_path / "curves.png", shared_scale=shared)
    (big_low, big_top), (small_low, small_top) = limits[:2]
    assert big_low == small_low == 0 and 12 <= big_top < 14
    assert small_top == big_top if shared else 1.5 <= small_top < 1.8


@pytest.mark.slow
def test_the_report_only_reads_files(pool_run, tiny, tmp_path, monkeypatch):
    """Drawn again from the same output directory, with replaying a genome made to fail and
    the data step skipped, the report comes out the same: it reads benchmarks.analysis.figure_data's
    files and replays nothing. Without those files it says so in one line."""
    from benchmarks.analysis import figure_data

    out = tmp_path / "out"
    shutil.copytree(pool_run, out)
    run_ablate("--config", tiny, "--out", out, "--workers", 1)
    invocation = lambda md: [line for line in md.splitlines() if not line.startswith("- This invocation")]
    first = invocation((out / "report.md").read_text())
    for name in ("report.md", *FIGURES):
        (out / name).unlink()

    def replay(*args, **kwargs):
        raise AssertionError("the report replayed a genome")

    monkeypatch.setattr("evolution.replay.walk.replay", replay)
    monkeypatch.setattr(figure_data, "compute", lambda *args: None)
    assert ablate.main(["--config", str(tiny), "--out", str(out), "--workers", "1"]) == 0
    assert invocation((out / "report.md").read_text()) == first
    assert all((out / name).is_file() for name in FIGURES)
    with pytest.raises(ValueError, match=r"data: the report's data files are missing"):
        figure_data.read(tmp_path)


def test_every_figure_the_report_shows_is_published_beside_it(pool_run, tmp_path):
    """An image the report links beyond the usual figures (a damaged study's damage.png) is
    published with it; a report that links one its study did not draw is refused, naming it."""
    out = tmp_path / "out"
    shutil.copytree(pool_run, out)
    assert ablate.main(["--out", str(out), "--report-only"]) == 0
    report = (out / "report.md").read_text() + "\n![damage.png](damage.png)\n"
    (out / "report.md").write_text(report)
    with pytest.raises(StudyError, match=r"missing damage\.png\)"):
        publish(out, tmp_path / "refused")
    shutil.copy(out / "curves.png", out / "damage.png")
    published = publish(out, tmp_path / "published")
    assert (published / "damage.png").read_bytes() == (out / "damage.png").read_bytes()
    assert "![damage.png](damage.png)" in (published / "report.md").read_text()


@pytest.mark.slow
def test_the_dct_figure_is_a_scope_trials_and_paths_are_the_repositorys(pool_run, tiny, tmp_path):
    """dct.png shows the history of the best SCOPE trial with its arm's kept block, and is not
    drawn for a study of baselines alone (they see no DCT); the report and the published
    manifest name the robot relative to the repository, never this machine's path."""
    from benchmarks.analysis import figure_data

    out = tmp_path / "out"
    shutil.copytree(pool_run, out)
    assert ablate.main(["--config", str(tiny), "--out", str(out), "--workers", "1"]) == 0
    dct = figure_data.read(out).dct
    assert dct["meta"]["arm"] == "scope-6x9" and dct["meta"]["keep"] == [6, 9]
    report = (out / "report.md").read_text()
    assert (out / "dct.png").is_file() and f"History of scope-6x9 trial {dct['meta']['trial']}" in report
    assert "| settings.robot | `urdf/mantis.urdf` |" in report and str(ROOT) not in report

    baselines = tmp_path / "baselines.toml"
    baselines.write_text(TINY.replace('arms = ["scope-6x9", "first54"]', 'arms = ["first54"]'))
    assert ablate.main(["--config", str(baselines), "--out", str(out), "--workers", "1"]) == 0
    report = (out / "report.md").read_text()
    assert figure_data.read(out).dct is None and not (out / "dct.png").exists() and "dct.png" not in report

    published = publish(out, tmp_path / "published")
    assert not (published / "dct.png").exists() and (published / "curves.png").is_file()
    manifest = json.loads((published / "manifest.json").read_text())
    assert manifest["study"]["settings"]["robot"] == "urdf/mantis.urdf" and manifest["command"][0] == "python"
    for path in published.iterdir():   # (study.toml names the robot relative to itself, by design)
        if path.suffix in (".md", ".json", ".csv"):
            assert str(ROOT) not in path.read_text(), path.name


def test_optimizer_is_a_study_axis_like_sensor_noise(capsys):
    """--optimizer: one name sets every trial's optimizer, a comma list is a grid axis (one
    setting per optimizer); an unknown one is refused in one line naming the flag."""
    def check(*flags):
        code = ablate.main(["--arms", "scope-6x9", "--trials", "1", "--check", *flags])
        return code, capsys.readouterr().out

    code, out = check("--optimizer", "ssga,cmaes,map-elites")
    assert code == 0 and 'optimizer = ["ssga", "cmaes", "map-elites"]' in out and "3 setting(s)" in out
    code, out = check("--optimizer", "cmaes")
    assert code == 0 and 'optimizer = "cmaes"' in out and "1 setting(s)" in out
    assert ablate.main(["--arms", "scope-6x9", "--check", "--optimizer", "ssga,cma"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "python -m benchmarks.ablate: error: --optimizer: trial config: optimizer='cma' must be one of "
        "ssga, cmaes, map-elites"]
