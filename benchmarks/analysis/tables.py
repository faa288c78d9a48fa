"""A study's tables: results.csv (a row per finished trial, from its result.json alone) and
stats.csv (the comparisons of stats.compare, Holm-corrected across the study), their columns,
how they are written, and the check that a published folder's tables are those of its records.
"""
from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from benchmarks.analysis import findings, stats
from benchmarks.analysis.bodies import reset_columns
from benchmarks.analysis.damage import damage_cells, damage_columns, damage_stats, stat_columns
from benchmarks.harness.records import LIMIT_BYTES, recorded
from benchmarks.harness.study import Study, Trial, load_study
from evolution.io.files import read_regular, write_text
from evolution.trial.run import TrialError
from scope.arms import parse_arm, robot_keep

__all__ = ["TIMING_COLUMNS", "RESULT_COLUMNS", "STATS_COLUMNS", "result_columns", "stats_columns", "csv_text", "write_csv", "keep_on_robot", "results_row", "stats_rows",
           "check_tables"]

TIMING_COLUMNS = ("wall_seconds", "seconds_per_evaluation", "cpu_seconds_per_evaluation")  # vary by run
RESULT_COLUMNS = ("setting", "arm", "kind", "keep", "sparsity", "dense", "trial", "seed", "protocol",
                  "generations", "population", "sensor_noise", "optimizer", "backend", "final_best",
                  "best_fitness", "evaluations", "falls", *TIMING_COLUMNS, "dir")
STATS_COLUMNS = ("setting", "arm", "baseline", "alternative", "n_arm", "n_baseline", "median_arm", "median_baseline",
                 "U", "p", "p_holm", "cliffs_delta", "median_diff", "ci_low", "ci_high", "note")


def result_columns(study: Study) -> tuple:
    """results.csv's columns for the study: its resets where it rights fallen robots, its damage
    columns where it damages them."""
    return RESULT_COLUMNS + reset_columns(study) + damage_columns(study)


def stats_columns(study: Study) -> tuple:
    """stats.csv's columns for the study (its recovery statistics where it damages robots)."""
    return STATS_COLUMNS + stat_columns(study)


def csv_text(columns, rows) -> str:
    """The table as its CSV file holds it."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)  # floats as repr: the numbers read back exactly
    return buffer.getvalue()


def write_csv(path: Path, columns, rows) -> None:
    write_text(path, csv_text(columns, rows))


def keep_on_robot(task: Trial, arm) -> tuple:
    """The keep of a SCOPE arm on the task's robot (the arm `scope` takes the robot's own)."""
    if arm.keep:
        return arm.keep
    robot = task.config.load_robot()
    return robot_keep(arm, robot.n_legs, robot.joints_per_leg)


def results_row(task: Trial, result: dict, out: Path) -> dict:
    """The results-table row of a finished trial (from its result.json alone)."""
    arm, stored = parse_arm(task.config.arm), task.config.to_dict()
    return {
        "setting": task.setting, "arm": task.config.arm, "kind": arm.kind,
        "keep": "x".join(map(str, keep_on_robot(task, arm))) if arm.kind == "scope" else "",
        "sparsity": arm.sparsity if arm.kind == "scope" else "", "dense": arm.dense,
        **{k: stored[k] for k in ("trial", "seed", "protocol", "generations", "population", "sensor_noise",
                                  "optimizer", "backend")},
        **{k: result[k] for k in ("final_best", "best_fitness", "evaluations", *TIMING_COLUMNS[:2])},
        "falls": "" if result.get("falls") is None else result["falls"],   # "": not recorded (an older trial)
        "cpu_seconds_per_evaluation": result.get("cpu_seconds_per_evaluation") or "",
        "dir": task.out.relative_to(out).as_posix(),
    } | (damage_cells(task.config.damage, result) if task.config.damage else {}) \
      | ({"resets": result.get("resets", 0)} if task.config.protocol.on_fall == "right" else {})


def stats_rows(rows: list, seed: int = 0) -> list:
    """Per setting: every SCOPE arm against every baseline (stats.compare, one-sided: SCOPE
    greater, the paper's claim), then every other SCOPE arm against the study's first one (its
    reference keep, two-sided: does the keep or the sparsity matter, either way). Where the
    optimizer is a grid axis, each SCOPE arm's optimizers against each other (two-sided: which
    one the arm prefers; findings.across_rows). Where a setting has a damage, the damage's own
    measures (benchmarks.analysis.damage.damage_stats). Holm's correction across every comparison
    of the study."""
    out = []
    for setting in dict.fromkeys(r["setting"] for r in rows):
        arms = {}
        for r in rows:
            if r["setting"] == setting:
                arms.setdefault(r["arm"], []).append(float(r["final_best"]))
        baselines = [a for a in arms if parse_arm(a).kind != "scope"]
        scope = [a for a in arms if a not in baselines]
        if baselines and scope:
            out += [{"setting": setting, **row} for row in stats.compare(arms, baselines, seed=seed)]
        if len(scope) > 1:
            within = {a: arms[a] for a in scope}
            out += [{"setting": setting, **row}
                    for row in stats.compare(within, scope[:1], seed=seed, alternative="two-sided")]
    out += _across_optimizers(rows, seed)
    out += damage_stats(rows, seed)
    stats.holm_tested(out)
    return out


def _across_optimizers(rows: list, seed: int) -> list:
    """Each SCOPE arm under every optimizer against itself under each earlier one (two-sided),
    within each combination of the other grid axes; none where the study ran one optimizer."""
    cells: dict = {}   # (other axes' label, arm) -> optimizer -> final bests
    for r in rows:
        axes = Study.axes_of(r["setting"])
        if "optimizer" in axes and parse_arm(r["arm"]).kind == "scope":
            rest = ",".join(f"{k}={v}" for k, v in axes.items() if k != "optimizer")
            cells.setdefault((rest, r["arm"]), {}).setdefault(axes["optimizer"], []).append(float(r["final_best"]))
    out = []
    for (rest, arm), by_optimizer in cells.items():
        names = list(by_optimizer)
        setting = findings.across_setting(rest)
        for i in range(len(names) - 1):
            later = {findings.by_optimizer(arm, o): by_optimizer[o] for o in names[i:]}
            for row in stats.compare(later, [findings.by_optimizer(arm, names[i])], seed=seed, alternative="two-sided"):
                out.append({"setting": setting, **row})
    return out


def check_tables(folder: Path) -> None:
    """TrialError unless the published folder's results.csv and stats.csv are, byte for byte,
    the tables of its records (each row from its record's result.json, as the run wrote it),
    where it publishes tables and a record of each trial of its study.toml."""
    folder = Path(folder)
    study = load_study(config=folder / "study.toml")   # the whole published study, whatever part reruns
    tasks = study.tasks(folder)
    if not (folder / "results.csv").is_file() or not all(recorded(t.out) for t in tasks):
        return
    rows = []
    for task in tasks:
        try:
            result = json.loads(read_regular(task.out / "result.json", LIMIT_BYTES))
            rows.append(results_row(task, result, folder))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise TrialError(f"{task.out / 'result.json'}: not a trial's result ({e})") from None
    for name, columns, table in (("results.csv", result_columns(study), rows),
                                 ("stats.csv", stats_columns(study), stats_rows(rows, study.seed))):
        text = csv_text(columns, table)
        published = read_regular(folder / name, LIMIT_BYTES).decode(errors="replace")
        if published != text:
            ours, theirs = text.splitlines(), published.splitlines()
            line = next((i for i, (a, b) in enumerate(zip(ours, theirs)) if a != b), min(len(ours), len(theirs)))
            raise TrialError(f"{folder / name}:{line + 1}: not the table of the study's records (they give "
                             f"{(ours[line] if line < len(ours) else 'no line')[:120]!r})")
