"""Online evolution: the steady-state GA and the never-reset trial loop, with logs and resume."""
from importlib import metadata as _metadata

try:   # pyproject.toml's version, as installed
    __version__ = _metadata.version("scope-hexapod")
except _metadata.PackageNotFoundError:   # sources on sys.path without an install
    __version__ = "unknown"

from .trial.protocols import PROTOCOLS, Protocol, get_protocol
from .optimizers.ssga import SSGA

__all__ = ["__version__", "PROTOCOLS", "Protocol", "SSGA", "TrialConfig", "get_protocol", "run_trial", "run_trials"]


def __getattr__(name):
    # Lazy, so that `python -m evolution.trial` does not import the module twice.
    if name in ("TrialConfig", "run_trial", "run_trials"):
        from .trial import run as trial
        return getattr(trial, name)
    raise AttributeError(f"module 'evolution' has no attribute {name!r}")
