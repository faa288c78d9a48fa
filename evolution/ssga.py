"""Steady-state genetic algorithm of method section 6, batched over B independent trials.

Protocol (evosax-like ask / tell over explicit state)::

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

Each GA draws only from its own CPU ``torch.Generator`` seeded with its entry of
``seeds``, so a trial's run does not depend on B or on its neighbours in the batch.
Draws are made on the CPU and then moved to ``device``.
"""

import operator

import torch

from . import operators as ops

_CONFIG = ("genome_size", "population_size", "tournament_size", "batch",
           "mutation_rate", "mutation_scale", "init_low", "init_high")
_TENSORS = ("population", "fitness", "best_fitness", "best_genome", "children",
            "tournament", "ranked", "cut", "rng")


def _view(key, doc):
    return property(lambda self: self._s[key].clone(), doc=doc)


class SSGA:
    def __init__(self, genome_size, population=100, tournament=5, mutation_rate=0.003,
                 mutation_scale=0.5, init=(-1.0, 1.0), seeds=None, batch=1, device=None,
                 dtype=torch.float64, seed=None):
        """``seeds``: one integer per trial (default 0..batch-1); ``seed=S`` for one GA is the
        same as ``seeds=[S]``."""
        if seed is not None:
            if seeds is not None:
                raise ValueError("give seed= (one GA) or seeds= (a batch), not both")
            seeds = [seed]
        genome_size, population, tournament, batch = (
            _whole(genome_size, "genome_size"), _whole(population, "population"),
            _whole(tournament, "tournament"), _whole(batch, "batch"))
        low, high = (float(v) for v in init)
        seeds = list(range(batch)) if seeds is None else [_whole(s, "seed") for s in seeds]
        checks = [
            (genome_size >= 2, f"genome_size={genome_size}: crossover needs at least 2 genes"),
            (tournament >= 2, f"tournament={tournament}: needs at least 2 to pick two parents"),
            (population >= tournament,
             f"population={population} < tournament={tournament}: cannot draw that many "
             "distinct individuals"),
            (batch >= 1, f"batch={batch}: needs at least one GA"),
            (0.0 <= mutation_rate <= 1.0,
             f"mutation_rate={mutation_rate}: a probability must lie in [0, 1]"),
            (0.0 <= mutation_scale < float("inf"),
             f"mutation_scale={mutation_scale}: a standard deviation must be finite and >= 0"),
            (low < high, f"init=({low}, {high}): low must be below high"),
            (len(seeds) == batch, f"len(seeds)={len(seeds)} but batch={batch}: one seed per GA"),
        ]
        for ok, reason in checks:
            if not ok:
                raise ValueError(reason)

        self.genome_size, self.population_size, self.tournament_size = (
            genome_size, population, tournament)
        self.batch, self.device, self.dtype = batch, torch.device(device or "cpu"), dtype
        self.mutation_rate, self.mutation_scale = float(mutation_rate), float(mutation_scale)
        self.init_low, self.init_high = low, high

        self._rngs = [torch.Generator().manual_seed(s) for s in seeds]
        # Scale on the CPU too, so the initial genomes are the same bits on every device.
        pop = torch.stack([torch.rand(population, genome_size, generator=g, dtype=dtype)
                           for g in self._rngs]) * (high - low) + low
        B, P, G, k = batch, population, genome_size, tournament
        nan = float("nan")
        self._s = {
            "population": pop.to(self.device),
            "fitness": torch.full((B, P), nan, dtype=dtype, device=self.device),
            "best_fitness": torch.full((B,), -float("inf"), dtype=dtype, device=self.device),
            "best_genome": torch.full((B, G), nan, dtype=dtype, device=self.device),
            "children": torch.full((B, 2, G), nan, dtype=dtype, device=self.device),
            "tournament": torch.full((B, k), -1, dtype=torch.long, device=self.device),
            "ranked": torch.full((B, k), -1, dtype=torch.long, device=self.device),
            "cut": torch.zeros(B, dtype=torch.long, device=self.device),
        }
        self._generation, self._individual, self._awaiting = 0, 0, False

    # ---- protocol ---------------------------------------------------------------------

    def ask(self):
        """The next individual to evaluate, (B, genome_size)."""
        if self._awaiting:
            raise RuntimeError("ask() called twice: tell() the fitness of the last asked "
                               "individual first")
        if self._generation == 0:
            genes = self._s["population"][:, self._individual]
        else:
            if self._individual == 0:
                self._breed()
            genes = self._s["children"][:, self._individual]
        self._awaiting = True
        return genes.clone()

    def tell(self, fitness):
        """Fitness (B,) of the individual returned by the last ask() (higher is better); a
        plain number when the batch is 1."""
        if not self._awaiting:
            raise RuntimeError("tell() called without a pending ask(): call ask() first")
        f = torch.as_tensor(fitness, dtype=self.dtype).to(self.device)
        if f.ndim == 0 and self.batch == 1:
            f = f.reshape(1)
        if f.shape != (self.batch,):
            raise ValueError(f"fitness has shape {tuple(f.shape)}, expected ({self.batch},)")
        s, rows, i = self._s, torch.arange(self.batch, device=self.device), self._individual
        if self._generation == 0:
            genes = s["population"][:, i]
            s["fitness"][:, i] = f
        else:
            slot, genes = s["ranked"][:, -1 - i], s["children"][:, i]   # worst, then 2nd worst
            s["population"][rows, slot] = genes
            s["fitness"][rows, slot] = f
        better = f > s["best_fitness"]                                   # NaN never wins
        s["best_fitness"] = torch.where(better, f, s["best_fitness"])
        s["best_genome"] = torch.where(better.unsqueeze(-1), genes, s["best_genome"])

        self._awaiting = False
        self._individual += 1
        if self._individual == (self.population_size if self._generation == 0 else 2):
            self._generation, self._individual = self._generation + 1, 0

    def _breed(self):
        """Tournament, crossover and mutation for one generation of every GA."""
        draws = [self._draw(g) for g in self._rngs]                      # B small CPU draws
        idx, cut, mask, step = (torch.stack(d).to(self.device) for d in zip(*draws))
        s, rows = self._s, torch.arange(self.batch, device=self.device).unsqueeze(-1)
        ranked = idx.gather(1, ops.rank(s["fitness"][rows, idx]))
        parents = s["population"][rows, ranked[:, :2]]                   # (B, 2, G)
        kids = torch.stack(ops.single_point_crossover(parents[:, 0], parents[:, 1], cut), 1)
        s["children"] = ops.mutate(kids, mask, step)
        s["tournament"], s["ranked"], s["cut"] = idx, ranked, cut

    def _draw(self, g):
        # Fixed order per generation: tournament, cut, mutation mask and steps.
        idx = ops.draw_tournament(g, self.population_size, self.tournament_size)
        cut = ops.draw_cut(g, self.genome_size)
        mask, step = ops.draw_mutation(g, (2, self.genome_size), self.mutation_rate,
                                       self.mutation_scale, self.dtype)
        return idx, cut, mask, step

    # ---- read-only views --------------------------------------------------------------

    @property
    def generation(self):
        """0 during the initial evaluations, then 1, 2, ... (of the next ask or pending tell)."""
        return self._generation

    @property
    def individual(self):
        """Index within the generation: 0..P-1 in generation 0, then 0/1 for the children."""
        return self._individual

    @property
    def slot(self):
        """(B,) population slot that the pending (asked, not yet told) individual fills."""
        if self._generation == 0:
            return torch.full((self.batch,), self._individual, dtype=torch.long)
        return self._s["ranked"][:, -1 - self._individual].clone()

    # Copies, so callers cannot change the GA's state by writing into them.
    best_fitness = _view("best_fitness", "(B,) best fitness told so far (-inf before any).")
    best_genome = _view("best_genome", "(B, G) genome of best_fitness, replaced children "
                        "included (NaN before any).")
    population_genomes = _view("population", "(B, P, G) current population.")
    population_fitness = _view("fitness", "(B, P); NaN for initial individuals not yet told.")
    last_tournament = _view("tournament", "(B, k) indices of the last tournament in draw "
                            "order (-1 before the first).")
    last_cut = _view("cut", "(B,) crossover cut of the last generation (0 before the first).")

    # ---- state ------------------------------------------------------------------------

    def state_dict(self):
        """Plain CPU tensors and Python numbers: fits torch.save (weights_only) and savez."""
        d = {name: getattr(self, name) for name in _CONFIG}
        d.update({k: v.cpu().clone() for k, v in self._s.items()})
        d["rng"] = torch.stack([g.get_state() for g in self._rngs])
        d.update(generation=self._generation, individual=self._individual,
                 awaiting=self._awaiting)
        return d

    def load_state_dict(self, d):
        """Restore a state_dict (values may be tensors or numpy arrays, as from np.load)."""
        missing = [k for k in _CONFIG + _TENSORS + ("generation", "individual", "awaiting")
                   if k not in d]
        if missing:
            raise KeyError(f"state is missing {missing}")
        for name in _CONFIG:
            if float(d[name]) != float(getattr(self, name)):
                raise ValueError(f"state has {name}={d[name]!r} but this SSGA has "
                                 f"{getattr(self, name)!r}")
        pop = torch.as_tensor(d["population"])
        if pop.dtype != self.dtype:
            raise ValueError(f"state has dtype {pop.dtype} but this SSGA has {self.dtype}")
        for k in self._s:
            self._s[k] = torch.as_tensor(d[k]).to(self._s[k].dtype).to(self.device).clone()
        for g, st in zip(self._rngs, torch.as_tensor(d["rng"])):
            g.set_state(st.to(torch.uint8).clone())
        self._generation, self._individual = int(d["generation"]), int(d["individual"])
        self._awaiting = bool(d["awaiting"])


def _whole(value, name):
    try:
        return operator.index(value)
    except TypeError:
        raise ValueError(f"{name}={value!r}: must be an integer") from None
