"""No module of the project reaches into another's private names or rebinds its attributes.

An AST walk over scope/, dynamics/, evolution/ and benchmarks/ finds, across modules:
`from M import _name`; `M._name` where M is an imported project module (or a name imported
from one); assignments to an imported module's attributes (`M.x = ...`, setattr(M, ...)); and
assignments to an object's method where the method is defined by a class of another module
(`obj.step = ...`, `self.sim.step = ...`), as a monkeypatch would rebind it. A module's own
names (`self.x = ...`, its own classes) are its business, and so is a package's private
submodule imported inside that package (dynamics._native, the compiled core of
dynamics.native_backend).
"""
from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scope", "dynamics", "evolution", "benchmarks")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _package(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _source(module: str, path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = _package(module, path).split(".")
    base = base[:len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _ours(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _is_submodule(dotted: str) -> bool:
    """dotted names a module (a .py file, a package or a compiled extension) of the project."""
    try:
        return importlib.util.find_spec(dotted) is not None
    except ImportError:
        return False


def _files():
    return [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]


def _parsed():
    return {p: ast.parse(p.read_text(), filename=str(p)) for p in _files()}


def _methods(trees) -> dict:
    """module -> names of the functions defined in its classes' bodies (methods, properties)."""
    out = {}
    for path, tree in trees.items():
        names = out.setdefault(_module(path), set())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                names |= {f.name for f in node.body if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))}
    return out


def findings(trees=None) -> list[str]:
    trees = _parsed() if trees is None else trees
    methods = _methods(trees)
    out = []
    for path, tree in trees.items():
        module, where = _module(path), path.relative_to(ROOT).as_posix()
        others = set().union(*(names for m, names in methods.items() if m != module)) - methods.get(module, set())
        imported = {}   # local name -> the project module or name it stands for
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if _ours(a.name):
                        imported[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
            elif isinstance(node, ast.ImportFrom):
                source = _source(module, path, node)
                if not _ours(source):
                    continue
                for a in node.names:
                    imported[a.asname or a.name] = f"{source}.{a.name}"
                    own_submodule = source == _package(module, path) and _is_submodule(f"{source}.{a.name}")
                    if _private(a.name) and not own_submodule:
                        out.append(f"{where}:{node.lineno}: from {source} import {a.name}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in imported
                    and _private(node.attr) and isinstance(node.ctx, ast.Load)):
                out.append(f"{where}:{node.lineno}: {node.value.id}.{node.attr} ({imported[node.value.id]}'s private name)")
            targets = (node.targets if isinstance(node, ast.Assign) else
                       [node.target] if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else [])
            for target in targets:
                for t in ast.walk(target):
                    if not isinstance(t, ast.Attribute) or not isinstance(t.ctx, ast.Store):
                        continue
                    if isinstance(t.value, ast.Name) and t.value.id in imported:
                        out.append(f"{where}:{node.lineno}: rebinds {t.value.id}.{t.attr} of {imported[t.value.id]}")
                    # (an augmented assignment, x.n += 1, changes a number, never rebinds a method)
                    elif (t.attr in others and not isinstance(node, ast.AugAssign)
                          and not (isinstance(t.value, ast.Name) and t.value.id in ("self", "cls"))):
                        out.append(f"{where}:{node.lineno}: rebinds method {ast.unparse(t)} of another module's class")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr" and node.args:
                obj, name = node.args[0], node.args[1] if len(node.args) > 1 else None
                named = name.value if isinstance(name, ast.Constant) else None
                if ((isinstance(obj, ast.Name) and obj.id in imported) or named in others
                        and not (isinstance(obj, ast.Name) and obj.id in ("self", "cls"))):
                    out.append(f"{where}:{node.lineno}: setattr({ast.unparse(obj)}, ...) of another module")
    return out


def test_no_module_reaches_into_another():
    found = findings()
    assert not found, "\n".join(found)


@pytest.mark.parametrize("source, caught", [
    ("from evolution.trial.controller import _x\n", "import _x"),
    ("from . import ssga\nssga._whole(1, 'a')\n", "ssga._whole"),
    ("import evolution.optimizers.ssga as ga\nga.TENSORS = ()\n", "rebinds ga.TENSORS"),
    ("def f(ctrl, timed):\n    ctrl.use_gait = timed(ctrl.use_gait)\n", "rebinds method ctrl.use_gait"),
    ("def f(self, timed):\n    self.sim.step = timed(self.sim.step)\n", "rebinds method self.sim.step"),
    ("def f(sim):\n    setattr(sim, 'step', None)\n", "setattr(sim"),
])
def test_the_walk_catches_each_kind(source, caught):
    """Each kind of reach the walk looks for, as a module of evolution/ would write it (the
    controller's pattern generator rebound from outside is the case that started this test)."""
    trees = _parsed()
    fake = ROOT / "evolution" / "_house_example.py"
    found = findings({**trees, fake: ast.parse(source)})
    assert any(caught in line and "_house_example.py" in line for line in found), found


def test_own_names_are_not_flagged():
    source = ("class A:\n    def step(self):\n        pass\n    def wrap(self, timed):\n"
              "        self.step = timed(self.step)\n        setattr(self, 'step', None)\n"
              "from dynamics import _native\n")
    fake = ROOT / "dynamics" / "_house_example.py"
    found = findings({**_parsed(), fake: ast.parse(source)})
    assert not [line for line in found if "_house_example.py" in line], found


def test_no_test_imports_a_speed_script():
    """benchmarks/speed/ holds scripts that time things; tests hold physics and behaviour, so a
    test runs a speed script only as a user does (python -m), never imports it."""
    found = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [f"{node.module}.{a.name}" for a in node.names] if isinstance(node, ast.ImportFrom) and node.module else [])
            found += [f"{path.name}:{node.lineno}: {n}" for n in names if n.startswith("benchmarks.speed")]
    assert not found, "\n".join(found)
