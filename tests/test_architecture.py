"""The shape of the code: no import cycles between modules or packages, modules of a
readable size, and the layers in the order ARCHITECTURE.md draws them."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mission", "sitl", "web", "gcs")
# Who may import whom, package by package (ARCHITECTURE.md): lower layers never import
# higher ones.
LAYERS = {
    "mission": set(),
    "sitl": {"mission"},
    "web": {"mission"},
    "gcs": {"mission", "sitl", "web"},
}
MAX_LINES = 400


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The project modules `name` imports anywhere in its text (TYPE_CHECKING and
    function-level imports included: a cycle through them is still a cycle)."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(here[: len(here) - node.level + 1] + ([base] if base else []))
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


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package(module: str) -> str:
    """A module's package: gcs.flight.tick -> gcs.flight, mission.step -> mission."""
    parts = module.split(".")
    if MODULES[module].name == "__init__.py":
        return module
    return ".".join(parts[:-1]) or parts[0]


def test_no_import_cycle_between_modules():
    assert _cycles(GRAPH) == []


def test_no_import_cycle_between_packages():
    pkgs: dict[str, set[str]] = {}
    for m, deps in GRAPH.items():
        pkgs.setdefault(_package(m), set()).update(
            _package(d) for d in deps if _package(d) != _package(m))
    # a package depends on its parent package's __init__ only by being inside it
    assert _cycles(pkgs) == []


def test_layers_only_import_downwards():
    wrong = [(m, d) for m, deps in GRAPH.items() for d in deps
             if d.split(".")[0] != m.split(".")[0]
             and d.split(".")[0] not in LAYERS[m.split(".")[0]]]
    assert wrong == []


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_stay_readable(name):
    path = MODULES[name]
    lines = len(path.read_text().splitlines())
    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    assert lines <= MAX_LINES or "Long because" in doc, (
        f"{path.relative_to(ROOT)}: {lines} lines; split it, or say in its docstring "
        "why it is long ('Long because ...')")


def test_the_mission_core_does_no_io():
    banned = {"asyncio", "socket", "mavsdk", "pymavlink", "viser", "mcap", "threading"}
    for name, path in MODULES.items():
        if not name.startswith("mission"):
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not {m.split(".")[0] for m in mods} & banned, (name, mods)
