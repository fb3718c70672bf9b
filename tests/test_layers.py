"""The packages form layers: imports point down, and no two modules import each other.

Lowest first: ``common`` → ``map_tools`` → ``chair_runtime`` → ``analysis`` → ``webui`` →
``console``. A module may import from its own layer or a lower one. Every import counts for
that rule, function-local ones too: a local import still runs. Cycles are looked for twice:
among module-level imports (none allowed), and with function-local imports included, because
a local import is the usual way to hide a cycle (none is allowed: ``ALLOWED_CYCLES`` is empty).
"""

from __future__ import annotations

import ast
import json
import pkgutil
import subprocess
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS: tuple[str, ...] = ("common", "map_tools", "chair_runtime", "analysis", "webui", "console")
ALLOWED_CYCLES: frozenset[frozenset[str]] = frozenset()  # none: keep it so
PREFIX = "tandem."


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` (both project modules) at ``line``; ``local`` inside a function."""

    source: str
    target: str
    line: int
    local: bool


# ------------------------------------------------------------------------------------------
# The checker
# ------------------------------------------------------------------------------------------
def project_modules(root: Path = ROOT, packages: Iterable[str] = LAYERS, prefix: str = PREFIX) -> dict[str, Path]:
    """Every module of ``packages`` by dotted name (a package by its own name) → its source file."""
    modules: dict[str, Path] = {}

    def walk(name: str, directory: Path) -> None:  # pkgutil.iter_modules: finds without importing
        modules[name] = directory / "__init__.py"
        for info in pkgutil.iter_modules([str(directory)]):
            if info.ispkg:
                walk(f"{name}.{info.name}", directory / info.name)
            else:
                modules[f"{name}.{info.name}"] = directory / f"{info.name}.py"

    for package in packages:  # installed as tandem.<package> (tandem/__init__.py)
        walk(f"{prefix}{package}", root / package)
    return modules


def _imported_names(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """Dotted names an import statement may load: ``from a import b`` may load ``a`` or ``a.b``."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        parts = module.split(".") if is_package else module.split(".")[:-1]
        base = ".".join(parts[: len(parts) - node.level + 1])
        source = f"{base}.{node.module}" if node.module else base
    else:
        source = node.module or ""
    return [source, *(f"{source}.{alias.name}" for alias in node.names)]


def _owner(name: str, modules: Mapping[str, Path]) -> str | None:
    """The project module that ``name`` is or lives in (``a.b.f`` → ``a.b``), if any."""
    while name not in modules:
        if "." not in name:
            return None
        name = name.rsplit(".", 1)[0]
    return name


def import_edges(modules: Mapping[str, Path]) -> list[Edge]:
    """Every import of one project module by another, module-level and function-local."""
    edges: list[Edge] = []
    for module, path in modules.items():
        is_package = path.name == "__init__.py"

        def visit(node: ast.AST, local: bool) -> None:
            for child in ast.iter_child_nodes(node):
                inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    targets = {_owner(n, modules) for n in _imported_names(child, module, is_package)}
                    edges.extend(Edge(module, t, child.lineno, inner) for t in sorted(targets - {None, module}))
                visit(child, inner)

        visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)), False)
    return edges


def upward_imports(edges: Iterable[Edge], layers: Iterable[str] = LAYERS) -> list[Edge]:
    """Imports from a lower layer's module of a higher layer's module."""
    rank = {package: i for i, package in enumerate(layers)}
    return [e for e in edges if rank[_layer(e.source)] < rank[_layer(e.target)]]


def _layer(module: str) -> str:
    return module.removeprefix(PREFIX).split(".")[0]


def cycles(edges: Iterable[Edge], *, with_local: bool) -> list[list[str]]:
    """The import cycles: strongly connected groups of two or more modules (Tarjan), sorted."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        if with_local or not e.local:
            graph.setdefault(e.source, set()).add(e.target)
            graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return sorted(found)


def dependency_order(modules: Iterable[str], edges: Iterable[Edge]) -> list[str]:
    """Modules so that each comes after the ones it imports at module level (cycles: by name)."""
    deps: dict[str, set[str]] = {m: set() for m in modules}
    for e in edges:
        if not e.local:
            deps[e.source].add(e.target)
    order: list[str] = []
    done: set[str] = set()

    def place(m: str, visiting: frozenset[str]) -> None:
        if m in done or m in visiting:
            return
        for d in sorted(deps[m]):
            place(d, visiting | {m})
        done.add(m)
        order.append(m)

    for m in sorted(deps):
        place(m, frozenset())
    return order


def _describe(edge: Edge, modules: Mapping[str, Path], root: Path) -> str:
    kind = "function-local " if edge.local else ""
    return f"{modules[edge.source].relative_to(root)}:{edge.line}: {kind}import of {edge.target}"


# ------------------------------------------------------------------------------------------
# The project
# ------------------------------------------------------------------------------------------
MODULES = project_modules()
EDGES = import_edges(MODULES)


def test_every_package_is_walked() -> None:
    assert {_layer(m) for m in MODULES} == set(LAYERS)
    assert "tandem.analysis.study.protocol" in MODULES and "tandem.chair_runtime.policy.training" in MODULES


def test_imports_point_down() -> None:
    upward = upward_imports(EDGES)
    assert not upward, "imports from a lower layer to a higher one (order: " + " → ".join(LAYERS) + "):\n" + "\n".join(
        _describe(e, MODULES, ROOT) for e in upward)


def test_no_import_cycles_at_module_level() -> None:
    found = cycles(EDGES, with_local=False)
    assert not found, "import cycles among module-level imports:\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_no_import_cycles_through_function_local_imports() -> None:
    found = [c for c in cycles(EDGES, with_local=True) if frozenset(c) not in ALLOWED_CYCLES]
    assert not found, "import cycles (function-local imports included):\n" + "\n".join(" ↔ ".join(c) for c in found)


def test_the_allowed_cycles_still_exist() -> None:
    """An allow-list entry whose cycle has gone must be deleted, so the list only ever shrinks."""
    present = {frozenset(c) for c in cycles(EDGES, with_local=True)}
    assert ALLOWED_CYCLES <= present, f"no longer cycles, remove them from ALLOWED_CYCLES: {ALLOWED_CYCLES - present}"


def test_every_module_imports_cleanly_in_dependency_order() -> None:
    """Each module imported in a fresh interpreter, dependencies first (``__main__`` runs the CLI: not it)."""
    order = [m for m in dependency_order(MODULES, EDGES) if not m.endswith(".__main__")]
    script = (
        "import importlib, json, sys\n"
        "failed = []\n"
        "for name in json.loads(sys.argv[1]):\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        failed.append(f'{name}: {type(exc).__name__}: {exc}')\n"
        "print(json.dumps(failed))\n"
    )
    out = subprocess.run([sys.executable, "-c", script, json.dumps(order)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True)
    failed = json.loads(out.stdout.strip().splitlines()[-1])
    assert not failed, "modules that do not import:\n" + "\n".join(failed)


# ------------------------------------------------------------------------------------------
# The checker can fail
# ------------------------------------------------------------------------------------------
@pytest.fixture
def synthetic(tmp_path: Path) -> dict[str, Path]:
    """low.a ↔ low.b (b only through a relative, function-local import), low.c imports up to high."""
    files = {
        "low/__init__.py": "",
        "low/a.py": "from low import b\n",
        "low/b.py": "def f():\n    from . import a\n",
        "low/c.py": "import high.d\n",
        "high/__init__.py": "",
        "high/d.py": "from low.a import thing\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return project_modules(tmp_path, ("low", "high"), prefix="")


def test_the_checker_finds_a_cycle_and_an_upward_import(synthetic: dict[str, Path], tmp_path: Path) -> None:
    edges = import_edges(synthetic)
    assert Edge("low.b", "low.a", 2, local=True) in edges
    assert cycles(edges, with_local=True) == [["low.a", "low.b"]]
    assert cycles(edges, with_local=False) == []
    assert upward_imports(edges, ("low", "high")) == [Edge("low.c", "high.d", 1, local=False)]
    assert _describe(upward_imports(edges, ("low", "high"))[0], synthetic, tmp_path) == "low/c.py:1: import of high.d"
    order = dependency_order(synthetic, edges)
    assert order.index("low.a") > order.index("low.b") and order.index("low.c") > order.index("high.d")
