"""Benchmark: the in-process loop at 1 kHz (JSBSim + 3-axis ADRC) against bare JSBSim.

Both are measured in the same run, interleaved, best of several repeats, because the
machine is shared and noisy. Prints steps/s, real-time factor and their ratio.
Targets (issue 2): >= 50x real time and >= 0.35 of bare JSBSim stepping.

    python benchmarks/bench_loop.py [--steps N] [--repeats R]
"""

from __future__ import annotations

import argparse
import time

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import ScenarioLoop
from sitl_bridge.results import Recorder
from sitl_bridge.sim.fdm import QuadrotorFDM


def bare_jsbsim(n: int) -> float:
    """Seconds for n raw FGFDMExec.run() calls of the quadrotor model at hover."""
    fdm = QuadrotorFDM()
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    fdm.set_rotor_commands(w, w, w, w)
    run = fdm.jsbsim_exec.run
    t0 = time.perf_counter()
    for _ in range(n):
        run()
    dt = time.perf_counter() - t0
    fdm.close()
    return dt


def jsbsim_with_io(n: int) -> float:
    """Seconds for n steps of JSBSim as the loop drives it: 4 rotor writes, run(), state read."""
    fdm = QuadrotorFDM()
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    t0 = time.perf_counter()
    for _ in range(n):
        fdm.set_rotor_commands(w, w, w, w)
        fdm.step(1)
        fdm.state()
    dt = time.perf_counter() - t0
    fdm.close()
    return dt


def loop(n: int, record: bool, quantize: bool) -> float:
    """Seconds for n control steps of the three-axis scenario (repeated as needed)."""
    sc = load_scenario("three-axis")
    ident = (lambda s: s) if not quantize else None
    act = (lambda m: m) if not quantize else None
    lp = ScenarioLoop(sc, make_controller(sc, "adrc"), observe=ident, actuate=act)
    rec = Recorder() if record else None
    done = 0
    t_total = 0.0
    while done < n:
        lp.reset()
        m = min(n - done, lp.n_steps)
        t0 = time.perf_counter()
        for _ in range(m):
            lp.step(rec)
        t_total += time.perf_counter() - t0
        done += m
    lp.close()
    return t_total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    n = a.steps
    cases = {
        "bare JSBSim run()": lambda: bare_jsbsim(n),
        "JSBSim + the loop's property I/O (no controller)": lambda: jsbsim_with_io(n),
        "loop: ADRC x3, exact state": lambda: loop(n, record=False, quantize=False),
        "loop: ADRC x3, MAVLink-quantised state (run default)": lambda: loop(n, record=False, quantize=True),
        "loop: as `sitl-bridge run` (quantised + trace)": lambda: loop(n, record=True, quantize=True),
    }
    best = {k: float("inf") for k in cases}
    for _ in range(a.repeats):  # interleaved so load changes hit every case alike
        for k, f in cases.items():
            best[k] = min(best[k], f())
    base = n / best["bare JSBSim run()"]
    print(f"{n} steps at 1 kHz, best of {a.repeats} interleaved repeats")
    print(f"{'case':<55} {'steps/s':>10} {'x realtime':>11} {'vs bare':>8}")
    for k, t in best.items():
        sps = n / t
        print(f"{k:<55} {sps:>10.0f} {sps / 1000.0:>11.1f} {sps / base:>8.3f}")


if __name__ == "__main__":
    main()
