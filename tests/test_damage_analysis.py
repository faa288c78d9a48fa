"""What a damage study's tables say (benchmarks.analysis.damage): its measures compared across
arms with the right alternative and Holm over the whole grid, a trial that never recovered ranked
after every one that did, the drop-and-recovery curves from the logs, and the findings' sentences
per setting (a grid of robots or damages) and per damaged setting."""
import numpy as np
import pytest
import scipy.stats

from benchmarks.analysis.tables import stats_rows
from benchmarks.analysis import damage, findings, plots
from dynamics import FRAME
from evolution.trial.protocols import get_protocol
from evolution.trial.recovery import WINDOW

FRAMES = get_protocol("reference").evaluation_frames
POPULATION, GENERATION = 6, 10        # lost:LM@gen=10 strikes in evaluation 6 + 2 x 10 = 26
EVALUATIONS = POPULATION + 2 * 40     # 86 per trial: 60 after the damage


def row(arm, trial, final_best, damage_text="", **figures):
    label = f"damage={damage_text.replace(':', '_').replace('@', '_').replace('=', '_') or 'none'}"
    base = {"setting": label, "arm": arm, "trial": trial, "final_best": final_best, "protocol": "reference",
            "population": POPULATION, "evaluations": EVALUATIONS, "damage": damage_text}
    return base | {k: figures.get(k, "") for k in damage.DAMAGE_COLUMNS[1:]}


LOST = f"lost:LM@gen={GENERATION}"


def table():
    """Three trials per arm and setting; scope recovers in 10, 12 and 15 evaluations, current
    once (in 30) and twice not at all."""
    rows = []
    for k, (recovered, reactivity) in enumerate(zip((10, 12, 15), (0.9, 0.8, 0.7))):
        rows.append(row("scope-6x9", k, 3.0 + k, LOST, level_before=2.0, first_after=1.6 - 0.1 * k, best_after=2.5 + k,
                        recovery_evaluations=recovered, reactivity=reactivity))
    for k, (recovered, reactivity) in enumerate(zip((30, "", ""), (0.5, 0.4, 0.6))):
        rows.append(row("current", k, 2.0 + k, LOST, level_before=2.0, first_after=1.0, best_after=1.5 + k,
                        recovery_evaluations=recovered, reactivity=reactivity))
    rows += [row(arm, k, 3.5 + k) for arm in ("scope-6x9", "current") for k in range(3)]
    return rows


def test_the_damage_strikes_where_its_generation_says():
    assert damage.strike(row("scope-6x9", 0, 1.0, LOST)) == POPULATION + 2 * GENERATION
    at_time = row("scope-6x9", 0, 1.0, f"weak:RA:0.3@t={FRAMES * FRAME * 3.5:.6f}")
    assert damage.strike(at_time) == 3   # in the fourth evaluation, which it falls within


def test_each_measure_is_compared_with_its_alternative_and_a_censored_recovery_ranks_last():
    rows = damage.damage_stats(table(), seed=0)
    by = {r["measure"]: r for r in rows}
    assert sorted(by) == sorted(damage.MEASURES) and all(r["setting"] == "damage=lost_LM_gen_10" for r in rows)
    assert {m: r["alternative"] for m, r in by.items()} == damage.MEASURES
    left = EVALUATIONS - (POPULATION + 2 * GENERATION)   # 60 evaluations after the damage
    censored = [30.0, left + 1.0, left + 1.0]
    assert by["recovery_evaluations"]["median_baseline"] == left + 1.0
    u, p = scipy.stats.mannwhitneyu([10.0, 12.0, 15.0], censored, alternative="less")
    assert by["recovery_evaluations"]["U"] == u and by["recovery_evaluations"]["p"] == pytest.approx(p, rel=1e-12)
    assert by["retained"]["median_arm"] == pytest.approx(1.5 / 2.0) and by["retained"]["median_baseline"] == 0.5
    assert by["reactivity"]["median_arm"] == 0.8 and by["best_after"]["median_baseline"] == 2.5


def test_holm_runs_over_the_whole_grid_with_the_damage_measures():
    rows = stats_rows(table(), seed=0)
    assert sum(bool(r.get("measure")) for r in rows) == 4 and len(rows) == 6   # + final best in each setting
    tested = [r for r in rows if not r["note"]]
    assert len(tested) == 6   # one family: Holm's step-down over all six p-values
    ours, p = np.array([r["p_holm"] for r in tested]), np.array([r["p"] for r in tested])
    order = np.argsort(p)
    expected = np.minimum(1, np.maximum.accumulate((len(p) - np.arange(len(p))) * p[order]))
    assert np.allclose(ours[order], expected, rtol=1e-12)


def test_the_curves_are_the_median_of_each_trials_rolling_median(tmp_path):
    rng = np.random.default_rng(0)
    rows = table()
    for r in rows:
        r["dir"] = f"trials/{r['setting']}/{r['arm']}/trial-{r['trial']}"
        distances = [float(d) for d in rng.uniform(0, 3, EVALUATIONS)]
        r["_distances"] = distances
        folder = tmp_path / r["dir"]
        folder.mkdir(parents=True)
        generations = [0] * POPULATION + [1 + i // 2 for i in range(EVALUATIONS - POPULATION)]
        lines = ["Generation,Individual,DistanceDifference,StabilityRatio,Fitness"]
        lines += [f"{g},{i},{d!r},0.5,{d!r}" for i, (g, d) in enumerate(zip(generations, distances))]
        (folder / "log.csv").write_text("\n".join(lines) + "\n")
    panels = damage.recovery_panels(tmp_path, rows)
    (title, (lines, strike)), = panels.items()
    assert title == f"{LOST} (n = 3 per arm)" and strike == POPULATION + 2 * GENERATION
    for arm in ("scope-6x9", "current"):
        for kind, label in (("damaged", "damage=lost_LM_gen_10"), ("intact", "damage=none")):
            runs = [r["_distances"] for r in rows if r["arm"] == arm and r["setting"] == label]
            rolling = [[np.median(run[i - WINDOW + 1:i + 1]) for i in range(WINDOW - 1, EVALUATIONS)] for run in runs]
            assert np.allclose(lines[arm, kind], np.median(rolling, axis=0), rtol=0, atol=1e-15)
    path = tmp_path / "damage.png"
    assert damage.recovery_figure(tmp_path, rows, path)
    import matplotlib.image
    assert matplotlib.image.imread(path).shape[:2][::-1] == plots.pixel_size("recovery", 1)
    assert not damage.recovery_figure(tmp_path, [r for r in rows if not r["damage"]], path) and not path.exists()


def test_the_findings_give_a_sentence_per_setting_and_per_damage():
    rows = [{k: str(v) for k, v in r.items()} for r in stats_rows(table(), seed=0)]
    text = " ".join(findings.headline(rows, 40))
    assert text.startswith("After 40 generations: With damage lost_LM_gen_10, `scope-6x9` reaches a median best "
                           "distance of 4.00 m")
    assert "With damage none, `scope-6x9` reaches a median best distance of 4.50 m" in text
    assert "`scope-6x9` keeps a median 0.75 of its level right after the damage (`current` 0.5)" in text
    assert "takes a median 12 evaluations to return to 80% of it" in text and "(`current` 61)" in text
    assert "walks 0.8 times as far on the damaged robot as on the intact one (`current` 0.5)" in text
    # three trials per arm: a one-sided rank test cannot go below p = 0.05, so nothing is significant
    assert text.endswith("no difference from a baseline is significant after Holm.")
    robots = [dict(r, setting=r["setting"].replace("damage=none", "robot=solo12").replace(
        "damage=lost_LM_gen_10", "robot=go1"), measure="") for r in rows if not r.get("measure")]
    text = " ".join(findings.headline(robots, 40))
    assert "With robot solo12, `scope-6x9` reaches" in text and "With robot go1, `scope-6x9` reaches" in text
    assert "sensor noise" not in text and "damage" not in text


def test_a_damaged_studys_replay_pages_mark_the_damaged_leg_and_short_trials_draw_no_curve(tmp_path):
    """The report's replay pages mark the links below the damage as evolution.replay's do; trials
    too short for the rolling window give no damage.png and no error."""
    import subprocess
    import sys
    from pathlib import Path

    from benchmarks.analysis import figure_data
    from evolution.trial.config import TrialConfig
    from evolution.replay.walk import damaged_joints
    from evolution.replay.viewer import replay_html

    study = tmp_path / "study.toml"
    study.write_text('arms = ["scope-6x9", "current"]\ntrials = 1\n[settings]\ngenerations = 3\npopulation = 6\n'
                     'tournament = 3\ndamage = "lost:LM@gen=1"\n')
    run = subprocess.run([sys.executable, "-m", "benchmarks.ablate", "--config", str(study), "--out",
                          str(tmp_path / "run"), "--workers", "1"], capture_output=True, text=True, timeout=600,
                         cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr
    config = TrialConfig.of(damage="lost:LM@gen=1")   # the Mantis
    robot = config.load_robot()
    replays = figure_data.read(tmp_path / "run").replays
    assert sorted(r["meta"]["arm"] for r in replays) == ["current", "scope-6x9"]
    for replay in replays:
        title = f"{replay['meta']['arm']} trial {replay['meta']['trial']}"
        page = (tmp_path / "run" / f"replay-{replay['meta']['arm']}.html").read_text()
        assert page == replay_html(robot, replay, title, damaged_joints(config, robot)) != \
            replay_html(robot, replay, title)
    assert not (tmp_path / "run" / "damage.png").exists()


def test_a_count_of_evaluations_is_written_whole():
    """A median of 2,001 evaluations reads as 2001, not the 2e+03 three significant digits give."""
    rows = [{k: str(v) for k, v in r.items()} for r in stats_rows(table(), seed=0)]
    for r in rows:
        if r.get("measure") == "recovery_evaluations":
            r["median_arm"], r["median_baseline"] = "2001.0", "1534.5"
    text = " ".join(findings.headline(rows, 40))
    assert "takes a median 2001 evaluations to return to 80% of it" in text and "(`current` 1534)" in text


def test_the_reports_damage_table_gives_each_cells_medians():
    """A row per damaged cell: its trials, how many recovered, and the medians over them (the
    evaluations to recover whole: 1160, not 1.16e+03)."""
    rows = [dict(r, recovery_evaluations=r["recovery_evaluations"] and r["recovery_evaluations"] + 1150)
            if r["arm"] == "scope-6x9" else r for r in table()]
    section = damage.damage_section(rows)
    assert section[0] == "## Damage"
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in "\n".join(section).splitlines()
             if line.startswith("| ")]
    header, rows = cells[0], {row[1]: row for row in cells[1:]}
    assert sorted(rows) == ["`current`", "`scope-6x9`"]
    scope, current = rows["`scope-6x9`"], rows["`current`"]
    assert scope[3:5] == ["3", "3"] and current[3:5] == ["3", "1"]   # trials, recovered
    column = header.index("evaluations to recover")
    assert scope[column] == "1162" and current[column] == "30"
    assert scope[header.index("reactivity")] == "0.8" and scope[header.index("first after (m)")] == "1.5"
