"""The compiled kernels' import: missing or stale modules give one clear line, not old machine code."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_bridge.core import compiled
from sitl_bridge.core.compiled import load_kernels

PYX = Path(compiled.__file__).resolve().parent / "_kernels.pyx"


def test_the_kernels_are_compiled_modules() -> None:
    for name in ("sitl_bridge.core._kernels", "sitl_bridge.sim._kernels", "sitl_bridge.transport._kernels"):
        m = load_kernels(name)
        assert not m.__file__.endswith(".py"), f"{name} runs as Python: {m.__file__}"


def test_a_module_never_built_names_the_build_command() -> None:
    with pytest.raises(ImportError, match=r"sitl_bridge\.core\._absent is not built .*pip install -e \."):
        load_kernels("sitl_bridge.core._absent")


@pytest.mark.skipif(not compiled._IN_CHECKOUT, reason="file times are checked only in a source checkout")
@pytest.mark.parametrize("source", ["_kernels.pyx", "_policy_kernel.h"])
def test_a_source_newer_than_its_build_is_refused(source) -> None:
    src = PYX.with_name(source)  # the .pyx, or a C header it includes
    st = src.stat()
    built = Path(load_kernels("sitl_bridge.core._kernels").__file__).stat().st_mtime
    try:
        os.utime(src, (st.st_atime, max(st.st_mtime, built) + 3600.0))  # an hour newer than the build
        out = subprocess.run(
            [sys.executable, "-c", "import sitl_bridge.core.frames"], capture_output=True, text=True, timeout=60
        )
    finally:
        os.utime(src, (st.st_atime, st.st_mtime))
    assert out.returncode != 0
    last = out.stderr.strip().splitlines()[-1]
    assert f"older than {source}" in last and "pip install -e ." in last, out.stderr
