"""rliable's statistics (benchmarks.analysis.rliable_stats) against their definitions (Agarwal et
al. 2021: IQM, probability of improvement, performance profiles), scipy's Mann-Whitney U and an
independent bootstrap; the published studies' rliable.csv and report sections follow from their
results.csv, beside their unchanged stats.csv."""

import csv
import io

import numpy as np
import pytest
from scipy import stats as scipy_stats

from benchmarks.harness.paths import PUBLISHED
from benchmarks.analysis import rliable_stats


def _table(arms: dict, setting: str = "") -> list:
    return [{"setting": setting, "arm": arm, "final_best": repr(float(v))} for arm, values in arms.items() for v in values]


def test_iqm_is_the_mean_of_the_middle_half():
    assert rliable_stats.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)   # mean of 3, 4, 5, 6
    x = np.random.default_rng(1).normal(size=40)
    middle = np.sort(x)[10:30]
    assert rliable_stats.iqm(x) == pytest.approx(middle.mean(), rel=1e-12)


def test_probability_of_improvement_is_the_mann_whitney_u_over_the_pairs():
    rng = np.random.default_rng(2)
    x, y = rng.integers(0, 6, 25).astype(float), rng.integers(1, 7, 30).astype(float)   # many ties
    u = scipy_stats.mannwhitneyu(x, y, alternative="greater").statistic
    assert rliable_stats.probability_of_improvement(x, y) == pytest.approx(u / (x.size * y.size), rel=1e-12)
    assert rliable_stats.probability_of_improvement(x, y) + rliable_stats.probability_of_improvement(y, x) == pytest.approx(1)


def test_rows_and_intervals_agree_with_an_independent_bootstrap():
    rng = np.random.default_rng(3)
    arms = {"scope-6x9": rng.normal(7, 1, 30), "first54": rng.normal(5, 1, 30)}
    rows = rliable_stats.rows(_table(arms, "s"), seed=0)
    assert [(r["statistic"], r["arm"], r["baseline"]) for r in rows] == [
        ("iqm", "scope-6x9", ""), ("iqm", "first54", ""), ("probability_of_improvement", "scope-6x9", "first54")]
    # a plain resampling of the trials with numpy's generator, 20,000 times
    other = np.random.default_rng(99)
    for row in rows[:2]:
        x = arms[row["arm"]]
        means = rliable_stats.iqm(x[other.integers(0, x.size, (20_000, x.size))], axis=-1)
        low, high = np.percentile(means, [2.5, 97.5])
        width = high - low
        assert row["value"] == pytest.approx(rliable_stats.iqm(x))
        assert abs(row["ci_low"] - low) < 0.05 * width and abs(row["ci_high"] - high) < 0.05 * width
    poi = rows[2]
    x, y = arms["scope-6x9"], arms["first54"]
    resampled = rliable_stats.probability_of_improvement(x[other.integers(0, 30, (5_000, 30))],
                                                         y[other.integers(0, 30, (5_000, 30))])
    low, high = np.percentile(resampled, [2.5, 97.5])
    assert poi["ci_low"] <= poi["value"] <= poi["ci_high"]
    assert abs(poi["ci_low"] - low) < 0.1 * (high - low) and abs(poi["ci_high"] - high) < 0.1 * (high - low)


def test_profiles_are_the_share_of_trials_above_tau():
    arms = {"scope-6x9": [1.0, 2.0, 3.0, 4.0], "first54": [0.5, 1.5, 2.5, 2.5]}
    [(taus, curves)] = rliable_stats.profiles(_table(arms), seed=0).values()
    assert taus[0] == 0 and taus[-1] == 4.0 and taus.size == rliable_stats.TAUS
    for arm, values in arms.items():
        profile, low, high = curves[arm]
        assert np.array_equal(profile, [(np.array(values) > t).mean() for t in taus])
        assert np.all(low <= profile + 1e-12) and np.all(profile <= high + 1e-12)


def test_the_section_replaces_itself_and_leaves_the_rest_of_the_report_alone():
    report = "# r\n\n## Statistics\n\ntext\n\n## Figures\n\nimages\n"
    lines = rliable_stats.section(rliable_stats.rows(_table({"scope-6x9": [1.0, 2.0, 3.0], "sum": [0.5, 1.0, 1.5]})))
    once = rliable_stats.replace_section(report, lines)
    assert once.startswith("# r\n\n## Statistics\n\ntext\n\n" + rliable_stats.HEADING)
    assert once.endswith("## Figures\n\nimages\n")
    assert rliable_stats.replace_section(once, lines) == once


def test_the_long_study_publishes_rliable_statistics_that_follow_from_its_results():
    """rliable.csv regenerated from results.csv (read as published) is the published file byte for
    byte, and the published report carries its section and the profile figure."""
    folder = PUBLISHED / "long"
    with open(folder / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, rliable_stats.COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rliable_stats.rows(table, seed=0))
    assert buffer.getvalue() == (folder / "rliable.csv").read_text()
    for name in ("medium", "long", "optimizers"):
        report = (PUBLISHED / name / "report.md").read_text()
        assert rliable_stats.HEADING in report and "![profiles.png](profiles.png)" in report
        assert (PUBLISHED / name / "profiles.png").is_file() and (PUBLISHED / name / "rliable.csv").is_file()
