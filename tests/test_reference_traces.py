"""Every shipped scenario with every controller gives the reference trace, bit for bit.

``tests/data/reference_traces.json`` holds a SHA-256 prefix of each run's trace columns (and
the stop reason), recorded on main 08625ee before the control step was written once (the
realistic-* scenarios when they were added, with the realism models of the same commit); a change
of behaviour in any part of the step (controller, mixer, altitude hold, codec rounding, FDM
read) changes a digest. Regenerate only for an intended change of behaviour, and say why in
the commit: ``python tests/test_reference_traces.py > tests/data/reference_traces.json``.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

# isort: off
import sitl_bridge  # noqa: F401 - first, also as a script: it pins OpenBLAS's kernels before numpy loads (BLAS_PINNED)
import numpy as np
import pytest

# isort: on

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import run_inprocess

ROOT = Path(__file__).resolve().parents[1]
DIGESTS = json.loads((ROOT / "tests" / "data" / "reference_traces.json").read_text())
CASES = sorted(DIGESTS)


def trace_digest(scenario_stem: str, controller: str) -> str:
    """SHA-256 prefix of the trace of ``scenarios/<stem>.toml`` flown with ``controller``."""
    sc = load_scenario(ROOT / "scenarios" / f"{scenario_stem}.toml")
    res = run_inprocess(sc, resolve_controller(sc, controller, None))
    h = hashlib.sha256()
    for name in sorted(res.trace):
        h.update(name.encode())
        h.update(np.ascontiguousarray(res.trace[name]).tobytes())
    h.update(res.reason.encode())
    return h.hexdigest()[:16]


def test_every_shipped_scenario_has_reference_digests() -> None:
    stems = {p.stem for p in (ROOT / "scenarios").glob("*.toml")}
    assert stems == {c.split("/")[0] for c in CASES}


@pytest.mark.parametrize("case", CASES)
def test_trace_is_the_reference_bit_for_bit(case: str) -> None:
    stem, controller = case.split("/")
    assert trace_digest(stem, controller) == DIGESTS[case]


if __name__ == "__main__":
    out = {f"{p.stem}/{c}": trace_digest(p.stem, c) for p in sorted((ROOT / "scenarios").glob("*.toml"))
           for c in ("adrc", "pid", "mpc", "ddpg-adrc")}  # fmt: skip
    json.dump(out, sys.stdout, indent=1, sort_keys=True)
    print()
