"""MAP-Elites from pyribs, one independent archive, emitter and scheduler per trial of the batch.

- The behaviour descriptor is the evaluation's stability ratio (the share of its frames with the
  centre of mass above the support polygon, which the trial loop measures for every
  evaluation): a 1-D `GridArchive` of CELLS cells over [0, 1]. It is the one descriptor the
  loop gives today; duty factors or heading change would need new measurements in the loop.
- An `IsoLineEmitter` with pyribs' defaults (iso sigma 0.01, line sigma 0.2, batches of 64),
  clipped to the gene range; it starts from ``population`` genomes drawn uniformly in the
  gene range (the SSGA's initial population), which are its first batch.
- A `Scheduler` over the one emitter.

The never-reset protocol asks one genome at a time from the scheduler's batch and tells the
scheduler the batch when all its evaluations are in. `generation` counts the scheduler's
iterations (0: the initial genomes, then one per batch) and `slot` is the index in the batch;
a trial's last batch may end unfinished when its budget does. The best is the best told, which
is the archive's best elite after every iteration (it is elitist: learning rate 1). `coverage`
and `qd_score` are the archive's, as of its last iteration.
"""
import numpy as np
import torch

import ribs
from ribs.archives import GridArchive
from ribs.emitters import IsoLineEmitter
from ribs.schedulers import Scheduler

from .rules import gene_range, trial_seeds
from .state import BestSoFar, BestViews, check_stamp, generator_state, load_generator_state, stamp

__all__ = ["MapElites", "MEASURE", "CELLS"]

MEASURE = "stability_ratio"   # the loop's name of the descriptor, in tell's measures
CELLS = 20                    # archive cells over the stability ratio's [0, 1], 0.05 wide


def _archive_state(archive: GridArchive) -> dict:
    """A GridArchive's changing state as arrays but its generator (`_generators`): its
    store's fields and occupancy, running objective sum, statistics and best elite.

    pyribs 0.12.2 has no public state API (it supports pickle only), so this reads private
    attributes; `_load_archive_state` checks the layout and the version first. Rows of the
    store not occupied are written as zeros, so that a state is the same bits in every
    process (the library never reads them).
    """
    store, props = archive._store, archive._store._props
    occupied, n = props["occupied"], props["n_occupied"]
    d = {f"archive_{name}": np.where(occupied.reshape(-1, *([1] * (arr.ndim - 1))), arr, 0)
         for name, arr in store._fields.items()}
    listed = props["occupied_list"].astype(np.int64)
    listed[n:] = 0
    stats = archive._stats
    d |= {"archive_occupied": occupied.copy(), "archive_n_occupied": int(n), "archive_occupied_list": listed,
          "archive_updates": np.array(props["updates"], dtype=np.int64),
          "archive_objective_sum": float(archive._objective_sum),
          "archive_best_index": -1 if archive._best_elite is None else int(archive._best_elite["index"]),
          "archive_num_elites": int(stats.num_elites)}
    for name in ("coverage", "qd_score", "norm_qd_score", "obj_max", "obj_mean"):
        value = getattr(stats, name)
        d[f"archive_{name}"] = np.nan if value is None else float(value)
        d[f"archive_{name}_none"] = value is None
    return d


_ARCHIVE_ATTRIBUTES = {"_rng", "_dims", "_solution_dim", "_objective_dim", "_measure_dim", "_store", "_lower_bounds",
                       "_upper_bounds", "_interval_size", "_boundaries", "_epsilon", "_learning_rate",
                       "_threshold_min", "_qd_score_offset", "_best_elite", "_objective_sum", "_stats"}


def _load_archive_state(archive: GridArchive, d: dict) -> None:
    """Set a freshly built GridArchive's changing state from `_archive_state`'s dict."""
    if set(vars(archive)) != _ARCHIVE_ATTRIBUTES:
        raise ValueError(f"ribs {ribs.__version__}: GridArchive's attributes are not the ones this reads")
    store, props = archive._store, archive._store._props
    for name, arr in store._fields.items():
        arr[...] = np.asarray(d[f"archive_{name}"], dtype=arr.dtype).reshape(arr.shape)
    props["occupied"][...] = np.asarray(d["archive_occupied"], dtype=bool)
    props["n_occupied"] = int(d["archive_n_occupied"])
    props["occupied_list"][...] = np.asarray(d["archive_occupied_list"], dtype=props["occupied_list"].dtype)
    props["updates"] = [int(v) for v in np.asarray(d["archive_updates"])]
    dtype = archive.dtypes["objective"]
    archive._objective_sum = dtype.type(float(d["archive_objective_sum"]))
    best = int(d["archive_best_index"])
    if best < 0:
        archive._best_elite = None
    else:
        _, elite = store.retrieve([best])
        archive._best_elite = {k: v[0] for k, v in elite.items()}
    figures = {name: None if bool(d[f"archive_{name}_none"]) else np.asarray(float(d[f"archive_{name}"]), dtype=dtype)
               for name in ("coverage", "qd_score", "norm_qd_score", "obj_max", "obj_mean")}
    archive._stats = type(archive._stats)(num_elites=int(d["archive_num_elites"]), **figures)


def _generators(archive: GridArchive, emitter: IsoLineEmitter) -> tuple[np.random.Generator, np.random.Generator]:
    """The archive's generator (it picks the parents) and the emitter's (its noise): private in
    pyribs 0.12.2; the emitter's generator is its only changing state."""
    return archive._rng, emitter._rng


class MapElites(BestViews):
    """B independent MAP-Elites (len(seeds)), asked and told together, one genome at a time."""

    step_name = "iteration"   # one log generation: one scheduler iteration (a batch of the emitter)

    def __init__(self, genome_size: int, *, seeds, population: int, init=(-1.0, 1.0), dtype=torch.float64,
                 device="cpu"):
        self.genome_size, self.population = int(genome_size), int(population)
        self.low, self.high = gene_range(init)
        if self.population < 1:
            raise ValueError(f"population={self.population}: MAP-Elites needs at least one initial genome")
        self.seeds = trial_seeds(seeds)
        self.dtype, self.device = dtype, torch.device(device)
        self._build()
        B, G = len(self.seeds), self.genome_size
        self._iteration = 0
        self._batch = None                         # (B, n, G) of the iteration in progress
        self._objective, self._measure = [], []    # told so far in it, each (B,)
        self._before_ask = None                    # the generators' states before its ask
        self._awaiting = False
        self.best = BestSoFar(B, G)

    def _build(self):
        G = self.genome_size
        self.archives, self.emitters, self.schedulers = [], [], []
        for seed in self.seeds:
            first, archive_seed, emitter_seed = np.random.SeedSequence(seed).generate_state(3)
            initial = np.random.default_rng(first).uniform(self.low, self.high, (self.population, G))
            archive = GridArchive(solution_dim=G, dims=(CELLS,), ranges=[(0.0, 1.0)], seed=archive_seed)
            emitter = IsoLineEmitter(archive, initial_solutions=initial, bounds=[(self.low, self.high)] * G,
                                     seed=emitter_seed)
            self.archives.append(archive)
            self.emitters.append(emitter)
            self.schedulers.append(Scheduler(archive, [emitter]))

    def _generator_states(self) -> list[dict]:
        states = []
        for a, e in zip(self.archives, self.emitters):
            archive_rng, emitter_rng = _generators(a, e)
            states.append(generator_state(archive_rng, "archive_rng_") | generator_state(emitter_rng, "emitter_rng_"))
        return states

    def _set_generators(self, states: list[dict]) -> None:
        for a, e, s in zip(self.archives, self.emitters, states):
            archive_rng, emitter_rng = _generators(a, e)
            load_generator_state(archive_rng, s, "archive_rng_")
            load_generator_state(emitter_rng, s, "emitter_rng_")

    def ask(self) -> torch.Tensor:
        """(B, G): the next genome of each trial's current batch (a new batch when one is told)."""
        if self._awaiting:
            raise RuntimeError("ask() called twice: tell() the fitness of the last asked genome first")
        if self._batch is None:
            self._before_ask = self._generator_states()
            self._batch = np.stack([s.ask() for s in self.schedulers])
        self._awaiting = True
        return torch.from_numpy(self._batch[:, len(self._objective)].copy()).to(self.device, self.dtype)

    def tell(self, fitness, measures=None) -> None:
        """Fitness (B,) of the last asked genomes (higher is better) and the loop's measures,
        of which MAP-Elites reads MEASURE ((B,) each, finite)."""
        if not self._awaiting:
            raise RuntimeError("tell() called without a pending ask(): call ask() first")
        B = len(self.seeds)
        f = np.asarray(torch.as_tensor(fitness).detach().cpu(), dtype=np.float64).reshape(-1)
        if measures is None or MEASURE not in measures:
            raise ValueError(f"map-elites needs the measure {MEASURE!r} of every evaluation")
        m = np.asarray(measures[MEASURE], dtype=np.float64).reshape(-1)
        if f.shape != (B,) or m.shape != (B,):
            raise ValueError(f"fitness and {MEASURE} have shapes {f.shape} and {m.shape}, expected ({B},)")
        if not (np.isfinite(f).all() and np.isfinite(m).all()):
            raise ValueError(f"map-elites needs finite fitness and {MEASURE} (got {f.tolist()}, {m.tolist()})")
        genes = self._batch[:, len(self._objective)]
        self._objective.append(f)
        self._measure.append(m)
        self.best.update(f, genes)
        self._awaiting = False
        if len(self._objective) == self._batch.shape[1]:
            objective, measure = np.stack(self._objective, 1), np.stack(self._measure, 1)
            for b, scheduler in enumerate(self.schedulers):
                scheduler.tell(objective[b], measure[b][:, None])
            self._iteration += 1
            self._batch, self._before_ask, self._objective, self._measure = None, None, [], []

    @property
    def generation(self) -> int:
        """The scheduler iteration of the pending genome (0: the initial genomes)."""
        return self._iteration

    @property
    def slot(self) -> torch.Tensor:
        """(B,) index of the pending genome (asked, not yet told) in its batch."""
        k = len(self._objective)   # those told: the pending one is next
        return torch.full((len(self.seeds),), k, dtype=torch.long)

    @property
    def coverage(self) -> np.ndarray:
        """(B,) share of the archive's cells that hold an elite."""
        return np.array([float(a.stats.coverage) for a in self.archives])

    @property
    def qd_score(self) -> np.ndarray:
        """(B,) the archive's QD score: the sum of its elites' fitness (offset 0)."""
        return np.array([float(a.stats.qd_score) for a in self.archives])

    def step_figures(self) -> dict:
        """The archive's coverage and qd_score ((B,) each), as of its last iteration."""
        return {"coverage": self.coverage, "qd_score": self.qd_score}

    # ---- checkpoints -------------------------------------------------------------------

    def trial_state_dicts(self) -> list[dict]:
        """One dict per trial: the stamp, the iteration in progress, the best, the archive's
        state and the generators (now, and before the iteration's ask)."""
        G, k = self.genome_size, len(self._objective)
        now = self._generator_states()
        states = []
        for b, (seed, archive) in enumerate(zip(self.seeds, self.archives)):
            pending = self._batch is not None
            s = stamp("map-elites", ribs) | {
                "genome_size": G, "low": self.low, "high": self.high, "seed": seed, "population": self.population,
                "cells": CELLS, "iteration": self._iteration, "awaiting": self._awaiting,
                "batch": self._batch[b].copy() if pending else np.zeros((0, G)),
                "objective": np.array([o[b] for o in self._objective], dtype=np.float64).reshape(k),
                "measure": np.array([m[b] for m in self._measure], dtype=np.float64).reshape(k),
            } | self.best.entries(b) | _archive_state(archive) | now[b]
            if pending:
                s |= {f"ask_{key}": v for key, v in self._before_ask[b].items()}
            states.append(s)
        return states

    def load_trial_state_dicts(self, states) -> None:
        """Restore the batch from one trial_state_dicts entry per trial, in order (ValueError,
        one line, for another optimizer's or library version's state or another trial's)."""
        if len(states) != len(self.seeds):
            raise ValueError(f"{len(states)} optimizer states for a batch of {len(self.seeds)}")
        for s in states:
            check_stamp(s, "map-elites", ribs)
        for s, seed in zip(states, self.seeds):
            for key, mine in (("genome_size", self.genome_size), ("low", self.low), ("high", self.high),
                              ("seed", seed), ("population", self.population), ("cells", CELLS)):
                if float(s[key]) != float(mine):
                    raise ValueError(f"the map-elites state has {key}={s[key]!r} but this optimizer has {mine!r}")
        points = {(int(s["iteration"]), bool(s["awaiting"]), len(s["batch"]), len(s["objective"])) for s in states}
        if len(points) != 1:
            raise ValueError("the trials' map-elites states are at different points of an iteration")
        (iteration, awaiting, n, k), = points
        self._build()
        for archive, s in zip(self.archives, states):
            _load_archive_state(archive, s)
        self._batch, self._before_ask = None, None
        if n:   # the scheduler asked this batch: ask it again from the generators it started from
            self._before_ask = [{key[4:]: v for key, v in s.items() if key.startswith("ask_")} for s in states]
            self._set_generators(self._before_ask)
            self._batch = np.stack([sch.ask() for sch in self.schedulers])
            stored = np.stack([np.asarray(s["batch"], dtype=np.float64) for s in states])
            if not np.array_equal(self._batch, stored):
                raise ValueError("the map-elites state does not give back its batch: not this archive's state")
        self._set_generators(states)
        self._iteration, self._awaiting = iteration, awaiting
        self._objective = [np.array([float(s["objective"][i]) for s in states]) for i in range(k)]
        self._measure = [np.array([float(s["measure"][i]) for s in states]) for i in range(k)]
        self.best.load(states)
