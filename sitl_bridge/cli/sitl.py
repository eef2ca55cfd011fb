"""``sitl-bridge sim``, ``controller`` and ``up``: the SITL processes from the command line."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from sitl_bridge.builders import resolve_controller
from sitl_bridge.cli import options
from sitl_bridge.config import load_scenario
from sitl_bridge.transport.autopilot_process import DEFAULT_GCS, DEFAULT_SIM_CONNECT, ControllerOptions, serve_controller
from sitl_bridge.transport.launch import install_stop_handlers
from sitl_bridge.transport.sim_process import DEFAULT_SIM_LISTEN, DEFAULT_SIM_PORT, SimOptions, serve_sim
from sitl_bridge.transport.sitl import up

log = logging.getLogger(__name__)


def cmd_sim(args: argparse.Namespace) -> int:
    """The simulator process (ends with the scenario)."""
    install_stop_handlers()
    realtime, speed = options.pace(args)
    scenario = load_scenario(args.scenario)
    opts = SimOptions(
        url=args.url,
        lockstep=args.lockstep,
        realtime=realtime,
        speed=speed,
        resend_timeout_s=args.resend_timeout,
        stall_limit_s=args.stall_limit,
        duration_s=args.duration,
        tx_loss=args.loss,
        startup_timeout_s=3600.0,
    )
    rep = serve_sim(scenario, opts)
    print(f"sim: {rep.steps} steps, real-time factor {rep.realtime_factor:.1f}, resends {rep.resends}"
          + (f", {rep.reason}" if rep.reason else ""))  # fmt: skip
    return 1 if rep.error else 0


def cmd_controller(args: argparse.Namespace) -> int:
    """The autopilot process (runs until Ctrl-C / SIGTERM)."""
    install_stop_handlers()
    scenario = load_scenario(args.scenario)
    resolve_controller(scenario, args.controller, args.policy)  # bad input: one line, before the links open
    opts = ControllerOptions(
        sim_url=args.sim,
        gcs_urls=tuple(args.gcs or [DEFAULT_GCS]),
        setpoints=args.setpoints,
        controller_name=args.controller,
        policy=args.policy,
        tlog_path=args.tlog,
        armed=not args.disarmed,
        tx_loss=args.loss,
    )
    rep = serve_controller(scenario, opts)
    print(f"controller: {rep.answers} steps answered, {rep.duplicates} duplicates, {rep.failsafes} failsafes")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    """Simulator + autopilot (+ pilot) as separate processes."""
    realtime, speed = options.pace(args)
    if not args.pilot:
        realtime = True  # a person flies: wall-clock pacing (x --speed), as PX4 SITL does
    scenario = load_scenario(args.scenario)
    resolve_controller(scenario, args.controller, args.policy)  # a bad controller or policy fails here, not in a child
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-up"
    result = up(
        scenario,
        out,
        gcs_url=args.gcs,
        realtime=realtime,
        speed=speed,
        pilot=args.pilot,
        sim_url=f"udpin:127.0.0.1:{args.sim_port}",
        controller_name=args.controller,
        policy=args.policy,
        duration_s=args.duration,
        lockstep=args.lockstep,
    )
    if result is None:
        return 1
    rtf = result.extra["lockstep"]["realtime_factor"]
    print(
        f"up: {len(result.trace['t_s'])} steps, achieved real-time factor {rtf:.2f}; "
        f"wrote {out}/flight.tlog, summary.json, trace.csv"
    )
    return 1 if result.diverged else 0


def register(subparsers) -> None:
    """Add ``sim``, ``controller`` and ``up`` to the top-level subparsers."""
    p = subparsers.add_parser("sim", help=f"simulator process: JSBSim behind MAVLink HIL (UDP {DEFAULT_SIM_PORT})")
    options.add_scenario(p)
    p.add_argument("--url", default=DEFAULT_SIM_LISTEN, help=f"where to listen (default {DEFAULT_SIM_LISTEN})")
    options.add_pace(p)
    p.add_argument("--resend-timeout", type=options.positive_float, default=0.01,
                   help="re-send the state after this many s without answer")  # fmt: skip
    p.add_argument("--stall-limit", type=options.positive_float, default=10.0,
                   help="end the run after this many s without answer")  # fmt: skip
    options.add_duration(p)
    p.add_argument("--loss", type=float, default=0.0, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_sim)

    p = subparsers.add_parser("controller", help="autopilot process: controller core behind MAVLink")
    options.add_scenario(p, positional=False)
    options.add_controller(p)
    p.add_argument("--sim", default=DEFAULT_SIM_CONNECT, help=f"simulator link (default {DEFAULT_SIM_CONNECT})")
    p.add_argument("--gcs", action="append", default=None, help=f"ground-station link, repeatable (default {DEFAULT_GCS})")
    p.add_argument("--setpoints", choices=("gcs", "scenario"), default="gcs", help="setpoint source (default gcs)")
    p.add_argument("--tlog", default=None, help="telemetry log of the GCS links (default none)")
    p.add_argument("--disarmed", action="store_true", help="start disarmed")
    p.add_argument("--loss", type=float, default=0.0, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_controller)

    p = subparsers.add_parser("up", help="start simulator, autopilot and pilot; fly a scenario")
    options.add_scenario(p)
    p.add_argument("--gcs", default=DEFAULT_GCS, help=f"ground-station link (default {DEFAULT_GCS})")
    options.add_pace(p)
    p.add_argument(
        "--pilot",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fly the scenario's commands (default); --no-pilot waits for your ground station and runs in real time",
    )
    options.add_out(p, "runs/<scenario>-up")
    p.add_argument("--sim-port", type=int, default=DEFAULT_SIM_PORT, help=f"simulator UDP port (default {DEFAULT_SIM_PORT})")
    options.add_controller(p)
    options.add_duration(p)
    p.set_defaults(func=cmd_up)
