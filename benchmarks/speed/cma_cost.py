"""CPU cost of CMA-ES per evaluation by genome size: `python -m benchmarks.speed.cma_cost`.

For each genome size, full CMA (cmaes.CMA) and its separable variant (cmaes.SepCMA), built as
a trial builds them (evolution.optimizers.cmaes.library_optimizer: the gene range [-1, 1] as
bounds, sigma 1/3), are asked and told their first two generations on a sphere; the figure
is CPU milliseconds (all threads) per asked candidate (the library's ask and its share of tell).
It is what sets FULL_MAX_GENES; compare with an evaluation's cost on the robot
(python -m benchmarks.speed.trial_speed).
"""
from __future__ import annotations

import time

import cmaes

from benchmarks.harness.machine import cpu_model
from evolution.io.cli import Parser, run_main, summary
from evolution.optimizers.cmaes import FULL_MAX_GENES, library_optimizer

GENERATIONS = 2


def cost(variant, genome_size: int) -> float:
    """CPU seconds per candidate over GENERATIONS generations."""
    opt = library_optimizer(genome_size, seed=1, variant=variant)
    start = time.process_time()
    for _ in range(GENERATIONS):
        opt.tell([(x := opt.ask(), float(x @ x)) for _ in range(opt.population_size)])
    return (time.process_time() - start) / (GENERATIONS * opt.population_size)


def main(argv=None) -> int:
    parser = Parser(prog="python -m benchmarks.speed.cma_cost", description=summary(__doc__))
    parser.add_argument("--sizes", nargs="+", type=int, default=[54, 108, 160, 256, 512],
                        help="genome sizes to time")
    args = parser.parse_args(argv)
    bad = [n for n in args.sizes if not 2 <= n <= 5400]
    if bad:
        parser.error(f"--sizes {bad[0]}: a genome size must lie in [2, 5400]")
    print(f"CPU: {cpu_model()}; cmaes {cmaes.__version__}; full CMA up to {FULL_MAX_GENES} genes in a trial")
    print(f"{'genes':>6} {'lambda':>6} {'CMA ms/eval':>12} {'SepCMA ms/eval':>15}")
    for n in args.sizes:
        full, sep = cost(cmaes.CMA, n), cost(cmaes.SepCMA, n)
        print(f"{n:6d} {library_optimizer(n, 1).population_size:6d} {full * 1e3:12.2f} {sep * 1e3:15.3f}", flush=True)
    return 0


if __name__ == "__main__":
    run_main(main)
