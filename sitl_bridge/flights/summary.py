"""``format_info(flight)``: the readable summary printed by ``sitl-bridge log info LOG``.

Owns the text layout only: format, firmware, vehicle and the evidence, frame, duration,
in-air segments with modes and control kind, channels with native rates and sources, and
what is missing and why. All numbers come from the model and :mod:`segments`.
"""

from __future__ import annotations

import math
import os

from sitl_bridge.flights.model import FlightLog
from sitl_bridge.flights.segments import find_segments, in_air_windows, liftoff_s

FORMAT_NAMES = {
    "ulog": "PX4 ULog",
    "dataflash": "ArduPilot DataFlash (.bin)",
    "tlog": "MAVLink telemetry log (.tlog)",
    "blackbox": "Betaflight/Cleanflight blackbox (.bbl/.bfl)",
}

#: Blackbox headers shown by ``log info`` (the controller and the motors).
BLACKBOX_HEADERS = ("looptime", "pid_process_denom", "rollPID", "pitchPID", "yawPID", "feedforward_weight",
                    "rates_type", "rc_rates", "rates", "rc_expo", "motor_pwm_protocol", "motorOutput", "dshot_bidir")


def _fmt_rate(hz: float, n: int) -> str:
    if n < 10 or not math.isfinite(hz) or hz <= 0:
        return "events"
    return f"{hz:.1f} Hz" if hz < 100 else f"{hz:.0f} Hz"


def _blackbox_headers(flight: FlightLog) -> list[str]:
    """looptime, PID gains, rates, motor protocol and range, from the flattened headers."""
    from sitl_bridge.flights.blackbox import MOTOR_PROTOCOLS

    p = flight.parameters
    out = []
    for name in BLACKBOX_HEADERS:
        if name in p:
            v = p[name]
            text = f"{v:g}"
            if name == "motor_pwm_protocol":
                text += f" ({MOTOR_PROTOCOLS.get(int(v), 'unknown')})"
            elif name == "looptime":
                text += f" us ({1e6 / v:.0f} Hz gyro loop)" if v > 0 else " us"
        elif f"{name}[0]" in p:
            vals = [p[f"{name}[{i}]"] for i in range(8) if f"{name}[{i}]" in p]
            text = "/".join(f"{x:g}" for x in vals)
        else:
            continue
        out.append(f"header    {name} = {text}")
    return out


def format_info(flight: FlightLog) -> str:
    """Multi-line human-readable summary of a flight.

    Parameters
    ----------
    flight : FlightLog

    Returns
    -------
    str
        Text without a trailing newline.
    """
    size = os.path.getsize(flight.path) if os.path.exists(flight.path) else 0
    lines = [
        f"file      {flight.path} ({size / 1e6:.2f} MB)",
        f"format    {FORMAT_NAMES.get(flight.format, flight.format)}",
        f"firmware  {flight.firmware} {flight.firmware_version}",
        f"vehicle   {flight.vehicle_type} ({flight.vehicle_evidence})",
    ]
    if flight.frame is not None:
        lines.append(f"frame     {flight.frame.name}, {flight.frame.n_motors} motors ({flight.frame.source})")
    else:
        lines.append("frame     unknown")
    lines.append(f"duration  {flight.duration_s:.1f} s")
    if flight.format == "blackbox":
        lines += _blackbox_headers(flight)
    if flight.hover_thrust is not None:
        lines.append(f"hover     {flight.hover_thrust:.3f} ({flight.hover_source})")
    windows, method = in_air_windows(flight)
    segs = find_segments(flight)
    if not windows:
        lines.append(f"in air    none -- {method}")
    else:
        total = sum(b - a for a, b in windows)
        lines.append(f"in air    {total:.1f} s in {len(windows)} window(s), by {method}")
        for a, b in windows:
            t_lift, how = liftoff_s(flight, a, b)
            if how and t_lift > a:
                lines.append(f"lift-off  the window from {a:.2f} s starts its segments at {how}")
        lines.append("segments  #  start s    end s   dur s  mode                 control")
        for s in segs:
            lines.append(
                f"          {s.index:<2d}{s.start_s:8.2f} {s.end_s:8.2f} {s.duration_s:7.2f}  {s.mode or '-':20s} {s.control}"
            )
    lines.append("channels")
    for s in flight.channels():
        shape = "" if s.values.ndim == 1 else f" x{s.values.shape[1]}"
        lines.append(f"  {s.name:18s} {_fmt_rate(s.rate_hz, len(s)):>9s} {len(s):7d} samples{shape:4s}  {s.unit:10s} {s.source}")
    if flight.missing:
        lines.append("missing")
        for what, why in flight.missing:
            lines.append(f"  {what:18s} {why}")
    return "\n".join(lines)
