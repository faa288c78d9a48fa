"""The largest count or size each command takes, in one table, and the check made on it before
any work or allocation. Each bound is far above what anyone asks for by intent (the figure
it is set against is in its comment); beyond it a number is a typo or an attack, and would
run for days or allocate what no machine holds."""
from __future__ import annotations

BOUNDS = {
    "trials": 10_000,           # per arm and setting; the paper runs 500, the medium study 30
    "study trials": 100_000,    # arms x settings x trials of one study; the largest preset has 1,000
    "arms": 1_000,              # of one study; the medium study has 9
    "generations": 1_000_000,   # the paper runs 5,000
    "population": 100_000,      # the authors' 100; a genome is 54 numbers
    "seed": 2**32 - 1,          # a study seed or a trial index: NumPy's seeds are 32-bit words
    "batch": 100_000,           # trials in one lockstep batch; benchmarks.speed.torch_throughput tries 4,096
    "workers": 4_096,           # local worker processes; a large server has 256 cores
    "seconds": 3_600.0,         # of a replayed walk; an evaluation is 15 s
    "seeds": 1_000,             # seeds of one fidelity run; docs/fidelity.md uses 10
    "runs": 1_000_000,          # runs per arm of the authors' logs; they have 1,155 in all
}


def check(name: str, value, where: str | None = None) -> None:
    """ValueError naming `where` (default the bound's name) unless value <= BOUNDS[name]."""
    bound = BOUNDS[name]
    if value > bound:   # NaN passes: callers refuse it as not finite
        raise ValueError(f"{where or name} {value!r} is above the limit of {bound:,} ({name}); "
                         "no real run needs more")
