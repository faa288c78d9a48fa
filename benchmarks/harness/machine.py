"""The machine a run used: its CPU model and the instruction-set features that decide which kernels
the libraries pick (and so, where the code does not fix the order, the bits of a result)."""
from __future__ import annotations

import functools
import platform
from pathlib import Path

__all__ = ["cpu_model", "cpu_features", "KERNEL_FEATURES", "describe"]

# The features whose presence changes a kernel on a trial's path or beside it: glibc's libm picks
# FMA variants of sin, cos and exp; torch's and numpy's dispatch picks AVX2 or AVX-512 kernels.
KERNEL_FEATURES = ("fma", "avx2", "avx512f")


@functools.lru_cache(maxsize=1)   # the CPU does not change while a process runs
def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ""


def cpu_model() -> str:
    """The CPU's model name ('model name' in /proc/cpuinfo; else what platform reports)."""
    for line in _cpuinfo().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine() or "unknown"


def cpu_features() -> set:
    """The CPU's feature flags, as /proc/cpuinfo names them (empty where it is not readable)."""
    for line in _cpuinfo().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def describe() -> dict:
    """What a manifest records of the machine."""
    flags = cpu_features()
    return {"cpu": cpu_model(), "machine": platform.machine(),
            "kernel_features": [f for f in KERNEL_FEATURES if f in flags]}
