"""No import cycle between the package's modules, no private name imported across modules.

Read from the source (AST), so an import inside a function counts as much as one at the top:
a cycle hidden behind a lazy import is still two modules that need each other. A module is
an edge's target when it is named (``import a.b``, ``from a.b import c`` -> ``a.b``, or
``a.b.c`` when ``c`` is itself a module); the parents a submodule import runs first
(``a/__init__``) are not edges of their own.

A private name is one with a leading underscore (dunders excepted): imported from another
module (``from m import _x``) or read off an imported module (``m._x``). Tests may use
private names; the package may not.

:data:`ALLOWED_CYCLES` and :data:`ALLOWED_PRIVATE` list what is known and owned elsewhere
(the control-step files of issue 16, which the integrator reworks): each entry says why it
is there. An entry that no longer happens is an error too, so the lists only shrink.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sitl_bridge"

# Known cycles, as the sorted tuple of the modules in one strongly connected component.
# Owned by the control-step half of issue 16 (the integrator empties this list):
ALLOWED_CYCLES: set[tuple[str, ...]] = set()

# Known cycles between packages (and the package's top-level modules), as above.
# Owned by the control-step half of issue 16 (the integrator empties this list):
ALLOWED_PACKAGE_CYCLES: set[tuple[str, ...]] = set()

# Known private imports, as (importing module, imported module, name).
# Owned by the control-step half of issue 16 (the integrator empties this list):
ALLOWED_PRIVATE: set[tuple[str, str, str]] = set()


def _module_files() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _module_files()


def _resolve(name: str) -> str | None:
    """The project module ``name`` is, or the closest enclosing one (None: not the project)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


def _scan(module: str, path: Path) -> tuple[set[str], list[tuple[str, str, int]]]:
    """(modules imported, private names used as [(module, name, line)])."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    deps: set[str] = set()
    private: list[tuple[str, str, int]] = []
    aliases: dict[str, str] = {}  # local name -> project module
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                target = _resolve(a.name)
                if target:
                    deps.add(target)
                    if a.asname:
                        aliases[a.asname] = target
                    else:
                        aliases[a.name.split(".")[0]] = _resolve(a.name.split(".")[0]) or target
        elif isinstance(node, ast.ImportFrom) and node.module:
            base = node.module
            if node.level:
                pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rpartition(".")[0]
                base = f"{pkg}.{node.module}"
            if _resolve(base) is None:
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:
                    deps.add(sub)
                    aliases[a.asname or a.name] = sub
                else:
                    deps.add(_resolve(base))
                    if _is_private(a.name):
                        private.append((_resolve(base), a.name, node.lineno))
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            chain = _dotted(node.value)
            if chain and chain.split(".")[0] in aliases:
                head, _, rest = chain.partition(".")
                target = _resolve(f"{aliases[head]}.{rest}" if rest else aliases[head])
                if target and target != module:
                    private.append((target, node.attr, node.lineno))
    deps.discard(module)
    return deps, private


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        left = _dotted(node.value)
        return f"{left}.{node.attr}" if left else None
    return None


SCANS = {m: _scan(m, p) for m, p in MODULES.items()}
GRAPH = {m: deps for m, (deps, _) in SCANS.items()}


def _unit(module: str) -> str:
    """The package a module belongs to (``sitl_bridge.transport``), or the module itself when
    it sits at the top of ``sitl_bridge`` (``sitl_bridge.loop``)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 or (PACKAGE / parts[-1]).is_dir() else module


PACKAGE_GRAPH: dict[str, set[str]] = {}
for _m, _deps in GRAPH.items():
    PACKAGE_GRAPH.setdefault(_unit(_m), set()).update(_unit(d) for d in _deps if _unit(d) != _unit(_m))


def _cycles(graph: dict[str, set[str]]) -> list[tuple[str, ...]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[tuple[str, ...]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph.get(nxt, ())))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == node:
                        break
                if len(comp) > 1:
                    out.append(tuple(sorted(comp)))
    return out


def test_the_scan_sees_the_package() -> None:
    assert "sitl_bridge.config" in GRAPH and "sitl_bridge.schema" in GRAPH["sitl_bridge.config"]
    assert "sitl_bridge.evaluation.paper" in GRAPH["sitl_bridge.evaluation.suite"]


def test_the_cycle_finder_finds_cycles() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"} - {"e"}}
    assert _cycles(graph) == [("a", "b", "c")]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize(
    ("graph", "allowed", "what"),
    [(GRAPH, ALLOWED_CYCLES, "modules"), (PACKAGE_GRAPH, ALLOWED_PACKAGE_CYCLES, "packages")],
    ids=["modules", "packages"],
)
def test_no_import_cycle(graph, allowed, what) -> None:
    found = set(_cycles(graph))
    new = found - allowed
    assert not new, f"import cycles between {what}: " + "; ".join(" <-> ".join(c) for c in sorted(new))
    stale = allowed - found
    assert not stale, f"allowed cycles between {what} that no longer happen (remove them from the list): {sorted(stale)}"


def test_no_private_name_imported_across_modules() -> None:
    found = {(m, target, name): line for m, (_, private) in SCANS.items() for target, name, line in private}
    new = sorted(k for k in found if k not in ALLOWED_PRIVATE)
    assert not new, "private names used across modules: " + "; ".join(f"{m}:{found[(m, t, n)]} uses {t}.{n}" for m, t, n in new)
    stale = ALLOWED_PRIVATE - set(found)
    assert not stale, f"allowed private names no longer used (remove them from ALLOWED_PRIVATE): {sorted(stale)}"
