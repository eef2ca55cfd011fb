"""Real-time pacing of a lockstep MAVLink run: the achieved real-time factor against the asked one.

Moved here from ``tests/transport/test_lockstep.py`` (issue 16: no wall-clock assertion in the
tests). The test keeps what is physics: a lockstep run at ``--speed 3`` gives the in-process
trace. This measures what is time: ``run_lockstep`` with ``SimOptions(realtime=True,
speed=X)`` for each asked speed X, and the real-time factor the run reports (simulation
time over wall time). Sleep-debt pacing may run slower than asked on a loaded machine (the
compute does not fit) but never faster: the check is ``factor <= X * (1 + tolerance)``; and
a factor below :data:`SLOW_FRACTION` of X while the unpaced run of the same moment is faster
than X is a pacer that sleeps too long. The baseline of the same run: the unpaced lockstep
run's factor, which bounds what any speed can reach on this machine now.

Usage: ``python benchmarks/bench_pacing.py [--duration S] [--speed X ...] [--tolerance T]``;
exit 1 when a paced run went faster than asked, or far slower although the machine could keep up.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from sitl_bridge.config import load_scenario
from sitl_bridge.transport.sim_process import SimOptions
from sitl_bridge.transport.sitl import run_lockstep

#: A paced run below this fraction of the asked speed, on a machine whose unpaced run is
#: faster than asked, is a broken pacer (sleeping too long), not a loaded machine.
SLOW_FRACTION = 0.7


def paced_factor(scenario, speed: float | None) -> float:
    """The real-time factor of one lockstep run (``speed`` None: not paced)."""
    opts = SimOptions() if speed is None else SimOptions(realtime=True, speed=speed)
    res = run_lockstep(scenario, "adrc", sim_options=opts)
    return float(res.extra["lockstep"]["realtime_factor"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-gust")
    ap.add_argument("--duration", type=float, default=0.6, help="simulated seconds per run")
    ap.add_argument("--speed", type=float, nargs="+", default=[1.0, 3.0])
    ap.add_argument("--tolerance", type=float, default=0.1, help="allowed excess over the asked speed (fraction)")
    args = ap.parse_args(argv)
    sc = dataclasses.replace(load_scenario(args.scenario), duration_s=args.duration)
    free = paced_factor(sc, None)
    print(f"{args.scenario}, {args.duration:g} s simulated; loaded machine: compare within this run")
    print(f"{'asked':>8} {'achieved':>9} {'limit':>7}  verdict")
    print(f"{'free':>8} {free:9.2f} {'':>7}  (unpaced lockstep: the most this machine gives now)")
    ok = True
    for x in args.speed:
        got = paced_factor(sc, x)
        limit = x * (1.0 + args.tolerance)
        if got > limit:
            verdict, ok = "FASTER THAN ASKED", False
        elif got < SLOW_FRACTION * x and free > limit:
            verdict, ok = f"SLOWER THAN {SLOW_FRACTION:g} x ASKED although the unpaced run is faster", False
        elif got < (1.0 - args.tolerance) * x:
            verdict = "slower than asked (the compute does not fit: see 'free')"
        else:
            verdict = "ok"
        print(f"{x:8.2f} {got:9.2f} {limit:7.2f}  {verdict}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
