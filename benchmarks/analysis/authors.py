"""The authors' Webots results: raw logs, the per-run summary, the mean curves, the statistic.

The raw logs are in the format our trials write too; evolution.trial.logs owns it (read_log,
best_so_far, ...), and this module re-exports those names for the Webots data.

The paper's statistic (docs/method.md, "The published result"): per run, the best
DistanceDifference seen up to the final generation; the 500 most recent runs per arm; a
one-sided Mann-Whitney U (SCOPE greater), scipy defaults.

The authors' data ships with the project in `benchmarks/data/webots/` (see its README);
`python -m benchmarks.validation.reference` computes the statistic from it.
"""

from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path

import numpy as np

from benchmarks.analysis import stats
from evolution.trial.logs import COLUMNS as LOG_COLUMNS
from evolution.trial.logs import best_so_far, final_best, finite, offspring_mean, read_log, read_table

__all__ = [
    "DATA",
    "SUMMARY",
    "MEAN_CURVES",
    "LOGS",
    "PAPER_N",
    "LOG_COLUMNS",
    "read_log",
    "best_so_far",
    "final_best",
    "offspring_mean",
    "parse_log_name",
    "read_summary",
    "scan_logs",
    "most_recent",
    "paper_statistic",
    "mean_curves",
]

DATA = Path(__file__).resolve().parents[1] / "data" / "webots"
SUMMARY = DATA / "runs-summary.csv"        # one row per run, all 1,155 of the authors' logs
MEAN_CURVES = DATA / "mean-curves.csv"     # per generation, over the paper's 500 runs per arm
LOGS = DATA / "logs"                       # 20 raw logs, {scope,baseline}/*.csv.gz

PAPER_N = 500  # runs per arm in the paper's sample: the most recent log files of each arm
ARM_OF_PREFIX = {"DCT": "scope", "GA": "baseline"}
# e.g. DCT-1_SC_DF_250524_110939.csv = 2025-05-24 11:09:39; a copy may end in " 2.csv".
_LOG_NAME = re.compile(r"^(DCT|GA)-.*_(\d{6}_\d{6})(?: \d+)?\.csv(?:\.gz)?$")


def _bool(text: str) -> bool:
    if text not in ("True", "False"):
        raise ValueError(f"{text!r} is not True or False")
    return text == "True"


def _timestamp(text: str) -> np.datetime64:
    return np.datetime64(datetime.fromisoformat(text), "s")


def parse_log_name(name) -> tuple[str, np.datetime64]:
    """(arm, timestamp) from a log file name: DCT-* is scope, GA-* baseline.

    DCT-1_SC_DF_250524_110939.csv -> ('scope', 2025-05-24T11:09:39).
    """
    name = Path(name).name
    match = _LOG_NAME.match(name)
    if match is None:
        raise ValueError(
            f"{name}: not a log name of the form DCT-..._YYMMDD_HHMMSS.csv or GA-..._YYMMDD_HHMMSS.csv"
        )
    try:
        when = datetime.strptime(match[2], "%y%m%d_%H%M%S")
    except ValueError as e:
        raise ValueError(f"{name}: bad timestamp {match[2]!r} ({e})") from None
    return ARM_OF_PREFIX[match[1]], np.datetime64(when, "s")


SUMMARY_COLUMNS = {
    "arm": (str, None),
    "file": (str, None),
    "timestamp": (_timestamp, "datetime64[s]"),
    "recency_rank": (int, np.int64),
    "in_paper_sample": (_bool, bool),
    "generations": (int, np.int64),
    "final_best": (finite, np.float64),
    "mean_best_over_generations": (finite, np.float64),
    "mean_offspring_distance": (finite, np.float64),
    "mean_stability_ratio": (finite, np.float64),
}


def read_summary(path) -> np.ndarray:
    """The per-run summary CSV (one row per run) as a structured array of SUMMARY_COLUMNS."""
    summary, lines = read_table(path, SUMMARY_COLUMNS)
    bad = np.flatnonzero(~np.isin(summary["arm"], list(ARM_OF_PREFIX.values())))
    if bad.size:
        i = bad[0]
        raise ValueError(f"{path}:{lines[i]}: arm {str(summary['arm'][i])!r} is not scope or baseline")
    return summary


def scan_logs(folder) -> np.ndarray:
    """Every DCT-*/GA-* log below `folder`: arm, file, timestamp, final_best, path.

    Arm and timestamp come from the file name; a log in a folder named scope/ or baseline/
    must belong to that arm. Other files are ignored.
    """
    folder = Path(folder)
    rows = []
    for path in sorted(p for p in folder.rglob("*") if p.name.endswith((".csv", ".csv.gz"))):
        if not path.name.startswith(tuple(f"{prefix}-" for prefix in ARM_OF_PREFIX)):
            continue
        arm, when = parse_log_name(path)
        if path.parent.name in ARM_OF_PREFIX.values() and path.parent.name != arm:
            raise ValueError(f"{path}: a {arm} log (by its name) in the folder {path.parent.name}/")
        rows.append((arm, path.name.removesuffix(".gz"), when, final_best(read_log(path)), str(path)))
    if not rows:
        raise ValueError(f"{folder}: no log files named DCT-*.csv or GA-*.csv below it")
    width = max(len(r[4]) for r in rows)
    return np.array(rows, dtype=[
        ("arm", "U8"), ("file", f"U{width}"), ("timestamp", "datetime64[s]"),
        ("final_best", np.float64), ("path", f"U{width}"),
    ])


def most_recent(runs: np.ndarray, n: int = PAPER_N) -> dict:
    """arm -> the rows of `runs` for the `n` most recent runs of that arm (all, if fewer).

    Recency is the timestamp. A tie across the cut would make the choice arbitrary, so it is
    an error. Where `runs` is the summary, its recency_rank column must agree (the selection is
    ranks 0..n-1), and for n = PAPER_N so must its in_paper_sample flag.
    """
    sample = {}
    for arm in ARM_OF_PREFIX.values():
        rows = runs[runs["arm"] == arm]
        rows = rows[np.argsort(-rows["timestamp"].astype(np.int64), kind="stable")]
        if rows.size > n and rows["timestamp"][n - 1] == rows["timestamp"][n]:
            raise ValueError(
                f"{arm}: runs {n} and {n + 1} by recency share the timestamp "
                f"{rows['timestamp'][n]}; the {n} most recent are ambiguous"
            )
        chosen = rows[:n]
        names = runs.dtype.names
        if "recency_rank" in names and sorted(chosen["recency_rank"]) != list(range(chosen.size)):
            raise ValueError(f"{arm}: the summary's recency_rank disagrees with its timestamps")
        if "in_paper_sample" in names and n == PAPER_N:
            flagged = set(rows["file"][rows["in_paper_sample"]])
            if flagged != set(chosen["file"]):
                odd = sorted(flagged ^ set(chosen["file"]))
                raise ValueError(
                    f"{arm}: in_paper_sample disagrees with the {n} most recent runs, e.g. {odd[:3]}"
                )
        sample[arm] = chosen
    return sample


def paper_statistic(scope_scores, baseline_scores) -> tuple[float, float]:
    """(U, p): one-sided Mann-Whitney U, SCOPE greater than baseline, scipy defaults."""
    return stats.mann_whitney_greater(scope_scores, baseline_scores)


MEAN_CURVE_COLUMNS = {"generation": (int, np.int64)} | {
    f"{arm}_{what}": (finite, np.float64)
    for arm in ("scope", "baseline")
    for what in ("mean_best_so_far", "mean_generation_average")
}


def mean_curves(path) -> np.ndarray:
    """The authors' mean curves per generation 0..G over their 500 runs per arm.

    Fields: generation, {scope,baseline}_mean_best_so_far, {scope,baseline}_mean_generation_average.
    """
    curves, lines = read_table(path, MEAN_CURVE_COLUMNS)
    g = curves["generation"]
    bad = np.flatnonzero(g != np.arange(g.size))
    if bad.size:
        i = bad[0]
        raise ValueError(f"{path}:{lines[i]}: generation {g[i]}, expected {i}")
    return curves
