"""The compiled kernels' import: a clear error when they are missing or older than their sources.

The per-step numerics of the realism models and the rotations, and the simulator link's
signatures, are Cython modules (``sitl_bridge/core/_kernels.pyx``, ``sitl_bridge/sim/_kernels.pyx``,
``sitl_bridge/transport/_kernels.pyx``), compiled by the install (``make``, or ``pip install -e .``;
``hatch_build.py``). In a source checkout a ``.pyx`` edited after the last install would otherwise
go on running its old machine code, silently; this module refuses that with the command that
rebuilds. Standard library only.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType

_PACKAGE_DIR = Path(__file__).resolve().parent.parent
#: A source checkout (not an installed wheel, whose file times say nothing).
_IN_CHECKOUT = (_PACKAGE_DIR.parent / "pyproject.toml").is_file() and (_PACKAGE_DIR.parent / "hatch_build.py").is_file()
REBUILD = "pip install -e . (or make, which does it)"


def load_kernels(name: str) -> ModuleType:
    """Import the compiled module ``name`` (e.g. ``"sitl_bridge.core._kernels"``).

    Raises
    ------
    ImportError
        One line naming the module and the command that builds it, when it is not built or,
        in a source checkout, when its ``.pyx`` is newer than the built module.
    """
    rel = Path(*name.split(".")[1:])
    pyx = _PACKAGE_DIR / rel.with_suffix(".pyx")
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != name:
            raise
        raise ImportError(f"{name} is not built (a Cython module): run {REBUILD}") from None
    if _IN_CHECKOUT and pyx.is_file():
        built = Path(module.__file__)
        # the .pyx and the C headers beside it (``_policy_kernel.h``) that it includes
        for src in (pyx, *sorted(pyx.parent.glob("_*.h"))):
            if built.suffix != ".py" and src.stat().st_mtime > built.stat().st_mtime:
                raise ImportError(f"{built.name} is older than {src.name}, edited since the last build: run {REBUILD}")
    return module
