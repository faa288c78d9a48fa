"""Optimizer state as plain numpy arrays and numbers, for checkpoints read without pickle.

A checkpoint keeps each value as a tensor (evolution.trial.checkpoint): int64, float64 and bool
arrays and Python numbers come back bit for bit, so everything here is stored as one of those.
Text (the optimizer's name, its library's version) is stored as its bytes; numpy's generators
as their bit generator's state, 128-bit integers split into 32-bit words.
"""
import numpy as np
import torch

__all__ = ["BestSoFar", "BestViews", "stamp", "check_stamp", "random_state", "load_random_state", "generator_state",
           "load_generator_state"]


class BestSoFar:
    """Each trial's best fitness told so far and its genome (-inf and NaN before any; a NaN
    fitness never wins), as the optimizers without the SSGA's own bookkeeping keep it."""

    def __init__(self, batch: int, genome_size: int):
        self.fitness, self.genome = np.full(batch, -np.inf), np.full((batch, genome_size), np.nan)

    def update(self, fitness: np.ndarray, genes: np.ndarray) -> None:
        better = fitness > self.fitness
        self.fitness = np.where(better, fitness, self.fitness)
        self.genome[better] = genes[better]

    def entries(self, b: int) -> dict:
        return {"best_fitness": float(self.fitness[b]), "best_genome": self.genome[b].copy()}

    def load(self, states: list) -> None:
        self.fitness = np.array([float(s["best_fitness"]) for s in states])
        self.genome = np.stack([np.asarray(s["best_genome"], dtype=np.float64) for s in states])


class BestViews:
    """best_fitness and best_genome as the Optimizer protocol gives them, read from an
    optimizer's `best` (a BestSoFar) on its device and dtype: copies, so callers cannot change it."""

    @property
    def best_fitness(self):
        """(B,) best fitness told so far (-inf before any)."""
        return torch.from_numpy(self.best.fitness.copy()).to(self.device, self.dtype)

    @property
    def best_genome(self):
        """(B, G) genome of best_fitness (NaN before any)."""
        return torch.from_numpy(self.best.genome.copy()).to(self.device, self.dtype)


def _text(text: str) -> np.ndarray:
    return np.frombuffer(text.encode(), dtype=np.uint8).astype(np.int64)


def _read_text(array) -> str:
    return bytes(np.asarray(array, dtype=np.int64).astype(np.uint8).tolist()).decode(errors="replace")


def stamp(name: str, library) -> dict:
    """The entries that say which optimizer, on which library version, wrote a state."""
    return {"optimizer": _text(name), "library_version": _text(library.__version__)}


def check_stamp(state: dict, name: str, library) -> None:
    """ValueError (one line) unless `state` was written by optimizer `name` on this version of
    `library`: a resume continues the same run or is refused."""
    if "optimizer" not in state:
        raise ValueError(f"the optimizer state is not {name}'s (it has no optimizer stamp: another optimizer's)")
    written = _read_text(state["optimizer"])
    if written != name:
        raise ValueError(f"the optimizer state is {written}'s, not {name}'s")
    version = _read_text(state["library_version"])
    if version != library.__version__:
        raise ValueError(f"the {name} state was written with {library.__name__} {version}, this is "
                         f"{library.__version__}: a resume would not continue the same run")


def _words(value: int) -> np.ndarray:
    """A non-negative integer below 2**128 as four 32-bit words, least significant first."""
    return np.array([(value >> (32 * i)) & 0xFFFFFFFF for i in range(4)], dtype=np.int64)


def _from_words(words) -> int:
    return sum(int(w) << (32 * i) for i, w in enumerate(np.asarray(words, dtype=np.int64).tolist()))


def random_state(rng: np.random.RandomState, prefix: str) -> dict:
    """A legacy RandomState (MT19937) as arrays: its key, position and cached Gaussian."""
    s = rng.get_state(legacy=False)
    return {f"{prefix}key": s["state"]["key"].astype(np.int64), f"{prefix}pos": int(s["state"]["pos"]),
            f"{prefix}has_gauss": int(s["has_gauss"]), f"{prefix}gauss": float(s["gauss"])}


def load_random_state(rng: np.random.RandomState, state: dict, prefix: str) -> None:
    rng.set_state({"bit_generator": "MT19937",
                   "state": {"key": np.asarray(state[f"{prefix}key"], dtype=np.int64).astype(np.uint32),
                             "pos": int(state[f"{prefix}pos"])},
                   "has_gauss": int(state[f"{prefix}has_gauss"]), "gauss": float(state[f"{prefix}gauss"])})


def generator_state(rng: np.random.Generator, prefix: str) -> dict:
    """A PCG64 Generator (numpy's default_rng) as arrays."""
    s = rng.bit_generator.state
    if s["bit_generator"] != "PCG64":
        raise ValueError(f"cannot store a {s['bit_generator']} generator (only PCG64)")
    return {f"{prefix}state": _words(s["state"]["state"]), f"{prefix}inc": _words(s["state"]["inc"]),
            f"{prefix}has_uint32": int(s["has_uint32"]), f"{prefix}uinteger": int(s["uinteger"])}


def load_generator_state(rng: np.random.Generator, state: dict, prefix: str) -> None:
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": _from_words(state[f"{prefix}state"]), "inc": _from_words(state[f"{prefix}inc"])},
        "has_uint32": int(state[f"{prefix}has_uint32"]), "uinteger": int(state[f"{prefix}uinteger"])}
