"""Arms of the ablation by name: which encoder and head turn a pose history into a gait."""

import dataclasses
import re

import numpy as np
import torch

from .compress import SCOPE, fitting_keeps
from .dct import check_keep
from .heads import Current, Dense, Elementwise, FirstOutputs, SumOverFrames, check_order

__all__ = ["Arm", "Policy", "parse_arm", "arm_name", "build_policy", "default_arm", "robot_keep", "ARM_FORMS"]

ARM_FORMS = (
    "scope (the robot's default keep: a row per leg, all of the leg's features), scope-K1xK2 (e.g. scope-6x9), scope-K1xK2-pP (sparsity percentile P in [0, 100), e.g. scope-6x9-p50), "
    "scope-K1xK2-dense, scope-K1xK2-pP-dense, first54, sum, current"
)
_BASELINES = {  # (legs, joints_per_leg, history_length) -> head
    "first54": FirstOutputs,
    "sum": SumOverFrames,
    "current": lambda legs, joints_per_leg, _length: Current(legs, joints_per_leg),
}
_SCOPE_ARM = re.compile(r"scope-(\d+)x(\d+)(?:-p(\d+(?:\.\d+)?))?(-dense)?", re.ASCII)


@dataclasses.dataclass(frozen=True)
class Arm:
    """A parsed arm name. kind is 'scope' or one of the baselines; keep is None for the arm
    `scope`, whose keep is the robot's own (robot_keep)."""

    name: str
    kind: str
    keep: tuple = None
    sparsity: float = 0.0
    dense: bool = False


def parse_arm(name: str) -> Arm:
    """'scope-6x9', 'scope-6x9-p50', 'scope-6x9-dense', 'first54', 'sum', 'current' -> Arm."""
    if isinstance(name, str) and name in _BASELINES:
        return Arm(name, name)
    if name == "scope":   # one arm name for a study of several bodies: each robot's default keep
        return Arm(name, "scope")
    match = _SCOPE_ARM.fullmatch(name) if isinstance(name, str) else None
    if match is None:
        raise ValueError(f"unknown arm {name!r}; valid forms: {ARM_FORMS}")
    keep, sparsity = (int(match[1]), int(match[2])), float(match[3] or 0.0)
    try:
        SCOPE(keep, sparsity)  # the one place that knows what keep and sparsity may be
    except ValueError as error:
        raise ValueError(f"arm {name!r}: {error}; valid forms: {ARM_FORMS}") from None
    canonical = arm_name(keep, sparsity, bool(match[4]))
    if name != canonical:   # one arm, one name: its trials' folder, its rows, its statistics
        raise ValueError(f"arm {name!r} is the arm {canonical!r}; name it so (an arm has one name)")
    return Arm(name, "scope", keep, sparsity, bool(match[4]))


def arm_name(keep: tuple, sparsity: float = 0.0, dense: bool = False) -> str:
    """The one name of a SCOPE arm: no leading zeros, the sparsity as its shortest decimal and
    none at 0 (scope-6x9, scope-6x9-p50, scope-6x9-p12.5-dense)."""
    p = f"-p{np.format_float_positional(float(sparsity), trim='-')}" if sparsity else ""
    return f"scope-{int(keep[0])}x{int(keep[1])}{p}{'-dense' if dense else ''}"


def default_arm(legs: int, joints_per_leg: int, suffix: str = "") -> str:
    """The default SCOPE arm of a robot: one row per leg, all of the leg's 3 * joints_per_leg
    features (scope-6x9 on the Mantis, scope-4x9 on a 3-joint quadruped)."""
    return f"scope-{legs}x{3 * joints_per_leg}{suffix}"


class Policy:
    """history (..., legs, 3 * jpl * length) and genome (..., genome_size) -> gait (..., n_joints, 3)."""

    def __init__(self, arm: str, encoder, head, input_shape):
        self.arm, self.encoder, self.head, self.input_shape = arm, encoder, head, tuple(input_shape)
        self.genome_size = head.genome_size
        self.n_joints = head.n_joints

    def __call__(self, history: torch.Tensor, genome: torch.Tensor) -> torch.Tensor:
        if tuple(history.shape[-2:]) != self.input_shape:
            raise ValueError(
                f"arm {self.arm!r} needs a history of shape (..., {self.input_shape}), got {tuple(history.shape)}"
            )
        features = history if self.encoder is None else self.encoder(history)
        return self.head(features, genome)

    def __repr__(self) -> str:
        return f"Policy(arm={self.arm!r}, genome_size={self.genome_size}, input_shape={self.input_shape})"


def robot_keep(arm, legs: int, joints_per_leg: int) -> tuple:
    """The keep of a SCOPE arm on a robot of legs x joints_per_leg joints: the arm's own, or for
    `scope` the default one row per leg with all of the leg's 3 * joints_per_leg features."""
    spec = arm if isinstance(arm, Arm) else parse_arm(arm)
    return spec.keep or (legs, 3 * joints_per_leg)


def build_policy(arm, legs: int, joints_per_leg: int, history_length: int = 50, order: str = "row") -> Policy:
    """The policy of an arm for a robot with legs x joints_per_leg joints.

    order ('row' ref, 'col' paper) is the vec order of C' for the scope arms; the baselines
    read the history as their heads document. A keep that does not fit the history, or an
    elementwise head whose k1 * k2 is not 3 * n_joints, fails here, before anything runs.
    """
    spec = arm if isinstance(arm, Arm) else parse_arm(arm)
    check_order(order)
    shape = (legs, 3 * joints_per_leg * history_length)
    n_joints = legs * joints_per_leg
    if spec.kind != "scope":
        return Policy(spec.name, None, _BASELINES[spec.kind](legs, joints_per_leg, history_length), shape)
    n_out = 3 * n_joints
    keep = robot_keep(spec, legs, joints_per_leg)
    k1, k2 = keep
    fits = ", ".join(f"{a}x{b}" for a, b in fitting_keeps(n_out, *shape)) or "none"
    hint = (
        f"keeps with k1 * k2 = 3 * n_joints = {n_out} that fit a {shape[0]} x {shape[1]} history "
        f"(k1 <= {shape[0]}, k2 <= {shape[1]}): {fits}; or any fitting keep with the '-dense' arm"
    )
    try:
        check_keep(keep, shape)
    except ValueError as error:
        raise ValueError(f"arm {spec.name!r}: {error}; {hint}") from None
    if not spec.dense and k1 * k2 != n_out:
        raise ValueError(
            f"arm {spec.name!r}: the elementwise head maps feature j to output j, so keep {k1}x{k2} "
            f"({k1 * k2} features) cannot drive {n_out} gait parameters; {hint}, e.g. '{spec.name}-dense'"
        )
    head = (Dense if spec.dense else Elementwise)(k1 * k2, n_joints, order)
    return Policy(spec.name, SCOPE(keep, spec.sparsity), head, shape)
