"""Damaged trials in a study's tables (docs/method.md, section 9): results.csv's damage columns,
and the report's section on them (per damaged setting and arm, the medians of the recovery and
reactivity figures, and how many recovered)."""
from __future__ import annotations

import numpy as np

from evolution.injury import REACTIVITY
from evolution.recovery import FIGURES, LEVEL, SHARE, WINDOW

# A damaged study's rows also carry the damage and its figures (result.json's "damage"), after
# RESULT_COLUMNS; "" where a trial has none, or cannot give one.
DAMAGE_COLUMNS = ("damage", *FIGURES, "reactivity_intact", "reactivity_damaged", "reactivity")

SHOWN = (("level_before", "level before (m)"), ("first_after", "first after (m)"), ("best_after", "best after (m)"),
         ("recovery_evaluations", "evaluations to recover"), ("recovery_minutes", "robot minutes to recover"),
         ("reactivity", "reactivity"))


def damage_columns(study) -> tuple:
    """DAMAGE_COLUMNS where a setting of the study has a damage, else ()."""
    return DAMAGE_COLUMNS if any(setting.get("damage") for _, setting in study.grid()) else ()


def damage_cells(damage: str, result: dict) -> dict:
    """A damaged trial's DAMAGE_COLUMNS, from its result.json."""
    figures = result.get("damage") or {}
    return {"damage": damage} | {k: "" if figures.get(k) is None else figures[k] for k in DAMAGE_COLUMNS[1:]}


def _median(rows: list, key: str) -> str:
    values = [float(r[key]) for r in rows if r.get(key) not in ("", None)]
    return f"{np.median(values):.3g}" if values else "-"


def damage_section(table: list) -> list:
    """Markdown lines of the section ([] where no trial was damaged)."""
    groups = {}
    for r in table:
        if r.get("damage"):
            groups.setdefault((r["setting"], r["arm"], r["damage"]), []).append(r)
    if not groups:
        return []
    header = ("setting", "arm", "damage", "n", "recovered", *(name for _, name in SHOWN))
    rows = [(k[0] or "-", f"`{k[1]}`", f"`{k[2]}`", len(v), sum(r["recovery_evaluations"] not in ("", None) for r in v),
             *(_median(v, key) for key, _ in SHOWN)) for k, v in groups.items()]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return ["## Damage", "",
            f"Medians over each cell's trials (docs/method.md, section 9): the level before is the median "
            f"distance of the {LEVEL} evaluations before the damage; first after, the median of the first "
            f"{WINDOW} after it; a trial has recovered once the median of its last {WINDOW} evaluations "
            f"reaches {SHARE:.0%} of its level before (evaluations and the robot's own minutes from the "
            f"damage, over the trials that recovered); reactivity, the best controller from before the damage "
            f"run {REACTIVITY} evaluations on the damaged robot, as a share of the same on the intact one.", "",
            *lines, ""]
