"""``sitl-bridge sim``, ``controller`` and ``up``: the SITL processes from the command line.

Every flag is checked before any process or socket starts: addresses and ports at parse
time, then the output folder (writable), the signing key (readable, one line) and the ports
(free). Each problem is one line and exit status 2.

``sim`` and ``controller`` started by hand share the simulator link's key through a file
(``--sim-key-file``, as ``--signing-key``: 64 hex digits or a passphrase, best mode 0600);
without it their link is unauthenticated and each says so (a warning). ``up`` needs none:
it makes a secret for each flight and hands it to its processes.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
from pathlib import Path

from sitl_bridge.builders import resolve_controller
from sitl_bridge.cli import options
from sitl_bridge.config import load_scenario
from sitl_bridge.errors import UsageError
from sitl_bridge.output import check_writable, default_out_dir, trace_every
from sitl_bridge.transport.addresses import LinkError, check_udp_port_free, is_loopback, parse_url
from sitl_bridge.transport.autopilot_process import DEFAULT_GCS, DEFAULT_SIM_CONNECT, ControllerOptions, serve_controller
from sitl_bridge.transport.launch import RECORD_NOT_WRITTEN
from sitl_bridge.transport.sim_process import DEFAULT_SIM_LISTEN, DEFAULT_SIM_PORT, SimOptions, serve_sim
from sitl_bridge.transport.sitl import up
from sitl_bridge.transport.stop import install_stop_handlers

log = logging.getLogger(__name__)


def _check_exposure(args: argparse.Namespace, urls: list[str]) -> None:
    """Non-loopback addresses need --allow-remote; say so when the links are not signed."""
    remote = [u for u in urls if not is_loopback(parse_url(u)[1])]
    if remote and not args.allow_remote:
        raise UsageError(f"{remote[0]}: not a loopback address; pass --allow-remote to expose the link to other hosts")
    if remote and getattr(args, "signing_key", None) is None:
        log.warning("%s reachable from other hosts without --signing-key: anyone there can command the vehicle",
                    ", ".join(remote))  # fmt: skip


def _instance(text: str) -> int:
    """``--instance N``: an integer 0..253."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if not 0 <= value <= 253:
        raise argparse.ArgumentTypeError(f"must be in 0..253 (system id 1 + N), got {text!r}")
    return value


def _check_listen(url: str, flag: str) -> None:
    scheme, host, port = parse_url(url)
    if scheme in ("udpin", "udp") and port != 0:
        try:
            check_udp_port_free(host, port)
        except LinkError as exc:
            raise UsageError(f"{flag} {url}: {exc}") from None


def _sim_key(args: argparse.Namespace):  # noqa: ANN201 - SigningKey, imported lazily (pymavlink)
    """The key of ``--sim-key-file`` (None without it); a bad file is a UsageError, one readable by others a warning."""
    path = getattr(args, "sim_key_file", None)
    if path is None:
        return None
    from sitl_bridge.transport.signing import SigningKey

    try:
        key = SigningKey.from_file(path, "--sim-key-file")
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    try:
        if os.stat(path).st_mode & 0o077:
            log.warning("--sim-key-file %s can be read by other users: chmod 600 it", path)
    except OSError:
        pass
    return key


def cmd_sim(args: argparse.Namespace) -> int:
    """The simulator process (ends with the scenario)."""
    realtime, speed = options.pace(args)
    scenario = load_scenario(args.scenario, options.overrides(args))
    _check_exposure(args, [args.url])
    sim_key = _sim_key(args)  # the key file before the port
    _check_listen(args.url, "--url")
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
        allow_remote=args.allow_remote,
        sim_key=sim_key,
    )
    stop = install_stop_handlers()
    try:
        rep = serve_sim(scenario, opts, stop=stop)
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    print(f"sim: {rep.steps} steps, real-time factor {rep.realtime_factor:.1f}, resends {rep.resends}, "
          f"{rep.link.dropped} datagrams dropped" + (f", {rep.reason}" if rep.reason else ""))  # fmt: skip
    return 1 if rep.error else 0


def cmd_controller(args: argparse.Namespace) -> int:
    """The autopilot process (runs until Ctrl-C / SIGTERM)."""
    scenario = load_scenario(args.scenario, options.overrides(args))
    ctrl = resolve_controller(scenario, args.controller, args.policy)  # bad input: one line, before the links open
    _check_ctrl_type(args, ctrl.name)
    gcs_urls = list(args.gcs or [DEFAULT_GCS])
    _check_exposure(args, [args.sim, *gcs_urls])
    key = options.signing_key(args)  # the files before the ports (a busy port says nothing of a bad key)
    sim_key = _sim_key(args)
    for url in gcs_urls:
        _check_listen(url, "--gcs")
    if args.tlog is not None:
        check_writable(Path(args.tlog).parent, "--tlog")
        if Path(args.tlog).is_dir():
            raise UsageError(f"--tlog {args.tlog}: is a folder")
    opts = ControllerOptions(
        sim_url=args.sim,
        gcs_urls=tuple(gcs_urls),
        setpoints=args.setpoints,
        controller_name=args.controller,
        policy=args.policy,
        tlog_path=args.tlog,
        armed=not args.disarmed,
        tx_loss=args.loss,
        signing_key=key,
        allow_remote=args.allow_remote,
        params=_params(args),
        sysid=_sysid(args),
        sim_key=sim_key,
    )
    stop = install_stop_handlers()
    try:
        rep = serve_controller(scenario, opts, stop=stop)
    except LinkError as exc:
        raise UsageError(str(exc)) from None
    print(f"controller: {rep.answers} steps answered, {rep.duplicates} duplicates, {rep.failsafes} failsafes, "
          f"{rep.gcs_dropped} ground-station messages dropped, {rep.sim_link.dropped} simulator-link datagrams dropped, "
          f"{rep.restarts} simulator restarts")  # fmt: skip
    return 0


def _params(args: argparse.Namespace) -> tuple[tuple[str, float], ...]:
    """``--param NAME=VALUE`` start values, checked against the parameter table now."""
    from sitl_bridge.transport.params import ParamTable

    table = ParamTable()
    out = []
    for name, value in args.param or []:
        if not table.set(name, value):
            known = name in table.values
            why = f"outside {table.spec(name).min_value:g}..{table.spec(name).max_value:g} or not an integer" if known \
                else "unknown parameter"  # fmt: skip
            raise UsageError(f"--param {name}={value:g}: {why}")
        out.append((name, value))
    return tuple(out)


def _preload_plotting() -> None:
    """Import matplotlib (Agg) now, so the end of a flight does not wait for it (about 1 s here)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - the plot at the end says what is wrong
        log.debug("matplotlib preload failed: %s", exc)


def _check_ctrl_type(args: argparse.Namespace, controller: str) -> None:
    """``--param CTRL_TYPE=N`` must name the controller that flies (it is chosen by ``--controller``)."""
    from sitl_bridge.transport.params import CONTROLLER_IDS

    for name, value in args.param or []:
        if name == "CTRL_TYPE" and value != CONTROLLER_IDS.get(controller):
            raise UsageError(f"--param CTRL_TYPE={value:g}: the controller is {controller} "
                             f"(CTRL_TYPE {CONTROLLER_IDS.get(controller)}); choose it with --controller")  # fmt: skip


def _sysid(args: argparse.Namespace) -> int:
    """Our MAVLink system id: ``--param SYSID_THISMAV=N`` (checked by :func:`_params`), else 1 + ``--instance``."""
    for name, value in args.param or []:
        if name == "SYSID_THISMAV":
            return int(value)
    return 1 + getattr(args, "instance", 0)


def cmd_up(args: argparse.Namespace) -> int:
    """Simulator + autopilot (+ pilot) as separate processes."""
    realtime, speed = options.pace(args)
    if not args.pilot:
        realtime = True  # a person flies: wall-clock pacing (x --speed), as PX4 SITL does
    scenario = options.with_twin(load_scenario(args.scenario, options.overrides(args)), args)
    ctrl = resolve_controller(scenario, args.controller, args.policy)  # a bad controller or policy fails here, not in a child
    _check_ctrl_type(args, ctrl.name)
    out = Path(args.out) if args.out else default_out_dir(scenario, "", suffix="up")
    check_writable(out)
    sim_port = args.sim_port if args.sim_port is not None else DEFAULT_SIM_PORT + args.instance
    sim_url = f"udpin:127.0.0.1:{sim_port}"
    _check_exposure(args, [args.gcs] if args.gcs else [])
    key = options.signing_key(args)  # the files before the ports (a busy port says nothing of a bad key)
    _check_listen(sim_url, "--sim-port")
    if args.gcs:
        _check_listen(args.gcs, "--gcs")
    open_ended = not args.pilot and args.duration is None
    trace_hz = args.trace_hz if args.trace_hz is not None else (options.OPEN_ENDED_TRACE_HZ if open_ended else None)
    every = trace_every(scenario.sim.control_rate_hz, trace_hz)
    threading.Thread(target=_preload_plotting, name="preload-plotting", daemon=True).start()
    result = up(
        scenario,
        out,
        gcs_url=args.gcs,
        realtime=realtime,
        speed=speed,
        pilot=args.pilot,
        sim_url=sim_url,
        controller_name=args.controller,
        policy=args.policy,
        duration_s=args.duration,
        lockstep=args.lockstep,
        signing_key=key,
        allow_remote=args.allow_remote,
        params=_params(args),
        trace_every=every,
        sysid=_sysid(args),
    )
    if result is None:
        print("up: the simulator left no record; nothing written but flight.tlog")
        return 1
    rtf = result.extra["lockstep"]["realtime_factor"]
    faults = result.extra.get("process_faults") or []
    written = [n for n in ("flight.tlog", "summary.json", "trace.csv", "response.png", "report.html") if (out / n).is_file()]
    how = f"{result.reason}, " if result.reason and not result.diverged else ""
    print(
        f"up: {how}{result.steps} steps ({result.sim_time_s:.1f} s), achieved real-time factor {rtf:.2f}; "
        f"wrote {out}/{', '.join(written)}" + (f"; {'; '.join(faults)}" if faults else "")
    )
    if RECORD_NOT_WRITTEN in faults:  # its rows may stop before the flight did: not a clean ending
        raise UsageError(f"{out / 'trace.csv'}: the simulator could not write its record (disk full?): "
                         f"{len(result.trace['t_s'])} steps kept, later ones lost")  # fmt: skip
    return 1 if result.diverged else 0


def _add_sim_key(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim-key-file", metavar="FILE", default=None,
                        help="key of the simulator link, shared by sim and controller: 64 hex digits or a passphrase, "
                             "one line (every HIL frame signed; without it any local process can pair)")  # fmt: skip


def register(subparsers) -> None:
    """Add ``sim``, ``controller`` and ``up`` to the top-level subparsers."""
    p = subparsers.add_parser("sim", help=f"simulator process: JSBSim behind MAVLink HIL (UDP {DEFAULT_SIM_PORT})")
    options.add_scenario(p)
    p.add_argument("--url", type=options.mavlink_url, default=DEFAULT_SIM_LISTEN,
                   help=f"where to listen (default {DEFAULT_SIM_LISTEN})")  # fmt: skip
    options.add_pace(p)
    p.add_argument("--resend-timeout", type=options.positive_float, default=0.01,
                   help="re-send the state after this many s without answer")  # fmt: skip
    p.add_argument("--stall-limit", type=options.positive_float, default=10.0,
                   help="end the run after this many s without answer")  # fmt: skip
    options.add_duration(p)
    options.add_exposure(p, signing=False)
    _add_sim_key(p)
    p.add_argument("--loss", type=options.probability, default=0.0, help=argparse.SUPPRESS)
    options.add_override(p)
    p.set_defaults(func=cmd_sim)

    p = subparsers.add_parser("controller", help="autopilot process: controller core behind MAVLink")
    options.add_scenario(p, positional=False)
    options.add_controller(p)
    p.add_argument("--sim", type=options.mavlink_url, default=DEFAULT_SIM_CONNECT,
                   help=f"simulator link (default {DEFAULT_SIM_CONNECT})")  # fmt: skip
    p.add_argument("--gcs", type=options.mavlink_url, action="append", default=None,
                   help=f"ground-station link, repeatable (default {DEFAULT_GCS})")  # fmt: skip
    p.add_argument("--setpoints", choices=("gcs", "scenario"), default="gcs", help="setpoint source (default gcs)")
    options.add_param(p)
    p.add_argument("--instance", type=_instance, default=0, help="vehicle instance N: system id 1 + N")
    p.add_argument("--tlog", default=None, help="telemetry log of the GCS links (default none)")
    p.add_argument("--disarmed", action="store_true", help="start disarmed")
    options.add_exposure(p)
    _add_sim_key(p)
    p.add_argument("--loss", type=options.probability, default=0.0, help=argparse.SUPPRESS)
    options.add_override(p)
    p.set_defaults(func=cmd_controller)

    p = subparsers.add_parser("up", help="start simulator, autopilot and pilot; fly a scenario")
    options.add_scenario(p)
    p.add_argument("--gcs", type=lambda t: options.mavlink_url(t) if t else "", default=DEFAULT_GCS,
                   help=f"ground-station link (default {DEFAULT_GCS}; '' for none)")  # fmt: skip
    options.add_pace(p)
    p.add_argument(
        "--pilot",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fly the scenario's commands (default); --no-pilot waits for your ground station, runs in real time "
        "and flies until stopped (Ctrl-C) unless --duration is given",
    )
    options.add_out(p, "runs/<scenario>-up")
    p.add_argument("--sim-port", type=options.udp_port, default=None,
                   help=f"simulator UDP port (default {DEFAULT_SIM_PORT} + --instance)")  # fmt: skip
    p.add_argument("--instance", type=_instance, default=0,
                   help="vehicle instance N, as PX4's -i: system id 1 + N, simulator port 4560 + N (default 0)")  # fmt: skip
    options.add_controller(p)
    options.add_duration(p)
    options.add_trace_hz(p, f"every control step; {options.OPEN_ENDED_TRACE_HZ:g} Hz for --no-pilot without --duration")
    options.add_exposure(p)
    options.add_param(p)
    options.add_override(p)
    options.add_twin(p)
    p.set_defaults(func=cmd_up)
