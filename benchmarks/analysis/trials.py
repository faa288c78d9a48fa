"""Trials outside a study: the best-so-far distance of one or more trial directories (their
log.csv, finished or still running), on one figure and as one line each.

    python -m benchmarks.analysis.trials runs/t0                          # one trial -> runs/t0/best-so-far.png
    python -m benchmarks.analysis.trials runs/t0 runs/t1 --out cmp.png    # several, compared
    python -m benchmarks.analysis.trials runs/ablate-quick/trials/*/*/*   # a study's trial directories

The x axis counts evaluations, so trials of different optimizers, populations or lengths share it.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from evolution.io.cli import Parser, RawHelpFormatter, nonempty_path, run_main, summary
from evolution.io.files import write_bytes
from evolution.trial.logs import read_log

__all__ = ["label", "summary_line", "plot", "main"]


def label(d: Path) -> str:
    """'scope-6x9 trial 0 (runs/t0)': the trial's arm and index, as its manifest.json says."""
    try:
        config = json.loads((d / "manifest.json").read_text())["config"]
        return f"{config['arm']} trial {config['trial']} ({d})"
    except (OSError, ValueError, KeyError, TypeError):
        return str(d)


def summary_line(d: Path, log: np.ndarray) -> str:
    """One line: evaluations so far, the best distance and the evaluation that walked it."""
    best = int(np.argmax(log["DistanceDifference"]))
    state = "finished" if (d / "result.json").is_file() else "unfinished"
    return (f"{label(d)}: {log.size} evaluations ({state}), best distance {log['DistanceDifference'][best]:.3f} m "
            f"at evaluation {best + 1} (generation {int(log['Generation'][best])})")


def plot(logs: dict, path: Path) -> None:
    """Best-so-far distance against evaluations, one line per trial directory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for d, log in logs.items():
        ax.plot(np.arange(1, log.size + 1), np.maximum.accumulate(log["DistanceDifference"]), label=label(d))
    ax.set(xlabel="evaluations", ylabel="best distance so far (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, buffer.getvalue())   # whole or absent


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.analysis.trials", description=summary(__doc__),
               formatter_class=RawHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("dirs", nargs="+", type=nonempty_path, metavar="DIR", help="trial directories (each with a log.csv)")
    p.add_argument("--out", type=nonempty_path, help="the figure (PNG; default: DIR/best-so-far.png for one "
                   "trial, runs/trials.png for several)")
    args = p.parse_args(argv)
    logs = {}
    for d in args.dirs:
        try:
            logs[d] = read_log(d / "log.csv")
        except (OSError, EOFError, UnicodeDecodeError, ValueError) as err:
            p.error(f"{d}: not a trial directory with a readable log.csv ({err})")
        if logs[d].size == 0:
            p.error(f"{d / 'log.csv'}: no evaluation logged yet")
    out = args.out or (args.dirs[0] / "best-so-far.png" if len(args.dirs) == 1 else Path("runs") / "trials.png")
    if out.suffix.lower() != ".png":
        p.error(f"--out {out}: expected a .png file")
    for d, log in logs.items():
        print(summary_line(d, log))
    plot(logs, out)
    print(f"figure: {out}")
    return 0


if __name__ == "__main__":
    run_main(main)
