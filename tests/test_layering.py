"""The import rules of the package, checked on the source (AST) and on a fresh interpreter.

* ``core`` imports nothing of the project but ``core``, and no jsbsim, pymavlink, torch or
  matplotlib;
* ``sim`` never imports pymavlink or torch;
* ``transport``, ``rl`` and every library module never import the CLI;
* the in-process loop and the gymnasium environment load no pymavlink;
* no ``try/except ImportError`` around the project's own modules.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sitl_bridge"


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append((".".join(parts), path))
    return out


def _imports(path: Path) -> list[str]:
    """Every module name imported anywhere in the file (absolute, as written)."""
    tree = ast.parse(path.read_text())
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
            names.extend(f"{node.module}.{a.name}" for a in node.names)
    return names


MODULES = _modules()


def _project(names: list[str]) -> set[str]:
    return {n for n in names if n.startswith("sitl_bridge")}


@pytest.mark.parametrize(("name", "path"), [m for m in MODULES if m[0].startswith("sitl_bridge.core")], ids=lambda x: str(x))
def test_core_imports_only_core_and_no_heavy_libraries(name, path) -> None:
    names = _imports(path)
    outside = {n for n in _project(names) if not n.startswith("sitl_bridge.core")}
    assert not outside, f"{name} imports {outside}"
    heavy = {n for n in names if n.split(".")[0] in ("jsbsim", "pymavlink", "torch", "matplotlib", "stable_baselines3")}
    assert not heavy, f"{name} imports {heavy}"


@pytest.mark.parametrize(("name", "path"), [m for m in MODULES if m[0].startswith("sitl_bridge.sim")], ids=lambda x: str(x))
def test_sim_never_imports_pymavlink_or_torch(name, path) -> None:
    bad = {n for n in _imports(path) if n.split(".")[0] in ("pymavlink", "torch", "stable_baselines3")}
    bad |= {n for n in _project(_imports(path)) if n.startswith(("sitl_bridge.transport", "sitl_bridge.cli", "sitl_bridge.rl"))}
    assert not bad, f"{name} imports {bad}"


LIBRARY = [m for m in MODULES if not m[0].startswith("sitl_bridge.cli") and m[0] != "sitl_bridge.__main__"]


@pytest.mark.parametrize(("name", "path"), LIBRARY, ids=lambda x: str(x))
def test_library_never_imports_the_cli(name, path) -> None:
    bad = {n for n in _project(_imports(path)) if n.startswith("sitl_bridge.cli")}
    assert not bad, f"{name} imports {bad}"


@pytest.mark.parametrize(("name", "path"), MODULES, ids=lambda x: str(x))
def test_no_import_error_guard_around_project_modules(name, path) -> None:
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if not isinstance(node, ast.Try):
            continue
        catches_import_error = any(
            isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError") for h in node.handlers
        )
        if not catches_import_error:
            continue
        guarded = [n for stmt in node.body for n in _imports_of(stmt)]
        assert not _project(guarded), f"{name}:{node.lineno} guards {guarded} with except ImportError"


def _imports_of(stmt: ast.stmt) -> list[str]:
    mod = ast.Module(body=[stmt], type_ignores=[])
    out = []
    for node in ast.walk(mod):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.append(node.module)
        elif isinstance(node, ast.Import):
            out.extend(a.name for a in node.names)
    return out


@pytest.mark.parametrize(
    ("module", "forbidden"),
    [
        ("sitl_bridge.core", ("jsbsim", "pymavlink", "torch", "matplotlib")),
        ("sitl_bridge.loop", ("pymavlink", "torch", "stable_baselines3")),
        ("sitl_bridge.rl.env", ("pymavlink", "torch", "stable_baselines3")),
        ("sitl_bridge.sim.fdm", ("pymavlink", "torch")),
        ("sitl_bridge.transport.codec", ("pymavlink", "jsbsim", "torch")),
    ],
)
def test_importing_a_layer_loads_no_heavier_layer(module, forbidden) -> None:
    code = f"import sys, {module}; print(','.join(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"importing {module} loaded {out}"
