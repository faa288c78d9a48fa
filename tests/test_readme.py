"""The README as a user reads it: its first screen holds the two commands (the ones .ci/run runs),
its Python block runs and prints what its comments say, its times are the newcomer script's
lines, the version is one number everywhere, and no product text cites a tracker's issue."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_first_screen_holds_the_two_commands_ci_runs():
    first_screen = "\n".join(README.splitlines()[:40])
    ci = (ROOT / ".ci" / "run").read_text()
    for command in ('-c constraints.txt -e ".[test]"', "python -m pytest -q"):
        assert command in first_screen and command in ci, command
    assert "python -m benchmarks.ablate --out results/quick" in first_screen
    assert "--index-url https://download.pytorch.org/whl/cpu" in first_screen   # the CPU-only torch
    assert "4.6 GB" in first_screen and "GPU" in first_screen


def test_the_python_block_runs_and_prints(tmp_path):
    block = re.search(r"## Python API\n\n```python\n(.*?)```", README, re.S)
    assert block, "README.md has no Python API block"
    assert "evolution.run_trial(" in block[1]
    done = subprocess.run([sys.executable, "-c", block[1]], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert lines[0] == "SCOPE features: (8, 6, 9)"
    assert lines[1] == "simulated 3.01 s"            # 94 frames of 32 ms
    assert lines[2] == "0.016 reference 6"
    best = re.fullmatch(r"best distance (\d+\.\d+) m after 12 evaluations", lines[3])   # 6 + 2 x 3
    assert best and 0.0 < float(best[1]) < 23.09   # below the authors' farthest run
    import scope
    assert lines[4] == scope.__version__


def test_the_times_are_the_newcomer_scripts_lines(tmp_path):
    from benchmarks.newcomer import BLOCK, write_line

    block = BLOCK.search(README)
    assert block, "README.md has no newcomer-times block"
    pattern = (r"- on a \d+-core [\w-]+ machine \(.+\), pip cache (empty|filled): install \d+ s, "
               r"quick study \d+ s, tests \d+ s( \(.+\))?")
    lines = block[2].splitlines()
    assert [re.fullmatch(pattern, line)[1] for line in lines] == ["empty", "filled"]
    copy = tmp_path / "README.md"
    copy.write_text(README)
    new = "on a 2-core x86-64 machine (AMD EPYC), pip cache filled: install 1 s, quick study 2 s, tests 3 s (9 passed)"
    write_line(copy, new, "filled")
    written = BLOCK.search(copy.read_text())[2].splitlines()
    assert written == [lines[0], f"- {new}"]   # the empty-cache line kept, the filled one replaced
    assert copy.read_text().split("<!-- newcomer times: start -->")[0] == README.split("<!-- newcomer times: start -->")[0]


def test_the_newcomer_script_names_the_machine_as_the_readme_does():
    import os

    from benchmarks.harness.machine import cpu_model
    from benchmarks.newcomer import machine_words

    words = machine_words()
    assert re.fullmatch(r"\d+-core [\w-]+ machine \(.+\)", words), words
    assert words.startswith(f"{os.cpu_count()}-core ") and cpu_model().split()[0] in words


def test_one_version_everywhere():
    import benchmarks
    import dynamics
    import evolution
    import scope

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert scope.__version__ == dynamics.__version__ == evolution.__version__ == benchmarks.__version__ == version
    assert re.search(rf'(?m)^version: "{re.escape(version)}"$', (ROOT / "CITATION.cff").read_text())
    released = re.findall(r"(?m)^## \[(\d[^\]]*)\]", (ROOT / "CHANGELOG.md").read_text())
    assert released and released[0] == version


@pytest.mark.parametrize("folder", ["scope", "dynamics", "evolution", "benchmarks", "docs", "tests", ".ci"])
def test_no_product_text_cites_an_issue_number(folder):
    pattern = re.compile(r"\bissue \d+", re.I)
    files = [p for p in (ROOT / folder).rglob("*") if p.is_file() and p.suffix in (".py", ".md", ".toml", ".json", "")]
    files += [ROOT / name for name in ("README.md", "CHANGELOG.md", "pyproject.toml")] if folder == "docs" else []
    cited = [f"{p.relative_to(ROOT)}: {m[0]}" for p in files for m in [pattern.search(p.read_text(errors="replace"))] if m]
    assert not cited, cited
