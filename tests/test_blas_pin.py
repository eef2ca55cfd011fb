"""Importing the package pins OpenBLAS's kernels where the CPU can run them (real numpy, a fresh process)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = r"""
import ctypes, sys
import sitl_bridge
import numpy as np
np.ones((4, 4)) @ np.ones(4)  # OpenBLAS loaded and used
lib = next(line.split()[-1] for line in open("/proc/self/maps") if "openblas" in line.lower())
blas = ctypes.CDLL(lib)
name = None
for sym in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
    if hasattr(blas, sym):
        f = getattr(blas, sym)
        f.restype = ctypes.c_char_p
        name = f().decode()
        break
print(sitl_bridge.BLAS_PINNED, name)
"""


def _cpu_flags() -> set[str]:
    with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
        return next((set(ln.split(":", 1)[1].split()) for ln in fh if ln.startswith("flags")), set())


@pytest.mark.skipif(not os.path.exists("/proc/cpuinfo"), reason="reads the CPU's flags from /proc/cpuinfo (Linux)")
def test_importing_the_package_first_pins_the_haswell_kernels_where_the_cpu_has_avx2_and_fma() -> None:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120, check=True)
    pinned, name = out.stdout.split()
    if {"avx2", "fma"} <= _cpu_flags():
        assert pinned == "True" and name.lower() == "haswell", out.stdout
    else:
        assert pinned == "False", out.stdout


def test_a_coretype_the_user_set_is_left_alone_and_numpy_loaded_first_is_not_pinned() -> None:
    env = dict(os.environ, OPENBLAS_CORETYPE="Sandybridge")
    code = "import sitl_bridge, os; print(sitl_bridge.BLAS_PINNED, os.environ['OPENBLAS_CORETYPE'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "Sandybridge"]
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    code = "import numpy, sitl_bridge, os; print(sitl_bridge.BLAS_PINNED, os.environ.get('OPENBLAS_CORETYPE'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["False", "None"]
