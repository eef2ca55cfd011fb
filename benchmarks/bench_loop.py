"""Benchmark: the in-process loop at 1 kHz (JSBSim + controller) against bare JSBSim.

Every case is measured in the same run, interleaved, best of several repeats, because the
machine is shared and noisy; each is reported in us a step, x real time and as a ratio to
bare JSBSim ``run()`` of the same run. ``run_inprocess`` cases are what ``sitl-bridge run``
does (quantised state, trace recorded) and report the ``realtime_factor`` of its summary.
The peak memory (RSS) of ``sitl-bridge run`` itself is measured in a child process.
Targets (issue 12): ``run`` of three-axis with fixed ADRC >= 80x real time and >= 0.30 of
bare JSBSim; with ddpg-adrc >= 60x.

    python benchmarks/bench_loop.py [--steps N] [--repeats R] [--scenario NAME] [--no-rss]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

from baselines import bare_jsbsim

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import ScenarioLoop, run_inprocess
from sitl_bridge.results import Recorder
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.transport.codec import controller_view, quantize_motors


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


def jsbsim_fused_io(n: int) -> float:
    """Seconds for n steps of what ``fly`` does around JSBSim: rotor commands quantised and
    written, run(), state read, the controller's view of it (the MAVLink rounding)."""
    fdm = QuadrotorFDM()
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    adv = fdm.advance
    t0 = time.perf_counter()
    for _ in range(n):
        controller_view(adv(*quantize_motors((w, w, w, w)), 1))
    dt = time.perf_counter() - t0
    fdm.close()
    return dt


def fly(scenario: str, controller: str, n: int, record: bool) -> float:
    """Seconds for n control steps of ``ScenarioLoop.fly`` (the loop of ``run``), repeated as needed."""
    sc = load_scenario(scenario)
    ctrl = resolve_controller(sc, controller, None)
    lp = ScenarioLoop(sc, ctrl)
    done = 0
    t_total = 0.0
    while done < n:
        lp.reset()
        if ctrl.scheduler is not None:
            ctrl.scheduler.reset()
        rec = Recorder() if record else None
        m = min(n - done, lp.n_steps)
        t0 = time.perf_counter()
        lp.fly(m, rec)
        t_total += time.perf_counter() - t0
        done += m
    lp.close()
    return t_total


def loop(scenario: str, controller: str, n: int, record: bool, quantize: bool) -> float:
    """Seconds for n ``ScenarioLoop.step`` calls of ``scenario`` (the gymnasium env's path), repeated as needed."""
    sc = load_scenario(scenario)
    def truth(s):  # noqa: ANN001, ANN202 - the true state's fields, unrounded
        return s.roll_rad, s.pitch_rad, s.yaw_rad, s.p_rad_s, s.q_rad_s, s.r_rad_s, s.vd_m_s, s.alt_m

    ident = truth if not quantize else None
    act = (lambda m: m) if not quantize else None
    ctrl = resolve_controller(sc, controller, None)
    lp = ScenarioLoop(sc, ctrl, observe=ident, actuate=act)
    done = 0
    t_total = 0.0
    while done < n:
        lp.reset()
        if ctrl.scheduler is not None:
            ctrl.scheduler.reset()
        rec = Recorder() if record else None
        m = min(n - done, lp.n_steps)
        t0 = time.perf_counter()
        for _ in range(m):
            lp.step(rec)
        t_total += time.perf_counter() - t0
        done += m
    lp.close()
    return t_total


def run_wall(scenario: str, controller: str) -> tuple[float, int]:
    """(wall seconds, steps) of one ``run_inprocess``, as ``sitl-bridge run`` times it."""
    sc = load_scenario(scenario)
    r = run_inprocess(sc, resolve_controller(sc, controller, None))
    return r.wall_time_s, len(r.trace["t_s"])


_RSS_CHILD = """
import resource, sys
from sitl_bridge.cli import main
rc = main(sys.argv[1:])
print("MAXRSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, rc)
"""


def peak_rss_mb(argv: list[str]) -> float:
    """Peak RSS (MB) of a child process running ``sitl-bridge ARGV`` (resource.getrusage)."""
    p = subprocess.run([sys.executable, "-c", _RSS_CHILD, *argv], capture_output=True, text=True, check=True)
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("MAXRSS_KB"))
    return int(line.split()[1]) / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scenario", default="three-axis")
    ap.add_argument("--no-rss", action="store_true", help="skip the child-process RSS measurement")
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    a = ap.parse_args()
    n, sc = a.steps, a.scenario
    steps_cases: dict[str, Callable[[], float]] = {
        "bare JSBSim run()": lambda: bare_jsbsim(n),
        "JSBSim + the loop's property I/O (no controller)": lambda: jsbsim_with_io(n),
        "JSBSim + fused I/O and quantisation (fly's)": lambda: jsbsim_fused_io(n),
        "step(): ADRC x3, exact state": lambda: loop(sc, "adrc", n, record=False, quantize=False),
        "step(): ADRC x3, quantised + trace": lambda: loop(sc, "adrc", n, record=True, quantize=True),
        "fly(): ADRC x3, quantised (no trace)": lambda: fly(sc, "adrc", n, record=False),
        "fly(): ADRC x3, quantised + trace": lambda: fly(sc, "adrc", n, record=True),
        "fly(): ddpg-adrc, quantised + trace": lambda: fly(sc, "ddpg-adrc", n, record=True),
    }
    runs = max(1, n // load_scenario(sc).n_control_steps)
    run_cases = {
        f"run_inprocess {sc} adrc (= sitl-bridge run)": lambda: run_wall(sc, "adrc"),
        f"run_inprocess {sc} ddpg-adrc": lambda: run_wall(sc, "ddpg-adrc"),
    }
    best = {k: float("inf") for k in [*steps_cases, *run_cases]}
    for _ in range(a.repeats):  # interleaved so load changes hit every case alike
        for k, f in steps_cases.items():
            best[k] = min(best[k], f() / n)
        for k, g in run_cases.items():
            for _ in range(runs):
                wall, m = g()
                best[k] = min(best[k], wall / m)
    base = best["bare JSBSim run()"]
    print(f"{n} steps at 1 kHz ({sc}), best of {a.repeats} interleaved repeats; run_inprocess: best of {a.repeats * runs} runs")
    print(f"{'case':<52} {'us/step':>8} {'steps/s':>9} {'x realtime':>11} {'vs bare':>8}")
    doc: dict = {"steps": n, "repeats": a.repeats, "scenario": sc, "cases": {}}
    for k, t in best.items():
        us = t * 1e6
        print(f"{k:<52} {us:>8.2f} {1.0 / t:>9.0f} {1e-3 / t:>11.1f} {base / t:>8.3f}")
        doc["cases"][k] = {"us_per_step": us, "x_realtime": 1e-3 / t, "vs_bare": base / t}
    k_adrc, k_ddpg = f"run_inprocess {sc} adrc (= sitl-bridge run)", f"run_inprocess {sc} ddpg-adrc"
    t_adrc, t_ddpg = best[k_adrc], best[k_ddpg]
    print(
        f"targets (issue 12): adrc {1e-3 / t_adrc:.1f}x (>= 80) and {base / t_adrc:.3f} of bare (>= 0.30); "
        f"ddpg-adrc {1e-3 / t_ddpg:.1f}x (>= 60)"
    )
    parts = {
        "JSBSim run()": base,
        "rotor/state I/O + quantisation": best["JSBSim + fused I/O and quantisation (fly's)"] - base,
        "controller + loop": best["fly(): ADRC x3, quantised (no trace)"] - best["JSBSim + fused I/O and quantisation (fly's)"],
        "trace recording": best["fly(): ADRC x3, quantised + trace"] - best["fly(): ADRC x3, quantised (no trace)"],
        "policy (ddpg-adrc over adrc)": best["fly(): ddpg-adrc, quantised + trace"] - best["fly(): ADRC x3, quantised + trace"],
    }
    print(
        "breakdown of fly() a step (differences of the cases above): "
        + ", ".join(f"{k} {v * 1e6:.2f} us" for k, v in parts.items())
    )
    doc["breakdown_us"] = {k: v * 1e6 for k, v in parts.items()}
    if not a.no_rss:
        with tempfile.TemporaryDirectory() as tmp:
            for ctrl in ("adrc", "ddpg-adrc"):
                mb = peak_rss_mb(["run", sc, "--controller", ctrl, "--out", f"{tmp}/{ctrl}"])
                print(f"peak RSS of `sitl-bridge run {sc} --controller {ctrl}`: {mb:.0f} MB")
                doc[f"rss_run_{ctrl}_mb"] = mb
    if a.json:
        with open(a.json, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=2)


if __name__ == "__main__":
    main()
