"""`python -m evolution.replay`: replay a genome or show a recording (evolution.replay.walk)."""
from .walk import main

if __name__ == "__main__":   # not when multiprocessing re-imports it
    raise SystemExit(main())
