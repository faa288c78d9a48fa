"""CMA-ES from CyberAgent's `cmaes`, one independent optimizer per trial of the batch.

The library's defaults, with the gene range as the search box:

- population ``4 + floor(3 ln n)`` (the library's default; 18 for SCOPE's 108 genes, 29 for
  the 5,400-gene baselines);
- the mean at the range's centre and ``sigma = (high - low) / 6``, so that mean +- 3 sigma spans
  the range: the rule of Optuna's CmaEsSampler, which drives this library (1/3 on [-1, 1]);
- the range as the library's bounds: a candidate outside is drawn again, up to the library's
  100 draws, then clipped;
- full CMA (`cmaes.CMA`) up to FULL_MAX_GENES genes, the separable variant (`cmaes.SepCMA`,
  a diagonal covariance) above.

It maximises: the library minimises, so it is told negated fitness (NaN as +inf, the worst).
The never-reset protocol asks one candidate at a time (each is evaluated on the running robot
after the previous one) and tells the library a whole generation once its lambda evaluations
are in. `generation` is the library's generation count of the pending candidate and `slot` its
index in that generation; a trial's last generation may end unfinished when its budget does.
"""
import numpy as np
import torch

import cmaes

from .rules import gene_range, trial_seeds
from .state import BestSoFar, BestViews, check_stamp, load_random_state, random_state, stamp

__all__ = ["CMAES", "FULL_MAX_GENES", "library_optimizer"]

# Full CMA costs O(n^3) per candidate in cmaes 0.13.1 (it forms B diag(D), n x n, for every
# draw) and per generation (its eigendecomposition); SepCMA O(n). CPU per evaluation measured by
# `python -m benchmarks.speed.cma_cost` on a 2-core x86-64 machine (AMD EPYC): 0.68 ms at 108 genes,
# 1.7 ms at 160, 8.8 ms at 256, 125 ms at 512 (SepCMA: 0.08 to 0.4 ms), against the 23 ms CPU
# of a reference-protocol evaluation (median of docs/results/medium/results.csv). Up to 160
# genes full CMA adds under a tenth to an evaluation; at 256 it would add over a third.
FULL_MAX_GENES = 160


def library_optimizer(genome_size: int, seed: int, init=(-1.0, 1.0), variant=None):
    """The library's optimizer that runs one trial: `variant` (cmaes.CMA or cmaes.SepCMA; by
    default full CMA up to FULL_MAX_GENES genes) with the settings of this module's docstring."""
    low, high = (float(v) for v in init)
    variant = variant or (cmaes.CMA if genome_size <= FULL_MAX_GENES else cmaes.SepCMA)
    return variant(mean=np.full(genome_size, (low + high) / 2), sigma=(high - low) / 6,
                   bounds=np.tile([low, high], (genome_size, 1)), seed=seed)


def _library_state(opt) -> dict:
    """All of a cmaes optimizer's attributes as arrays and numbers, under "cma<attribute>".

    cmaes has no public state API (it supports pickle only), so this reads its private
    attributes: the whole object (mean, sigma, covariance C with its cached eigenvectors B
    and roots D, the evolution paths p_sigma and pc, generation g, constants) and its
    RandomState. `load_library_state` checks the version that wrote it first. The function-
    value history the library fills generation by generation (_funhist_values, np.empty at
    first) is stored with the entries not yet written as NaN, so that a state is the same
    bits in every process; only should_stop reads it, after all are written.
    """
    d = {}
    for name, value in vars(opt).items():
        key = "cma" + name
        if name == "_rng":
            d.update(random_state(value, "cma_rng_"))
        elif value is None:
            d[key + "_none"] = True
        elif isinstance(value, np.ndarray):
            d[key] = value.copy()
        elif isinstance(value, (bool, int, float)):   # np.float64 is a float
            d[key] = type(value)(value) if isinstance(value, (bool, int)) else float(value)
        else:
            raise TypeError(f"cmaes {cmaes.__version__}: cannot store {type(opt).__name__}.{name} "
                            f"of type {type(value).__name__}")
    history, written = d["cma_funhist_values"], min(opt.generation, opt._funhist_term)
    unwritten = np.ones(opt._funhist_term, dtype=bool)
    unwritten[np.arange(1, written + 1) % opt._funhist_term] = False
    history.reshape(-1, 2)[unwritten] = np.nan
    return d


def _load_library_state(opt, d: dict) -> None:
    """Set every attribute of a freshly built cmaes optimizer from `_library_state`'s dict."""
    names = set(vars(opt))
    stored = {k[3:].removesuffix("_none") for k in d if k.startswith("cma_") and not k.startswith("cma_rng_")}
    if stored != names - {"_rng"}:
        raise ValueError(f"the cmaes state's attributes differ from {type(opt).__name__}'s "
                         f"({sorted(stored ^ (names - {'_rng'}))})")
    for name in names:
        key, fresh = "cma" + name, getattr(opt, name)
        if name == "_rng":
            load_random_state(fresh, d, "cma_rng_")
        elif key + "_none" in d:
            setattr(opt, name, None)
        elif np.ndim(d[key]) > 0 or isinstance(fresh, np.ndarray):
            setattr(opt, name, np.array(d[key], dtype=np.float64 if fresh is None else fresh.dtype))
        elif isinstance(fresh, bool):
            setattr(opt, name, bool(d[key]))
        elif isinstance(fresh, int):
            setattr(opt, name, int(d[key]))
        else:
            setattr(opt, name, type(fresh)(float(d[key])) if fresh is not None else float(d[key]))


class CMAES(BestViews):
    """B independent CMA-ES (len(seeds)), asked and told together, one candidate at a time."""

    step_name = "generation"   # one log generation: the library's, lambda candidates

    def __init__(self, genome_size: int, *, seeds, init=(-1.0, 1.0), dtype=torch.float64, device="cpu"):
        self.genome_size = int(genome_size)
        self.low, self.high = gene_range(init)
        if self.genome_size < 2:
            raise ValueError(f"genome_size={self.genome_size}: CMA-ES needs at least 2 genes")
        self.seeds = trial_seeds(seeds)
        self.dtype, self.device = dtype, torch.device(device)
        self.libraries = [self._new(s) for s in self.seeds]
        self.variant = type(self.libraries[0])
        self.population_size = self.libraries[0].population_size
        B, G = len(self.seeds), self.genome_size
        self._asked = [[] for _ in self.seeds]    # this generation's candidates, per trial
        self._values = [[] for _ in self.seeds]   # their negated fitness, as told
        self._awaiting = False
        self.best = BestSoFar(B, G)

    def _new(self, seed: int):
        return library_optimizer(self.genome_size, seed, (self.low, self.high))

    def ask(self) -> torch.Tensor:
        """(B, G): the next candidate of each trial's CMA-ES."""
        if self._awaiting:
            raise RuntimeError("ask() called twice: tell() the fitness of the last asked candidate first")
        for asked, lib in zip(self._asked, self.libraries):
            asked.append(lib.ask())
        self._awaiting = True
        return torch.from_numpy(np.stack([a[-1] for a in self._asked])).to(self.device, self.dtype)

    def tell(self, fitness, measures=None) -> None:
        """Fitness (B,) of the last asked candidates, higher is better (``measures`` unused)."""
        if not self._awaiting:
            raise RuntimeError("tell() called without a pending ask(): call ask() first")
        f = np.asarray(torch.as_tensor(fitness).detach().cpu(), dtype=np.float64).reshape(-1)
        if f.shape != (len(self.seeds),):
            raise ValueError(f"fitness has shape {f.shape}, expected ({len(self.seeds)},)")
        for values, v in zip(self._values, f):
            values.append(np.inf if np.isnan(v) else -float(v))
        self.best.update(f, np.stack([a[-1] for a in self._asked]))
        self._awaiting = False
        if len(self._asked[0]) == self.population_size:
            for lib, asked, values in zip(self.libraries, self._asked, self._values):
                lib.tell(list(zip(asked, values)))
                asked.clear()
                values.clear()

    @property
    def generation(self) -> int:
        """The library's generation of the pending candidate (0 for the first lambda)."""
        return self.libraries[0].generation

    @property
    def slot(self) -> torch.Tensor:
        """(B,) index of the pending candidate (asked, not yet told) in its generation."""
        k = len(self._asked[0]) - (1 if self._awaiting else 0)
        return torch.full((len(self.seeds),), k, dtype=torch.long)

    def step_figures(self) -> dict:
        """None: a generation's figures beyond the log's (mean, sigma) live in the checkpoint."""
        return {}

    # ---- checkpoints -------------------------------------------------------------------

    def trial_state_dicts(self) -> list[dict]:
        """One dict per trial: the stamp, this adapter's generation in progress and best, and
        the library's whole state (generator included)."""
        G = self.genome_size
        return [stamp("cmaes", cmaes) | {
            "genome_size": G, "low": self.low, "high": self.high, "seed": seed,
            "asked": np.array(asked, dtype=np.float64).reshape(-1, G), "values": np.array(values, dtype=np.float64),
            "awaiting": self._awaiting} | self.best.entries(b) | _library_state(lib)
            for b, (seed, lib, asked, values) in enumerate(zip(self.seeds, self.libraries, self._asked, self._values))]

    def load_trial_state_dicts(self, states) -> None:
        """Restore the batch from one trial_state_dicts entry per trial, in order (ValueError,
        one line, for another optimizer's or library version's state or another trial's)."""
        if len(states) != len(self.seeds):
            raise ValueError(f"{len(states)} optimizer states for a batch of {len(self.seeds)}")
        for s in states:
            check_stamp(s, "cmaes", cmaes)
        for s, seed in zip(states, self.seeds):
            for key, mine in (("genome_size", self.genome_size), ("low", self.low), ("high", self.high),
                              ("seed", seed)):
                if float(s[key]) != float(mine):
                    raise ValueError(f"the cmaes state has {key}={s[key]!r} but this optimizer has {mine!r}")
        if len({(len(s["asked"]), len(s["values"]), bool(s["awaiting"])) for s in states}) != 1:
            raise ValueError("the trials' cmaes states are at different points of a generation")
        libraries = [self._new(seed) for seed in self.seeds]
        for lib, s in zip(libraries, states):
            _load_library_state(lib, s)
        self.libraries = libraries
        self._asked = [list(np.array(s["asked"], dtype=np.float64).reshape(-1, self.genome_size)) for s in states]
        self._values = [[float(v) for v in np.asarray(s["values"], dtype=np.float64)] for s in states]
        self._awaiting = bool(states[0]["awaiting"])
        self.best.load(states)
