"""The trial runtime: one never-reset trial (or a lockstep batch of them) from its settings to its
files. `python -m evolution.trial` is its command line; run_trial and run_trials its API.

The parts: config (the settings), protocols (the authors' and other protocols), loop (the frame
loop), controller (the pose history to the joints), evaluation (what a window measures),
stability, injury and recovery (damage during the run and what it measures), checkpoint and
directory (the files and their checks), logs (log.csv), recording (the best evaluation, frame by
frame), tracking (TensorBoard, MLflow), physics_record (the physics a resume must match) and run
(the command and run_trials)."""

_RUN = ("TrialConfig", "TrialError", "LoopObserver", "run_trial", "run_trials", "finished_result", "main")
__all__ = list(_RUN)


def __getattr__(name):
    # Lazy: reading a log (evolution.trial.logs) should not import the simulator and torch.
    if name in _RUN:
        from . import run
        return getattr(run, name)
    raise AttributeError(f"module 'evolution.trial' has no attribute {name!r}")
