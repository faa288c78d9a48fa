"""SCOPE: orthonormal 2-D DCT, truncation, sparsification, pose history and policy heads (torch only)."""

from .arms import ARM_FORMS, Arm, Policy, build_policy, parse_arm
from .compress import SCOPE, fitting_keeps
from .dct import check_keep, dct2, dct2_truncated, dct_basis, idct2
from .heads import Current, Dense, Elementwise, FirstOutputs, SumOverFrames, vec
from .history import PoseHistory

__all__ = [
    "dct2", "idct2", "dct2_truncated", "dct_basis",
    "SCOPE", "check_keep", "fitting_keeps",
    "PoseHistory",
    "Elementwise", "Dense", "FirstOutputs", "SumOverFrames", "Current", "vec",
    "Arm", "Policy", "parse_arm", "build_policy", "ARM_FORMS",
]
