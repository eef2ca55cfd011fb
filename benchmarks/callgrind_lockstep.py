"""Instructions a lockstep step costs, with and without the authenticated simulator link (callgrind).

For a machine too loaded for wall-clock figures: ``run_lockstep`` of paper-step (default
controller) under ``valgrind --tool=callgrind --trace-children=yes`` for a short and a long
flight, each with the simulator link authenticated and not; the difference of the two
flights' instruction counts over their difference in steps is what a step costs, in the
simulator and the autopilot process (the parent's merge at the end is not part of a step).
Timeouts are raised so that valgrind's slowness causes no resends. Valgrind runs SHA-256 on
its software path (no SHA-NI): the hashes count more here than on the CPU.
About 35 minutes on a loaded 2-vCPU machine.

Usage: ``python benchmarks/callgrind_lockstep.py [--short 200] [--long 1200] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import os
import subprocess
import sys
import tempfile


def fly(steps: int, authenticate: bool) -> None:
    """One flight of ``steps`` control steps (run inside valgrind)."""
    from sitl_bridge.config import load_scenario
    from sitl_bridge.transport.sim_process import SimOptions
    from sitl_bridge.transport.sitl import run_lockstep

    sc = load_scenario("paper-step")
    sc = dataclasses.replace(sc, duration_s=steps / sc.sim.control_rate_hz)
    opts = SimOptions(resend_timeout_s=5.0, stall_limit_s=3000.0, controller_timeout_s=60.0, startup_timeout_s=3000.0)
    res = run_lockstep(sc, None, sim_options=opts, authenticate=authenticate)
    print("steps", len(res.trace["t_s"]), "resends", res.extra["lockstep"]["resends"])


def _children_instructions(folder: str) -> int:
    """Instructions of the simulator and the autopilot (the spawned children) of one flight."""
    total = 0
    for path in glob.glob(os.path.join(folder, "cg.*")):
        cmd, count = "", 0
        with open(path, errors="replace") as fh:
            for line in fh:
                if line.startswith("cmd:"):
                    cmd = line
                elif line.startswith(("totals:", "summary:")):
                    count = max(count, int(line.split()[1]))
        if "multiprocessing.spawn" in cmd:
            total += count
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", type=int, default=200)
    ap.add_argument("--long", type=int, default=1200)
    ap.add_argument("--out", default=None, help="keep the callgrind files there (default: a temporary folder)")
    ap.add_argument("--fly", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.fly:
        fly(int(args.fly[0]), args.fly[1] == "auth")
        return
    root = args.out or tempfile.mkdtemp(prefix="callgrind-lockstep-")
    per_step = {}
    for mode in ("noauth", "auth"):
        counts = {}
        for n in (args.short, args.long):
            folder = os.path.join(root, f"{mode}-{n}")
            os.makedirs(folder, exist_ok=True)
            subprocess.run(["valgrind", "--tool=callgrind", "--trace-children=yes",
                            f"--callgrind-out-file={folder}/cg.%p", sys.executable, __file__, "--fly", str(n), mode],
                           check=True, capture_output=True)  # fmt: skip
            counts[n] = _children_instructions(folder)
        per_step[mode] = (counts[args.long] - counts[args.short]) / (args.long - args.short)
        print(f"{mode:7s} {per_step[mode]:10.0f} instructions a step (simulator + autopilot)")
    extra = per_step["auth"] - per_step["noauth"]
    print(f"authentication {extra:+10.0f} instructions a step ({100 * extra / per_step['noauth']:+.1f} %); files in {root}")


if __name__ == "__main__":
    main()
