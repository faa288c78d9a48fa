"""The newcomer's path, timed: a fresh clone of this checkout's commit in an empty folder, a new
virtual environment, the README's install, its quick study and its tests.

    python -m benchmarks.newcomer                     # pip cache filled (pip's own cache)
    python -m benchmarks.newcomer --cache empty       # a new, empty pip cache
    python -m benchmarks.newcomer --write README.md   # also put the line into README.md's block
    python -m benchmarks.newcomer --torch-index ""    # torch as pip finds it (e.g. a GPU build)

It prints one line, "on a N-core MACHINE machine (CPU), pip cache empty|filled: install ... s,
quick study ... s, tests ... s (pytest's summary)"; --write replaces that cache state's line in
the file's block between "<!-- newcomer times: start -->" and "<!-- newcomer times: end -->".
It takes as long as the three steps (several minutes to half an hour on 2 cores).
"""
from __future__ import annotations

import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness.machine import cpu_model
from evolution.io.cli import Parser, RawHelpFormatter, run_main, summary

__all__ = ["BLOCK", "machine_words", "timed_path", "write_line", "main"]

ROOT = Path(__file__).resolve().parents[1]
CPU_INDEX = "https://download.pytorch.org/whl/cpu"
BLOCK = re.compile(r"(<!-- newcomer times: start -->\n)(.*?)(<!-- newcomer times: end -->)", re.S)


def machine_words() -> str:
    """'2-core x86-64 machine (AMD EPYC)': the cores, the architecture, the CPU's vendor and family."""
    arch = {"x86_64": "x86-64", "AMD64": "x86-64", "aarch64": "arm64"}.get(platform.machine(), platform.machine())
    cpu = " ".join(cpu_model().split()[:2])
    return f"{os.cpu_count()}-core {arch} machine ({cpu})"


def _step(command: str, cwd: Path, env: dict, log: Path) -> float:
    """Seconds that `command` (bash) took; SystemExit with its log's tail if it failed."""
    start = time.time()
    with open(log, "w") as out:
        done = subprocess.run(["bash", "-c", command], cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    if done.returncode != 0:
        tail = log.read_text(errors="replace").splitlines()[-15:]
        raise SystemExit(f"newcomer: `{command}` failed (exit {done.returncode}):\n" + "\n".join(tail))
    return time.time() - start


def timed_path(cache: str, torch_index: str) -> str:
    """Run the path in a fresh clone; its line (see the module's docstring)."""
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        project = work / "project"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(project)], check=True)
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
        if cache == "empty":
            env["PIP_CACHE_DIR"] = str(work / "pip-cache")
        venv = f"{sys.executable} -m venv .venv && . .venv/bin/activate && pip install -q --upgrade pip"
        torch = (f" && pip install -q -c constraints.txt torch --index-url {torch_index}" if torch_index else "")
        install = _step(f"{venv}{torch} && pip install -q -c constraints.txt -e '.[test]'", project, env,
                        work / "install.log")
        study = _step(". .venv/bin/activate && python -m benchmarks.ablate --out results/quick", project, env,
                      work / "study.log")
        tests = _step(". .venv/bin/activate && python -m pytest -q -p no:cacheprovider", project, env,
                      work / "tests.log")
        summary = (work / "tests.log").read_text().strip().splitlines()[-1].strip("= ")
    return (f"on a {machine_words()}, pip cache {cache}: install {install:.0f} s, quick study {study:.0f} s, "
            f"tests {tests:.0f} s ({summary})")


def write_line(path: Path, line: str, cache: str) -> None:
    """Put `line` into path's newcomer-times block, in place of that cache state's line."""
    text = path.read_text()
    block = BLOCK.search(text)
    if not block:
        raise SystemExit(f"newcomer: {path} has no <!-- newcomer times: start/end --> block")
    lines = [l for l in block[2].splitlines() if f"pip cache {cache}:" not in l] + [f"- {line}"]
    lines.sort(key=lambda l: "pip cache filled" in l)   # empty first
    body = "\n".join(lines) + "\n"
    path.write_text(text[:block.start(2)] + body + text[block.end(2):])


def main(argv=None) -> int:
    p = Parser(prog="python -m benchmarks.newcomer", description=summary(__doc__),
               formatter_class=RawHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--cache", choices=("filled", "empty"), default="filled", help="pip's download cache")
    p.add_argument("--torch-index", default=CPU_INDEX, help="the index torch is installed from first "
                   "(PyTorch's CPU wheels; empty: torch as the project's install resolves it)")
    p.add_argument("--write", type=Path, help="a file with a newcomer-times block to update (README.md)")
    args = p.parse_args(argv)
    if args.write is not None and not args.write.is_file():
        p.error(f"--write {args.write}: not a file")
    line = timed_path(args.cache, args.torch_index)
    print(line)
    if args.write is not None:
        write_line(args.write, line, args.cache)
    return 0


if __name__ == "__main__":
    run_main(main)
