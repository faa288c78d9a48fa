"""Online evolution: the steady-state GA and the never-reset trial loop, with logs and resume."""
from .protocols import PROTOCOLS, Protocol, get_protocol
from .ssga import SSGA

__all__ = ["PROTOCOLS", "Protocol", "SSGA", "TrialConfig", "get_protocol", "run_trial", "run_trials"]


def __getattr__(name):
    # Lazy, so that `python -m evolution.trial` does not import the module twice.
    if name in ("TrialConfig", "run_trial", "run_trials"):
        from . import trial
        return getattr(trial, name)
    raise AttributeError(f"module 'evolution' has no attribute {name!r}")
