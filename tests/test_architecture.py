"""The code's shape: jaxwave never imports inverse, its modules import each
other without cycles, no function is longer than the design allows, and
importing jaxwave does not import jax-md."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LONGEST = 80   # lines of a function, docstring included


def _modules(package):
    return {p.stem: ast.parse(p.read_text()) for p in sorted((ROOT / package).glob("*.py"))}


def _imports(tree, package):
    """(module names of ``package`` imported anywhere in ``tree``, other top-level packages imported)."""
    own, other = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                own.update([node.module.split(".")[0]] if node.module else [a.name for a in node.names])
            elif node.module:
                other.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            other.update(a.name.split(".")[0] for a in node.names)
    return own, other


def test_jaxwave_never_imports_inverse():
    offenders = [name for name, tree in _modules("jaxwave").items() if "inverse" in _imports(tree, "jaxwave")[1]]
    assert offenders == []


def test_jaxwave_modules_import_each_other_without_cycles():
    modules = _modules("jaxwave")
    graph = {name: _imports(tree, "jaxwave")[0] & set(modules) - {name} for name, tree in modules.items()}
    state = {}

    def visit(name, path):
        if state.get(name) == "done":
            return
        assert state.get(name) != "open", "import cycle: " + " -> ".join(path + [name])
        state[name] = "open"
        for dependency in sorted(graph[name]):
            visit(dependency, path + [name])
        state[name] = "done"

    for name in sorted(graph):
        visit(name, [])


@pytest.mark.parametrize("package", ["jaxwave", "inverse"])
def test_no_function_is_longer_than_the_limit(package):
    long = [f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines"
            for name, tree in _modules(package).items() for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > LONGEST]
    assert long == []


def test_importing_jaxwave_leaves_jax_md_for_the_first_run():
    # jax-md takes seconds to import; the CLI's input errors and --help come before it
    code = "import sys, jaxwave, jaxwave.cli; print('jax_md' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
