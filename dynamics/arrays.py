"""The simulator's array world: the kind of array its state lives in (numpy float64 on the
native backend, torch tensors on the torch backend's device and dtype), and the few operations
the trial loop runs on such arrays, so that nothing above dynamics/ asks which kind it holds.

`Simulator.arrays` is the world of a simulator; the evolution layer makes, copies and fetches
the arrays it records from the simulator's readings only through it. Each world keeps its
arithmetic where it was: numpy arrays with numpy's operations (at batch 1 a torch call's
overhead costs more than the arithmetic), tensors with torch's on their device (one host
synchronisation per evaluation window, in `to_host`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .cpg import NumpyPattern, PatternGenerator, TorchPattern


@dataclass(frozen=True)
class NumpyArrays:
    """numpy float64 arrays on the host: the native backend's. Worlds are equal where their
    arrays are of one kind, device and dtype."""

    xp = np                      # the array namespace, for kernels written over either world
    device = torch.device("cpu")  # where the tensors the trial makes beside them live (genomes, history)

    def zeros(self, shape, dtype=None) -> np.ndarray:
        """Zeros of `shape`; dtype bool or int64, else the world's float."""
        return np.zeros(shape, dtype=_numpy_dtype(dtype))

    def asarray(self, values, dtype=None) -> np.ndarray:
        """A copy of numbers (a list, a numpy array) in this world; dtype as zeros'."""
        return np.array(values, dtype=_numpy_dtype(dtype))

    def copy(self, array: np.ndarray) -> np.ndarray:
        return array.copy()

    def like(self, values: np.ndarray, array: np.ndarray) -> np.ndarray:
        """numpy `values`, as they are written into `array`."""
        return values

    def float64(self, array: np.ndarray) -> np.ndarray:
        return array.astype(np.float64)

    def row_norms(self, rows: np.ndarray) -> np.ndarray:
        """(B,) Euclidean length of each row of (B, n)."""
        return np.linalg.norm(rows, axis=1)

    def tensor(self, array: np.ndarray) -> torch.Tensor:
        """A tensor sharing the array's memory, for the torch parts above (the pose history)."""
        return torch.from_numpy(array)

    def from_tensor(self, tensor: torch.Tensor) -> np.ndarray:
        """A copy of a tensor (a checkpoint's, or a noise draw's) in this world."""
        return tensor.numpy().copy()

    def noise(self, draw: torch.Tensor, like: np.ndarray) -> np.ndarray:
        """A float64 CPU draw (B, n), to be added to `like`."""
        return draw.numpy()

    def to_host(self, *arrays) -> list[np.ndarray]:
        """The arrays as numpy arrays (here they are)."""
        return [np.asarray(a) for a in arrays]

    def pattern(self, generator: PatternGenerator) -> NumpyPattern:
        """The pattern generator's face for this world (dynamics.cpg)."""
        return NumpyPattern(generator)


@dataclass(frozen=True)
class TorchArrays:
    """Tensors on a device in a dtype: the torch backend's."""

    device: torch.device
    dtype: torch.dtype
    xp = torch

    def __post_init__(self):
        object.__setattr__(self, "device", torch.device(self.device))

    def zeros(self, shape, dtype=None) -> torch.Tensor:
        return torch.zeros(shape, dtype=_torch_dtype(dtype, self.dtype), device=self.device)

    def asarray(self, values, dtype=None) -> torch.Tensor:
        return torch.as_tensor(values, dtype=_torch_dtype(dtype, self.dtype), device=self.device)

    def copy(self, array: torch.Tensor) -> torch.Tensor:
        return array.clone()

    def like(self, values: np.ndarray, array: torch.Tensor) -> torch.Tensor:
        """numpy `values` as a tensor of `array`'s device and dtype."""
        return torch.as_tensor(values).to(array)

    def float64(self, array: torch.Tensor) -> torch.Tensor:
        return array.double()

    def row_norms(self, rows: torch.Tensor) -> torch.Tensor:
        return torch.linalg.vector_norm(rows.double(), dim=1)

    def tensor(self, array: torch.Tensor) -> torch.Tensor:
        return array

    def from_tensor(self, tensor: torch.Tensor) -> torch.Tensor:
        return tensor.to(self.device).clone()

    def noise(self, draw: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return draw.to(like)

    def to_host(self, *arrays) -> list[np.ndarray]:
        """The (B,) tensors as numpy arrays, fetched in one host synchronisation (bool ones stay bool)."""
        packed = torch.stack([a.double() for a in arrays]).cpu().numpy()
        return [row > 0 if a.dtype == torch.bool else row for a, row in zip(arrays, packed)]

    def pattern(self, generator: PatternGenerator) -> TorchPattern:
        return TorchPattern(generator)


def _numpy_dtype(dtype):
    return {bool: bool, "int64": np.int64, None: np.float64}[dtype]


def _torch_dtype(dtype, float_dtype):
    return {bool: torch.bool, "int64": torch.int64, None: float_dtype}[dtype]
