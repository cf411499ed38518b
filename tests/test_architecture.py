"""The import rules of the package's layers (docs/architecture.md).

Every ``import clusterspace...`` in the source, at module level or inside a function, goes to
the importing module's own package or to a lower layer; nothing imports upward or sideways,
so each layer can be used, tested and replaced without the ones above it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "clusterspace"

#: Layers from the bottom up; a module may import its own package and lower layers only.
LAYERS = (
    {"base", "arguments", "results_folder"},  # plain functions and types every layer uses
    {"kinematics"},  # cluster definitions: robot space <-> cluster space
    {"models"},  # robots, sensors, estimators
    {"control"},  # the law, J^-1, guards, avoidance, templates, trajectories
    {"sim"},  # scenarios, the servo-loop session, the simulated plant, results
    {"io", "pilot", "analysis"},  # ROS 2, the pilot station, offline analysis: side by side
)
TOP = {"cli", "__init__", "__main__"}  # the command line and the package's facade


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
