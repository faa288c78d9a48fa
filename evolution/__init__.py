"""Online evolution: the steady-state GA and the never-reset trial loop, with logs and resume."""
from .presets import PRESETS, Preset, get_preset
from .ssga import SSGA
from .trial import TrialConfig, run_trial, run_trials

__all__ = ["PRESETS", "Preset", "SSGA", "TrialConfig", "get_preset", "run_trial", "run_trials"]
