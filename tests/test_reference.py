from pathlib import Path

import numpy as np
import pytest

from benchmarks.analysis import authors as ref
from benchmarks.validation import reference

# The authors' data as the project ships it (benchmarks/data/webots).
SUMMARY = ref.SUMMARY
LOGS = sorted(ref.LOGS.glob("*/*.csv.gz"))


@pytest.fixture(scope="module")
def summary():
    return ref.read_summary(SUMMARY)


@pytest.fixture(scope="module")
def logs():
    return {path.name.removesuffix(".gz"): ref.read_log(path) for path in LOGS}


def test_paper_statistic_from_summary(summary):
    # method section 7: U = 176,524.0, p = 7.998e-30, mean final best 15.95 vs 13.62.
    sample = ref.most_recent(summary)
    scope, baseline = sample["scope"]["final_best"], sample["baseline"]["final_best"]
    assert scope.size == baseline.size == 500
    u, p = ref.paper_statistic(scope, baseline)
    assert u == 176524.0
    assert p == pytest.approx(7.998e-30, rel=1e-3)
    assert (round(scope.mean(), 2), round(baseline.mean(), 2)) == (15.95, 13.62)


def test_sample_agrees_with_summary_flag_and_rank(summary):
    sample = ref.most_recent(summary)
    for arm, rows in sample.items():
        mine = set(rows["file"])
        of_arm = summary[summary["arm"] == arm]
        assert mine == set(of_arm["file"][of_arm["in_paper_sample"]])
        assert mine == set(of_arm["file"][of_arm["recency_rank"] < 500])
        # The chosen runs are newer than every run left out.
        left_out = of_arm["timestamp"][~np.isin(of_arm["file"], list(mine))]
        assert rows["timestamp"].min() > left_out.max()


def test_flag_disagreement_is_an_error(summary):
    tampered = summary.copy()
    newest_left_out = np.flatnonzero((tampered["arm"] == "scope") & (tampered["recency_rank"] == 500))
    tampered["in_paper_sample"][newest_left_out] = True
    with pytest.raises(ValueError, match="scope: in_paper_sample disagrees"):
        ref.most_recent(tampered)


def test_tie_across_cut_is_an_error(summary):
    with pytest.raises(ValueError, match="share the timestamp"):
        ref.most_recent(summary, n=97)  # scope ranks 96..103 share 2025-05-26T15:03:13


def test_file_name_timestamps_match_summary(summary):
    for row in summary:
        arm, when = ref.parse_log_name(row["file"])
        assert (arm, when) == (row["arm"], row["timestamp"]), row["file"]


def test_parse_log_name():
    assert ref.parse_log_name("DCT-1_SC_DF_250524_110939.csv") == (
        "scope", np.datetime64("2025-05-24T11:09:39"))
    assert ref.parse_log_name("some/dir/GA-12_SC_DF_250601_000000 2.csv") == (
        "baseline", np.datetime64("2025-06-01T00:00:00"))
    with pytest.raises(ValueError, match="not a log name"):
        ref.parse_log_name("PPO-1_SC_DF_250524_110939.csv")
    with pytest.raises(ValueError, match="bad timestamp"):
        ref.parse_log_name("GA-1_SC_DF_251324_110939.csv")  # month 13


def test_raw_logs_match_summary(summary, logs):
    assert len(logs) == 20
    by_file = {row["file"]: row for row in summary}
    for name, log in logs.items():
        row = by_file[name]
        best, mean = ref.best_so_far(log), ref.offspring_mean(log)
        assert len(best) == row["generations"] + 1
        # The summary prints 6 decimals.
        assert abs(ref.final_best(log) - row["final_best"]) <= 5e-7, name
        assert abs(best.mean() - row["mean_best_over_generations"]) <= 5e-7, name
        # Its offspring mean leaves out generation 0, the initial population.
        assert abs(mean[1:].mean() - row["mean_offspring_distance"]) <= 5e-7, name
        assert abs(log["StabilityRatio"].mean() - row["mean_stability_ratio"]) <= 5e-7, name


def test_raw_log_curves(logs):
    log = logs["DCT-1_SC_DF_250524_110939.csv"]
    g, x = log["Generation"], log["DistanceDifference"]
    counts = np.bincount(g)
    assert counts[0] == 100 and np.all(counts[1:] == 2) and counts.size == 5001
    best, mean = ref.best_so_far(log), ref.offspring_mean(log)
    assert best.shape == mean.shape == (5001,)
    assert best[0] == x[:100].max() and mean[0] == pytest.approx(x[:100].mean())
    assert mean[7] == pytest.approx(x[g == 7].mean())
    # Its definition, row by row: at every 250th generation, the largest distance of the rows
    # up to and including that generation.
    for generation in range(0, 5001, 250):
        assert best[generation] == x[g <= generation].max()
    assert np.all(best >= mean)
    assert best[-1] == x.max() == ref.final_best(log)
    # Best so far is not just the running maximum of the means.
    assert np.any(best > np.maximum.accumulate(mean))


def test_scan_logs_and_cli(tmp_path, capsys):
    runs = ref.scan_logs(ref.LOGS)
    assert runs.size == 20 and sorted(set(runs["arm"])) == ["baseline", "scope"]
    for run in runs:
        assert run["arm"] == Path(run["path"]).parent.name
        assert run["final_best"] == ref.final_best(ref.read_log(run["path"]))
    sample = ref.most_recent(runs, n=3)
    scope = runs[runs["arm"] == "scope"]
    assert set(sample["scope"]["file"]) == set(scope["file"][np.argsort(scope["timestamp"])[-3:]])

    assert reference.main([str(ref.LOGS)]) == 0
    out = capsys.readouterr().out
    assert "scope     n =   10" in out and "baseline  n =   10" in out

    assert reference.main([]) == 0   # the shipped summary by default: no path needed
    out = capsys.readouterr().out
    assert "U = 176524.0, p = 7.998e-30" in out
    assert "mean final best = 15.95" in out and "mean final best = 13.62" in out

    assert reference.main([str(tmp_path)]) == 1
    assert "no log files" in capsys.readouterr().err


def test_misfiled_log_is_an_error(tmp_path):
    (tmp_path / "scope").mkdir()
    (tmp_path / "scope" / "GA-1_SC_DF_250524_110939.csv").write_text(
        "Generation,Individual,DistanceDifference,StabilityRatio,Fitness\n0,1,1.0,0.5,1.0\n")
    with pytest.raises(ValueError, match="a baseline log .* in the folder scope/"):
        ref.scan_logs(tmp_path)


def test_mean_curves_agree_with_summary(summary):
    curves = ref.mean_curves(ref.MEAN_CURVES)
    assert curves.size == 5001 and curves["generation"][-1] == 5000
    sample = ref.most_recent(summary)
    for arm in ("scope", "baseline"):
        best = curves[f"{arm}_mean_best_so_far"]
        assert np.all(np.diff(best) >= 0)
        assert best[-1] == pytest.approx(sample[arm]["final_best"].mean(), abs=1e-6)


HEADER = "Generation,Individual,DistanceDifference,StabilityRatio,Fitness\n"


@pytest.mark.parametrize(
    "text, message",
    [
        ("", r":1: header \[\] lacks"),
        ("Gen,Individual,DistanceDifference,StabilityRatio,Fitness\n0,1,1,1,1\n", ":1: header"),
        (HEADER, ": no data rows"),
        (HEADER + "0,1,1.0,0.5,1.0\n0,2,1.0,0.5\n", ":3: expected 5 fields, got 4"),
        (HEADER + "0,1,1.0,0.5,1.0\n\n", ":3: expected 5 fields, got 0"),
        (HEADER + "0,1,1.0,0.5,1.0\n0,2,abc,0.5,1.0\n", ":3: column DistanceDifference: 'abc' is not a number"),
        (HEADER + "0,1,nan,0.5,1.0\n", ":2: column DistanceDifference: 'nan' is not a number"),
        (HEADER + "0.5,1,1.0,0.5,1.0\n", ":2: column Generation"),
        (HEADER + "0,1,1.0,0.5,1.0\n2,1,1.0,0.5,1.0\n", ":3: generation 2 follows 0"),
        (HEADER + "0,1,1.0,0.5,1.0\n1,1,1.0,0.5,1.0\n0,2,1.0,0.5,1.0\n", ":4: generation 0 follows 1"),
        (HEADER + "1,1,1.0,0.5,1.0\n", ":2: generation 1 follows the header"),
    ],
)
def test_malformed_log_names_file_and_line(tmp_path, text, message):
    path = tmp_path / "DCT-0_SC_DF_250101_000000.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match="DCT-0_SC_DF_250101_000000.csv" + message):
        ref.read_log(path)


def test_malformed_summary_names_file_and_line(tmp_path):
    lines = SUMMARY.read_text().splitlines(keepends=True)
    path = tmp_path / "summary.csv"
    path.write_text("".join(lines[:3]) + lines[3].replace(",True,", ",yes,"))
    with pytest.raises(ValueError, match=r"summary.csv:4: column in_paper_sample: 'yes'"):
        ref.read_summary(path)
    path.write_text("".join(lines[:2]) + lines[2].replace("scope,", "scoop,", 1))
    with pytest.raises(ValueError, match=r"summary.csv:3: arm 'scoop'"):
        ref.read_summary(path)
