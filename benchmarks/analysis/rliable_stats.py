"""The statistics of rliable (Agarwal et al., "Deep reinforcement learning at the edge of the
statistical precipice", NeurIPS 2021) of a study's final best distances, per setting:

- each arm's interquartile mean (IQM: the mean of the middle 50 % of its trials) with a 95 %
  stratified-bootstrap interval;
- each arm's performance profile: the share of its trials whose final best exceeds a distance
  tau, over a grid of tau, with 95 % bands;
- the probability of improvement of each SCOPE arm X over each baseline Y, P(X > Y) + P(X = Y) / 2
  over a random pair of trials (the Mann-Whitney U over n_X n_Y), with a 95 % interval.

rliable's definitions, computed with scipy.stats (trim_mean; bootstrap, percentile intervals,
resampling trials within the setting: the stratified bootstrap with one task, rliable's
StratifiedBootstrap when a setting is a task; for the probability of improvement both arms'
trials independently, as its StratifiedIndependentBootstrap), from a generator seeded with the
study seed.

Reads results.csv only, so a published study's figures are regenerated from its table alone:
`python -m benchmarks.analysis.rliable_stats docs/results/NAME` rewrites rliable.csv,
profiles.png and the report's section in place.
"""
from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
from scipy import stats as scipy_stats

from evolution.io.cli import Parser, nonempty_path, run_main, summary
from evolution.io.files import write_text
from scope.arms import parse_arm

__all__ = ["COLUMNS", "FILES", "HEADING", "IQM_RESAMPLES", "PROFILE_RESAMPLES", "iqm", "probability_of_improvement",
           "profiles", "rows", "section", "write", "main"]

COLUMNS = ("setting", "statistic", "arm", "baseline", "n_arm", "n_baseline", "value", "ci_low", "ci_high")
FILES = ("rliable.csv", "profiles.png")
HEADING = "## rliable's statistics"
IQM_RESAMPLES = 10_000      # of the IQM's and the probability of improvement's intervals (rliable's default: 50,000)
PROFILE_RESAMPLES = 2_000   # of a profile's bands (rliable's default)
TAUS = 101                  # points of a profile, from 0 to the setting's largest final best
CONFIDENCE = 0.95


def iqm(x, axis=-1):
    """The interquartile mean: the 25 % trimmed mean (rliable's aggregate_iqm)."""
    return scipy_stats.trim_mean(x, 0.25, axis=axis)


def probability_of_improvement(x, y, axis=-1):
    """P(X > Y) + P(X = Y) / 2 over the pairs of x's and y's values (vectorized along axis)."""
    x, y = np.moveaxis(np.asarray(x, float), axis, -1), np.moveaxis(np.asarray(y, float), axis, -1)
    difference = x[..., :, None] - y[..., None, :]
    return ((difference > 0) + 0.5 * (difference == 0)).mean(axis=(-2, -1))


def _interval(samples: tuple, statistic, resamples: int, seed: int) -> tuple:
    if min(len(s) for s in samples) < 2 or all(np.ptp(s) == 0 for s in samples):
        value = statistic(*samples)
        return value, value
    ci = scipy_stats.bootstrap(samples, statistic, n_resamples=resamples, method="percentile", vectorized=True,
                               confidence_level=CONFIDENCE, batch=1000, random_state=np.random.default_rng(seed)
                               ).confidence_interval
    return ci.low, ci.high


def _by_setting(table: list) -> dict:
    """setting -> arm -> final bests (float array), in the table's order."""
    out: dict = {}
    for r in table:
        out.setdefault(r["setting"], {}).setdefault(r["arm"], []).append(float(r["final_best"]))
    return {s: {a: np.array(v) for a, v in arms.items()} for s, arms in out.items()}


def rows(table: list, seed: int = 0) -> list:
    """rliable.csv's rows: per setting, every arm's IQM, then every SCOPE arm's probability of
    improvement over every baseline (none where the setting lacks either)."""
    out = []
    for setting, arms in _by_setting(table).items():
        for arm, x in arms.items():
            low, high = _interval((x,), iqm, IQM_RESAMPLES, seed)
            out.append({"setting": setting, "statistic": "iqm", "arm": arm, "baseline": "", "n_arm": x.size,
                        "n_baseline": "", "value": float(iqm(x)), "ci_low": float(low), "ci_high": float(high)})
        baselines = [a for a in arms if parse_arm(a).kind != "scope"]
        for arm in (a for a in arms if a not in baselines):
            for baseline in baselines:
                x, y = arms[arm], arms[baseline]
                low, high = _interval((x, y), probability_of_improvement, IQM_RESAMPLES, seed)
                out.append({"setting": setting, "statistic": "probability_of_improvement", "arm": arm,
                            "baseline": baseline, "n_arm": x.size, "n_baseline": y.size,
                            "value": float(probability_of_improvement(x, y)), "ci_low": float(low),
                            "ci_high": float(high)})
    return out


def profiles(table: list, seed: int = 0) -> dict:
    """setting -> (taus, {arm: (profile, low, high)}): each arm's share of trials above each tau."""
    out = {}
    for setting, arms in _by_setting(table).items():
        taus = np.linspace(0.0, max(float(x.max()) for x in arms.values()), TAUS)

        def profile(x, axis=-1):
            x = np.moveaxis(x, axis, -1)
            return (x[None] > taus.reshape((-1,) + (1,) * x.ndim)).mean(axis=-1)

        curves = {}
        for arm, x in arms.items():
            low, high = _interval((x,), profile, PROFILE_RESAMPLES, seed)
            curves[arm] = (profile(x), np.asarray(low), np.asarray(high))
        out[setting] = (taus, curves)
    return out


def _num(x) -> str:
    return f"{float(x):.3g}"


def section(stat_rows: list) -> list:
    """The report's section (markdown lines) on rliable.csv's rows and profiles.png."""
    md = [HEADING, "", "The statistics rliable (Agarwal et al., NeurIPS 2021) reports, on the trials' final best "
          "distances ([rliable.csv](rliable.csv); benchmarks.analysis.rliable_stats): the interquartile mean "
          "(IQM) of each arm with a 95 % stratified-bootstrap interval, and the probability of improvement of "
          "each SCOPE arm over each baseline, P(X > Y) + P(X = Y) / 2 for a random trial of each, with a 95 % "
          f"bootstrap interval ({IQM_RESAMPLES:,} resamples of the trials of each setting).", ""]
    iqms = [r for r in stat_rows if r["statistic"] == "iqm"]
    md += ["| setting | arm | n | IQM (m) | 95 % CI |", "|---|---|---|---|---|"]
    md += [f"| {r['setting'] or '-'} | `{r['arm']}` | {r['n_arm']} | {_num(r['value'])} | "
           f"[{_num(r['ci_low'])}, {_num(r['ci_high'])}] |" for r in iqms]
    improvements = [r for r in stat_rows if r["statistic"] == "probability_of_improvement"]
    if improvements:
        md += ["", "| setting | arm | baseline | P(arm > baseline) | 95 % CI |", "|---|---|---|---|---|"]
        md += [f"| {r['setting'] or '-'} | `{r['arm']}` | `{r['baseline']}` | {_num(r['value'])} | "
               f"[{_num(r['ci_low'])}, {_num(r['ci_high'])}] |" for r in improvements]
    md += ["", "![profiles.png](profiles.png)", "",
           "*profiles.png*: performance profiles, one panel per setting: the share of each arm's trials whose "
           "final best distance exceeds tau, with 95 % bootstrap bands "
           f"({PROFILE_RESAMPLES:,} resamples of the trials).", ""]
    return md


def write(out: Path, table: list, seed: int = 0) -> list:
    """rliable.csv and profiles.png into `out` from the results rows; returns the section's lines."""
    from benchmarks.analysis import plots

    stat_rows = rows(table, seed)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(stat_rows)   # floats as repr: they read back exactly
    write_text(out / "rliable.csv", buffer.getvalue())
    plots.profiles(profiles(table, seed), out / "profiles.png")
    return section(stat_rows)


def replace_section(report: str, lines: list) -> str:
    """report.md with its rliable section replaced, or inserted after its Statistics section."""
    text = "\n".join(lines)
    found = re.search(rf"(?ms)^{re.escape(HEADING)}\n.*?(?=^## |\Z)", report)
    if found:
        return report[:found.start()] + text + "\n" + report[found.end():]
    statistics = re.search(r"(?ms)^## Statistics\n.*?(?=^## |\Z)", report)
    if statistics is None:
        raise ValueError("the report has no Statistics section to put rliable's statistics after")
    return report[:statistics.end()] + text + "\n" + report[statistics.end():]


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.analysis.rliable_stats", description=summary(__doc__))
    p.add_argument("folders", nargs="+", type=nonempty_path, help="study folders: results.csv, study.toml, report.md")
    args = p.parse_args(argv)
    from benchmarks.harness.study import StudyError, read_toml

    for folder in args.folders:
        try:
            seed = int(read_toml(folder / "study.toml")[0].get("seed", 0))
            with open(folder / "results.csv", newline="") as f:
                table = list(csv.DictReader(f))
            report = (folder / "report.md").read_text()
            write_text(folder / "report.md", replace_section(report, write(folder, table, seed)))
        except (OSError, ValueError, KeyError, StudyError) as e:
            p.error(f"{folder}: {e}")
        print(f"{folder}: rliable.csv, profiles.png and report.md's section written")
    return 0


if __name__ == "__main__":
    run_main(main)
