"""What a trial did, shown again: a genome replayed on a fresh robot (walk), and the walk as an
interactive 3-D page (viewer). `python -m evolution.replay` is its command line."""

__all__ = ["replay", "main"]


def __getattr__(name):
    # Lazy, as evolution.trial's: the viewer alone needs no simulator.
    if name in __all__:
        from . import walk
        return getattr(walk, name)
    raise AttributeError(f"module 'evolution.replay' has no attribute {name!r}")
