"""A rerun of a study against its published tables: which trials came out bit for bit, and whether
the rest are draws from the same distributions.

Each cell (one arm under one configuration) present in both tables is compared on the trials
both ran (same configuration and trial index, so the same seeds): "identical" when every such trial's final best distance
is the same float, else a two-sample Kolmogorov-Smirnov test of the cell's final best distances
(rerun against published), Holm-corrected across the cells: "agree" unless the corrected p is
below ALPHA, then "differ". A cell of too few trials for the test to reach ALPHA at all (under 4
against 4) is "too few to test", not "agree".
"""
from __future__ import annotations

import csv
from pathlib import Path

from scipy import stats as sps

from benchmarks.analysis.stats import holm
from evolution.trial.config import stored

__all__ = ["ALPHA", "STATEMENT", "compare_results", "format_comparison", "testable"]

ALPHA = 0.05

# What reproduces where (README and every report). tests/test_reproducible.py holds the first
# sentence on one machine by imitating other CPUs' kernels; the second names what it cannot.
STATEMENT = (
    "A trial reruns bit for bit, alone or in a lockstep batch of any size, on any x86-64 CPU with FMA "
    "under glibc: the physics is compiled without runtime dispatch, the policy adds in a fixed order "
    "(scope.ordered), and the suite checks the policy and short trials under torch's default, AVX2 and "
    "AVX-512 kernels (those the CPU has), MKL's compatible mode, numpy's baseline kernels and "
    "OpenBLAS' generic core. On a CPU without FMA, or with another C library, libm's sin, cos and exp "
    "give other last bits, so the chaotic trials go elsewhere: the same distributions, not the same "
    "trials. `python -m benchmarks.ablate --preset NAME --out RUN --check` compares a rerun, whole or "
    "partial, with the published tables and says which of the two it is.")


# What a results row says of its trial's configuration: a cell is matched on these, not on the
# setting's label, which names only the grid axes of the study that ran it.
_CONFIG_COLUMNS = ("arm", "seed", "protocol", "generations", "population", "sensor_noise", "optimizer", "backend")
_OLD_TABLES = {"optimizer": "ssga"}   # a column that tables written before it lack, and what those trials ran


def _read(path: Path) -> dict:
    """(configuration, setting label) -> {trial index: final best} of a results.csv."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{path}: cannot read it ({e})") from None
    cells: dict = {}
    try:
        for row in rows:
            row = stored(row)   # a table written before the rename calls the protocol `preset`
            config = tuple(row.get(c) or _OLD_TABLES.get(c, "") for c in _CONFIG_COLUMNS)
            cells.setdefault(config, (row["setting"] or "-", {}))[1][int(row["trial"])] = float(row["final_best"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not a study's results.csv ({e!r})") from None
    return cells


def testable(n: int) -> bool:
    """Whether a two-sample KS test of n against n values can reach ALPHA at all (its smallest
    p-value, of two samples that do not overlap, is below it)."""
    return n > 0 and float(sps.ks_2samp(range(n), range(n, 2 * n)).pvalue) < ALPHA


def compare_results(rerun: Path, published: Path) -> list[dict]:
    """One row per cell (trials of one arm and configuration) that both tables hold, in the
    published table's order, named by the published setting's label."""
    ours, theirs = _read(rerun), _read(published)
    rows = []
    for config, (setting, published_trials) in theirs.items():
        rerun_trials = ours.get(config, ("", {}))[1]
        trials = sorted(set(rerun_trials) & set(published_trials))
        if not trials:
            continue
        a = [rerun_trials[t] for t in trials]
        b = [published_trials[t] for t in trials]
        same = sum(x == y for x, y in zip(a, b))
        p = 1.0 if same == len(trials) else float(sps.ks_2samp(a, b).pvalue)
        rows.append({"setting": setting, "arm": config[0], "trials": len(trials), "identical": same, "p": p})
    if rows:
        for row, p_holm in zip(rows, holm([r["p"] for r in rows])):
            row["p_holm"] = float(p_holm)
            row["verdict"] = ("identical" if row["identical"] == row["trials"]
                              else "too few to test" if not testable(row["trials"])
                              else "agree" if p_holm >= ALPHA else "differ")
    return rows


def format_comparison(rows: list[dict]) -> str:
    """The comparison as lines: a line per cell, then the verdict over all cells."""
    if not rows:
        return "no trial of the rerun is in the published table"
    lines = [f"{r['setting']:<22} {r['arm']:<22} {r['identical']:>3} of {r['trials']:>3} trials identical, "
             f"KS Holm p = {r['p_holm']:.3g}: {r['verdict']}" for r in rows]
    verdicts = {r["verdict"] for r in rows}
    if verdicts == {"identical"}:
        lines.append("the rerun reproduces the published trials bit for bit")
    elif "differ" in verdicts:
        lines.append(f"the rerun DIFFERS from the published distributions (Holm p < {ALPHA} in "
                     f"{sum(r['verdict'] == 'differ' for r in rows)} cell(s))")
    elif "too few to test" in verdicts:
        lines.append(f"{sum(r['verdict'] == 'too few to test' for r in rows)} cell(s) have too few trials for the "
                     f"KS test to tell their distributions apart (it needs at least 4 trials a cell at alpha {ALPHA}); "
                     f"{sum(r['identical'] for r in rows)} of {sum(r['trials'] for r in rows)} trials identical")
    else:
        lines.append(f"the rerun's distributions agree with the published ones (no cell with Holm p < {ALPHA}); "
                     f"{sum(r['identical'] for r in rows)} of {sum(r['trials'] for r in rows)} trials identical")
    return "\n".join(lines)
