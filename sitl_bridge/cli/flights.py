"""``sitl-bridge log info|to-scenario``, ``replay`` and ``identify``: recorded flights."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from sitl_bridge.cli import options
from sitl_bridge.errors import UsageError
from sitl_bridge.fileio import write_text
from sitl_bridge.flights.commands import identify_log, log_info
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.export import choose_window, write_scenario
from sitl_bridge.flights.identify import AXES
from sitl_bridge.flights.loader import load_flight
from sitl_bridge.flights.replay import format_report, plot_overlays, replay, require_replayable
from sitl_bridge.output import json_safe
from sitl_bridge.policy import default_policy_dir

log = logging.getLogger(__name__)


def _log_file(path: str) -> None:
    """Refuse what is not a readable file, saying what it is."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{path}: is a folder, not a log file")
    if not p.exists():
        raise UsageError(f"{path}: no such file")
    if not p.is_file():
        raise UsageError(f"{path}: not a regular file")


def _load(path: str, index: int = 1):
    _log_file(path)
    size_mb = Path(path).stat().st_size / 1e6
    log.info("reading %s (%.1f MB)", path, size_mb)
    try:
        return load_flight(path, index)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None


def _window(flight, args: argparse.Namespace):
    if args.segment is not None and (args.from_s is not None or args.to_s is not None):
        raise UsageError("--segment and --from/--to exclude each other")
    try:
        return choose_window(flight, args.segment, args.from_s, args.to_s)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None


def _writable_dir(path: Path) -> Path:
    if path.exists() and not path.is_dir():
        raise UsageError(f"--out {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        write_text(path / ".write-test", "")  # a new file, whatever a planted link says
        (path / ".write-test").unlink()
    except OSError as exc:
        raise UsageError(f"--out {path}: not writable ({exc.strerror or exc})") from None
    return path


def cmd_log_info(args: argparse.Namespace) -> int:
    """Print a readable summary of a log."""
    _log_file(args.log)
    try:
        print(log_info(args.log))
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_to_scenario(args: argparse.Namespace) -> int:
    """Write a segment's setpoints as a scenario file (+ side CSV)."""
    out = Path(args.out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {out}: a scenario file ends in .toml")
    for p in (out, out.with_suffix(".csv")):  # before reading the log, not after writing the CSV
        if p.is_dir() and not p.is_symlink():
            raise UsageError(f"--out {p}: is a folder, not a file name")
    _writable_dir(out.parent if str(out.parent) else Path("."))
    flight = _load(args.log, args.flight)
    try:
        require_replayable(flight)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    window = _window(flight, args)
    try:
        path = write_scenario(flight, window, out, name=args.name, collective=args.collective)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path} and {path.with_suffix('.csv')} ({window.label}, {window.end_s - window.start_s:.2f} s)")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Fly a log's setpoints with several controllers; write report.md, results.json, PNGs."""
    flight = _load(args.log, args.flight)
    try:
        require_replayable(flight)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    window = _window(flight, args)
    names = args.controller or (["ddpg-adrc"] if default_policy_dir().is_dir() else []) + ["adrc", "pid"]
    out = _writable_dir(Path(args.out) if args.out else Path("runs") / f"replay-{Path(args.log).stem}")
    twin, why_none = _twin_for_replay(args, out)
    try:
        rep = replay(flight, window, names, out, transport=args.transport, policy=args.policy, collective=args.collective,
                     overrides=options.overrides(args), twin=twin)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    if why_none:
        rep.notes.append(f"--twin auto: no twin of this log, so the paper's airframe flies ({why_none})")
    text = format_report(rep)
    write_text(out / "report.md", text)
    write_text(out / "results.json", json.dumps(json_safe(rep.to_dict()), indent=2) + "\n")
    pngs = plot_overlays(rep, flight, out)
    from sitl_bridge.report_html import write_html_report

    write_html_report(out / "report.html", f"Replay of {Path(args.log).name}", text,
                      [(p, f"{p.stem.removeprefix('replay-')}: setpoint, logged attitude and each controller (deg)")
                       for p in pngs or []])  # fmt: skip
    print(text)
    print(f"wrote {out}/report.md, report.html, results.json" + (", replay-{roll,pitch,yaw}.png" if rep.controllers else ""))
    return 1 if any(c.diverged for c in rep.controllers) else 0


def _twin_for_replay(args: argparse.Namespace, out: Path) -> tuple[str | None, str]:
    """The twin file ``replay`` flies (``--twin FILE``, or ``auto``: identify the log now, into
    ``out/identify.json`` and its ``identify.twin.json``), and why there is none."""
    if args.twin != "auto":
        return args.twin, ""
    from sitl_bridge.flights.commands import identify_log, twin_path

    why = ""
    try:
        identify_log(args.log, AXES, out / "identify.json", flight_index=args.flight)
    except FlightLogError as exc:
        why = str(exc)
    path = twin_path(out / "identify.json")
    if path.is_file():
        log.info("replay: flying the twin %s", path)
        return str(path), ""
    return None, why or "no axis identified"


def cmd_identify(args: argparse.Namespace) -> int:
    """Estimate b, delay and motor lag per axis; write identify.json and identify.toml."""
    _log_file(args.log)
    out = Path(args.out)
    _writable_dir(out.parent if str(out.parent) else Path("."))
    try:
        data = identify_log(args.log, tuple(args.axis or AXES), out, strict=args.strict, flight_index=args.flight,
                            method=args.method)
    except FlightLogError as exc:
        raise UsageError(str(exc)) from None
    for axis, r in data.items():
        if r.get("identifiable"):
            ci = r.get("b_ci95")
            ci_text = f" (95 % {ci[0]:.4g}..{ci[1]:.4g})" if ci else ""
            fit = "fit" if r.get("method") == "closed-loop" else "R^2"
            print(f"{axis}: b = {r['b']:.4g}{ci_text} per {r.get('b_unit', '')}, {r.get('method', '')}, {fit} {r['r2']:.3f}, "
                  f"delay {r['delay_s'] * 1e3:.1f} ms, tau {r['tau_s'] * 1e3:.1f} ms")  # fmt: skip
        else:
            print(f"{axis}: {_refusal(r)}")
    print(f"wrote {out} and {out.with_suffix('.toml')}")
    refused = [axis for axis, r in data.items() if not r.get("identifiable")]
    if refused:  # identify_log raised when none was identified (or with --strict): some were
        log.warning("%s not identifiable; the files hold the other axes (--strict makes this exit 2)", ", ".join(refused))
    return 0


def _refusal(r: dict) -> str:
    """An axis's refusal, said once: ``not identifiable: <why>``."""
    reason = str(r.get("reason", "")).strip()
    return reason if reason.startswith("not identifiable") else f"not identifiable: {reason}"


def _add_flight(p: argparse.ArgumentParser) -> None:
    p.add_argument("--flight", type=int, default=1, help="flight in the file, 1-based (a blackbox holds several; default 1)")


def _add_window(p: argparse.ArgumentParser) -> None:
    _add_flight(p)
    p.add_argument("--segment", type=int, default=None, help="in-air segment (see log info; default the first attitude one)")
    p.add_argument("--from", dest="from_s", type=float, default=None, help="window start, s from the log start")
    p.add_argument("--to", dest="to_s", type=float, default=None, help="window end, s from the log start")
    p.add_argument("--collective", choices=("hold", "logged"), default="hold",
                   help="our altitude hold (default) or the log's collective, open loop, scaled to our hover")  # fmt: skip


def register(subparsers) -> None:
    """Add ``log``, ``replay`` and ``identify`` to the top-level subparsers."""
    lg = subparsers.add_parser("log", help="recorded flights: summary, conversion to a scenario")
    sub = lg.add_subparsers(dest="log_command", required=True, parser_class=options.Parser)
    p = sub.add_parser("info", help="format, firmware, vehicle, in-air segments, channels with rates, what is missing")
    p.add_argument("log", help="PX4 .ulg, ArduPilot .bin, MAVLink .tlog or Betaflight blackbox .bbl/.bfl")
    p.set_defaults(func=cmd_log_info)
    p = sub.add_parser("to-scenario", help="a segment's setpoints as a scenario file (+ side CSV)")
    p.add_argument("log", help="PX4 .ulg, ArduPilot .bin or MAVLink .tlog")
    _add_window(p)
    p.add_argument("--out", required=True, help="scenario file to write, e.g. scenarios/NAME.toml")
    p.add_argument("--name", default=None, help="scenario name (default replay-<log>-<segment>)")
    p.set_defaults(func=cmd_to_scenario)

    p = subparsers.add_parser("replay", help="fly a recorded flight's setpoints with our controllers and compare")
    p.add_argument("log", help="PX4 .ulg, ArduPilot .bin or MAVLink .tlog")
    _add_window(p)
    p.add_argument("--controller", action="append", default=None,
                   help="controller to fly (repeatable; default ddpg-adrc when a policy exists, adrc, pid)")  # fmt: skip
    p.add_argument("--policy", default=None, help="policy folder for ddpg-adrc")
    p.add_argument("--transport", choices=("inprocess", "mavlink"), default="inprocess",
                   help="inprocess (default) or mavlink: through the SITL processes in lockstep, the same numbers")  # fmt: skip
    options.add_override(p)
    p.add_argument("--twin", default=None, metavar="FILE",
                   help="a twin of the logged vehicle (identify's NAME.twin.json), or 'auto' (identify the log first): "
                        "its own controller and ours fly the twin from the log's setpoints (and the JSBSim flights "
                        "fly it when it is in our units)")  # fmt: skip
    options.add_out(p, "runs/replay-<log>")
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser("identify", help="control effectiveness b, delay and motor lag from a log or a trace.csv")
    p.add_argument("log", help="ULog, DataFlash .bin, .tlog, blackbox or a trace.csv of a run")
    p.add_argument("--axis", action="append", choices=AXES, default=None, help="axis (repeatable; default all)")
    p.add_argument("--out", default="identify.json", help="JSON to write (identify.toml beside it)")
    p.add_argument("--strict", action="store_true", help="exit 2 when any requested axis is not identifiable")
    p.add_argument("--method", choices=("auto", "derivative", "multistep"), default="auto",
                   help="auto: derivative at >= 200 Hz, else multi-step prediction (then the closed loop with the "
                        "vehicle's own controller when that fails)")  # fmt: skip
    _add_flight(p)
    p.set_defaults(func=cmd_identify)
