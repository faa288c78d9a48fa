"""The house rules of the trial's code: one array world above dynamics/, and the size limits.

Above dynamics/ (evolution/ and benchmarks/) nothing asks which kind of array it holds: the
simulator's arrays are made, copied and fetched through its world (dynamics.arrays,
`Simulator.arrays`), and the pattern generator's numpy and torch faces live in dynamics.cpg.
The product packages evolution/, dynamics/ and scope/ keep modules of at most 450 lines and
functions of at most 80.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ABOVE_DYNAMICS = ("evolution", "benchmarks")
SIZED = ("evolution", "dynamics", "scope")
MODULE_LINES, FUNCTION_LINES = 450, 80
ARRAY_TYPES = {"ndarray", "Tensor"}
ARRAY_METHODS = {"numpy", "detach", "cpu", "__array__", "__array_namespace__"}
# Stored formats, not the simulator's arrays: the checkpoint turns the optimizers' stored
# values (numpy arrays, numbers, tensors) into tensors and back, and the CMA-ES state is the
# cmaes library's own attributes, numpy arrays and numbers.
STORED_FORMATS = {("evolution/trial/checkpoint.py", "_encode"), ("evolution/trial/checkpoint.py", "_decode"),
                  ("evolution/optimizers/cmaes.py", "_library_state"),
                  ("evolution/optimizers/cmaes.py", "_load_library_state")}


def _names(node) -> set[str]:
    """The names and attribute names within an expression (np.ndarray gives ndarray and np)."""
    return {n.id if isinstance(n, ast.Name) else n.attr for n in ast.walk(node)
            if isinstance(n, (ast.Name, ast.Attribute))}


def _branches(tree: ast.AST) -> list[tuple[int, str, str]]:
    """(line, enclosing function, what) of each test of an array's kind in a module's tree:
    isinstance / issubclass / type(...) is against ndarray or Tensor, torch.is_tensor,
    hasattr(x, 'numpy') and its kin, and the backend's takes_tensors trait."""
    found, scope = [], {}
    for fn in sorted((n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))),
                     key=lambda n: n.lineno):
        for node in ast.walk(fn):
            scope[node] = fn.name   # outer functions first: the innermost names a node
    for node in ast.walk(tree):
        what = None
        if isinstance(node, ast.Call):
            callee = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
            if callee in ("isinstance", "issubclass") and len(node.args) == 2 and _names(node.args[1]) & ARRAY_TYPES:
                what = f"{callee}(..., {ast.unparse(node.args[1])})"
            elif callee == "is_tensor":
                what = "is_tensor"
            elif (callee == "hasattr" and len(node.args) == 2 and isinstance(node.args[1], ast.Constant)
                  and node.args[1].value in ARRAY_METHODS):
                what = f"hasattr(..., {node.args[1].value!r})"
        elif isinstance(node, ast.Compare) and any(isinstance(op, (ast.Is, ast.IsNot, ast.Eq, ast.NotEq))
                                                   for op in node.ops):
            if any(isinstance(s, ast.Call) and getattr(s.func, "id", "") == "type" for s in [node.left, *node.comparators]) \
                    and _names(ast.Tuple(elts=node.comparators, ctx=ast.Load())) & ARRAY_TYPES:
                what = ast.unparse(node)
        elif isinstance(node, ast.Attribute) and node.attr == "takes_tensors":
            what = "takes_tensors"
        if what:
            found.append((node.lineno, scope.get(node, "<module>"), what))
    return found


def _modules(packages):
    for package in packages:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path


def test_no_array_kind_branch_above_dynamics():
    """evolution/ and benchmarks/ never test which kind of array they hold (stored formats aside)."""
    offences = [f"{rel}:{line} in {fn}: {what}" for rel, path in _modules(ABOVE_DYNAMICS)
                for line, fn, what in _branches(ast.parse(path.read_text(), rel))
                if (rel, fn) not in STORED_FORMATS]
    assert not offences, "array-kind branches above dynamics/ (use the simulator's dynamics.arrays world):\n" + \
        "\n".join(offences)


@pytest.mark.parametrize("source", [
    "def f(x):\n    return x.copy() if isinstance(x, np.ndarray) else x.clone()",
    "def f(x):\n    if isinstance(x, (int, torch.Tensor)):\n        return 1",
    "def f(x):\n    return torch.is_tensor(x)",
    "def f(x):\n    return x.numpy() if hasattr(x, 'numpy') else x",
    "def f(x):\n    return type(x) is np.ndarray",
    "def f(sim):\n    return 'cpu' if sim.physics.takes_tensors else 'cuda'",
])
def test_the_branch_finder_finds(source):
    """Each kind of branch the rule forbids is found (so the rule can fail)."""
    assert [(line, fn) for line, fn, _ in _branches(ast.parse(source))][0][1] == "f"


def test_the_branch_finder_leaves_other_tests():
    source = "def f(x):\n    return isinstance(x, (int, float)) and isinstance(x, str) or type(x) is dict"
    assert _branches(ast.parse(source)) == []


def _sizes(packages):
    modules, functions = [], []
    for rel, path in _modules(packages):
        text = path.read_text()
        if len(text.splitlines()) > MODULE_LINES:
            modules.append(f"{rel}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text, rel)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1
                if length > FUNCTION_LINES:
                    functions.append(f"{rel}:{node.lineno} {node.name}: {length} lines")
    return modules, functions


def test_product_modules_and_functions_keep_their_size():
    modules, functions = _sizes(SIZED)
    assert not modules, f"modules over {MODULE_LINES} lines: {modules}"
    assert not functions, f"functions over {FUNCTION_LINES} lines: {functions}"
