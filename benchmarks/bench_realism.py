"""Benchmark: what the realism models cost a step of ``run`` (issue 17), against bare JSBSim.

One scenario, ``realistic-step`` (the ``realistic`` preset: IMU at 1 kHz, PX4 estimator, 3-step
delay, iris rotors with a DShot ESC, battery), flown by ``ScenarioLoop.fly`` with the trace
recorded (what ``sitl-bridge run`` does), in variants measured in the same run, interleaved,
best of several repeats (the machine is shared and noisy):

* ``realism off``: the same scenario with its ``[realism]`` table removed (the ideal vehicle);
* each model alone (IMU, IMU + estimator, actuators + battery, delay) and the whole preset.

Each is printed in us a step, as a ratio to bare JSBSim ``run()`` of the same run, and as the
extra cost over ``realism off``. Issue 17 asks the whole preset for at most +25 %.

Wall time on a shared machine moves; instruction counts do not. ``--fly CASE --steps N`` flies
100 steps of one case, then N steps inside one call of the builtin ``sum`` (and exits), so
that callgrind can count the flight alone: ``--toggle-collect=builtin_sum`` collects only
inside it, and the summary over N is the cost of a step, start-up (imports, JSBSim load)
excluded. Set PYTHONHASHSEED for counts that repeat to the instruction::

    python benchmarks/bench_realism.py [--steps N] [--repeats R] [--processes P]
    PYTHONHASHSEED=0 valgrind --tool=callgrind --dump-instr=no --toggle-collect=builtin_sum \
        python benchmarks/bench_realism.py --fly preset --steps 2000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

from baselines import bare_jsbsim

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import Scenario, load_scenario
from sitl_bridge.loop import ScenarioLoop
from sitl_bridge.results import Recorder
from sitl_bridge.sim.realism import RealismConfig

SCENARIO = "realistic-step"


def variants() -> dict[str, Scenario]:
    """The scenario with its realism off, each model alone, and the whole preset."""
    sc = load_scenario(SCENARIO)
    r = sc.realism

    def with_(**models) -> Scenario:  # noqa: ANN003 - RealismConfig fields
        return dataclasses.replace(sc, realism=RealismConfig(seed=r.seed, **models))

    return {
        "off": with_(),
        "imu": with_(imu=r.imu),
        "imu+estimator": with_(imu=r.imu, estimator=r.estimator),
        "actuators+battery": with_(actuators=r.actuators, battery=r.battery),
        "delay": with_(delay_steps=r.delay_steps),
        "preset": sc,
    }


def fly(sc: Scenario, n: int) -> float:
    """Seconds for n control steps of ``ScenarioLoop.fly`` with the trace (``run``'s loop), repeated as needed."""
    lp = ScenarioLoop(sc, resolve_controller(sc, "adrc", None))
    done, total = 0, 0.0
    while done < n:
        lp.reset()
        rec = Recorder()
        m = min(n - done, lp.n_steps)
        t0 = time.perf_counter()
        reason = lp.fly(m, rec)
        total += time.perf_counter() - t0
        if reason:
            raise RuntimeError(f"{sc.name} stopped: {reason}")
        done += m
    lp.close()
    return total


def fly_for_callgrind(sc: Scenario, n: int) -> None:
    """100 steps of ``sc``, then n steps inside one ``sum`` call (callgrind's ``--toggle-collect=builtin_sum``)."""
    lp = ScenarioLoop(sc, resolve_controller(sc, "adrc", None))
    lp.reset()
    rec = Recorder()
    lp.fly(100, rec)
    sum(map(lambda _: len(lp.fly(n, rec)), [0]))
    lp.close()


def measure(n: int, repeats: int) -> dict[str, float]:
    """Seconds a step of bare JSBSim and of every case, best of ``repeats`` interleaved rounds."""
    cases = variants()
    timed: dict[str, Callable[[], float]] = {BARE: lambda: bare_jsbsim(n)}
    timed.update({k: (lambda sc=sc: fly(sc, n)) for k, sc in cases.items()})
    best = {k: float("inf") for k in timed}
    for _ in range(repeats):  # interleaved so load changes hit every case alike
        for k, f in timed.items():
            best[k] = min(best[k], f() / n)
    return best


BARE = "bare JSBSim run()"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--processes", type=int, default=1,
        help="measure in this many fresh processes, one after the other, and give the median of each figure "
        "(the same flight can run 1.7x faster in one process than in the next on a shared machine)",
    )  # fmt: skip
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # a child's answer
    ap.add_argument("--fly", choices=list(variants()), help="fly 100 + --steps of this case once and exit (for callgrind)")
    a = ap.parse_args()
    if a.fly:
        fly_for_callgrind(variants()[a.fly], a.steps)
        return
    n = a.steps
    if a.json:
        print(json.dumps(measure(n, a.repeats)))
        return
    if a.processes <= 1:
        runs = [measure(n, a.repeats)]
    else:
        cmd = [sys.executable, __file__, "--json", "--steps", str(n), "--repeats", str(a.repeats)]
        runs = [json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout) for _ in range(a.processes)]
    best = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    base, off = best[BARE], best["off"]
    how = f"best of {a.repeats} interleaved repeats" + (f", median of {len(runs)} processes" if len(runs) > 1 else "")
    print(f"{SCENARIO}, {n} steps at 1 kHz with the trace, {how}")
    print(f"{'case':<22} {'us/step':>8} {'x realtime':>11} {'vs bare':>8} {'over off':>9}")
    for k, t in best.items():
        extra = f"{(t / off - 1.0) * 100.0:+8.1f}%" if k != BARE else ""
        print(f"{k:<22} {t * 1e6:>8.2f} {1e-3 / t:>11.1f} {base / t:>8.3f} {extra:>9}")
    ratios = sorted((r["preset"] / r["off"] - 1.0) * 100.0 for r in runs)
    extra = statistics.median(ratios)
    per = f" (per process: {', '.join(f'{x:+.1f}' for x in ratios)})" if len(runs) > 1 else ""
    print(f"issue 17: the realistic preset costs {extra:+.1f} % a step over realism off{per} (target <= +25 %)")


if __name__ == "__main__":
    main()
