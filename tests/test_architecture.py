"""The import rules of the package's layers (docs/architecture.md).

Every ``import clusterspace...`` in the source, at module level or inside a function, goes to
the importing module's own package or to a lower layer; nothing imports upward or sideways,
so each layer can be used, tested and replaced without the ones above it. No module imports
itself back through others (no circle), and the servo loop's users (the simulator, ROS 2, the
pilot station) stand on the loop package side by side: none imports another.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "clusterspace"

#: Layers from the bottom up; a module may import its own package and lower layers only.
LAYERS = (
    {"base", "arguments"},  # plain functions and types every layer uses
    {"kinematics"},  # cluster definitions: robot space <-> cluster space
    {"models"},  # robots, sensors, estimators
    {"control"},  # the law, J^-1, guards, avoidance, templates, trajectories
    {"loop"},  # the servo loop: Session, the interfaces of its parts, tick records
    {"scenario"},  # scenario files: schema, and building a session around any plant
    {"results"},  # metrics, plots, logs and live views, the results folder
    {"sim", "io", "pilot", "analysis"},  # the simulator, ROS 2, the pilot station, offline
    # analysis: side by side on the loop
)
#: The command line (its subcommands put the layers together) and the package's facade.
TOP = {"cli", "commands", "__init__", "__main__"}


def layer_of(part: str) -> int:
    for k, names in enumerate(LAYERS):
        if part in names:
            return k
    raise AssertionError(f"clusterspace.{part}: not in any layer of tests/test_architecture.py")


def imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` of every clusterspace import in a source file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module == "clusterspace":
            names = [f"clusterspace.{a.name}" for a in node.names]  # submodules by name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out += [(node.lineno, n) for n in names if n.split(".")[0] == "clusterspace"]
    return out


def top_part(path: Path) -> str:
    rel = path.relative_to(SRC).with_suffix("")
    return rel.parts[0]


SOURCES = sorted(p for p in SRC.rglob("*.py") if "_generated" not in p.parts)


def test_every_package_is_in_a_layer():
    for p in SOURCES:
        if top_part(p) not in TOP:
            layer_of(top_part(p))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_module_imports_upward_or_sideways(path):
    me = top_part(path)
    if me in TOP:
        return
    mine = layer_of(me)
    bad = []
    for line, mod in imports(path):
        parts = mod.split(".")
        if len(parts) == 1:
            bad.append(f"line {line}: imports the package facade 'clusterspace'")
            continue
        other = parts[1]
        if other == me:
            continue
        if other in TOP:
            bad.append(f"line {line}: imports {mod} (the command line / facade)")
        elif layer_of(other) >= mine:
            bad.append(f"line {line}: imports {mod} (layer {layer_of(other)} from layer {mine})")
    assert not bad, f"{path.relative_to(SRC)}: " + "; ".join(bad)


def _module_name(path: Path) -> str:
    name = ".".join(path.relative_to(SRC.parent).with_suffix("").parts)
    return name.removesuffix(".__init__")


MODULES = {_module_name(p): p for p in SOURCES}


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` except those under ``if TYPE_CHECKING:`` (imports for type
    hints only, which never run)."""
    out, todo = [], [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                todo.extend(child.orelse)
                continue
            todo.append(child)
    return out


def module_graph() -> dict[str, set[str]]:
    """Which source modules each one imports when it runs: ``from a.b import c`` imports
    ``a.b``, and ``a.b.c`` too when that is a module (a package's own ``__init__`` importing
    its submodules is how packages work, not a circle, so parents are not counted)."""
    graph = {}
    for name, path in MODULES.items():
        out = set()
        for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        graph[name] = (out & MODULES.keys()) - {name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle():
    assert cycles(module_graph()) == []


def test_the_cycle_check_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_imports_for_type_hints_only_do_not_count_as_running():
    tree = ast.parse("from typing import TYPE_CHECKING\nimport x\nif TYPE_CHECKING:\n"
                     "    import y\nelse:\n    import z\n")
    names = {a.name for n in _runtime_nodes(tree) if isinstance(n, ast.Import) for a in n.names}
    assert names == {"x", "z"}


@pytest.mark.parametrize("user", ["io", "pilot"])
def test_ros2_and_the_pilot_station_run_the_loop_package_not_the_simulator(user):
    users = [p for p in SOURCES if top_part(p) == user]
    imported = {mod for p in users for _, mod in imports(p)}
    assert not {m for m in imported if m == "clusterspace.sim" or m.startswith("clusterspace.sim.")}
