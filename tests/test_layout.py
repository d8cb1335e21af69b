"""The package's shape: the chain readable in the tree, no import circle, functions that fit on a screen."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "proppant_wf"
CHAIN_ORDER = ("pack", "dem", "grains", "rock", "coupling", "pore_space", "flow")
MAX_FUNCTION_LINES = 80


def modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Every import of a package module anywhere in a module (inside functions and TYPE_CHECKING blocks too);
    importing a submodule is an edge to that submodule."""
    def owner(name: str) -> str:
        while name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        return name

    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                edges[mod] |= {owner(a.name) for a in node.names if a.name.startswith("proppant_wf")}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("proppant_wf"):
                edges[mod] |= {f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods else owner(node.module)
                               for a in node.names}
        edges[mod].discard(mod)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                comp.append(w)
            if comp:
                found.append(sorted([v, *comp]))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in edges:
        if v not in index:
            visit(v)
    return found


def test_the_package_imports_have_no_circle():
    assert cycles(import_graph(modules())) == []


def test_the_cycle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_chain_steps_are_in_the_tree():
    chain = PACKAGE / "chain"
    names = {p.stem if p.is_file() else p.name for p in chain.iterdir() if not p.name.startswith("_")}
    assert set(CHAIN_ORDER) <= names
    doc = ast.get_docstring(ast.parse((chain / "__init__.py").read_text())) or ""
    positions = [doc.find(f"``{name}``") for name in CHAIN_ORDER]
    assert all(p >= 0 for p in positions) and positions == sorted(positions), doc


def test_no_function_of_the_chain_or_the_models_is_longer_than_a_screen():
    long = []
    for folder in ("chain", "models", "workflow", "mechanisms", "physics"):
        for path in (PACKAGE / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    length = node.end_lineno - node.lineno + 1
                    if length > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(PACKAGE)}::{node.name} ({length} lines)")
    assert long == []
