"""The paper's statistic (method section 7) from the authors' Webots results
(benchmarks.analysis.authors reads them), from the data that ships in `benchmarks/data/webots/`:

    python -m benchmarks.validation.reference          # the shipped per-run summary
    python -m benchmarks.validation.reference PATH     # PATH: a folder of logs (.csv or .csv.gz), or a summary CSV
"""

from __future__ import annotations

import sys

from benchmarks.analysis.authors import PAPER_N, SUMMARY, most_recent, paper_statistic, read_summary, scan_logs
from evolution.io.bounds import BOUNDS
from evolution.io.cli import Parser, nonempty_path, run_main

__all__ = ["main"]


def main(argv=None) -> int:
    parser = Parser(
        prog="python -m benchmarks.validation.reference",
        description="The paper's statistic (method section 7) from the authors' Webots results.",
    )
    parser.add_argument("path", type=nonempty_path, nargs="?",
                        help="a folder of DCT-*/GA-* logs, or the summary CSV (default: the shipped summary, "
                             f"benchmarks/data/webots/{SUMMARY.name})")
    parser.add_argument("-n", type=int, default=PAPER_N, help="most recent runs per arm")
    args = parser.parse_args(argv)
    args.path = args.path or SUMMARY
    if not 1 <= args.n <= BOUNDS["runs"]:
        parser.error(f"-n must be in [1, {BOUNDS['runs']:,}], got {args.n}")
    try:
        if args.path.is_dir():
            runs, kind = scan_logs(args.path), "raw logs"
        else:
            runs, kind = read_summary(args.path), "run summary"
        sample = most_recent(runs, args.n)
        scores = {arm: rows["final_best"] for arm, rows in sample.items()}
        u, p = paper_statistic(scores["scope"], scores["baseline"])
    except (OSError, EOFError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{args.path}: {kind}, {runs.size} runs; the {args.n} most recent per arm")
    for arm, x in scores.items():
        print(f"{arm:<9} n = {x.size:4d}  mean final best = {x.mean():.2f}")
    gain = scores["scope"].mean() / scores["baseline"].mean() - 1
    print(f"scope vs baseline: {gain:+.1%} in mean final best")
    print(f"Mann-Whitney U (one-sided, scope greater): U = {u!r}, p = {p:.4g}")
    return 0


if __name__ == "__main__":
    run_main(main)
