"""Writing results so that a crash never leaves a half-written file, and reading them safely."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch


def _atomic(path: Path, write) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    _atomic(path, lambda h: h.write(text.encode()))


def write_json(path: Path, data) -> None:
    _atomic(path, lambda h: h.write((json.dumps(data, indent=2, sort_keys=True) + "\n").encode()))


def write_npz(path: Path, **arrays) -> None:
    _atomic(path, lambda h: np.savez(h, **arrays))


def write_torch(path: Path, state: dict) -> None:
    _atomic(path, lambda h: torch.save(state, h))


def read_torch(path: Path) -> dict:
    return torch.load(path, weights_only=True)  # tensors and plain containers only: no code runs


def read_npz(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def versions() -> dict:
    """Versions of the project and of what its numbers depend on, for manifests."""
    import importlib.metadata as md
    import platform

    out = {"python": platform.python_version()}
    for dist in ("scope-hexapod", "numpy", "scipy", "torch", "pin", "pytorch-kinematics", "yourdfpy"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = None
    return out
