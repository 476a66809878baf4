"""The package's layers: no import circle between modules, and no package imports one above it.

Layers, bottom to top (docs/architecture.md): the core modules (``nvsaug/*.py``: errors → files → dataset →
stage, geometry, metrics, …) → ingest, recon, render, synth → posegen → augment → qa, trainers → demo / cli.
Every import counts, at module level or inside a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "nvsaug"
LAYER = {"ingest": 1, "recon": 1, "render": 1, "synth": 1, "posegen": 2, "augment": 3, "qa": 4, "trainers": 4}
TOP = {"demo", "cli"}  # entry points: they may import every stage


def modules() -> dict[str, Path]:
    out = {}
    for f in ROOT.rglob("*.py"):
        parts = f.relative_to(ROOT.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def imports_of(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The nvsaug modules ``name`` imports (``from pkg import submodule`` counts the submodule only)."""
    deps = set()
    pkg = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            deps |= {a.name for a in node.names if a.name in mods}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg[:len(pkg) - node.level + 1] + ([base] if base else []))
            subs = {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods}
            deps |= subs
            if len(subs) < len(node.names) and base in mods:
                deps.add(base)
    deps.discard(name)
    return deps


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: imports_of(m, p, mods) for m, p in mods.items()}


def find_cycle(g: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``g`` (depth-first search), or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(g.get(m, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (c := visit(m)):
            return c
    return None


def layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) > 2 or parts[-1] in LAYER:
        return LAYER[parts[1]]
    return 9 if parts[-1] in TOP else 0


def test_the_cycle_finder_finds_a_circle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_circle():
    cycle = find_cycle(graph())
    assert cycle is None, " → ".join(cycle)


def test_no_upward_import():
    up = [f"{a} → {b}" for a, deps in graph().items() for b in deps
          if a.count(".") and layer(a) < layer(b)]
    assert not up, up
