"""evolution/ and benchmarks/ in layers. A module imports from its own layer or from those below
it, never from one above, and no chain of imports among a package's modules comes back to where
it started.

- evolution/: the shared command-line and file helpers (evolution/io/), then the optimizers
  (evolution/optimizers/), then the trial runtime (evolution/trial/), then what shows a trial
  again (evolution/replay/), then the package's own API (evolution/__init__.py).
- benchmarks/: the harness (benchmarks/harness/: the study file, running trials, records, paths,
  the cluster), then the analysis (benchmarks/analysis/: tables, statistics, figures, the report),
  then the commands (benchmarks.ablate, benchmarks.newcomer, benchmarks.harness.publish and the
  scripts of benchmarks/validation/ and benchmarks/speed/). benchmarks.harness.publish is a
  command, placed by its command line (`python -m benchmarks.harness.publish`): it copies what the
  analysis wrote. The package itself holds its version, nothing else.

An AST walk reads every import of every module, those inside functions (lazy imports) too: a
lazy import is still a dependency, it only waits to be needed.
"""
from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ("benchmarks.ablate", "benchmarks.newcomer", "benchmarks.harness.publish",
            "benchmarks.validation", "benchmarks.speed")
# package -> its layers, lowest first, each with the module prefixes it holds (the first match wins)
PACKAGES = {
    "evolution": (("io", ("evolution.io",)), ("optimizers", ("evolution.optimizers",)),
                  ("trial", ("evolution.trial",)), ("replay", ("evolution.replay",)), ("api", ("evolution",))),
    "benchmarks": (("package", ()), ("harness", ("benchmarks.harness",)), ("analysis", ("benchmarks.analysis",)),
                   ("commands", COMMANDS)),
}


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def layer(module: str) -> tuple[str, int]:
    """The module's layer in its package: (name, place, lowest first)."""
    package = module.split(".")[0]
    layers = PACKAGES[package]
    if package == "benchmarks":   # the package's __init__: its version, below everything
        if module == package:
            return "package", 0
        if any(_within(module, c) for c in COMMANDS):   # publish is a command inside harness/
            return "commands", len(layers) - 1
    for place, (name, prefixes) in enumerate(layers):
        if any(_within(module, p) for p in prefixes) and (name != "api" or module == package):
            return name, place
    raise ValueError(f"{module}: in no layer of {package}/ (add it to PACKAGES in tests/test_layers.py "
                     f"or move it into one of {', '.join(n for n, _ in layers)})")


def _parsed(package: str) -> dict:
    return {p: ast.parse(p.read_text(), filename=str(p)) for p in sorted((ROOT / package).rglob("*.py"))}


def imports(trees: dict) -> dict:
    """module -> {module of the same package it imports: the first line that does}, lazy imports included.
    `from P import name` counts as importing P.name where that is a module, else P."""
    modules = {_module(p) for p in trees}
    out = {}
    for path, tree in trees.items():
        module = _module(path)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        found = out.setdefault(module, {})
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    base = ".".join(parts + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            for target in targets:
                if target.split(".")[0] == module.split(".")[0] and target != module:
                    found.setdefault(target, node.lineno)
    return out


def upward(trees: dict) -> list[str]:
    where = {_module(p): p.relative_to(ROOT).as_posix() for p in trees}
    return [f"{where[m]}:{line}: {m} ({layer(m)[0]}) imports {t} ({layer(t)[0]})"
            for m, targets in imports(trees).items() for t, line in targets.items() if layer(t)[1] > layer(m)[1]]


def cycle(trees: dict) -> list[str]:
    """A chain of imports that returns to its start, each module importing the next ([] where
    there is none)."""
    graph = {m: set(targets) for m, targets in imports(trees).items()}
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as e:
        return list(reversed(e.args[1]))   # graphlib lists each module before the one importing it
    return []


@pytest.mark.parametrize("package", PACKAGES)
def test_every_module_has_a_layer(package):
    for path in _parsed(package):
        layer(_module(path))


@pytest.mark.parametrize("package", PACKAGES)
def test_no_module_imports_from_a_layer_above(package):
    found = upward(_parsed(package))
    assert not found, "\n".join(found)


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_cycle(package):
    found = cycle(_parsed(package))
    assert not found, " imports ".join(found)


def _with(relative: str, source: str) -> dict:
    return {**_parsed(relative.split("/")[0]), ROOT / relative: ast.parse(source)}


@pytest.mark.parametrize("relative, source, caught", [
    ("benchmarks/harness/_layers_example.py", "def f():\n    from benchmarks.analysis import stats\n",
     "imports benchmarks.analysis.stats (analysis)"),
    ("benchmarks/harness/_layers_example.py", "from benchmarks.ablate import main\n", "imports benchmarks.ablate (commands)"),
    ("benchmarks/analysis/_layers_example.py", "def f():\n    from ..validation import reference\n",
     "imports benchmarks.validation.reference (commands)"),
    ("benchmarks/analysis/_layers_example.py", "import benchmarks.harness.publish\n",
     "imports benchmarks.harness.publish (commands)"),
    ("evolution/io/_layers_example.py", "def f():\n    from ..trial import config\n",
     "imports evolution.trial.config (trial)"),
    ("evolution/optimizers/_layers_example.py", "from evolution.trial.loop import Batch\n",
     "imports evolution.trial.loop (trial)"),
    ("evolution/trial/_layers_example.py", "def f():\n    from ..replay import viewer\n",
     "imports evolution.replay.viewer (replay)"),
    ("evolution/trial/_layers_example.py", "import evolution\n", "imports evolution (api)"),
])
def test_the_walk_catches_an_upward_import(relative, source, caught):
    """Each way of importing from above, lazy and relative ones included."""
    found = upward(_with(relative, source))
    assert any(caught in line and "_layers_example.py" in line for line in found), found


def test_the_walk_catches_a_cycle():
    """A lazy import back into a module that imports this one (as execute and cluster once did)."""
    found = cycle(_with("benchmarks/harness/_layers_example.py",
                        "from benchmarks.harness import execute\n"))
    assert "benchmarks.harness._layers_example" not in found   # one way only: no cycle
    trees = _with("benchmarks/harness/_layers_example.py", "from benchmarks.harness import execute\n")
    execute = ROOT / "benchmarks/harness/execute.py"
    trees[execute] = ast.parse(execute.read_text() + "\ndef _back():\n    from . import _layers_example\n")
    found = cycle(trees)
    assert "benchmarks.harness._layers_example" in found and "benchmarks.harness.execute" in found, found


def test_a_command_may_import_every_layer():
    found = upward(_with("benchmarks/speed/_layers_example.py",
                         "from benchmarks.harness import study\nfrom benchmarks.analysis import stats\n"))
    assert not [line for line in found if "_layers_example.py" in line], found
