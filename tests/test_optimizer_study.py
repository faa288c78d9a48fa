"""A study with the optimizer as a grid axis: SCOPE against the baselines within each
optimizer, each SCOPE arm's optimizers against each other, Holm across all of it, the sentences
said of them, and the report's quality-diversity table from MAP-Elites' steps logs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.analysis.tables import stats_rows
from benchmarks.analysis import figure_data, findings, stats
from evolution.trial import logs

from test_ablate import read_table, run_ablate

# Final bests by optimizer: SCOPE ahead of the baseline under each, and far ahead with cmaes.
FINAL_BESTS = {
    "ssga": {"scope-6x9": [3.0, 4.0, 5.0, 6.0, 7.0], "current": [1.0, 2.0, 3.0, 3.5, 4.0]},
    "cmaes": {"scope-6x9": [9.0, 10.0, 11.0, 12.0, 13.0], "current": [2.0, 2.5, 3.0, 3.5, 4.5]},
    "map-elites": {"scope-6x9": [3.5, 4.5, 5.5, 6.5, 7.5], "current": [1.5, 2.0, 2.5, 3.0, 5.0]},
}


def _table(noise=("0.0",)) -> list:
    labels = [(f"optimizer={o}" + (f",sensor_noise={n}" if len(noise) > 1 else ""), o) for n in noise
              for o in FINAL_BESTS]
    return [{"setting": label, "arm": arm, "optimizer": o, "final_best": value}
            for label, o in labels for arm, values in FINAL_BESTS[o].items() for value in values]


def test_each_scope_arm_is_compared_across_optimizers_and_holm_covers_every_row():
    rows = stats_rows(_table())
    within = [r for r in rows if not findings.is_across(r)]
    across = [r for r in rows if findings.is_across(r)]
    assert [(r["setting"], r["arm"], r["baseline"]) for r in within] == [
        (f"optimizer={o}", "scope-6x9", "current") for o in FINAL_BESTS]
    # every pair of optimizers once, later against earlier, two-sided
    assert [(r["arm"], r["baseline"], r["alternative"]) for r in across] == [
        ("scope-6x9 with cmaes", "scope-6x9 with ssga", "two-sided"),
        ("scope-6x9 with map-elites", "scope-6x9 with ssga", "two-sided"),
        ("scope-6x9 with map-elites", "scope-6x9 with cmaes", "two-sided")]
    cmaes_vs_ssga = stats.compare({"a": FINAL_BESTS["cmaes"]["scope-6x9"], "b": FINAL_BESTS["ssga"]["scope-6x9"]},
                                  ["b"], alternative="two-sided")[0]
    assert across[0]["p"] == cmaes_vs_ssga["p"] and across[0]["median_diff"] == 6.0
    np.testing.assert_array_equal([r["p_holm"] for r in rows], stats.holm([r["p"] for r in rows]))


def test_the_other_axes_keep_the_across_rows_apart():
    rows = [r for r in stats_rows(_table(noise=("0.0", "0.035"))) if findings.is_across(r)]
    assert [r["setting"] for r in rows] == ["sensor_noise=0.0,across optimizers"] * 3 + [
        "sensor_noise=0.035,across optimizers"] * 3


def test_a_study_of_one_optimizer_has_no_across_rows():
    table = [r | {"setting": ""} for r in _table() if r["optimizer"] == "ssga"]
    assert not any(findings.is_across(r) for r in stats_rows(table))


def test_the_headline_names_the_optimizer_scope_prefers():
    rows = stats_rows(_table())
    text = " ".join(findings.headline(rows, 1000))
    assert text.startswith("Every optimizer had the SSGA's budget of 1000 generations")
    assert "With optimizer cmaes, `scope-6x9` reaches a median best distance of 11.00 m" in text
    assert ("Across the optimizers, `scope-6x9` reaches 5.00 m with `ssga`, 11.00 m with `cmaes`, 5.50 m with "
            "`map-elites`; it does best with `cmaes`") in text
    cmaes_wins = all(r["p_holm"] < findings.ALPHA for r in rows if findings.is_across(r) and "cmaes" in r["arm"] + r["baseline"])
    assert cmaes_wins and "significantly against each other optimizer after Holm" in text
    # the best arm per setting is a grid setting's, never an across row's
    assert set(findings.best_arms(rows)) == {f"optimizer={o}" for o in FINAL_BESTS}


def test_the_headline_does_not_call_an_untested_preference_significant():
    rows = stats_rows(_table())
    for r in rows:
        if findings.is_across(r):
            r["p_holm"] = 0.5
    text = " ".join(findings.headline(rows, 1000))
    assert "it does best with `cmaes`, not significantly against every other optimizer" in text
    assert "(no two optimizers differ significantly)" in text


TINY = """\
trials = 2
arms = ["scope-6x9", "current"]
[settings]
generations = 2
population = 5
optimizer = ["ssga", "map-elites"]
"""


@pytest.fixture(scope="module")
def optimizer_study(tmp_path_factory):
    folder = tmp_path_factory.mktemp("optimizers")
    (folder / "study.toml").write_text(TINY)
    out = folder / "out"
    run_ablate("--config", folder / "study.toml", "--out", out, "--workers", 2)
    return out


@pytest.mark.slow   # about 60 s: eight trials and the report with its figures and replays
def test_a_study_across_optimizers_tables_and_reports_them(optimizer_study):
    out = optimizer_study
    results = read_table(out / "results.csv")
    assert [(r["setting"], r["optimizer"]) for r in results] == [
        (f"optimizer={o}", o) for o in ("ssga", "map-elites") for _ in range(4)]
    written, expected = read_table(out / "stats.csv"), stats_rows(results)
    assert [(r["setting"], r["arm"], r["baseline"]) for r in written] == [
        ("optimizer=ssga", "scope-6x9", "current"), ("optimizer=map-elites", "scope-6x9", "current"),
        ("across optimizers", "scope-6x9 with map-elites", "scope-6x9 with ssga")]
    assert [float(r["p_holm"]) for r in written] == [r["p_holm"] for r in expected]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["versions"]["cmaes"] and manifest["versions"]["ribs"]
    # every optimizer's curves on the SSGA's generations 0..2 of budget (5 + 2 g evaluations)
    curves = figure_data.read(out).curves
    assert sorted(curves) == ["optimizer=map-elites", "optimizer=ssga"]
    assert {len(c) for by_arm in curves.values() for cs in by_arm.values() for c in cs} == {3}

    report = (out / "report.md").read_text()
    section = report.split("## Quality diversity", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| optimizer=map-elites")]
    assert len(rows) == 2     # one per arm, and none for the SSGA, which keeps no archive
    for arm, row in zip(("scope-6x9", "current"), rows):
        finals = [logs.read_steps(d / "steps.csv")[-1] for d in (out / "trials" / "optimizer=map-elites" / arm).iterdir()]
        coverage = np.median([f["Coverage"] for f in finals])
        assert f"`{arm}`" in row and f"{coverage:.3g} [" in row


def test_curves_put_every_optimizer_on_the_ssga_budget_axis():
    # population 10 and 5 SSGA generations: 20 evaluations, whatever the optimizer's own step
    distance = np.random.default_rng(3).normal(size=20)
    log = np.zeros(20, dtype=[("Generation", np.int64), ("DistanceDifference", np.float64)])
    log["DistanceDifference"] = distance
    log["Generation"] = np.arange(20) // 7                               # CMA-ES-like steps of 7
    curve = logs.best_so_far_by_budget(log, 10)
    assert curve.tolist() == [distance[:10 + 2 * g].max() for g in range(6)]
    log["Generation"] = np.r_[np.zeros(10, np.int64), 1 + np.arange(10) // 2]   # the SSGA's
    np.testing.assert_array_equal(logs.best_so_far(log), curve)
    with pytest.raises(ValueError, match="log of 21 evaluations is not population 10"):
        logs.best_so_far_by_budget(np.resize(log, 21), 10)
