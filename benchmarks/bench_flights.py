"""Import throughput of recorded flights: ``load_flight`` against a bare library parse.

For each shipped log in ``../shared/flights`` (or the paths given), measured in the same run,
best of ``--repeat``:

- ULog: ``pyulog.ULog(path)`` (every topic) vs ``load_flight``;
- DataFlash: a bare DFReader pass over every message, and one over the message types the
  importer decodes (type filter), vs ``load_flight``;
- tlog: a bare ``mavlogfile`` pass over every message vs ``load_flight``;
- blackbox: a bare orangebox pass (``Parser.load`` and every frame of every flight) vs
  ``load_flight`` of each flight.

Then identification time of a 2-minute log, per method: the ArduCopter log's 170 s in the
air at 50 Hz (multi-step prediction, with the closed-loop fit tried on the refused axes),
the Betaflight Gecko's 122 s in the air at 500 Hz (derivative, then the setpoint-instrumented
fit on the refused axes) and the same decimated to 50 Hz (multi-step, instrumented, closed
loop), and the 16 s AR8 flight at 1 kHz (instrumented); target under 30 s on 2 cores. The
baseline beside each, measured in the same run: the bare import of the same log
(``load_flight``, best of ``--repeat``), so a loaded machine shows in both.

Prints MB/s and the ratio import time / bare time (target: within 1.5x of the bare parse).

Then the replay: the wall time of ``replay`` of the ArduCopter LOITER segment's setpoints
(134 s, the longest attitude-controlled stretch of the shipped logs; the issue's 200 s is
more than any of them holds, and the ACRO flips after it are a rate segment) with three controllers,
in real-time factor per controller (target > 20x), beside bare JSBSim stepping of the same
length measured in the same run.

    .venv/bin/python benchmarks/bench_flights.py [--repeat 3] [--no-import] [--no-replay] [--no-identify] [LOG ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time
from pathlib import Path

FLIGHTS = Path(__file__).resolve().parents[2] / "shared" / "flights"


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bare_ulog(path: str) -> None:
    from pyulog import ULog

    ULog(path)


def bare_dataflash(path: str, types: list[str] | None = None) -> None:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(path)
    while r.recv_match(type=types) is not None:
        pass


def bare_tlog(path: str) -> None:
    from pymavlink import mavutil

    m = mavutil.mavlogfile(path)
    while m.recv_match() is not None:
        pass


def bare_blackbox(path: str) -> int:
    """Frames of every flight of a blackbox file decoded by orangebox alone."""
    import logging

    from orangebox import Parser
    from orangebox.reader import Reader

    logging.getLogger("orangebox").setLevel(logging.ERROR)
    n = 0
    for i in range(1, Reader(path).log_count + 1):
        try:
            for _ in Parser.load(path, log_index=i).frames():
                n += 1
        except ValueError:  # a truncated end of log, as the importer tolerates
            pass
    return n


def load_all(path: str) -> None:
    """``load_flight`` of every flight in the file."""
    from sitl_bridge.flights.loader import flight_count, load_flight

    for i in range(1, flight_count(path) + 1):
        load_flight(path, i)


def _decimated(f, k: int):
    from dataclasses import replace

    from sitl_bridge.flights.model import Series

    return replace(f, series={n: Series(s.name, s.t_s[::k], s.values[::k], s.unit, s.source, s.rate_hz / k, s.columns)
                              for n, s in f.series.items()})  # fmt: skip


def bench_identify(repeat: int = 1) -> None:
    """Wall time of ``identify_flight`` on the 2-minute logs, beside the bare import of each
    log measured in the same run (see the module docstring)."""
    from sitl_bridge.flights import find_segments, load_flight
    from sitl_bridge.flights.identify import identify_flight

    cases = []
    logs = [("ArduCopter .bin, 50 Hz", "arducopter-3.3-loiter-acro.bin", 0),
            ("Betaflight Gecko, 500 Hz", "betaflight-4.2-gecko-500hz.bbl", 0),
            ("Betaflight Gecko decimated to 50 Hz", "betaflight-4.2-gecko-500hz.bbl", 10),
            ("Betaflight AR8, 1 kHz", "betaflight-4.2-ar8-1khz.bfl", 0)]  # fmt: skip
    loaded: dict[str, tuple[object, float]] = {}
    for label, name, dec in logs:
        path = FLIGHTS / name
        if not path.is_file():
            print(f"  {label}: {path} not available")
            continue
        if name not in loaded:
            loaded[name] = (load_flight(path), _best(lambda p=path: load_flight(p), repeat))
        f, t_import = loaded[name]
        cases.append((label, _decimated(f, dec) if dec else f, t_import))
    print("identify (all three axes), wall time, beside the bare import of the same log (same run):")
    for label, f, t_import in cases:
        air = sum(s.duration_s for s in find_segments(f))
        t0 = time.perf_counter()
        r = identify_flight(f)
        wall = time.perf_counter() - t0
        how = ", ".join(f"{a} {x.method} " + (f"b={x.b:.3g}" if x.identifiable else "refused") for a, x in r.axes.items())
        print(f"  {label:38s} {air:6.1f} s in the air: {wall:6.1f} s (import {t_import:5.1f} s; {wall / t_import:5.1f}x) "
              f"(target < 30 s)\n      {how}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--no-identify", action="store_true")
    ap.add_argument("--no-import", action="store_true", help="skip the import table")
    ap.add_argument("--replay-s", type=float, default=200.0)
    args = ap.parse_args(argv)
    from sitl_bridge.flights import detect_format
    from sitl_bridge.flights.dataflash import TYPES as DF_TYPES

    logs = args.logs or sorted(str(p) for p in FLIGHTS.glob("*") if p.suffix in (".ulg", ".bin", ".tlog", ".bbl", ".bfl"))
    if not logs:
        print(f"no logs (looked in {FLIGHTS})")
        return 1
    print(f"{'log':36s} {'MB':>6s} {'bare':>24s} {'import':>16s} {'ratio':>6s}")
    for p in [] if args.no_import else logs:
        mb = os.path.getsize(p) / 1e6
        fmt = detect_format(p)
        rows = []
        if fmt == "ulog":
            rows.append(("pyulog ULog()", _best(lambda p=p: bare_ulog(p), args.repeat)))
        elif fmt == "dataflash":
            rows.append(("DFReader all", _best(lambda p=p: bare_dataflash(p), args.repeat)))
            rows.append(("DFReader filtered", _best(lambda p=p: bare_dataflash(p, DF_TYPES), args.repeat)))
        elif fmt == "blackbox":
            rows.append(("orangebox frames", _best(lambda p=p: bare_blackbox(p), args.repeat)))
        else:
            rows.append(("mavlogfile all", _best(lambda p=p: bare_tlog(p), args.repeat)))
        t_imp = _best(lambda p=p: load_all(p), args.repeat)
        for i, (label, t_bare) in enumerate(rows):
            name = Path(p).name if i == 0 else ""
            size = f"{mb:6.2f}" if i == 0 else " " * 6
            imp = f"{mb / t_imp:7.1f} MB/s {t_imp * 1e3:5.0f}ms" if i == 0 else ""
            print(f"{name:36s} {size} {label:>17s} {mb / t_bare:6.1f} MB/s {imp:>16s} {t_imp / t_bare:5.2f}x")
    print("ratio = import time / bare parse time (target <= 1.5)")
    if not args.no_identify:
        bench_identify(1 if args.no_import else args.repeat)
    if not args.no_replay:
        bench_replay(args.replay_s)
    return 0


def bench_replay(duration_s: float) -> None:
    """Replay ``duration_s`` of recorded setpoints with three controllers; print x real time."""
    import tempfile

    from sitl_bridge.builders import fdm_config
    from sitl_bridge.config import load_scenario
    from sitl_bridge.flights import load_flight
    from sitl_bridge.flights.export import Window, choose_window
    from sitl_bridge.flights.replay import replay
    from sitl_bridge.sim.fdm import QuadrotorFDM

    path = FLIGHTS / "arducopter-3.3-loiter-acro.bin"
    if not path.is_file():
        print(f"replay: {path} not available")
        return
    flight = load_flight(path)
    seg = choose_window(flight)
    window = Window(seg.start_s, min(seg.start_s + duration_s, seg.end_s), seg.segment)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rep = replay(flight, window, ["ddpg-adrc", "adrc", "pid"], tmp)
        wall = time.perf_counter() - t0
        sc = load_scenario(rep.scenario_path)
    fdm = QuadrotorFDM(fdm_config(sc))
    fdm.reset()
    n = sc.n_control_steps
    tb = time.perf_counter()
    fdm.step(n)
    bare = time.perf_counter() - tb
    fdm.close()
    sim_s = window.end_s - window.start_s
    print(f"replay of {sim_s:.0f} s ({window.label}) with 3 controllers: {wall:.1f} s wall in all")
    for c in rep.controllers:
        print(f"  {c.controller:10s} {c.realtime_factor:6.1f}x real time (target > 20x)")
    print(f"  bare JSBSim stepping of the same {n} steps: {sim_s / bare:6.0f}x real time")


if __name__ == "__main__":
    sys.exit(main())
