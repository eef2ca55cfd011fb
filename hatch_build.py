"""Build hook: compile the Cython kernels (``sitl_bridge/*/_kernels.pyx``) into extension modules.

Hatchling runs it for wheels and for editable installs (``pip install -e .``, what ``make``
does); the extensions are built in place, beside their sources, so an editable install
imports them from the checkout. Compiler flags: ``-O2`` with ``-ffp-contract=off`` (no fused
multiply-add, whatever the target) and no fast-math: the kernels must give the bits the
Python they replaced gave (``tests/test_reference_traces.py``).
"""

from __future__ import annotations

import sysconfig
from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

#: Extension module names and their sources, relative to the project root.
KERNELS = {
    "sitl_bridge.core._kernels": "sitl_bridge/core/_kernels.pyx",
    "sitl_bridge.sim._kernels": "sitl_bridge/sim/_kernels.pyx",
    "sitl_bridge.transport._kernels": "sitl_bridge/transport/_kernels.pyx",
}
#: C libraries a kernel links with: OpenSSL's libcrypto (SHA-256) for the simulator link's signatures.
LIBRARIES = {"sitl_bridge.transport._kernels": ["crypto"]}
FLAGS = ["-O2", "-ffp-contract=off", "-fno-fast-math"]


class KernelsBuildHook(BuildHookInterface):
    """Cythonize and compile :data:`KERNELS` in place; ship the built modules in wheels."""

    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict) -> None:
        from Cython.Build import cythonize
        from setuptools import Distribution, Extension

        root = Path(self.root)
        exts = [
            Extension(name, [src], extra_compile_args=FLAGS, libraries=LIBRARIES.get(name, [])) for name, src in KERNELS.items()
        ]
        dist = Distribution({"ext_modules": cythonize(exts, quiet=True), "script_name": "hatch_build.py"})
        dist.src_root = str(root)
        cmd = dist.get_command_obj("build_ext")
        cmd.inplace = True
        cmd.build_temp = str(root / "build" / "temp")
        cmd.ensure_finalized()
        try:
            cmd.run()
        except Exception as exc:  # noqa: BLE001 - setuptools' CompileError / LinkError / DistutilsExecError
            raise RuntimeError(
                f"compiling the Cython kernels failed ({type(exc).__name__}: {exc}). They need a C compiler, "
                "the Python headers and OpenSSL's headers and libcrypto (Debian/Ubuntu: apt install build-essential "
                "python3-dev libssl-dev; Fedora: gcc python3-devel openssl-devel); the compiler's own message is above"
            ) from exc
        suffix = sysconfig.get_config_var("EXT_SUFFIX")
        built = [src.rsplit("/", 1)[0] + "/_kernels" + suffix for src in KERNELS.values()]
        build_data["pure_python"] = False
        build_data["infer_tag"] = True
        build_data["artifacts"].extend(built)
