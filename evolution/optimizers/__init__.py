"""Optimizers behind one ask/tell seam, batched over the trials of one batch.

The trial loop builds its optimizer only through `make` and uses only the members of
`Optimizer`: it asks one individual per trial, evaluates it on the running robot, and tells
its fitness (higher is better) with the figures the loop measured for it. Every optimizer is
asked exactly ``population + 2 * generations`` times per trial, so each gets the SSGA's budget.

- ``ssga``: the steady-state GA of method section 6 (`evolution.optimizers.ssga.SSGA`, unchanged).
- ``cmaes``: CMA-ES from CyberAgent's `cmaes` (`evolution.optimizers.cmaes`).
- ``map-elites``: MAP-Elites from pyribs (`evolution.optimizers.map_elites`).
"""
from typing import Protocol

import numpy as np
import torch


__all__ = ["GENE_RANGE", "NAMES", "Optimizer", "make"]

NAMES = ("ssga", "cmaes", "map-elites")
GENE_RANGE = (-1.0, 1.0)   # the initial individuals' genes are uniform in it (method section 6)


class Optimizer(Protocol):
    """B = len(seeds) independent optimizers, one per trial, stepped together."""
    step_name: str              # what one log "generation" is for this optimizer
    generation: int             # the optimizer's own step of the pending individual (log column)
    slot: torch.Tensor          # (B,) long: 0-based index of the pending individual in its step
    best_genome: torch.Tensor   # (B, G) best told so far
    best_fitness: torch.Tensor  # (B,)

    def ask(self) -> torch.Tensor:
        """(B, G): the next individual per trial."""

    def tell(self, fitness: torch.Tensor, measures: dict[str, np.ndarray] | None = None) -> None:
        """Fitness (B,) of the last asked individuals, higher is better; `measures`: the
        per-evaluation figures the loop computed ("distance", "stability_ratio", ... (B,) each)."""

    def step_figures(self) -> dict[str, np.ndarray]:
        """Figures of the optimizer's last finished step, name -> (B,), which the loop writes to
        each trial's steps log (steps.csv) whenever `generation` advances; {} (no steps log)
        where the log's columns say all (ssga, cmaes). The names are the same at every call."""

    def trial_state_dicts(self) -> list[dict]:
        """One dict per trial of numpy arrays / numbers: the whole state, generators included."""

    def load_trial_state_dicts(self, states: list[dict]) -> None:
        """Restore the batch from one `trial_state_dicts` entry per trial, in order."""


def make(ga, genome_size: int, *, seeds: list[int], init: tuple[float, float], dtype=torch.float64,
         device="cpu") -> Optimizer:
    """One independent optimizer per seed (trial) of the batch, of the trial configuration's GA
    part `ga` (evolution.trial.config.GAConfig, whose rules evolution.optimizers.rules holds): its
    optimizer, population, tournament and mutation figures (the SSGA's; the other optimizers
    take the library's defaults) and ``init`` as the gene range."""
    if ga.optimizer == "ssga":
        from .ssga import SSGA
        return SSGA(genome_size, ga.population, ga.tournament, ga.mutation_rate, ga.mutation_scale, init,
                    seeds=seeds, batch=len(seeds), device=device, dtype=dtype)
    if ga.optimizer == "cmaes":
        from .cmaes import CMAES
        return CMAES(genome_size, seeds=seeds, init=init, dtype=dtype, device=device)
    if ga.optimizer == "map-elites":
        from .map_elites import MapElites
        return MapElites(genome_size, seeds=seeds, population=ga.population, init=init, dtype=dtype, device=device)
    raise ValueError(f"optimizer={ga.optimizer!r}: must be one of {', '.join(NAMES)}")
