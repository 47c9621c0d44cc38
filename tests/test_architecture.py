"""The code's shape, over every module of jaxwave and inverse, subpackages
included: jaxwave never imports inverse, modules import each other without
cycles, no function is longer than the design allows, the contact kernel
takes pytrees rather than long lists of arrays, the design's module map
matches the tree, and importing jaxwave does not import jax-md."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LONGEST = 80         # lines of a function, docstring included
KERNEL = ("jaxwave.engine.forces", "jaxwave.engine.contact_law")
KERNEL_PARAMETERS = 8


def _modules(package):
    """{dotted module name: (ast, is a package __init__)} of every module under ``package``."""
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        init = parts[-1] == "__init__"
        out[".".join(parts[:-1] if init else parts)] = (ast.parse(path.read_text()), init)
    return out


def _imported(name, tree, init):
    """Dotted names of every module that ``tree`` (of module ``name``) imports, lazily or not."""
    package = name if init else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            stem = ".".join(base + ([node.module] if node.module else []))
            out.add(stem)
            out.update(f"{stem}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def _graph():
    modules = {**_modules("jaxwave"), **_modules("inverse")}
    return {name: {m for m in _imported(name, tree, init) if m in modules and m != name}
            for name, (tree, init) in modules.items()}


def test_the_walk_sees_the_engine_subpackage():
    assert {"jaxwave.engine.build", "jaxwave.engine.forces", "jaxwave.engine.verlet"} <= set(_graph())


def test_jaxwave_never_imports_inverse():
    offenders = sorted(name for name, (tree, init) in _modules("jaxwave").items()
                       if any(m.split(".")[0] == "inverse" for m in _imported(name, tree, init)))
    assert offenders == []


def test_modules_import_each_other_without_cycles():
    graph, state = _graph(), {}

    def visit(name, path):
        if state.get(name) == "done":
            return
        assert state.get(name) != "open", "import cycle: " + " -> ".join(path + [name])
        state[name] = "open"
        for dependency in sorted(graph[name]):
            # a package's __init__ is imported with each of its modules: only real edges count
            if not name.startswith(dependency + "."):
                visit(dependency, path + [name])
        state[name] = "done"

    for name in sorted(graph):
        visit(name, [])


def _functions(package):
    for name, (tree, _) in _modules(package).items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield name, node


@pytest.mark.parametrize("package", ["jaxwave", "inverse"])
def test_no_function_is_longer_than_the_limit(package):
    long = [f"{name}.{node.name}: {node.end_lineno - node.lineno + 1} lines" for name, node in _functions(package)
            if node.end_lineno - node.lineno + 1 > LONGEST]
    assert long == []


def test_no_kernel_function_takes_more_than_eight_parameters():
    wide = []
    for name, node in _functions("jaxwave"):
        if name in KERNEL:
            a = node.args
            count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
            if count > KERNEL_PARAMETERS:
                wide.append(f"{name}.{node.name}: {count}")
    assert wide == []


def test_the_design_module_map_lists_exactly_the_modules_of_the_tree():
    design = (ROOT / "docs" / "design.md").read_text()
    section = design[design.index("## §6"):design.index("## §7")]
    listed = set(re.findall(r"^\s*\| `((?:jaxwave|inverse)/[\w/]+\.py)` \|", section, flags=re.M))
    tree = {str(p.relative_to(ROOT)) for pkg in ("jaxwave", "inverse") for p in (ROOT / pkg).rglob("*.py")}
    assert listed == tree


def test_importing_jaxwave_leaves_jax_md_for_the_first_run():
    # jax-md takes seconds to import; the CLI's input errors and --help come before it
    code = "import sys, jaxwave, jaxwave.cli; print('jax_md' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_jax_md_is_imported_by_module_without_its_package_init_and_stays_whole():
    # jax-md's package __init__ imports all of jax-md (its neural networks and
    # rigid bodies: seconds); the library takes only the modules it uses, and
    # a later import jax_md still gets the real package, bound to them
    for path in ROOT.joinpath("jaxwave").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n == "jax_md" or n.startswith("jax_md.") for n in names), path
    code = ("import sys\n"
            "from jaxwave.engine import jaxmd\n"
            "partition, minimize = jaxmd.module('partition'), jaxmd.module('minimize')\n"
            "print(callable(partition.neighbor_list), 'jax_md.rigid_body' in sys.modules, 'jax_md' in sys.modules)\n"
            "import jax_md\n"
            "print(jax_md.partition is partition, jax_md.minimize is minimize, callable(jax_md.rigid_body.RigidBody))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "False", "False", "True", "True", "True"]
