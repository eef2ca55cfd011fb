"""Import throughput of recorded flights: ``load_flight`` against a bare library parse.

For each shipped log in ``../shared/flights`` (or the paths given), measured in the same run,
best of ``--repeat``:

- ULog: ``pyulog.ULog(path)`` (every topic) vs ``load_flight``;
- DataFlash: a bare DFReader pass over every message, and one over the message types the
  importer decodes (type filter), vs ``load_flight``;
- tlog: a bare ``mavlogfile`` pass over every message vs ``load_flight``.

Prints MB/s and the ratio import time / bare time (target: within 1.5x of the bare parse).

    .venv/bin/python benchmarks/bench_flights.py [--repeat 3] [LOG ...]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from sitl_bridge.flights import detect_format, load_flight
    from sitl_bridge.flights.dataflash import TYPES as DF_TYPES

    logs = args.logs or sorted(str(p) for p in FLIGHTS.glob("*") if p.suffix in (".ulg", ".bin", ".tlog"))
    if not logs:
        print(f"no logs (looked in {FLIGHTS})")
        return 1
    print(f"{'log':36s} {'MB':>6s} {'bare':>24s} {'import':>16s} {'ratio':>6s}")
    for p in logs:
        mb = os.path.getsize(p) / 1e6
        fmt = detect_format(p)
        rows = []
        if fmt == "ulog":
            rows.append(("pyulog ULog()", _best(lambda p=p: bare_ulog(p), args.repeat)))
        elif fmt == "dataflash":
            rows.append(("DFReader all", _best(lambda p=p: bare_dataflash(p), args.repeat)))
            rows.append(("DFReader filtered", _best(lambda p=p: bare_dataflash(p, DF_TYPES), args.repeat)))
        else:
            rows.append(("mavlogfile all", _best(lambda p=p: bare_tlog(p), args.repeat)))
        t_imp = _best(lambda p=p: load_flight(p), args.repeat)
        for i, (label, t_bare) in enumerate(rows):
            name = Path(p).name if i == 0 else ""
            size = f"{mb:6.2f}" if i == 0 else " " * 6
            imp = f"{mb / t_imp:7.1f} MB/s {t_imp * 1e3:5.0f}ms" if i == 0 else ""
            print(f"{name:36s} {size} {label:>17s} {mb / t_bare:6.1f} MB/s {imp:>16s} {t_imp / t_bare:5.2f}x")
    print("ratio = import time / bare parse time (target <= 1.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
