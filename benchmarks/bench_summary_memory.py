"""Peak memory of the end-of-flight summary: streamed from the row files against the whole-trace merge.

Run: ``.venv/bin/python benchmarks/bench_summary_memory.py [--steps 20000 200000 1000000]``.
For each length it writes the row files of a synthetic flight (a simulator's and two
autopilots', as ``up`` leaves them) into a temporary folder, then measures with tracemalloc
the peak of ``launch.summarize_flight(...).summary()`` (what ``up`` does now, with the plot's
lines) and of ``launch.merge_flight(...).summary()`` (the baseline: the whole merged trace in
memory, what ``up`` did before), and the wall time of each. Memory is traced Python/numpy
allocations (not RSS); scipy.signal is imported before measuring.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, nargs="+", default=[20_000, 200_000, 1_000_000])
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import scipy.signal  # noqa: F401
    from test_flight_summary import _plan, _write_flight

    from sitl_bridge.output import PlotLines
    from sitl_bridge.transport.launch import merge_flight, summarize_flight

    logging.disable(logging.WARNING)  # the synthetic flight has no process reports

    def peak(fn) -> tuple[float, float]:
        gc.collect()
        tracemalloc.start()
        t0 = time.perf_counter()
        try:
            fn()
            return tracemalloc.get_traced_memory()[1] / 1e6, time.perf_counter() - t0
        finally:
            tracemalloc.stop()

    print(f"{'steps':>10} {'streamed MB':>12} {'s':>6} {'whole trace MB':>15} {'s':>6}")
    for n in args.steps:
        with tempfile.TemporaryDirectory(prefix="bench-summary-") as d:
            plan = _plan(Path(d), n * 1e-3)
            _write_flight(plan, n)

            def streamed(plan=plan, n=n) -> None:
                summarize_flight(plan, 2, consumers=(PlotLines(n, plan.scenario.commanded_axes),)).summary()

            new, t_new = peak(streamed)
            old, t_old = peak(lambda plan=plan: merge_flight(plan, 2).summary())
        print(f"{n:>10} {new:>12.1f} {t_new:>6.2f} {old:>15.1f} {t_old:>6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
