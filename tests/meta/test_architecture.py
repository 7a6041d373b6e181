"""The floor plan (docs/architecture.md) holds: no import loops, no room imports a room above it,
and few modules directly in pyactuator/.

Every ``import`` and ``from ... import`` of every module is read with :mod:`ast`, at module
level and inside functions (a lazy import is still a dependency).  Importing a package
``__init__`` counts as importing that module; importing ``a.b`` counts as importing ``a.b``.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "pyactuator"

# Rooms from the bottom up: a module may import its own room and the rooms below it.
# ``__init__`` is the facade pyactuator/__init__.py (parameters, waveforms, Simulation, Solution, and
# sweep / fit_each of batch, imported lazily): no room below it imports the facade.
ROOMS = ["errors", "atomic", "model", "io", "spice", "solvers", "simulation",
         "analysis", "inference", "batch", "__init__", "plotting", "cli", "__main__"]
MAX_TOP_LEVEL_MODULES = 8


class KnownViolation(Exception):
    """Raised for a violation listed below, which the xfail marks expect (and nothing else)."""


# Violations still expected, each an exact pair (xfail(strict=True)): none left.
KNOWN_UPWARD: dict[str, set[str]] = {}
KNOWN_LOOPS: list[set[str]] = []


@cache
def modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the package."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _absolute(name: str, node: ast.ImportFrom) -> str:
    """The absolute module of a (possibly relative) ``from ... import``."""
    if not node.level:
        return node.module or ""
    base = name.split(".") if modules()[name].name == "__init__.py" else name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def imports() -> dict[str, frozenset[str]]:
    """Module -> the package modules it imports (anywhere in its body)."""
    mods = modules()
    edges = {}
    for name, path in mods.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name in mods}
            elif isinstance(node, ast.ImportFrom):
                target = _absolute(name, node)
                if target in mods:
                    found.add(target)
                found |= {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in mods}
        found.discard(name)
        edges[name] = frozenset(found)
    return edges


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def upward(module: str) -> set[str]:
    """The imports of ``module`` that belong to a room above its own."""
    level = ROOMS.index(room(module))
    return {t for t in imports()[module] if ROOMS.index(room(t)) > level}


def loops() -> list[set[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    edges, index, low, stack, on, out = imports(), {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def _marks(module: str):
    if module not in KNOWN_UPWARD:
        return ()
    pairs = ", ".join(f"{module} -> {t}" for t in sorted(KNOWN_UPWARD[module]))
    return pytest.mark.xfail(raises=KnownViolation, strict=True, reason=f"known upward import (WIP elsewhere): {pairs}")


def test_every_module_is_in_a_room():
    assert {m: room(m) for m in modules() if room(m) not in ROOMS} == {}, f"add the room to ROOMS: {ROOMS}"


def test_known_violations_name_existing_modules():
    mods = modules()
    assert set(KNOWN_UPWARD) <= set(mods) and all(t in mods for ts in KNOWN_UPWARD.values() for t in ts)
    assert all(loop <= set(mods) for loop in KNOWN_LOOPS)


@pytest.mark.parametrize("module", [pytest.param(m, marks=_marks(m)) for m in sorted(modules())])
def test_no_room_imports_a_room_above_it(module):
    found = upward(module)
    new = found - KNOWN_UPWARD.get(module, set())
    assert not new, f"{module} ({room(module)}) imports " + ", ".join(f"{t} ({room(t)})" for t in sorted(new))
    if found:
        raise KnownViolation(", ".join(sorted(found)))


def test_no_new_import_loops():
    new = [sorted(c) for c in loops() if c not in KNOWN_LOOPS]
    assert new == [], f"import loops: {new}"


def test_no_import_loops_at_all():
    assert loops() == [], [sorted(c) for c in loops()]


def test_few_modules_directly_in_the_package():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, top


def test_the_graph_sees_lazy_imports():
    # imported inside functions only: a module-level-only reader would miss these edges
    assert "pyactuator.io.drive" in imports()["pyactuator.io.measurement"]
    assert "pyactuator.model.circuit" in imports()["pyactuator.cli.simulate"]
