"""The two protocols of method section 8: what the authors' code does, and what the paper says.

A trial names its protocol in the setting `protocol` (TrialConfig.protocol, `--protocol`); trial
directories written before the rename carry it as `preset`, and read the same."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Protocol:
    name: str
    frequency: float          # Hz, CPG
    push_every_frame: bool    # pose history: every control frame (paper) or once per sub-episode (ref)
    subepisode_frames: int    # the policy runs at the start of each sub-episode
    evaluation_frames: int    # one individual's evaluation window
    hold_first_frame: bool    # ref: a sub-episode's first frame still holds the previous targets
    vec_order: str            # "row" (ref) or "col" (paper)
    baseline: str             # the protocol's reading of the uncompressed baseline

    def to_dict(self) -> dict:
        return asdict(self)


PROTOCOLS = {
    # 98 frames = the control loop's own frame + 97 CPG frames; 470-frame windows not aligned.
    "reference": Protocol("reference", 0.5, False, 98, 470, True, "row", "first54"),
    # 3 s and 15 s rounded to whole 32 ms frames: 94 and 470 (5 sub-episodes), aligned.
    "paper": Protocol("paper", 1.0, True, 94, 470, False, "col", "sum"),
}


def get_protocol(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; choose one of {sorted(PROTOCOLS)}") from None
