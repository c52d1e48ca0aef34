"""The package's structure: no import circle, no import back up the layers, no module over 600 lines.

The layers, bottom up: ``inhand.common`` (the wire, configs), ``inhand.edge`` (a sensor's Pi),
``inhand.hub`` (the desktop), ``inhand.twin`` (the digital twin) and ``inhand.experiments``.
A module may import its own layer and the ones below. Every ``import`` statement counts, also
one inside a function: a lazy import is still a dependency. (Plug-ins named by string, such as
the twin's camera in the edge's table of frame sources, are not imports.)
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

from tests.conftest import REPO

LAYERS = ("inhand.common", "inhand.edge", "inhand.hub", "inhand.twin", "inhand.experiments")
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    mapping = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    out = {}
    for package, folder in mapping.items():
        for path in (REPO / folder).rglob("*.py"):
            parts = list(path.relative_to(REPO / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([package, *parts])] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The inhand modules that module ``name`` imports."""
    found = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(name: str) -> int:
    return max((i for i, layer in enumerate(LAYERS) if name == layer or name.startswith(layer + ".")), default=-1)


def test_every_module_is_in_a_layer() -> None:
    assert [n for n in MODULES if n != "inhand" and _layer(n) < 0] == []


def test_no_import_runs_back_up_the_layers() -> None:
    upward = sorted(f"{a} -> {b}" for a, deps in GRAPH.items() for b in deps
                    if a != "inhand" and b != "inhand" and _layer(b) > _layer(a))
    assert upward == []


def test_no_import_circle() -> None:
    # Tarjan's strongly connected components; a component of more than one module is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert circles == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_stay_small(name: str) -> None:
    lines = MODULES[name].read_text().count("\n")
    assert lines <= MAX_LINES, f"{MODULES[name].relative_to(REPO)} has {lines} lines: split it by responsibility"
