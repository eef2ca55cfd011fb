"""Evaluation benchmarks: the full paper suite and the 200-run robustness campaign.

Run: ``.venv/bin/python benchmarks/bench_evaluation.py [--jobs 1 2] [--runs 200] [--skip-suite]
[--skip-campaign] [--out DIR]``. Prints the wall time of the paper suite (target <= 30 s with
2 jobs) and of the robustness campaign with each job count (target <= 3 min with 2), checks
that the numbers are identical for every job count, and prints the campaign's divergence
counts and paired ITAE differences.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def bench_suite(jobs: int, out: Path) -> tuple[float, dict]:
    """Wall time (s) of ``evaluate --suite paper`` with ``jobs`` workers, and its results.json."""
    from sitl_bridge.evaluation.executors import LocalExecutor
    from sitl_bridge.evaluation.report import write_report
    from sitl_bridge.evaluation.suite import SUITES, run_suite, write_results

    t0 = time.perf_counter()
    res = run_suite(SUITES["paper"], LocalExecutor(jobs))
    write_results(res, out)
    write_report(res, out)
    return time.perf_counter() - t0, json.loads((out / "results.json").read_text())


def bench_campaign(jobs: int, runs: int, out: Path) -> tuple[float, str, dict]:
    """Wall time (s) of the robustness campaign, its runs.csv text and its stats."""
    from sitl_bridge.evaluation.campaign import load_campaign, run_campaign
    from sitl_bridge.evaluation.campaign_report import write_campaign_report
    from sitl_bridge.evaluation.executors import LocalExecutor

    spec = load_campaign(ROOT / "scenarios" / "campaigns" / "robustness.toml")
    t0 = time.perf_counter()
    res = run_campaign(spec, out, LocalExecutor(jobs), runs)
    st = write_campaign_report(res)
    return time.perf_counter() - t0, (out / "runs.csv").read_text(), st


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--skip-suite", action="store_true")
    ap.add_argument("--skip-campaign", action="store_true")
    ap.add_argument("--out", default=None, help="keep the outputs here (default: a temporary folder, removed)")
    args = ap.parse_args()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_eval_"))
    try:
        if not args.skip_suite:
            j = max(args.jobs)
            wall, doc = bench_suite(j, base / f"suite-j{j}")
            print(f"paper suite, {j} jobs: {wall:.1f} s wall (target <= 30 s with 2 jobs)")
            b = doc["adrc_best"]
            print(f"  adrc-best: b = {b['b']:g}, w_c = {b['wc_rad_s']:g} rad/s over {b['grid']['points']} grid points")
        if not args.skip_campaign:
            texts = {}
            for j in args.jobs:
                wall, text, st = bench_campaign(j, args.runs, base / f"campaign-j{j}")
                texts[j] = text
                n_c = len(st["controllers"])
                print(f"robustness campaign, {args.runs} runs x {n_c} controllers, {j} jobs: {wall:.1f} s wall")
            same = len(set(texts.values())) == 1
            print(f"  runs.csv identical for jobs {args.jobs}: {same}")
            for c, e in st["per_controller"].items():
                d = st["paired"].get(c, {}).get("itae")
                ci = f"ITAE - {st['reference']}: {d['mean_diff']:+.4g} [{d['ci_low']:+.4g}, {d['ci_high']:+.4g}]" if d else ""
                print(f"  {c:<10} diverged {e['diverged']:3d}/{e['runs']}  {ci}")
    finally:
        if args.out is None:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
