import numpy as np
import pytest
import torch
from scipy import stats

from evolution.optimizers import operators as ops
from evolution.optimizers.ssga import SSGA


def sphere(x):
    return -(x ** 2).sum(-1)


def run_initial(ga, fitness=sphere):
    for _ in range(ga.population):
        ga.tell(fitness(ga.ask()))


def watch_generations(ga, n, fitness=sphere):
    """Run n generations; yield what each one looked like to an outside observer."""
    for _ in range(n):
        pop, fit = ga.population_genomes, ga.population_fitness
        c1 = ga.ask()
        f1 = fitness(c1)
        ga.tell(f1)
        c2 = ga.ask()
        f2 = fitness(c2)
        ga.tell(f2)
        yield dict(pop=pop, fit=fit, c1=c1, c2=c2, f1=f1, f2=f2,
                   tour=ga.last_tournament, cut=ga.last_cut,
                   after=ga.population_genomes, fit_after=ga.population_fitness)


def expected_children(g):
    """Rank each tournament by hand (fitness descending, ties to the earlier drawn),
    then cross the two best over at the cut."""
    B, G = g["c1"].shape
    out1, out2, worst = [], [], []
    for b in range(B):
        tour = g["tour"][b].tolist()
        ranked = sorted(tour, key=lambda i: (-g["fit"][b, i].item(), tour.index(i)))
        a, p = g["pop"][b, ranked[0]], g["pop"][b, ranked[1]]
        c = int(g["cut"][b])
        out1.append(torch.cat([a[:c], p[c:]]))
        out2.append(torch.cat([p[:c], a[c:]]))
        worst.append((ranked[-1], ranked[-2]))
    return torch.stack(out1), torch.stack(out2), worst


def test_initial_population_is_asked_in_order_and_uniform():
    ga = SSGA(6, population=30, init=(-2.0, 3.0), seeds=[7])
    init = ga.population_genomes
    assert init.shape == (1, 30, 6) and init.dtype == torch.float64
    assert init.min() >= -2.0 and init.max() < 3.0
    assert init.min() < -1.5 and init.max() > 2.5            # spans the range
    for i in range(30):
        assert (ga.generation, ga.individual) == (0, i)
        x = ga.ask()
        assert torch.equal(x, init[:, i])
        ga.tell(torch.tensor([float(i)]))
    assert (ga.generation, ga.individual) == (1, 0)
    assert torch.equal(ga.population_fitness, torch.arange(30.0, dtype=torch.float64)[None])
    assert torch.equal(ga.population_genomes, init)            # nothing replaced yet


def test_children_are_crossovers_of_the_two_best_and_replace_the_two_worst():
    ga = SSGA(12, population=15, mutation_rate=0.0, seeds=[3, 4, 5], batch=3)
    run_initial(ga)
    cuts = []
    for gen, g in enumerate(watch_generations(ga, 200), start=1):
        e1, e2, worst = expected_children(g)
        assert torch.equal(g["c1"], e1) and torch.equal(g["c2"], e2)
        for b, (w1, w2) in enumerate(worst):
            assert torch.equal(g["after"][b, w1], g["c1"][b])
            assert torch.equal(g["after"][b, w2], g["c2"][b])
            assert g["fit_after"][b, w1] == g["f1"][b] and g["fit_after"][b, w2] == g["f2"][b]
            others = [i for i in range(15) if i not in (w1, w2)]
            assert torch.equal(g["after"][b, others], g["pop"][b, others])
            assert torch.equal(g["fit_after"][b, others], g["fit"][b, others])
        cuts += g["cut"].tolist()
        assert ga.generation == gen + 1
    assert set(cuts) == set(range(1, 12))                      # every cut 1..L-1, no other


def test_children_replace_even_when_worse():
    # Fitness that punishes every child: they must still enter the population.
    ga = SSGA(4, population=6, mutation_rate=0.0, seeds=[0])
    run_initial(ga, lambda x: torch.zeros(1, dtype=x.dtype))
    g = next(watch_generations(ga, 1, lambda x: torch.full((1,), -1e9, dtype=x.dtype)))
    assert (g["fit_after"] == -1e9).sum() == 2


def test_ties_go_to_earlier_drawn_and_nan_is_worst():
    ga = SSGA(5, population=8, mutation_rate=0.0, seeds=[11])
    run_initial(ga, lambda x: torch.zeros(1, dtype=x.dtype))  # all tied
    pop = ga.population_genomes[0]
    assert torch.equal(ga.best_genome[0], pop[0])              # first to reach the best keeps it
    ga.ask()
    t = ga.last_tournament[0].tolist()
    c = int(ga.last_cut[0])
    assert torch.equal(ga.state.children[0, 0], torch.cat([pop[t[0], :c], pop[t[1], c:]]))
    ga.tell(torch.tensor([1.0]))
    assert ga.population_fitness[0, t[-1]] == 1.0              # last drawn counts as worst
    assert torch.equal(ops.rank(torch.tensor([float("nan"), 1.0, 1.0, -5.0])),
                       torch.tensor([1, 2, 3, 0]))


def test_mutation_frequency_and_step_size():
    rate, scale, G = 0.003, 0.5, 50
    ga = SSGA(G, population=20, mutation_rate=rate, mutation_scale=scale,
              seeds=list(range(100, 108)), batch=8)
    run_initial(ga)
    steps, genes = [], 0
    for g in watch_generations(ga, 600):
        e1, e2, _ = expected_children(g)
        d = torch.cat([g["c1"] - e1, g["c2"] - e2])
        steps.append(d[d != 0])
        genes += d.numel()
    steps = torch.cat(steps).numpy()
    lo, hi = stats.binom.interval(0.99, genes, rate)
    assert lo <= steps.size <= hi, (steps.size, genes * rate)
    assert stats.kstest(steps, "norm", args=(0.0, scale)).pvalue > 0.01
    # sum of squares / scale^2 ~ chi2(n): the step std is 0.5, not just the shape.
    q = (steps ** 2).sum() / scale ** 2
    assert stats.chi2.ppf(0.005, steps.size) < q < stats.chi2.ppf(0.995, steps.size)


def test_tournaments_are_distinct_and_uniform():
    P, k = 20, 5
    ga = SSGA(3, population=P, tournament=k, seeds=[1, 2, 3, 4], batch=4)
    run_initial(ga)
    counts = np.zeros(P)
    for g in watch_generations(ga, 500):
        for row in g["tour"].tolist():
            assert len(set(row)) == k and all(0 <= i < P for i in row)
            counts[row] += 1
    assert stats.chisquare(counts).pvalue > 0.01


def test_sphere_improves_steadily():
    ga = SSGA(10, population=20, seeds=list(range(8)), batch=8)   # paper's rate and scale
    run_initial(ga)
    best0, median0 = ga.best_fitness, ga.population_fitness.median(1).values
    best = [best0]
    for _ in range(3):
        for _ in watch_generations(ga, 100):
            pass
        best.append(ga.best_fitness)
    median = ga.population_fitness.median(1).values
    means = [b.mean().item() for b in best]
    assert means[0] < means[1] < means[2] < means[3]            # keeps improving
    assert means[3] > 0.5 * means[0]                            # at least twice as close
    assert (median > 0.5 * median0).all()                       # the whole population moved


def test_best_so_far_includes_replaced_children():
    # With a tournament of 2, child 2 replaces the better of the two, so the best ever
    # told can leave the population; best_genome must keep it.
    ga = SSGA(4, population=5, tournament=2, seeds=[9], mutation_rate=0.2)
    rng = np.random.default_rng(0)
    best_f, best_x, gone = -np.inf, None, 0
    for _ in range(5 + 2 * 100):
        x, f = ga.ask(), rng.normal()                          # fitness unrelated to genome
        ga.tell(torch.tensor([f], dtype=torch.float64))
        if f > best_f:
            best_f, best_x = f, x
        assert ga.best_fitness.item() == best_f and torch.equal(ga.best_genome, best_x)
        gone += not (ga.population_genomes[0] == best_x[0]).all(1).any()
    assert gone > 0


def asks(ga, n):
    out = []
    for _ in range(n):
        x = ga.ask()
        out.append(x)
        ga.tell(sphere(x))
    return torch.stack(out, 1)


def test_batch_independence():
    n = 10 + 2 * 60
    alone = asks(SSGA(8, population=10, seeds=[42], mutation_rate=0.05), n)
    crowd = asks(SSGA(8, population=10, seeds=[1, 2, 42, 3], batch=4, mutation_rate=0.05), n)
    other = asks(SSGA(8, population=10, seeds=[42, 99], batch=2, mutation_rate=0.05), n)
    assert torch.equal(crowd[2], alone[0]) and torch.equal(other[0], alone[0])
    assert not torch.equal(crowd[0], crowd[2])


@pytest.mark.parametrize("pending", [False, True])
def test_state_round_trip_through_torch_file(tmp_path, pending):
    kw = dict(genome_size=6, population=8, mutation_rate=0.1, batch=2)
    ga = SSGA(seeds=[5, 6], **kw)
    asks(ga, 8 + 2 * 7 + 1)                                     # stop mid-generation
    if pending:
        ga.ask()
    torch.save(ga.state_dict(), tmp_path / "ga.pt")
    back = SSGA(seeds=[0, 0], **kw)                             # state, not seeds, decides
    back.load_state_dict(torch.load(tmp_path / "ga.pt", weights_only=True))
    if pending:
        for g in (ga, back):
            g.tell(torch.zeros(2, dtype=torch.float64))
    assert (back.generation, back.individual) == (ga.generation, ga.individual)
    assert torch.equal(asks(back, 40), asks(ga, 40))
    assert torch.equal(back.best_genome, ga.best_genome)
    assert torch.equal(back.population_fitness, ga.population_fitness)


def test_state_round_trip_through_npz(tmp_path):
    ga = SSGA(5, population=6, seeds=[1], mutation_rate=0.2)
    asks(ga, 20)
    np.savez(tmp_path / "ga.npz", **ga.state_dict())
    back = SSGA(5, population=6, seeds=[2], mutation_rate=0.2)
    with np.load(tmp_path / "ga.npz") as d:
        back.load_state_dict(dict(d))
    assert torch.equal(asks(back, 20), asks(ga, 20))


def test_state_is_plain_and_checked_on_load():
    ga = SSGA(5, population=6, seeds=[1])
    d = ga.state_dict()
    assert all(isinstance(v, (torch.Tensor, int, float, bool)) for v in d.values())
    with pytest.raises(ValueError, match="population_size"):
        SSGA(5, population=7, seeds=[1]).load_state_dict(d)
    with pytest.raises(ValueError, match="dtype"):
        SSGA(5, population=6, seeds=[1], dtype=torch.float32).load_state_dict(d)


def test_protocol_errors():
    ga = SSGA(3, population=4, tournament=2)
    with pytest.raises(RuntimeError, match="without a pending ask"):
        ga.tell(torch.zeros(1))
    ga.ask()
    with pytest.raises(RuntimeError, match="twice"):
        ga.ask()
    with pytest.raises(ValueError, match=r"expected \(1,\)"):
        ga.tell(torch.zeros(2))


@pytest.mark.parametrize("kw, word", [
    (dict(population=4, tournament=5), "population=4"),
    (dict(tournament=1), "tournament=1"),
    (dict(genome_size=1), "genome_size=1"),
    (dict(mutation_rate=-0.1), "mutation_rate=-0.1"),
    (dict(mutation_rate=1.5), "mutation_rate=1.5"),
    (dict(mutation_scale=-1.0), "mutation_scale=-1.0"),
    (dict(init=(1.0, 1.0)), r"init=\(1.0, 1.0\)"),
    (dict(seeds=[1, 2], batch=3), "len\\(seeds\\)=2"),
])
def test_validation(kw, word):
    kw = {"genome_size": 4, **kw}
    with pytest.raises(ValueError, match=word):
        SSGA(**kw)


def test_float32_and_device_argument():
    ga = SSGA(4, population=5, seeds=[3], dtype=torch.float32, device="cpu")
    x = ga.ask()
    assert x.dtype == torch.float32 and x.device.type == "cpu"
    ga.tell(sphere(x))


def test_single_seed_and_float_tell_match_the_batch_spelling():
    import evolution
    one, batch = evolution.SSGA(12, population=8, seed=7), SSGA(12, population=8, seeds=[7])
    rng = np.random.default_rng(3)
    for _ in range(8 + 2 * 20):    # generation 0, then 20 generations of two children
        a, b = one.ask(), batch.ask()
        assert torch.equal(a, b)
        fitness = float(rng.normal())
        one.tell(fitness)
        batch.tell(torch.tensor([fitness], dtype=torch.float64))
    assert torch.equal(one.population_genomes, batch.population_genomes)
    with pytest.raises(ValueError, match="not both"):
        SSGA(12, seed=1, seeds=[1])
    with pytest.raises(ValueError, match="shape"):
        two = SSGA(12, population=8, seeds=[1, 2], batch=2)
        two.ask()
        two.tell(0.5)
