"""The GA's settings and their rules, written once. The trial configuration's GA part
(evolution.trial.config.GAConfig) checks them where it is made, and so does a GA built on its own
(evolution.optimizers.ssga.SSGAConfig); the optimizers take the settings the part holds
(evolution.optimizers.make) and check only what is theirs alone (the genome, the seeds, the
gene range)."""
from __future__ import annotations

import numpy as np

from ..io.bounds import BOUNDS


def whole_number(value) -> bool:
    """An int that is not a bool (a setting's integer, as a configuration holds it)."""
    return isinstance(value, int) and not isinstance(value, bool)


def finite_number(value) -> bool:
    """A finite int or float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and bool(np.isfinite(value))


def ga_rules(population, tournament, mutation_rate, mutation_scale) -> list[tuple[bool, str, object, str]]:
    """(holds, setting, value, why not) of each rule of the steady-state GA's settings (method
    section 6), in the order they are checked."""
    return [
        (whole_number(tournament) and tournament >= 2, "tournament", tournament,
         "must be an integer >= 2 (two parents are drawn)"),
        (whole_number(population) and whole_number(tournament) and tournament <= population <= BOUNDS["population"],
         "population", population,
         f"must be an integer from the tournament size {tournament} to {BOUNDS['population']:,}"),
        (finite_number(mutation_rate) and 0 <= mutation_rate <= 1, "mutation_rate", mutation_rate, "must lie in [0, 1]"),
        (finite_number(mutation_scale) and mutation_scale >= 0, "mutation_scale", mutation_scale, "must be >= 0"),
    ]


def refuse_broken(rules) -> None:
    """ValueError naming the setting of the first rule that does not hold."""
    for ok, setting, value, why in rules:
        if not ok:
            raise ValueError(f"{setting}={value!r} {why}")


def gene_range(init) -> tuple[float, float]:
    """(low, high) of the initial genes; ValueError unless low < high."""
    low, high = (float(v) for v in init)
    if not low < high:
        raise ValueError(f"init=({low}, {high}): low must be below high")
    return low, high


def trial_seeds(seeds) -> list[int]:
    """One integer seed per trial of the batch; ValueError for none."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("seeds=[]: needs one seed per trial")
    return seeds
