"""Degradation of a SITL flight against the loss rate of the simulator link (issue 10).

The autopilot and the simulator talk through :class:`sitl_bridge.transport.faults.LossyProxy`
(both ways: drop at the given rate, plus 1 % duplicates and 1 % reordered datagrams when the
rate is not zero). For each rate and scenario:

* lockstep (as fast as it goes): the largest difference from the loss-free in-process trace
  (must be 0) and the wall time / re-sends it costs;
* real time without lockstep (a late answer holds the last command): the largest attitude
  error once settled (0.6 s after each command change) and the ITAE, against the loss-free
  real-time run.

Run: ``.venv/bin/python benchmarks/bench_lossy.py [--rates 0 0.01 0.05 0.1 0.2] [--quick]``
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.types import AXES
from sitl_bridge.loop import run_inprocess
from sitl_bridge.results import RunResult, trace_difference
from sitl_bridge.transport.faults import FaultSpec
from sitl_bridge.transport.sim_process import SimOptions
from sitl_bridge.transport.sitl import run_lockstep

SETTLE_S = 0.6


def settled_error_deg(res: RunResult) -> float:
    """Largest |attitude - command| over the commanded axes (all three if none), once settled after each change, deg."""
    tr = res.trace
    t = tr["t_s"]
    worst = 0.0
    for i in res.commanded_axes or range(len(AXES)):
        a = AXES[i]
        cmd = tr[f"{a}_cmd_rad"]
        ok = np.isfinite(cmd)
        changes = t[1:][np.abs(np.diff(np.nan_to_num(cmd))) > 1e-9]
        settled = ok & (t >= SETTLE_S)
        for tc in changes:
            settled &= ~((t >= tc) & (t < tc + SETTLE_S))
        if settled.any():
            worst = max(worst, float(np.degrees(np.max(np.abs(tr[f"{a}_rad"][settled] - cmd[settled])))))
    return worst


def itae(res: RunResult) -> float:
    """Sum over the commanded axes (all three if none) of the SI ITAE, rad s^2."""
    from sitl_bridge.core.metrics import tracking_metrics

    e = res.errors_rad()
    axes = res.commanded_axes or range(len(AXES))
    return float(sum(tracking_metrics(res.trace["t_s"], e[:, i], res.dt_s).itae for i in axes))


def faults(rate: float) -> tuple[FaultSpec, FaultSpec, int]:
    extra = 0.01 if rate > 0 else 0.0
    spec = FaultSpec(drop=rate, duplicate=extra, reorder=extra)
    return spec, spec, 7


def max_diff(a: RunResult, b: RunResult) -> float:
    """Largest difference over the common rows (inf where one side only is NaN)."""
    return trace_difference(a.trace, b.trace, rows=min(len(a.trace["t_s"]), len(b.trace["t_s"])))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", type=float, nargs="+", default=[0.0, 0.01, 0.05, 0.10, 0.20])
    p.add_argument("--scenarios", nargs="+", default=["paper-step", "hover"])
    p.add_argument("--quick", action="store_true", help="2 s flights")
    args = p.parse_args()
    print(f"{'scenario':<11} {'loss':>5} | {'lockstep diff':>13} {'wall s':>7} {'resends':>8} | "
          f"{'rt settled err deg':>18} {'rt ITAE':>9} {'rt late':>8} {'rt max |d| vs loss-free deg':>27}")  # fmt: skip
    for name in args.scenarios:
        sc = load_scenario(name)
        if args.quick:
            sc = dataclasses.replace(sc, duration_s=2.0)
        ref = run_inprocess(sc, make_controller(sc, "adrc"))
        rt_ref = None
        for rate in args.rates:
            t0 = time.perf_counter()
            ls = run_lockstep(sc, "adrc", faults=faults(rate), sim_options=SimOptions(resend_timeout_s=0.003))
            wall = time.perf_counter() - t0
            rt = run_lockstep(sc, "adrc", faults=faults(rate), sim_options=SimOptions(realtime=True, lockstep=False))
            for a in AXES:  # steps whose state was lost have no controller row: the command is the scenario's
                cmd = rt.trace[f"{a}_cmd_rad"]
                cmd[np.isnan(cmd)] = ref.trace[f"{a}_cmd_rad"][: len(cmd)][np.isnan(cmd)]
            if rt_ref is None:
                rt_ref = rt
            dev = math.degrees(trace_difference(rt.trace, rt_ref.trace, [f"{a}_rad" for a in AXES]))
            print(f"{name:<11} {rate:>5.2f} | {max_diff(ref, ls):>13.3g} {wall:>7.2f} {ls.extra['lockstep']['resends']:>8} | "
                  f"{settled_error_deg(rt):>18.3g} {itae(rt):>9.3g} {rt.extra['lockstep']['late_answers']:>8} {dev:>27.3f}",
                  flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
