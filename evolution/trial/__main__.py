"""`python -m evolution.trial`: one trial, or a batch of them (evolution.trial.run)."""
from .run import main
from evolution.io.cli import run_main

if __name__ == "__main__":   # not when multiprocessing re-imports it
    run_main(main)
