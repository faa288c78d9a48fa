"""A finished trial's files as one consistent whole, without simulating anything.

The optimizer sees of an evaluation only what the log records of it (its fitness and the loop's
measures), and draws from its own seeded stream; so the log, told back to a fresh optimizer of
the trial, gives again every individual asked, the best genome and its fitness, and the figures
of every optimizer step. A trial is consistent when that replay gives its best.npz genome, its
result.json's figures and its steps log byte for byte, and every row's fitness follows from the
row's distance, stability ratio and fall as the trial's fitness rule scores them; and its
result.json's figures are numbers of their kind, in their range, of the trial it names.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from . import logs
from .. import optimizers
from .evaluation import score


class Inconsistent(ValueError):
    """The trial's files disagree; the message names the file and the first disagreement."""


# result.json's figures: (type, whether it may be missing (a trial of an earlier version), least value)
_FIGURES = {"final_best": (float, False, 0.0), "best_fitness": (float, False, None), "evaluations": (int, False, 1),
            "generations": (int, True, 0), "wall_seconds": (float, False, 0.0),
            "seconds_per_evaluation": (float, True, 0.0), "cpu_seconds_per_evaluation": (float, True, 0.0),
            "batch": (int, True, 1), "refined_frames": (int, True, 0)}


def check_result(path: Path, result: dict, config) -> None:
    """Inconsistent unless result.json's figures are numbers of their kind in their range, and it
    names the trial's arm, index, seed and generations."""
    for key, (kind, optional, least) in _FIGURES.items():
        value = result.get(key)
        if value is None and optional:
            continue
        number = isinstance(value, (int, float) if kind is float else int) and not isinstance(value, bool)
        if not (number and np.isfinite(value) and (least is None or value >= least)):
            raise Inconsistent(f"{path}: {key} {value!r} is not a finite {kind.__name__}"
                               + ("" if least is None else f" of at least {least:g}"))
    falls = result.get("falls")
    if falls is not None and not (isinstance(falls, int) and not isinstance(falls, bool) and falls >= 0):
        raise Inconsistent(f"{path}: falls {falls!r} is not a count")
    own = {"arm": config.arm, "trial": config.trial, "seed": config.seed, "generations": config.ga.generations}
    for key, value in own.items():
        if key in result and result[key] != value:
            raise Inconsistent(f"{path}: {key} {result[key]!r} is not the trial's {value!r}")


def check_rows(config, log: np.ndarray, path: Path) -> None:
    """Inconsistent unless every row's ratio is a count of frames of the window and its fitness is
    what the trial's rule scores its distance, ratio and fall."""
    frames = config.protocol.rules().evaluation_frames
    ratio, distance = log["StabilityRatio"], log["DistanceDifference"]
    stable = np.round(ratio * frames)
    fell = log[logs.FELL].astype(bool) if logs.FELL in log.dtype.names else np.zeros(len(log), bool)
    checks = (
        ("StabilityRatio", (ratio < 0) | (ratio > 1) | (stable / frames != ratio),
         f"is not a count of the window's {frames} frames divided by {frames}"),
        ("DistanceDifference", distance < 0, "is negative"),
        ("DistanceDifference", config.protocol.fall_scores_zero & fell & (distance != 0),
         "is not 0 in a fallen evaluation, which fall_scores_zero scores 0"),
        ("Fitness", score(distance, ratio, config.protocol.fitness) != log["Fitness"],
         f"is not what fitness={config.protocol.fitness!r} scores the row's distance and ratio"),
    )
    for column, bad, why in checks:
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise Inconsistent(f"{path}:{i + 2}: {column} {log[column][i]!r} {why}")


def replay(configs: list, trial_logs: list, genome_size: int) -> list[dict]:
    """Tell each trial's log (configs alike but for seed and trial) to a fresh optimizer of it,
    all in one batch; per trial: the best genome and fitness, the generation reached, whether
    each row's Generation and Individual are the optimizer's, and its steps log's text."""
    cfg, B = configs[0], len(configs)
    optimizer = optimizers.make(cfg.ga, genome_size, seeds=[c.streams()[0] for c in configs],
                                init=optimizers.GENE_RANGE)
    figures = list(optimizer.step_figures())
    steps = [logs.step_header(figures) if figures else None for _ in range(B)]
    table = np.stack(trial_logs)   # (B, rows): every log has the trial's evaluations (checked before)
    fitness = torch.from_numpy(np.ascontiguousarray(table["Fitness"]))
    has_fell = logs.FELL in table.dtype.names
    placed = np.ones(B, dtype=bool)
    for i in range(table.shape[1]):
        optimizer.ask()   # then, before the tell, the asked one's generation and 1-based slot (as the loop logs them)
        generation, slot = optimizer.generation, (optimizer.slot + 1).cpu().numpy()
        placed &= (table["Generation"][:, i] == generation) & (table["Individual"][:, i] == slot)
        row = table[:, i]
        optimizer.tell(fitness[:, i].contiguous(), measures={
            "distance": row["DistanceDifference"], "stability_ratio": row["StabilityRatio"],
            "fell": row[logs.FELL].astype(bool) if has_fell else np.zeros(B, dtype=bool)})
        if figures and optimizer.generation != generation:
            values = optimizer.step_figures()
            for b in range(B):
                steps[b] += logs.format_step_row(generation, [values[name][b] for name in figures])
    genomes, best = optimizer.best_genome.cpu().numpy(), optimizer.best_fitness.cpu().numpy()
    return [{"genome": genomes[b], "best_fitness": float(best[b]), "generation": optimizer.generation,
             "placed": bool(placed[b]), "steps": steps[b]} for b in range(B)]


def check_replay(d: Path, replayed: dict, result: dict, best: dict, steps_name: str) -> None:
    """Inconsistent unless the trial in d (its result.json, best.npz arrays `best`, steps log)
    is what the replay of its log gave."""
    genome = np.asarray(best["genome"])
    checks = (
        (replayed["placed"], "log.csv", "its Generation and Individual columns are not the optimizer's order"),
        (genome.shape == replayed["genome"].shape and np.array_equal(genome, replayed["genome"]), "best.npz",
         f"its genome ({genome.size} genes) is not the best one the log's fitness selects"),
        (float(best["fitness"]) == replayed["best_fitness"], "best.npz",
         f"fitness {float(best['fitness'])!r} is not the log's best {replayed['best_fitness']!r}"),
        (int(best["generation"]) == replayed["generation"], "best.npz",
         f"generation {int(best['generation'])} is not the {replayed['generation']} the log reaches"),
        (float(best["best_distance"]) == result["final_best"], "best.npz",
         f"best_distance {float(best['best_distance'])!r} is not result.json's final_best"),
        (result["best_fitness"] == replayed["best_fitness"], "result.json",
         f"best_fitness {result['best_fitness']!r} is not the log's best {replayed['best_fitness']!r}"),
    )
    for ok, name, why in checks:
        if not ok:
            raise Inconsistent(f"{d / name}: {why}")
    path = d / steps_name
    if replayed["steps"] is None:
        if path.exists():
            raise Inconsistent(f"{path}: the trial's optimizer writes no steps log")
    else:
        if not path.is_file():
            raise Inconsistent(f"{path}: missing; the trial's optimizer writes one")
        if logs.read_text(path) != replayed["steps"]:
            raise Inconsistent(f"{path}: not the figures of the optimizer's steps that the log replays into")
