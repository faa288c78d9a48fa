"""The optimizer seam (evolution.optimizers): SSGA unchanged behind make(), CMA-ES and MAP-Elites
drive their libraries exactly as the libraries' own loops do, count their steps as the loop logs
them, and resume bit for bit from a checkpoint written with np.savez and read without pickle."""
import io

import cmaes
import numpy as np
import pytest
import torch
from ribs.archives import GridArchive
from ribs.emitters import IsoLineEmitter
from ribs.schedulers import Scheduler

from evolution import optimizers
from evolution.trial.config import GAConfig
from evolution.optimizers.cmaes import FULL_MAX_GENES
from evolution.optimizers.ssga import SSGA

SSGA_SETTINGS = dict(tournament=5, mutation_rate=0.003, mutation_scale=0.5)


def make(name, genes, seeds, population=10):
    """The optimizer `name` as a trial's GA part asks for it."""
    ga = GAConfig(optimizer=name, population=population, **SSGA_SETTINGS)
    return optimizers.make(ga, genes, seeds=list(seeds), init=(-1.0, 1.0))


def sphere(x):
    return (x ** 2).sum(-1)


def rastrigin(x):
    return 10 * x.shape[-1] + (x ** 2 - 10 * np.cos(2 * np.pi * x)).sum(-1)


def descriptor(x):
    """A stand-in for the stability ratio: the first gene mapped onto [0, 1]."""
    return (x[..., 0] + 1) / 2


def step(opt, f=sphere):
    """One ask and tell, maximising -f, as the trial loop does (measures included)."""
    genes = opt.ask()
    x = genes.numpy()
    opt.tell(torch.from_numpy(-f(x)), {"distance": -f(x), "stability_ratio": descriptor(x),
                                        "fell": np.zeros(len(x), dtype=bool)})
    return genes


def through_npz(states):
    """The trials' state dicts written with np.savez and read back with allow_pickle=False."""
    buf = io.BytesIO()
    np.savez(buf, **{f"{b}/{k}": np.asarray(v) for b, s in enumerate(states) for k, v in s.items()})
    buf.seek(0)
    z = np.load(buf, allow_pickle=False)
    return [{k.split("/", 1)[1]: (z[k].item() if z[k].ndim == 0 else z[k]) for k in z.files
             if k.startswith(f"{b}/")} for b in range(len(states))]


def same_bits(a: list[dict], b: list[dict]) -> bool:
    return all(sa.keys() == sb.keys() and all(np.asarray(sa[k]).tobytes() == np.asarray(sb[k]).tobytes()
                                              and np.asarray(sa[k]).dtype == np.asarray(sb[k]).dtype for k in sa)
               for sa, sb in zip(a, b))


def test_names_and_bad_name():
    assert optimizers.NAMES == ("ssga", "cmaes", "map-elites")
    with pytest.raises(ValueError, match="optimizer='cma-es' must be one of ssga, cmaes, map-elites"):
        make("cma-es", 8, [0])


def test_ssga_is_todays_ga_bit_for_bit():
    opt, ga = make("ssga", 54, [3, 4]), SSGA(54, 10, 5, 0.003, 0.5, (-1.0, 1.0), seeds=[3, 4], batch=2)
    assert type(opt) is SSGA and opt.step_name == "generation"
    for _ in range(40):
        genes = opt.ask()
        assert torch.equal(genes, ga.ask())
        opt.tell(-genes.sum(1), {"distance": genes.sum(1).numpy()})
        ga.tell(-genes.sum(1))
    assert torch.equal(opt.best_genome, ga.best_genome) and opt.generation == ga.generation == 16


def library_cma_best(variant, genes, seed, evaluations, f):
    """The library's own loop (cmaes' README): ask population_size candidates, tell them, with
    the adapter's settings; the best value over `evaluations` candidates."""
    opt = variant(mean=np.zeros(genes), sigma=2 / 6, bounds=np.tile([-1.0, 1.0], (genes, 1)), seed=seed)
    best, asked = np.inf, 0
    while asked < evaluations:
        solutions = []
        for _ in range(min(opt.population_size, evaluations - asked)):
            x = opt.ask()
            solutions.append((x, f(x)))
            best = min(best, solutions[-1][1])
        asked += len(solutions)
        if len(solutions) == opt.population_size:
            opt.tell(solutions)
    return best


@pytest.mark.parametrize("genes, variant, f, reached", [
    (20, cmaes.CMA, sphere, 3e-3), (20, cmaes.CMA, rastrigin, 3.0), (200, cmaes.SepCMA, sphere, 12.0)])
def test_cmaes_reaches_what_the_library_reaches(genes, variant, f, reached):
    population, generations = 20, 400   # 820 evaluations
    opt = make("cmaes", genes, [11], population)
    assert opt.variant is variant and (genes <= FULL_MAX_GENES) == (variant is cmaes.CMA)
    for _ in range(population + 2 * generations):
        step(opt, f)
    best = -float(opt.best_fitness[0])
    assert best == library_cma_best(variant, genes, 11, population + 2 * generations, f)
    # from 2.2 (sphere, 20 genes), 22 (sphere, 200) and about 25 (rastrigin) at the mean's spread;
    # measured 1.4e-3, 9.0 and 1.6
    assert best < reached
    assert f(opt.best_genome[0].numpy()) == best


def library_map_elites_best(genes, seed, population, evaluations, f):
    """pyribs' own loop (its README: archive, emitter, scheduler; ask, evaluate, tell), with the
    adapter's settings; the best objective over `evaluations` solutions, coverage, QD score."""
    first, archive_seed, emitter_seed = np.random.SeedSequence(seed).generate_state(3)
    archive = GridArchive(solution_dim=genes, dims=(20,), ranges=[(0.0, 1.0)], seed=archive_seed)
    initial = np.random.default_rng(first).uniform(-1.0, 1.0, (population, genes))
    emitter = IsoLineEmitter(archive, initial_solutions=initial, bounds=[(-1.0, 1.0)] * genes, seed=emitter_seed)
    scheduler = Scheduler(archive, [emitter])
    best, asked = -np.inf, 0
    while asked < evaluations:
        solutions = scheduler.ask()
        objective = -f(solutions[:evaluations - asked])
        best, asked = max(best, objective.max()), asked + len(objective)
        if len(objective) == len(solutions):   # a batch cut short by the budget is not told
            scheduler.tell(objective, descriptor(solutions)[:, None])
    return best, float(archive.stats.coverage), float(archive.stats.qd_score)


@pytest.mark.parametrize("f, reached", [(sphere, 0.3), (rastrigin, 12.0)])
def test_map_elites_reaches_what_the_library_reaches(f, reached):
    genes, population, generations = 10, 20, 400
    opt = make("map-elites", genes, [11], population)
    for _ in range(population + 2 * generations):
        step(opt, f)
    best, coverage, qd = library_map_elites_best(genes, 11, population, population + 2 * generations, f)
    assert float(opt.best_fitness[0]) == best
    assert float(opt.coverage[0]) == coverage and float(opt.qd_score[0]) == qd
    # from about 3.3 (sphere) and 50 (rastrigin) at random; measured 0.18 and 9.0
    assert -best < reached


def test_steps_and_budget_as_the_loop_logs_them():
    """population + 2 * generations asks: cmaes' generation is the library's and slot the index
    in it; map-elites' generation 0 is the initial genomes, then one per batch of 64."""
    population, generations = 10, 60
    assert make("cmaes", 108, [1]).population_size == 4 + int(3 * np.log(108)) == 18   # SCOPE's genome
    opt = make("cmaes", 12, [1, 2], population)
    lam = opt.population_size
    for i in range(population + 2 * generations):
        opt.ask()
        assert (opt.generation, opt.slot.tolist()) == (i // lam, [i % lam] * 2)
        assert opt.libraries[0].generation == i // lam
        opt.tell(torch.tensor([float(i), -float(i)]))
    opt = make("map-elites", 6, [1, 2], population)
    for i in range(population + 2 * generations):
        opt.ask()
        expected = (0, i) if i < population else (1 + (i - population) // 64, (i - population) % 64)
        assert (opt.generation, opt.slot[0].item()) == expected
        step_measures = {"stability_ratio": np.array([0.1, 0.9])}
        opt.tell(torch.tensor([float(i), -float(i)]), step_measures)
    assert opt.step_name == "iteration" and make("cmaes", 6, [0]).step_name == "generation"


@pytest.mark.parametrize("name, genes", [("cmaes", 12), ("cmaes", FULL_MAX_GENES + 1), ("map-elites", 12)])
@pytest.mark.parametrize("cut", [37, 42])
def test_resume_mid_generation_is_bit_identical(name, genes, cut):
    """A run checkpointed mid-generation (after a tell at 37; between an ask and its tell at 42),
    restored from npz into a fresh optimizer and continued, asks, tells and ends as the
    uninterrupted run, to the bit (the state's arrays and the generators included)."""
    n, seeds = 150, [5, 9]
    whole = make(name, genes, seeds)
    asked_whole = torch.stack([step(whole) for _ in range(n)])
    run = make(name, genes, seeds)
    asked = [step(run) for _ in range(cut)]
    pending = None
    if cut == 42:
        pending = run.ask()
    states = through_npz(run.trial_state_dicts())
    assert same_bits(states, through_npz(run.trial_state_dicts()))   # reading a state changes nothing
    resumed = make(name, genes, seeds)
    resumed.load_trial_state_dicts(states)
    if pending is not None:
        x = pending.numpy()
        resumed.tell(torch.from_numpy(-sphere(x)), {"stability_ratio": descriptor(x)})
        asked.append(pending)
    asked += [step(resumed) for _ in range(n - len(asked))]
    assert torch.equal(torch.stack(asked), asked_whole)
    assert torch.equal(resumed.best_genome, whole.best_genome) and torch.equal(resumed.best_fitness, whole.best_fitness)
    assert (resumed.generation, resumed.slot.tolist()) == (whole.generation, whole.slot.tolist())
    assert same_bits(through_npz(resumed.trial_state_dicts()), through_npz(whole.trial_state_dicts()))
    if name == "map-elites":
        assert np.array_equal(resumed.coverage, whole.coverage) and np.array_equal(resumed.qd_score, whole.qd_score)


def test_a_resume_of_another_run_is_refused_in_one_line():
    cma, me, ga = make("cmaes", 12, [5]), make("map-elites", 12, [5]), make("ssga", 12, [5])
    for opt in (cma, me):
        step(opt)
    cases = [
        (make("cmaes", 12, [5]), me.trial_state_dicts(), "the optimizer state is map-elites's, not cmaes's"),
        (make("map-elites", 12, [5]), cma.trial_state_dicts(), "the optimizer state is cmaes's, not map-elites's"),
        (make("cmaes", 12, [5]), [{k: v for k, v in s.items()} for s in ga.trial_state_dicts()],
         "the optimizer state is not cmaes's"),
        (make("cmaes", 12, [6]), cma.trial_state_dicts(), "the cmaes state has seed=5 but this optimizer has 6"),
        (make("cmaes", 12, [5, 5]), cma.trial_state_dicts(), "1 optimizer states for a batch of 2"),
    ]
    old = cma.trial_state_dicts()[0] | {"library_version": np.frombuffer(b"0.12.0", np.uint8).astype(np.int64)}
    cases.append((make("cmaes", 12, [5]), [old], "written with cmaes 0.12.0, this is 0.13.1"))
    for opt, states, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            opt.load_trial_state_dicts(states)
        assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="map-elites needs the measure 'stability_ratio'"):
        opt = make("map-elites", 12, [5])
        opt.ask()
        opt.tell(torch.zeros(1))
