"""Loaded before every test module: the package first, so that it pins OpenBLAS's kernels
before any test module loads numpy (the ``sitl_bridge`` docstring says why: the reference
digests and the policy card's figures are those of the pinned kernels)."""

import sitl_bridge  # noqa: F401
