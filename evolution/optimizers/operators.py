"""Genetic operators of the steady-state GA (method section 6) as small functions.

The draw_* functions consume one GA's CPU ``torch.Generator`` in a fixed order and
nothing else, so a GA's stream never depends on who else shares the batch. The other
functions are pure and batched over leading dimensions.
"""

import torch


def draw_tournament(generator, population, k):
    """k distinct indices into a population of ``population``, uniformly at random."""
    return torch.randperm(population, generator=generator)[:k]


def draw_cut(generator, genome_size):
    """Single-point crossover cut, uniform in 1..genome_size-1 (both children mix)."""
    return torch.randint(1, genome_size, (1,), generator=generator)[0]


def draw_mutation(generator, shape, rate, scale, dtype):
    """Per-gene mutation mask (probability ``rate``) and steps N(0, scale^2).

    Drawn densely whatever the rate, so the stream does not depend on it."""
    mask = torch.rand(shape, generator=generator, dtype=dtype) < rate
    step = torch.randn(shape, generator=generator, dtype=dtype) * scale
    return mask, step


def rank(fitness):
    """Indices that order ``fitness`` (..., k) best first.

    Stable, so ties keep their order along the last dimension (the draw order of the
    tournament); NaN counts as the worst fitness."""
    key = torch.where(torch.isnan(fitness), -torch.inf, fitness)
    return torch.argsort(key, dim=-1, descending=True, stable=True)


def single_point_crossover(a, b, cut):
    """Two children of parents a, b (..., G) cut at ``cut`` (...,):
    child1 = a[:c] + b[c:], child2 = b[:c] + a[c:]."""
    head = torch.arange(a.shape[-1], device=a.device) < cut.unsqueeze(-1)
    return torch.where(head, a, b), torch.where(head, b, a)


def mutate(x, mask, step):
    """x plus step where mask is set; genes left alone stay bit-identical."""
    return torch.where(mask, x + step, x)
