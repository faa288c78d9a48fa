"""`python -m evolution.trial`: one trial, or a batch of them (evolution.trial.run)."""
from .run import main

if __name__ == "__main__":   # not when multiprocessing re-imports it
    raise SystemExit(main())
