"""The package's import structure: no cycles, the layer order of docs/architecture.md, no private
names across modules.

Every ``import`` / ``from ... import`` of every module under ``lumimvs/`` is read with ``ast``,
function-level ones included (they run too, only later). Not seen: the implicit import of a
module's parent package, and ``importlib`` look-ups by name (the registries' built-in lists).
"""

from __future__ import annotations

import ast
import fnmatch
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "lumimvs"
DOC = ROOT / "docs" / "architecture.md"

KNOWN_CYCLES: dict[frozenset[str], str] = {}
"""Cycles that exist and are owned elsewhere (docs/architecture.md, "What remains"); a fixed one
must be taken out of this list."""

KNOWN_PRIVATE: dict[tuple[str, str, str], str] = {}
"""Private names imported across modules that are owned elsewhere (as ``KNOWN_CYCLES``)."""


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _owner(name: str) -> str | None:
    """The module that ``name`` (a module or a name inside one) belongs to."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> list[tuple[str, str | None]]:
    """``(target module, imported name or None)`` of every lumimvs import in ``module``."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(_owner(a.name), None) for a in node.names if a.name.split(".")[0] == "lumimvs"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if base.split(".")[0] != "lumimvs":
                continue
            for a in node.names:
                full = f"{base}.{a.name}"
                out.append((full, None) if full in MODULES else (_owner(base), a.name))
    return out


GRAPH = {m: sorted({t for t, _ in _imports(m) if t and t != m}) for m in MODULES}


def _cycles(graph: dict[str, list[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(graph[root]))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(graph.get(w, ()))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(frozenset(comp))
    return out


def _layers() -> list[tuple[str, list[str]]]:
    """The ``layers`` block of docs/architecture.md: ``(layer name, module patterns)``, lowest first."""
    block = re.search(r"```layers\n(.*?)```", DOC.read_text(), re.S)
    assert block, f"{DOC}: no ```layers block"
    out = []
    for line in block.group(1).splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, patterns = line.partition(":")
            out.append((name.strip(), patterns.split()))
    return out


LAYERS = _layers()


def layer_of(module: str) -> int | None:
    """A module's layer: a wildcard pattern (``lumimvs.*.commands``) or an exact name first, else
    the longest package prefix."""
    best, best_len = None, -1
    for i, (_, patterns) in enumerate(LAYERS):
        for p in patterns:
            if "*" in p or p == module:
                if fnmatch.fnmatchcase(module, p):
                    return i
            elif module.startswith(p + ".") and len(p) > best_len:
                best, best_len = i, len(p)
    return best


def test_the_walk_sees_function_level_and_relative_imports():
    assert "lumimvs.model.inference" in GRAPH["lumimvs.model.feature_net"]  # inside FeatureNet.fast_features
    assert "lumimvs.features.registry" in GRAPH["lumimvs.features.methods.fullon"]
    assert len(MODULES) > 50


def test_no_import_cycles():
    found = set(_cycles(GRAPH))
    new = [sorted(c) for c in found if c not in KNOWN_CYCLES]
    assert not new, f"import cycles: {new}"
    stale = [sorted(c) for c in KNOWN_CYCLES if c not in found]
    assert not stale, f"fixed cycles still listed in KNOWN_CYCLES: {stale}"


def test_every_module_has_a_layer():
    missing = [m for m in MODULES if m != "lumimvs" and layer_of(m) is None]
    assert not missing, f"modules in no layer of {DOC.name}: {missing}"


def test_imports_go_down_the_layers():
    bad = []
    for m, targets in GRAPH.items():
        if m == "lumimvs":
            continue
        for t in targets:
            if t != "lumimvs" and layer_of(t) > layer_of(m):
                bad.append(f"{m} ({LAYERS[layer_of(m)][0]}) imports {t} ({LAYERS[layer_of(t)][0]})")
    assert not bad, "imports of a higher layer:\n" + "\n".join(bad)


def test_no_private_names_across_modules():
    found = {(m, t, name) for m in MODULES for t, name in _imports(m)
             if name and t != m and name.startswith("_") and not (name.startswith("__") and name.endswith("__"))}
    new = sorted(found - set(KNOWN_PRIVATE))
    assert not new, f"private names imported across modules (make them public or move them): {new}"
    stale = sorted(set(KNOWN_PRIVATE) - found)
    assert not stale, f"fixed entries still listed in KNOWN_PRIVATE: {stale}"

