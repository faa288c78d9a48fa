"""Distances that compare across robots, and the plain statement that a study's robots mostly
fell: a report of fallen robots must not read like a result.

A distance in metres says little across bodies (the Mantis is 2.4 m long, solo12 0.39 m); the
report gives each robot's body length (dynamics.body) and the final best distances in body
lengths per evaluation too. Where more than MOSTLY_FELL of a study's evaluations fell, the
findings open with that, and the figures' captions call the best individual's motion what it is.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from benchmarks.analysis import markdown
from dynamics.body import body_length

__all__ = ["MOSTLY_FELL", "FELL_WALK", "reset_columns", "fallen_share", "mostly_fell", "warning", "distances_section"]

MOSTLY_FELL = 0.5
# walk.gif's caption where most evaluations fell
FELL_WALK = ("The replay that moves farthest of the arms' replays below (each arm's best trial, its best "
             "genome replayed from a standing start for one evaluation), a 3-D stick figure from the recorded "
             "base pose and joint angles. Most evaluations of this study fell: this is a fallen robot's "
             "motion, not a walk.")


def reset_columns(study) -> tuple:
    """results.csv's ("resets",) where a setting of the study rights fallen robots, else ()."""
    return ("resets",) if any(setting.get("on_fall") == "right" for _, setting in study.grid()) else ()


def fallen_share(table: list) -> float | None:
    """Fallen evaluations over all evaluations of the trials that recorded falls; None if none did."""
    known = [(int(r["falls"]), int(r["evaluations"])) for r in table if r.get("falls") not in ("", None)]
    total = sum(n for _, n in known)
    return sum(f for f, _ in known) / total if total else None


def mostly_fell(table: list) -> bool:
    share = fallen_share(table)
    return share is not None and share > MOSTLY_FELL


def warning(table: list) -> list:
    """The findings' first lines where most evaluations fell, else none."""
    if not mostly_fell(table):
        return []
    known = [r for r in table if r.get("falls") not in ("", None)]
    falls, evaluations = sum(int(r["falls"]) for r in known), sum(int(r["evaluations"]) for r in known)
    return [f"> **Most evaluations fell: {falls:,} of {evaluations:,} ({100 * falls / evaluations:.0f} %).** "
            "The robots lay on the ground or turned over in most of them, so the distances in this report "
            "are mostly those of fallen robots, not of walking gaits, and the comparisons between arms say "
            "nothing about walking.", ""]


@lru_cache(maxsize=32)
def _length(physics) -> float:
    return body_length(physics.load_robot())


def distances_section(table: list, config_of) -> list:
    """Per robot and gait space: body length, median final best in metres and in body lengths per
    evaluation, fallen evaluations and resets. config_of(trial dir) -> its TrialConfig."""
    groups: dict = {}
    for r in table:
        config = config_of(r["dir"])
        key = (config.physics.robot, config.gait.space, config.gait.frequency)
        groups.setdefault(key, (config, []))[1].append(r)
    rows = []
    for (robot, space, _), (config, group) in groups.items():
        length = _length(config.physics)
        best = np.median([float(r["final_best"]) for r in group])
        share = fallen_share(group)
        frequency = config.gait_space().frequency(config.protocol.rules().frequency)
        rows.append((config.load_robot().name, f"`{space}` at {frequency:.3g} Hz", f"{length:.3f}",
                     f"{best:.3f}", f"{best / length:.2f}", "unknown" if share is None else f"{100 * share:.1f} %",
                     f"{sum(int(r.get('resets') or 0) for r in group):,}"))
    header = ("robot", "gait space", "body length (m)", "median final best (m)",
              "median final best (body lengths per evaluation)", "fallen evaluations", "resets")
    return ["## Distances across bodies", "",
            "Body length: the fore-aft extent of the standing robot's hips and feet (dynamics.body). "
            "Resets: evaluations after which a fallen robot was righted in place (settings.on_fall `right`).",
            "", markdown.table(header, rows), ""]
