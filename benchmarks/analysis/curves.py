"""The report's comparisons of the best-so-far curves with the authors' Webots curves: their shape
(each curve over its generation-0 value, as the distances of two simulators differ) and SCOPE's
advantage over each baseline across the run.
"""
from __future__ import annotations

import numpy as np

from benchmarks.analysis import markdown

__all__ = ["RATIO_GENERATIONS", "ADVANTAGE_GENERATIONS", "shape", "shape_labels", "shape_section", "advantage",
           "advantage_section"]

RATIO_GENERATIONS = (10, 25, 50, 100, 150, 200, 500, 1000, 2000, 5000)  # the shape table's columns
ADVANTAGE_GENERATIONS = (200, 500, 1000, 2000, 3000, 5000)   # the advantage table's columns


def _ratio(runs) -> np.ndarray:
    """Mean best-so-far per generation over its generation-0 value (the authors' curves are means)."""
    mean = np.asarray(runs, dtype=float).mean(axis=0)
    return mean / mean[0]


def shape(curves: dict, webots, generations: int) -> tuple:
    """(setting, ours, theirs): our arm -> ratio per generation 0..generations for the first
    setting, and the authors' ("scope" and "baseline") over the same generations."""
    setting, by_arm = next(iter(curves.items()))
    ours = {arm: _ratio(runs) for arm, runs in by_arm.items()}
    theirs = {}
    if webots is not None and len(webots["generation"]) > generations:
        theirs = {arm: _ratio(np.asarray(webots[f"{arm}_mean_best_so_far"][None, :generations + 1], float))
                  for arm in ("scope", "baseline")}
    return setting, ours, theirs


def shape_labels(setting: str, ours: dict, theirs: dict) -> tuple:
    """The curves' names as the figure and the table show them."""
    return ({f"{arm}{' (' + setting + ')' if setting else ''}": r for arm, r in ours.items()},
            {f"Webots {arm} (authors)": r for arm, r in theirs.items()})


def shape_section(setting: str, ours: dict, theirs: dict, generations: int, matched: tuple = ()) -> list:
    """matched: (our SCOPE arm, our baseline) that the authors' two arms correspond to."""
    columns = [g for g in RATIO_GENERATIONS if g <= generations]
    if generations not in columns:
        columns.append(generations)
    named_ours, named_theirs = shape_labels(setting, ours, theirs)
    rows = [(f"**{label}**", *(f"{r[g]:.2f}" for g in columns)) for label, r in named_theirs.items()]
    rows += [(f"`{label}`", *(f"{r[g]:.2f}" for g in columns)) for label, r in named_ours.items()]
    md = ["## Shape of the curves against the authors' Webots runs", "",
          "Distances differ between the two simulators, so the curves are compared by shape: the mean "
          "best-so-far distance at generation g over its value at generation 0 (the best of the initial "
          "population), for the authors' 500 runs per arm and for our arms (first setting):", "",
          markdown.table(("curve", *(f"g = {g}" for g in columns)), rows), ""]
    if theirs and ours:
        end = {arm: r[generations] for arm, r in ours.items()}
        w = {arm: r[generations] for arm, r in theirs.items()}
        label = dict(zip(ours, named_ours))
        steepest, flattest = max(end, key=end.get), min(end, key=end.get)
        ours_rose = (f"{end[flattest]:.2f} (`{label[flattest]}`) to {end[steepest]:.2f} (`{label[steepest]}`)"
                     if len(end) > 1 else f"{end[steepest]:.2f} (`{label[steepest]}`)")
        md += [f"By generation {generations} the authors' curves have risen by a factor of "
               + " and ".join(f"{v:.2f} ({arm})" for arm, v in w.items()) + f"; ours by {ours_rose}."]
        pairs = [(mine, arm) for mine, arm in zip(matched, theirs) if mine in end]
        if pairs:
            md[-1] += " Arm for arm: " + "; ".join(
                f"`{mine}` {end[mine]:.2f} against {w[arm]:.2f} for the authors' {arm}" for mine, arm in pairs) + "."
        md.append("")
    return md


def advantage(by_arm: dict, scope_arm: str, baselines: list, webots, generations: int) -> tuple:
    """(columns, rows): SCOPE's mean best-so-far over each baseline's at ADVANTAGE_GENERATIONS up to
    `generations`; rows map a label to its ratios, the authors' ("authors") first where their
    mean curves reach that far. by_arm: arm -> best-so-far curves, one per trial."""
    columns = [g for g in ADVANTAGE_GENERATIONS if g <= generations]
    mean = {arm: np.asarray(runs, dtype=float).mean(axis=0) for arm, runs in by_arm.items()}
    rows = {}
    if columns and webots is not None and len(webots["generation"]) > columns[-1]:
        theirs = webots["scope_mean_best_so_far"] / webots["baseline_mean_best_so_far"]
        rows["authors"] = [float(theirs[g]) for g in columns]
    for b in baselines:
        if columns and scope_arm in mean and b in mean:
            rows[f"{scope_arm}/{b}"] = [float(mean[scope_arm][g] / mean[b][g]) for g in columns]
    return columns, rows


def advantage_section(curves: dict, webots, generations: int, scope_arm: str | None, baselines: list) -> list:
    setting, by_arm = next(iter(curves.items()))
    columns, rows = advantage(by_arm, scope_arm, baselines, webots, generations)
    if not columns or len(rows) < 2:
        return []
    shown = [("**authors (Webots): scope / baseline**" if k == "authors" else "`{}` / `{}`".format(*k.split("/")),
              *(f"{v:.2f}" for v in r)) for k, r in rows.items()]
    return ["## SCOPE's advantage over the run", "",
            "Mean best-so-far distance of the SCOPE arm over the baseline's, generation by generation"
            + (f" ({setting})" if setting else "") + "; the authors' ratio from their mean curves:", "",
            markdown.table(("ratio", *(f"g = {g}" for g in columns)), shown), ""]
