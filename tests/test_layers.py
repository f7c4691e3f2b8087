"""The package's layers: no module of etc_jax imports a layer above its own.

Read from the source (ast), not by importing: every import statement of every
module, at module level or inside a function, absolute or relative (`from . import
x` included), is resolved to the etc_jax module it names and mapped to a layer by
the table below. A module may import its own layer and the layers below it.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "etc_jax"

# layer: (rank, its members (a package covers its submodules), its rule in words).
# "etc_jax" stands for etc_jax/__init__.py alone: a new top-level module has no
# layer until it is placed here.
LAYERS = {
    "core": (0, ("etc_jax.core",), "foundations: imports nothing else of etc_jax"),
    "execution": (1, ("etc_jax.execution",), "how a batch runs, never what it computes: may import only core"),
    "problem": (2, ("etc_jax.problem",), "what is simulated: may import only core and execution"),
    "theory": (3, ("etc_jax.theory",), "the paper's conditions, no simulation: may import only core, execution "
                                       "and problem"),
    "mechanisms": (4, ("etc_jax.mechanisms",), "the triggering rules: may import only core, execution, problem "
                                               "and theory, never the simulator"),
    "simulation": (5, ("etc_jax.simulation",), "simulate() and its step: may import the library layers below, "
                                               "never a job"),
    "analysis": (6, ("etc_jax.reports", "etc_jax.plots"), "figures, statistics and report text from measured "
                                                          "arrays: may import the library, never a job"),
    "sweep": (7, ("etc_jax.sweep",), "the sweep job: may import the library and analysis"),
    "api": (8, ("etc_jax",), "the public names (etc_jax/__init__.py): may import every layer up to sweep"),
    "jobs": (9, ("etc_jax.score", "etc_jax.tune"), "the jobs built on sweeps and the public names: may import "
                                                   "everything but the command lines"),
    "cli": (10, ("etc_jax.cli",), "the etc-jax command: may import everything; nothing imports it"),
}
# (importer, imported) pairs allowed to point upward: none.
EXCEPTIONS: set = set()


def layer_of(module):
    """The layer of a dotted module name (None: not placed), by its longest member prefix."""
    best, length = None, -1
    for name, (_, members, _) in LAYERS.items():
        for member in members:
            covers = module == member or (member != "etc_jax" and module.startswith(member + "."))
            if covers and len(member) > length:
                best, length = name, len(member)
    return best


def package_modules(root=PACKAGE):
    """{dotted name: (is a package, source)} of every module under `root`."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_package else parts)
        modules[name] = (is_package, path.read_text())
    return modules


def imported_modules(name, is_package, source, known):
    """The etc_jax modules that the module `name` imports, each as the longest name in
    `known` that the import names (a submodule where `from package import x` names one)."""
    here = name.split(".") if is_package else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(here[:len(here) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            if target != "etc_jax" and not target.startswith("etc_jax."):
                continue
            while target not in known and "." in target:
                target = target.rsplit(".", 1)[0]
            if target != name:
                found.add(target)
    return found


def upward_imports(modules):
    """(importer, its layer, imported, its layer) for each import of a higher layer."""
    rank = {layer: r for layer, (r, _, _) in LAYERS.items()}
    found = []
    for name, (is_package, source) in modules.items():
        own = layer_of(name)
        for target in sorted(imported_modules(name, is_package, source, modules)):
            other = layer_of(target)
            if rank[other] > rank[own] and (name, target) not in EXCEPTIONS:
                found.append((name, own, target, other))
    return found


def test_every_module_is_placed_in_a_layer():
    modules = package_modules()
    assert len(modules) > 50  # the package was found
    unplaced = sorted(name for name in modules if layer_of(name) is None)
    assert not unplaced, f"modules in no layer of tests/test_layers.py (place them): {unplaced}"


def test_no_module_imports_a_layer_above_its_own():
    found = upward_imports(package_modules())
    assert not found, "\n".join(f"{a} ({la}) imports {b} ({lb})" for a, la, b, lb in found)


def test_the_layers_are_ordered_and_each_member_states_its_rule():
    ranks = [r for r, _, _ in LAYERS.values()]
    assert ranks == sorted(set(ranks))
    modules = package_modules()
    for _, members, _ in LAYERS.values():
        for member in members:
            doc = ast.get_docstring(ast.parse(modules[member][1])) or ""
            assert "may import" in doc or "imports nothing" in doc, f"{member}'s docstring states no layer rule"


@pytest.mark.parametrize("importer, source, target", [
    # A relative import of a module one layer up, at module level.
    ("etc_jax.core.checks", "from ..simulation.step import grid_step\n", "etc_jax.simulation.step"),
    # `from package import module`, inside a function.
    ("etc_jax.problem.graphs", "def f():\n    from .. import mechanisms\n", "etc_jax.mechanisms"),
    # `from . import x` in a package's __init__, naming a sibling package's module.
    ("etc_jax.mechanisms", "from ..simulation import simulator\n", "etc_jax.simulation.simulator"),
    # An absolute import, and a name from the root package (the api layer).
    ("etc_jax.sweep.runner", "import etc_jax.cli\n", "etc_jax.cli"),
    ("etc_jax.sweep.runner", "def f():\n    from .. import __version__\n", "etc_jax"),
])
def test_the_checker_finds_a_constructed_upward_import(importer, source, target):
    modules = package_modules()
    is_package = modules[importer][0]
    modules[importer] = (is_package, source)
    found = upward_imports(modules)
    assert [(a, b) for a, _, b, _ in found] == [(importer, target)]
    # The checker resolved the import to the module named.
    assert imported_modules(importer, is_package, source, modules) == {target}


def test_the_checker_allows_the_same_layer_and_the_layers_below():
    modules = package_modules()
    modules["etc_jax.simulation.step"] = (False, "from .methods import rk4\nfrom ..core import checks\n"
                                                 "import etc_jax.problem.scenario\n")
    assert upward_imports(modules) == []
    assert imported_modules("etc_jax.simulation.step", False, modules["etc_jax.simulation.step"][1], modules) == {
        "etc_jax.simulation.methods", "etc_jax.core.checks", "etc_jax.problem.scenario"}


def test_the_architecture_page_draws_the_layer_graph_of_the_code():
    # docs/architecture.md's mermaid graph: one arrow per pair of layers with an import.
    import re

    modules = package_modules()
    code = set()
    for name, (is_package, source) in modules.items():
        for target in imported_modules(name, is_package, source, modules):
            if layer_of(name) != layer_of(target):
                code.add((layer_of(name), layer_of(target)))
    page = (PACKAGE.parent / "docs" / "architecture.md").read_text()
    (block,) = re.findall(r"```mermaid\n(.*?)```", page, re.S)
    drawn = {(a, b) for a, b in re.findall(r"^\s*(\w+)(?:\[[^\]]*\])?\s*-->\s*(\w+)", block, re.M)}
    assert drawn == code, f"missing: {sorted(code - drawn)}; not in the code: {sorted(drawn - code)}"
