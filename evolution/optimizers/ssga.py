"""Steady-state genetic algorithm of method section 6, batched over B independent trials.

Protocol (evosax-like: a frozen `SSGAConfig`, an `SSGAState` of tensors, and pure functions
`init`, `ask` and `tell` over them; the class `SSGA` is a thin shell that holds one state)::

    ga = SSGA(genome_size=54, seeds=[s0, s1], batch=2)     # or SSGA(54, seed=s) for one GA
    while ga.generation <= 5000:
        genes = ga.ask()            # (B, G): the next individual to evaluate
        ga.tell(evaluate(genes))    # (B,): its fitness (higher is better)

Generation 0 evaluates the ``population`` initial individuals one at a time, in order.
Each later generation draws ``tournament`` distinct individuals; the two fittest are the
parents (parent 1 the fittest). Ties go to the earlier drawn individual, and NaN fitness
counts as the worst. Single-point crossover gives two children, each gene mutates with
probability ``mutation_rate`` by adding N(0, mutation_scale^2). Child 1 is asked and told
first and replaces the worst of the tournament, child 2 then replaces the second worst,
whatever their fitness.

Each GA draws only from its own CPU ``torch.Generator`` stream seeded with its entry of
``seeds`` (kept in the state as the generator's state tensor), so a trial's run does not
depend on B or on its neighbours in the batch. Draws are made on the CPU and then moved to
``device``.
"""

import dataclasses
import operator
from dataclasses import dataclass

import torch

from . import operators as ops
from .rules import ga_rules, refuse_broken

__all__ = ["SSGA", "SSGAConfig", "SSGAState", "init", "ask", "tell"]


@dataclass(frozen=True)
class SSGAConfig:
    genome_size: int
    population: int = 100
    tournament: int = 5
    batch: int = 1
    mutation_rate: float = 0.003
    mutation_scale: float = 0.5
    init_low: float = -1.0
    init_high: float = 1.0
    dtype: torch.dtype = torch.float64
    device: torch.device = torch.device("cpu")

    def __post_init__(self):
        """The GA's rules (evolution.optimizers.rules), then what only the GA itself needs."""
        refuse_broken(ga_rules(self.population, self.tournament, self.mutation_rate, self.mutation_scale))
        checks = [
            (self.genome_size >= 2, f"genome_size={self.genome_size}: crossover needs at least 2 genes"),
            (self.batch >= 1, f"batch={self.batch}: needs at least one GA"),
            (self.init_low < self.init_high, f"init=({self.init_low}, {self.init_high}): low must be below high"),
        ]
        for ok, reason in checks:
            if not ok:
                raise ValueError(reason)


@dataclass(frozen=True)
class SSGAState:
    """Everything that changes, for B GAs: tensors on the config's device, except `rng`."""
    population: torch.Tensor    # (B, P, G)
    fitness: torch.Tensor       # (B, P); NaN for initial individuals not yet told
    best_fitness: torch.Tensor  # (B,); -inf before any
    best_genome: torch.Tensor   # (B, G); NaN before any
    children: torch.Tensor      # (B, 2, G) of the current generation
    tournament: torch.Tensor    # (B, k) in draw order; -1 before the first
    ranked: torch.Tensor        # (B, k) the tournament, best first
    cut: torch.Tensor           # (B,) crossover cut of the last generation
    rng: torch.Tensor           # (B, n) uint8: each GA's CPU generator state
    generation: int = 0
    individual: int = 0
    awaiting: bool = False      # asked, not yet told


TENSORS = ("population", "fitness", "best_fitness", "best_genome", "children", "tournament", "ranked", "cut")
# The configuration as a state_dict stores it: stored key -> SSGAConfig field.
_CONFIG = {"genome_size": "genome_size", "population_size": "population", "tournament_size": "tournament",
           "batch": "batch", "mutation_rate": "mutation_rate", "mutation_scale": "mutation_scale",
           "init_low": "init_low", "init_high": "init_high"}
_COUNTERS = ("generation", "individual", "awaiting")


def init(config: SSGAConfig, seeds) -> SSGAState:
    """The initial population, uniform in [init_low, init_high), one generator per seed."""
    c = config
    if len(seeds) != c.batch:
        raise ValueError(f"len(seeds)={len(seeds)} but batch={c.batch}: one seed per GA")
    rngs = [torch.Generator().manual_seed(s) for s in seeds]
    # Scale on the CPU too, so the initial genomes are the same bits on every device.
    pop = torch.stack([torch.rand(c.population, c.genome_size, generator=g, dtype=c.dtype)
                       for g in rngs]) * (c.init_high - c.init_low) + c.init_low
    B, P, G, k = c.batch, c.population, c.genome_size, c.tournament
    z = dict(dtype=c.dtype, device=c.device)
    nan = float("nan")
    return SSGAState(
        population=pop.to(c.device), fitness=torch.full((B, P), nan, **z),
        best_fitness=torch.full((B,), -float("inf"), **z), best_genome=torch.full((B, G), nan, **z),
        children=torch.full((B, 2, G), nan, **z),
        tournament=torch.full((B, k), -1, dtype=torch.long, device=c.device),
        ranked=torch.full((B, k), -1, dtype=torch.long, device=c.device),
        cut=torch.zeros(B, dtype=torch.long, device=c.device),
        rng=torch.stack([g.get_state() for g in rngs]))


def ask(config: SSGAConfig, state: SSGAState) -> tuple[torch.Tensor, SSGAState]:
    """The next individual to evaluate (B, genome_size), and the state awaiting its fitness."""
    if state.awaiting:
        raise RuntimeError("ask() called twice: tell() the fitness of the last asked individual first")
    if state.generation == 0:
        genes = state.population[:, state.individual]
    else:
        if state.individual == 0:
            state = _breed(config, state)
        genes = state.children[:, state.individual]
    return genes.clone(), dataclasses.replace(state, awaiting=True)


def tell(config: SSGAConfig, state: SSGAState, fitness: torch.Tensor) -> SSGAState:
    """The state after the fitness (B,) of the last asked individual (higher is better)."""
    if not state.awaiting:
        raise RuntimeError("tell() called without a pending ask(): call ask() first")
    f = torch.as_tensor(fitness, dtype=config.dtype).to(config.device)
    if f.ndim == 0 and config.batch == 1:
        f = f.reshape(1)
    if f.shape != (config.batch,):
        raise ValueError(f"fitness has shape {tuple(f.shape)}, expected ({config.batch},)")
    rows, i = torch.arange(config.batch, device=config.device), state.individual
    population, fit = state.population.clone(), state.fitness.clone()
    if state.generation == 0:
        genes = population[:, i]
        fit[:, i] = f
    else:
        slot, genes = state.ranked[:, -1 - i], state.children[:, i]   # worst, then 2nd worst
        population[rows, slot] = genes
        fit[rows, slot] = f
    better = f > state.best_fitness                                    # NaN never wins
    individual, generation = i + 1, state.generation
    if individual == (config.population if generation == 0 else 2):
        generation, individual = generation + 1, 0
    return dataclasses.replace(
        state, population=population, fitness=fit,
        best_fitness=torch.where(better, f, state.best_fitness),
        best_genome=torch.where(better.unsqueeze(-1), genes, state.best_genome),
        generation=generation, individual=individual, awaiting=False)


def _breed(c: SSGAConfig, state: SSGAState) -> SSGAState:
    """Tournament, crossover and mutation for one generation of every GA."""
    draws, rng = [], []
    for st in state.rng:                                               # B small CPU draws
        g = torch.Generator()
        g.set_state(st.clone())
        # Fixed order per generation: tournament, cut, mutation mask and steps.
        draws.append((ops.draw_tournament(g, c.population, c.tournament),
                      ops.draw_cut(g, c.genome_size),
                      *ops.draw_mutation(g, (2, c.genome_size), c.mutation_rate, c.mutation_scale, c.dtype)))
        rng.append(g.get_state())
    idx, cut, mask, step = (torch.stack(d).to(c.device) for d in zip(*draws))
    rows = torch.arange(c.batch, device=c.device).unsqueeze(-1)
    ranked = idx.gather(1, ops.rank(state.fitness[rows, idx]))
    parents = state.population[rows, ranked[:, :2]]                     # (B, 2, G)
    kids = torch.stack(ops.single_point_crossover(parents[:, 0], parents[:, 1], cut), 1)
    return dataclasses.replace(state, children=ops.mutate(kids, mask, step), tournament=idx, ranked=ranked,
                               cut=cut, rng=torch.stack(rng))


def _view(key, doc):
    return property(lambda self: getattr(self.state, key).clone(), doc=doc)


class SSGA:
    """A thin shell over `init`, `ask` and `tell` that holds the current `state`."""

    step_name = "generation"   # one log generation: the initial population, then two children

    def __init__(self, genome_size, population=100, tournament=5, mutation_rate=0.003,
                 mutation_scale=0.5, init=(-1.0, 1.0), seeds=None, batch=1, device=None,
                 dtype=torch.float64, seed=None):
        """``seeds``: one integer per trial (default 0..batch-1); ``seed=S`` for one GA is the
        same as ``seeds=[S]``."""
        if seed is not None:
            if seeds is not None:
                raise ValueError("give seed= (one GA) or seeds= (a batch), not both")
            seeds = [seed]
        low, high = (float(v) for v in init)
        self.config = SSGAConfig(
            _whole(genome_size, "genome_size"), _whole(population, "population"),
            _whole(tournament, "tournament"), _whole(batch, "batch"), float(mutation_rate),
            float(mutation_scale), low, high, dtype, torch.device(device or "cpu"))
        seeds = list(range(self.config.batch)) if seeds is None else [_whole(s, "seed") for s in seeds]
        self.state = _init(self.config, seeds)

    def __getattr__(self, name):   # the configuration's fields read as the GA's own
        if name in _CONFIG.values() or name in ("dtype", "device"):
            return getattr(self.config, name)
        raise AttributeError(name)

    def ask(self):
        """The next individual to evaluate, (B, genome_size)."""
        genes, self.state = ask(self.config, self.state)
        return genes

    def tell(self, fitness, measures=None):
        """Fitness (B,) of the individual returned by the last ask() (higher is better); a
        plain number when the batch is 1. ``measures`` (the loop's other figures) is not used:
        the GA selects on fitness alone."""
        self.state = tell(self.config, self.state, fitness)

    # ---- read-only views --------------------------------------------------------------

    @property
    def generation(self):
        """0 during the initial evaluations, then 1, 2, ... (of the next ask or pending tell)."""
        return self.state.generation

    @property
    def individual(self):
        """Index within the generation: 0..P-1 in generation 0, then 0/1 for the children."""
        return self.state.individual

    @property
    def slot(self):
        """(B,) population slot that the pending (asked, not yet told) individual fills."""
        if self.state.generation == 0:
            return torch.full((self.config.batch,), self.state.individual, dtype=torch.long)
        return self.state.ranked[:, -1 - self.state.individual].clone()

    # Copies, so callers cannot change the GA's state by writing into them.
    best_fitness = _view("best_fitness", "(B,) best fitness told so far (-inf before any).")
    best_genome = _view("best_genome", "(B, G) genome of best_fitness, replaced children "
                        "included (NaN before any).")
    population_genomes = _view("population", "(B, P, G) current population.")
    population_fitness = _view("fitness", "(B, P); NaN for initial individuals not yet told.")
    last_tournament = _view("tournament", "(B, k) indices of the last tournament in draw "
                            "order (-1 before the first).")
    last_cut = _view("cut", "(B,) crossover cut of the last generation (0 before the first).")

    def step_figures(self) -> dict:
        """None: the GA's steps have no figures of their own beyond the log's."""
        return {}

    # ---- checkpoints: the state written field by field ----------------------------------

    def state_dict(self):
        """Plain CPU tensors and Python numbers: fits torch.save (weights_only) and savez."""
        d = {key: getattr(self.config, name) for key, name in _CONFIG.items()}
        d.update({k: getattr(self.state, k).cpu().clone() for k in TENSORS})
        d["rng"] = self.state.rng.clone()
        d.update({k: getattr(self.state, k) for k in _COUNTERS})
        return d

    def load_state_dict(self, d):
        """Restore a state_dict (values may be tensors or numpy arrays, as from np.load)."""
        missing = [k for k in (*_CONFIG, *TENSORS, "rng", *_COUNTERS) if k not in d]
        if missing:
            raise KeyError(f"state is missing {missing}")
        for key, name in _CONFIG.items():
            if float(d[key]) != float(getattr(self.config, name)):
                raise ValueError(f"state has {key}={d[key]!r} but this SSGA has "
                                 f"{getattr(self.config, name)!r}")
        pop = torch.as_tensor(d["population"])
        if pop.dtype != self.config.dtype:
            raise ValueError(f"state has dtype {pop.dtype} but this SSGA has {self.config.dtype}")
        tensors = {k: torch.as_tensor(d[k]).to(getattr(self.state, k).dtype).to(self.config.device).clone()
                   for k in TENSORS}
        self.state = SSGAState(**tensors, rng=torch.as_tensor(d["rng"]).to(torch.uint8).clone(),
                               generation=int(d["generation"]), individual=int(d["individual"]),
                               awaiting=bool(d["awaiting"]))


    def trial_state_dicts(self) -> list[dict]:
        """One state_dict per GA of the batch, each as a GA of batch 1 gives it, so that a
        trial's checkpoint reads alone or in any batch (load_trial_state_dicts)."""
        d = self.state_dict()
        return [{k: (v[b:b + 1].clone() if k in TENSORS + ("rng",) else v) for k, v in d.items()} | {"batch": 1}
                for b in range(self.config.batch)]

    def load_trial_state_dicts(self, states) -> None:
        """Restore the batch from one batch-1 state_dict per GA, in order (ValueError where they
        are not at the same generation and individual, or are not of batch 1)."""
        if len(states) != self.config.batch:
            raise ValueError(f"{len(states)} GA states for a batch of {self.config.batch}")
        for key in _COUNTERS:
            if len({int(s[key]) for s in states}) != 1:
                raise ValueError(f"the trials' GAs are at different {key}s")
        if any(int(s["batch"]) != 1 for s in states):
            raise ValueError("a trial's GA state must be of batch 1")
        joined = {k: (torch.cat([torch.as_tensor(s[k]) for s in states]) if k in TENSORS + ("rng",) else v)
                  for k, v in states[0].items()}
        self.load_state_dict(joined | {"batch": len(states)})


_init = init   # SSGA.__init__'s parameter `init` (the gene range) shadows the function


def _whole(value, name):
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name}={value!r}: must be an integer") from None
