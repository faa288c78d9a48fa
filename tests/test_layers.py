"""benchmarks/ in layers: the harness (benchmarks/harness/: the study file, running trials,
records, paths), then the analysis (benchmarks/analysis/: tables, statistics, figures, the report),
then the commands (benchmarks.ablate, benchmarks.newcomer, benchmarks.harness.publish and the
scripts of benchmarks/validation/ and benchmarks/speed/). A module imports from its own layer or
from those below it, never from one above, and no chain of imports among benchmarks' modules
comes back to where it started.

An AST walk reads every import of every module, those inside functions (lazy imports) too: a
lazy import is still a dependency, it only waits to be needed. benchmarks.harness.publish is a
command, placed by its command line (`python -m benchmarks.harness.publish`): it copies what the
analysis wrote.
"""
from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "benchmarks"
LAYERS = ("harness", "analysis", "commands")   # lowest first
COMMANDS = ("benchmarks.ablate", "benchmarks.newcomer", "benchmarks.harness.publish",
            "benchmarks.validation", "benchmarks.speed")


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> int:
    """The module's place in LAYERS; -1 for the package itself (its version, nothing else)."""
    if module == PACKAGE:
        return -1
    if any(module == c or module.startswith(c + ".") for c in COMMANDS):
        return LAYERS.index("commands")
    for name in ("harness", "analysis"):
        if module == f"{PACKAGE}.{name}" or module.startswith(f"{PACKAGE}.{name}."):
            return LAYERS.index(name)
    raise ValueError(f"{module}: in no layer of benchmarks/ (add it to COMMANDS or move it into harness/ or analysis/)")


def _parsed() -> dict:
    return {p: ast.parse(p.read_text(), filename=str(p)) for p in sorted((ROOT / PACKAGE).rglob("*.py"))}


def imports(trees: dict) -> dict:
    """module -> {benchmarks module it imports: the first line that does}, lazy imports included.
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
                if target.split(".")[0] == PACKAGE and target != module:
                    found.setdefault(target, node.lineno)
    return out


def upward(trees=None) -> list[str]:
    trees = _parsed() if trees is None else trees
    where = {_module(p): p.relative_to(ROOT).as_posix() for p in trees}
    return [f"{where[m]}:{line}: {m} ({LAYERS[layer(m)]}) imports {t} ({LAYERS[layer(t)]})"
            for m, targets in imports(trees).items() for t, line in targets.items() if layer(t) > layer(m)]


def cycle(trees=None) -> list[str]:
    """A chain of imports that returns to its start, each module importing the next ([] where
    there is none)."""
    graph = {m: set(targets) for m, targets in imports(_parsed() if trees is None else trees).items()}
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as e:
        return list(reversed(e.args[1]))   # graphlib lists each module before the one importing it
    return []


def test_every_module_has_a_layer():
    for path in _parsed():
        layer(_module(path))


def test_no_module_imports_from_a_layer_above():
    found = upward()
    assert not found, "\n".join(found)


def test_no_import_cycle_in_benchmarks():
    found = cycle()
    assert not found, " imports ".join(found)


def _with(relative: str, source: str) -> dict:
    return {**_parsed(), ROOT / relative: ast.parse(source)}


@pytest.mark.parametrize("relative, source, caught", [
    ("benchmarks/harness/_layers_example.py", "def f():\n    from benchmarks.analysis import stats\n",
     "imports benchmarks.analysis.stats (analysis)"),
    ("benchmarks/harness/_layers_example.py", "from benchmarks.ablate import main\n", "imports benchmarks.ablate (commands)"),
    ("benchmarks/analysis/_layers_example.py", "def f():\n    from ..validation import reference\n",
     "imports benchmarks.validation.reference (commands)"),
    ("benchmarks/analysis/_layers_example.py", "import benchmarks.harness.publish\n",
     "imports benchmarks.harness.publish (commands)"),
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
