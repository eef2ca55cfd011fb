"""``sitl-bridge evaluate`` (the paper suite) and ``sitl-bridge campaign`` (Monte Carlo).

Both fly many scenarios through :mod:`sitl_bridge.evaluation` on an executor (this process,
``--jobs`` local worker processes, or Ray) with a progress bar on stderr, and write their
folder: ``report.md``, ``results.json`` and figures for ``evaluate``; ``runs.csv``,
``stats.json``, ``summary.md`` and plots for ``campaign``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from sitl_bridge.cli import options
from sitl_bridge.output import check_writable


@contextlib.contextmanager
def _progress(enabled: bool, desc: str) -> Iterator[Callable[[int, int], None]]:
    """A tqdm bar on stderr driven by ``(done, total)`` calls."""
    from tqdm import tqdm

    bar = tqdm(total=0, desc=desc, unit="flight", disable=not enabled, file=sys.stderr, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        if bar.total != total:
            bar.total = total
            bar.refresh()
        bar.update(done - bar.n)

    try:
        yield update
    finally:
        bar.close()


def _executor(args: argparse.Namespace):
    from sitl_bridge.evaluation.executors import make_executor

    return make_executor(args.executor, args.jobs, args.address)


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Fly the paper suite and write report.md, results.json and the figures."""
    import dataclasses

    from sitl_bridge.evaluation.report import write_report
    from sitl_bridge.evaluation.suite import run_suite, suite_spec, write_results

    spec = suite_spec(args.suite)
    if args.scenarios:
        spec = dataclasses.replace(spec, scenarios=tuple(args.scenarios))
    if args.twin:
        from sitl_bridge.twin import load_twin

        load_twin(args.twin)  # a bad twin is one line before anything flies
        spec = dataclasses.replace(spec, twin=args.twin)
    out = Path(args.out) if args.out else Path("runs") / f"evaluate-{spec.name}"
    check_writable(out)  # before flying the suite, not after
    executor = _executor(args)
    try:
        with options.sigterm_as_interrupt(), _progress(not args.no_progress, f"evaluate {spec.name}") as bar:
            result = run_suite(spec, executor, args.policy, bar)
    finally:
        executor.close()
    write_results(result, out)
    write_report(result, out, figures=not args.no_figures)
    print(f"{'scenario':<12} {'controller':<12} {'ITAE':>9} {'ITSE':>9} {'IAE':>9} {'reward':>9}  (paper convention)")
    for s in result.scenarios:
        for k in result.controllers:
            f = result.outcomes[s][k].figures()
            flag = " DIVERGED" if f["diverged"] else ""
            print(f"{s:<12} {k:<12} {f['itae']:9.4g} {f['itse']:9.4g} {f['iae']:9.4g} {f['reward']:9.0f}{flag}")
    b = result.best
    tuned = ", ".join(b["tuned_on"])
    print(f"adrc-best: b = {b['b']:g}, w_c = {b['wc_rad_s']:g} rad/s (grid over the policy's bounds, tuned on {tuned})")
    frames = set(result.airframe.values())
    print("airframe: " + (next(iter(frames)) if len(frames) == 1 else "per scenario, see report.md"))
    print(f"wrote {out}/report.md, report.html, results.json and figures")
    return 0


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run (or resume) a campaign, or export one of its runs as scenario files."""
    from sitl_bridge.evaluation.campaign import export_run, load_campaign, run_campaign
    from sitl_bridge.evaluation.campaign_report import write_campaign_report

    spec = load_campaign(args.spec)
    if args.twin:
        from sitl_bridge.evaluation.campaign_spec import with_twin

        spec = with_twin(spec, args.twin)
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{spec.name}"
    check_writable(out)
    if args.export_run is not None:
        for p in export_run(spec, args.export_run, out):
            print(p)
        return 0
    executor = _executor(args)
    try:
        with options.sigterm_as_interrupt(), _progress(not args.no_progress, f"campaign {spec.name}") as bar:
            result = run_campaign(spec, out, executor, args.runs, bar)
    finally:
        executor.close()
    st = write_campaign_report(result, plots=not args.no_figures)
    ci_text = f"{100 * spec.confidence:.0f} % CI"
    print(f"ITAE: paper convention (sum of t|e| over 1 kHz samples, rad s), roll + pitch + yaw; "
          f"paired differences against {spec.reference}")  # fmt: skip
    print(f"{'controller':<12} {'runs':>5} {'diverged':>8} {'median':>10}  {'median diff':>11}  mean diff [{ci_text}]")
    for c, e in st["per_controller"].items():
        p50 = (e["itae"] or {}).get("p50")
        d = st["paired"].get(c, {}).get("itae") if c != spec.reference else None
        ci = f"{d['mean_diff']:+.4g} [{d['ci_low']:+.4g}, {d['ci_high']:+.4g}]" if d else ""
        md = f"{d['median_diff']:+11.4g}" if d and d.get("median_diff") is not None else f"{'':>11}"
        p50s = f"{p50:10.4g}" if p50 is not None and math.isfinite(p50) else f"{'-':>10}"
        print(f"{c:<12} {e['runs']:5d} {e['diverged']:8d} {p50s}  {md}  {ci}")
    print(f"flew {result.flown}, resumed {result.resumed}; wrote {out}/runs.csv, stats.json, summary.md, report.html and plots")
    return 0


def register(subparsers) -> None:
    """Add ``evaluate`` and ``campaign`` to the top-level subparsers."""
    from sitl_bridge.evaluation.suite import SUITE_NAMES

    e = subparsers.add_parser("evaluate", help="the paper's comparison: Tables 2-4 and Figs. 6-12 (report.md, results.json)")
    e.add_argument("--suite", choices=SUITE_NAMES, default="paper",
                   help="paper (full, Tables 2-4), quick (2.5 s runs, 2x2 search) or realistic (realistic-step, "
                        "realistic-gust and slow-rotors, with the realistic best constant and PID)")  # fmt: skip
    e.add_argument("--policy", default=None, help="policy folder or name for ddpg-adrc (default policies/ddpg-adrc)")
    e.add_argument(
        "--scenarios", nargs="+", default=None, help="scenario names or files (default: the suite's own)"
    )
    options.add_twin(e)
    options.add_out(e, "runs/evaluate-<suite>")
    options.add_parallel(e)
    e.add_argument("--no-figures", action="store_true", help="no PNG figures")
    e.set_defaults(func=cmd_evaluate)

    c = subparsers.add_parser("campaign", help="Monte Carlo campaign from a TOML file (runs.csv, stats, plots; resumable)")
    c.add_argument("spec", help="campaign file (TOML), e.g. scenarios/campaigns/robustness.toml")
    c.add_argument("--runs", type=options.positive_int, default=None, help="number of runs (default: the file's)")
    options.add_twin(c)
    options.add_out(c, "runs/campaign-<name>")
    options.add_parallel(c)
    c.add_argument(
        "--export-run", type=int, default=None, metavar="K", help="write run K as scenario files (one per controller) and stop"
    )
    c.add_argument("--no-figures", action="store_true", help="no PNG plots")
    c.set_defaults(func=cmd_campaign)
