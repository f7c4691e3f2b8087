"""The sweep package's modules form no import cycle and take no private name from
one another (ast only: nothing is imported, so the test costs milliseconds).

An import inside a function counts like one at the top: a late import that closes
a loop is still a loop."""

import ast
from pathlib import Path

import etc_jax.sweep

PACKAGE = Path(etc_jax.sweep.__file__).parent
# Private names taken from another module until that module's caller moves to the
# public one (each: importing module, imported module, name).
def _imports(module: str, tree: ast.AST):
    """(sweep module imported, names taken from it) of every import in `tree`."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1 and node.module:  # from .x import a, b
                yield node.module.split(".")[0], [a.name for a in node.names]
            elif node.level == 1:  # from . import x, y
                for alias in node.names:
                    yield alias.name, []
            elif node.module and node.module.startswith("etc_jax.sweep."):
                yield node.module.split(".")[2], [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("etc_jax.sweep."):
                    yield alias.name.split(".")[2], []


def _graph():
    modules = {p.stem: ast.parse(p.read_text(), str(p)) for p in PACKAGE.glob("*.py")}
    edges, private = {}, []
    for name, tree in modules.items():
        for target, names in _imports(name, tree):
            if target in modules and target != name:
                edges.setdefault(name, set()).add(target)
                private += [(name, target, n) for n in names if n.startswith("_")]
    return modules, edges, private


def _cycle(edges):
    """One import cycle as a list of modules, or None."""
    state = {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = "done"
        return None

    for start in sorted(edges):
        if start not in state:
            found = visit(start, [start])
            if found:
                return found
    return None


def test_the_sweep_modules_import_one_another_without_a_cycle():
    modules, edges, _ = _graph()
    assert {"runner", "executor", "config", "plan"} <= set(modules)
    assert _cycle(edges) is None, " -> ".join(_cycle(edges))


def test_no_sweep_module_takes_a_private_name_from_another():
    _, _, private = _graph()
    assert private == []


def test_the_checks_see_a_cycle_and_a_private_name():
    # The checks themselves, on made-up modules: a -> b -> a, and a private import.
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}}) is None
    tree = ast.parse("def f():\n    from .runner import _source_digest\n")
    assert list(_imports("executor", tree)) == [("runner", ["_source_digest"])]
