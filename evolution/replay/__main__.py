"""`python -m evolution.replay`: replay a genome or show a recording (evolution.replay.walk)."""
from .walk import main
from evolution.io.cli import run_main

if __name__ == "__main__":   # not when multiprocessing re-imports it
    run_main(main)
