"""SCOPE: orthonormal 2-D DCT, truncation, sparsification, pose history and policy heads (torch only)."""
from importlib import metadata as _metadata

try:   # pyproject.toml's version, as installed
    __version__ = _metadata.version("scope-hexapod")
except _metadata.PackageNotFoundError:   # sources on sys.path without an install
    __version__ = "unknown"

from .arms import ARM_FORMS, Arm, Policy, build_policy, parse_arm
from .compress import SCOPE, fitting_keeps
from .dct import check_keep, dct2, dct2_truncated, dct_basis, idct2
from .heads import Current, Dense, Elementwise, FirstOutputs, SumOverFrames, vec
from .history import PoseHistory

__all__ = ["__version__", 
    "dct2", "idct2", "dct2_truncated", "dct_basis",
    "SCOPE", "check_keep", "fitting_keeps",
    "PoseHistory",
    "Elementwise", "Dense", "FirstOutputs", "SumOverFrames", "Current", "vec",
    "Arm", "Policy", "parse_arm", "build_policy", "ARM_FORMS",
]
