"""sitl_bridge: a JSBSim quadrotor, an ADRC attitude controller tuned online by DDPG, and a
MAVLink SITL bridge between them and a ground station.

Importing the package pins OpenBLAS's kernels to its ``Haswell`` set on x86-64 CPUs that have
AVX2 and FMA (``OPENBLAS_CORETYPE``, read once when numpy loads OpenBLAS, and inherited by the
processes the package starts), unless ``OPENBLAS_CORETYPE`` is already set or numpy is already
loaded: the small matrix products of the policy's inference and of the MPC then give the same
bits on every such CPU. Without it OpenBLAS picks its kernels per CPU (AVX-512 ones on a Skylake-X
server), whose sums round differently in the last bit; in closed loop that moves a flight's
figures (a gate run's ITAE by 0.8 %) and every reference digest of those controllers
(``tests/test_reference_traces.py``). :data:`BLAS_PINNED` says whether it took effect.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

#: The kernel set pinned (OpenBLAS's name), for the CPUs that have what it needs.
BLAS_CORETYPE = "Haswell"


def _pin_blas() -> bool:
    if _os.environ.get("OPENBLAS_CORETYPE"):
        return _os.environ["OPENBLAS_CORETYPE"] == BLAS_CORETYPE
    if "numpy" in _sys.modules:
        return False
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
            else:
                return False
    except OSError:  # not Linux: OpenBLAS chooses
        return False
    if not {"avx2", "fma"} <= flags:
        return False
    _os.environ["OPENBLAS_CORETYPE"] = BLAS_CORETYPE
    return True


#: Whether numpy's OpenBLAS runs (or will run, once numpy loads) the pinned kernels.
BLAS_PINNED: bool = _pin_blas()
