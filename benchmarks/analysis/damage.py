"""Damaged trials in a study's tables (docs/method.md, section 9): results.csv's damage columns,
the comparisons of stats.csv that measure the damage, the report's section on them (per damaged
setting and arm, the medians of the recovery and reactivity figures, and how many recovered) and
its figure of the drop and the recovery.

The comparisons (each SCOPE arm against each baseline, within each damaged setting; their
`measure` names what they compare, MEASURES):
- `retained`: first_after / level_before, the share of its walking a trial keeps in the first
  WINDOW evaluations after the damage (greater is better);
- `recovery_evaluations`: evaluations from the damage until the rolling median is back at SHARE of
  the level before (less is better); a trial that did not recover counts as the evaluations it had
  left after the damage plus one, after every trial that did (a rank test needs no more);
- `reactivity`: the best controller from before the damage, run on the damaged robot, as a share
  of the same on the intact one (greater is better);
- `best_after`: the best distance from the damage on (greater is better).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.analysis import markdown, plots, stats
from benchmarks.analysis.findings import damage_figure
from benchmarks.harness.study import Study
from dynamics import FRAME
from dynamics.damage import parse
from evolution.trial import logs
from evolution.trial.injury import REACTIVITY
from evolution.trial.protocols import get_protocol
from evolution.trial.recovery import FIGURES, LEVEL, SHARE, WINDOW, strike_evaluation
from scope.arms import parse_arm

MEASURES = {"retained": "greater", "recovery_evaluations": "less", "reactivity": "greater", "best_after": "greater"}
FIGURE = "damage.png"
STAT_COLUMNS = ("measure",)   # stats.csv's column after STATS_COLUMNS where a setting has a damage; "" the final best

# A damaged study's rows also carry the damage and its figures (result.json's "damage"), after
# RESULT_COLUMNS; "" where a trial has none, or cannot give one.
DAMAGE_COLUMNS = ("damage", *FIGURES, "reactivity_intact", "reactivity_damaged", "reactivity")

SHOWN = (("level_before", "level before (m)"), ("first_after", "first after (m)"), ("best_after", "best after (m)"),
         ("recovery_evaluations", "evaluations to recover"), ("recovery_minutes", "robot minutes to recover"),
         ("reactivity", "reactivity"))


def damage_columns(study) -> tuple:
    """DAMAGE_COLUMNS where a setting of the study has a damage, else ()."""
    return DAMAGE_COLUMNS if any(setting.get("damage") for _, setting in study.grid()) else ()


def stat_columns(study) -> tuple:
    """STAT_COLUMNS where a setting of the study has a damage, else ()."""
    return STAT_COLUMNS if damage_columns(study) else ()


def strike(row: dict) -> int:
    """The evaluation a results row's damage strikes in (recovery.strike_evaluation)."""
    frames = get_protocol(row["protocol"]).evaluation_frames
    return strike_evaluation(parse(row["damage"]).strike_frame(int(row["population"]), frames, FRAME), frames)


def measure(row: dict, name: str) -> float | None:
    """A damaged trial's MEASURES figure `name` (None where it has none)."""
    figure = (lambda key: None if row.get(key) in ("", None) else float(row[key]))
    if name == "retained":
        first, level = figure("first_after"), figure("level_before")
        return None if first is None or not level else first / level
    if name == "recovery_evaluations":
        if figure("level_before") is None:
            return None   # no level to recover to
        recovered = figure("recovery_evaluations")
        return recovered if recovered is not None else float(int(row["evaluations"]) - strike(row) + 1)
    return figure(name)


def damage_stats(rows: list, seed: int = 0) -> list:
    """stats.csv's rows that measure the damage: per damaged setting and measure, every SCOPE arm
    against every baseline (stats.compare with the measure's alternative; Holm is the caller's,
    over the whole grid)."""
    out = []
    for setting in dict.fromkeys(r["setting"] for r in rows if r.get("damage")):
        mine = [r for r in rows if r["setting"] == setting]
        for name, alternative in MEASURES.items():
            arms = {}
            for r in mine:
                value = measure(r, name)
                if value is not None:
                    arms.setdefault(r["arm"], []).append(value)
            baselines = [a for a in arms if parse_arm(a).kind != "scope"]
            if baselines and len(baselines) < len(arms):
                out += [{"setting": setting, **row, "measure": name}
                        for row in stats.compare(arms, baselines, seed=seed, alternative=alternative)]
    return out


def intact_setting(setting: str) -> str:
    """The label of a damaged setting's undamaged twin (the same other axes, damage=none)."""
    return ",".join(f"{k}={'none' if k == 'damage' else v}" for k, v in Study.axes_of(setting).items())


def recovery_figure(out: Path, table: list, path: Path) -> bool:
    """Draw the drop and the recovery (plots.recovery of recovery_panels) into `path`; False (and
    no file) where no trial was damaged."""
    panels = recovery_panels(out, table)
    if not panels:
        path.unlink(missing_ok=True)
        return False
    plots.recovery(panels, WINDOW, path)
    return True


def recovery_panels(out: Path, table: list) -> dict:
    """From the trials' logs in `out`, per damaged setting ('DAMAGE (n = TRIALS per arm)'):
    ({(arm, 'damaged' | 'intact'): the median over trials of the rolling median of WINDOW
    evaluations' distances}, the evaluation the damage strikes in); intact is the undamaged
    setting's same arm. Trials of one cell are cut to the shortest; a cell shorter than WINDOW
    evaluations has no line, and a damaged setting without one no panel."""
    damaged = list(dict.fromkeys(r["setting"] for r in table if r.get("damage")))
    panels, read = {}, {}

    def distances(row):   # an undamaged trial's log serves every damage's panel: read it once
        if row["dir"] not in read:
            read[row["dir"]] = logs.read_log(out / row["dir"] / "log.csv")["DistanceDifference"]
        return read[row["dir"]]

    for setting in damaged:
        lines = {}
        for arm in dict.fromkeys(r["arm"] for r in table):
            for kind, label in (("damaged", setting), ("intact", intact_setting(setting))):
                runs = [distances(r) for r in table if r["setting"] == label and r["arm"] == arm]
                n = min((len(run) for run in runs), default=0)
                if n >= WINDOW:   # a trial shorter than the window has no rolling median
                    rolling = np.median(np.lib.stride_tricks.sliding_window_view(
                        np.stack([run[:n] for run in runs]), WINDOW, axis=1), axis=2)
                    lines[arm, kind] = np.median(rolling, axis=0)
        if not any(kind == "damaged" for _, kind in lines):
            continue
        first = next(r for r in table if r["setting"] == setting)
        n = max(sum(r["setting"] == setting and r["arm"] == arm for r in table) for arm, _ in lines)
        panels[f"{first['damage']} (n = {n} per arm)"] = (lines, strike(first))
    return panels


def damage_cells(damage: str, result: dict) -> dict:
    """A damaged trial's DAMAGE_COLUMNS, from its result.json."""
    figures = result.get("damage") or {}
    return {"damage": damage} | {k: "" if figures.get(k) is None else figures[k] for k in DAMAGE_COLUMNS[1:]}


def _median(rows: list, key: str) -> str:
    values = [float(r[key]) for r in rows if r.get(key) not in ("", None)]
    return damage_figure(key, np.median(values)) if values else "-"


def damage_section(table: list, out: Path | None = None) -> list:
    """Markdown lines of the section ([] where no trial was damaged), and its figure
    (out/damage.png, recovery_figure) where `out` holds the trials."""
    groups = {}
    for r in table:
        if r.get("damage"):
            groups.setdefault((r["setting"], r["arm"], r["damage"]), []).append(r)
    if not groups:
        return []
    header = ("setting", "arm", "damage", "n", "recovered", *(name for _, name in SHOWN))
    rows = [(k[0] or "-", f"`{k[1]}`", f"`{k[2]}`", len(v), sum(r["recovery_evaluations"] not in ("", None) for r in v),
             *(_median(v, key) for key, _ in SHOWN)) for k, v in groups.items()]
    return ["## Damage", "",
            f"Medians over each cell's trials (docs/method.md, section 9): the level before is the median "
            f"distance of the {LEVEL} evaluations before the damage; first after, the median of the first "
            f"{WINDOW} after it; a trial has recovered once the median of its last {WINDOW} evaluations "
            f"reaches {SHARE:.0%} of its level before (evaluations and the robot's own minutes from the "
            f"damage, over the trials that recovered); reactivity, the best controller from before the damage "
            f"run {REACTIVITY} evaluations on the damaged robot, as a share of the same on the intact one. "
            f"[stats.csv](stats.csv) compares the arms on the measures {', '.join(f'`{m}`' for m in MEASURES)} "
            "(section Statistics; a trial that did not recover ranks after every one that did).", "",
            markdown.table(header, rows), "", *_figure(table, out)]


def _figure(table: list, out: Path | None) -> list:
    if out is None or not recovery_figure(out, table, out / FIGURE):
        return []
    return [f"![{FIGURE}]({FIGURE})", "",
            f"*{FIGURE}*: the drop and the recovery. Per damage and arm, the median over trials of the rolling "
            f"median of {WINDOW} evaluations' distances (solid), beside the same arm undamaged (dashed); the "
            "dotted line is the evaluation the damage strikes in.", ""]
