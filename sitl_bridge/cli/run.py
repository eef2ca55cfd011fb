"""``sitl-bridge run``: fly a scenario in-process or over MAVLink and write its files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sitl_bridge.builders import best_available, controller_reason, resolve_controller
from sitl_bridge.cli import options
from sitl_bridge.config import load_scenario
from sitl_bridge.loop import run_inprocess
from sitl_bridge.output import check_writable, default_out_dir, metrics_table, trace_every, write_run


def cmd_run(args: argparse.Namespace) -> int:
    """Fly a scenario and write summary.json, trace.csv and response.png."""
    scenario = options.with_twin(load_scenario(args.scenario, options.overrides(args)), args)
    if args.controller is None and args.policy is None:  # the best available constant's gains, for both transports
        scenario = best_available(scenario) or scenario
    controller = resolve_controller(scenario, args.controller, args.policy)  # bad input fails here, before any run
    out = Path(args.out) if args.out else default_out_dir(scenario, controller.name)
    check_writable(out)  # before the run: a run's results are never lost to a bad --out
    every = trace_every(scenario.sim.control_rate_hz, args.trace_hz)
    if args.transport == "mavlink":
        from sitl_bridge.transport.sitl import run_lockstep  # loads pymavlink only when asked for

        result = run_lockstep(scenario, controller_name=controller.name, policy=args.policy, out_dir=out)
    else:
        result = run_inprocess(scenario, controller)
    summary = write_run(result, out, every=every)
    print(f"controller {controller.name}: {controller_reason(scenario, args.controller, args.policy)}")
    print(f"airframe: {summary['airframe']}")
    print(metrics_table(summary))
    print(f"wrote {out}/summary.json, trace.csv, response.png, report.html")
    if result.diverged:
        print(f"run diverged: {result.reason}", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    """Add ``run`` to the top-level subparsers."""
    p = subparsers.add_parser("run", help="fly a scenario (in-process or over MAVLink) and write its files")
    options.add_scenario(p)
    options.add_controller(p)
    options.add_override(p)
    options.add_twin(p)
    options.add_out(p, "runs/<scenario>-<controller>")
    options.add_trace_hz(p, "every control step")
    p.add_argument("--transport", choices=("inprocess", "mavlink"), default="inprocess",
                   help="inprocess (default) or mavlink: simulator and autopilot as two processes in lockstep over UDP, "
                        "the same trace")  # fmt: skip
    p.set_defaults(func=cmd_run)
