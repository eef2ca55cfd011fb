"""A recorded flight's setpoints as a scenario file: ``sitl-bridge log to-scenario``.

Owns how a window of a log becomes a scenario that ``run``, ``replay``, ``evaluate`` and
training fly like any other: the attitude setpoints (and the collective, scaled so that the
log's hover maps to our hover) go into a side CSV read by ``kind = "series"`` commands,
held at their previous value; the vehicle starts at the logged attitude; ``[provenance]``
records the source file's SHA-256, format, window and licence (when a README beside the
log names it).
"""

from __future__ import annotations

import csv
import hashlib
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl_bridge import __version__
from sitl_bridge.core.frames import wrap_pi_array
from sitl_bridge.core.params import G_M_S2, NOMINAL
from sitl_bridge.fileio import atomic_writer, check_output_file, write_text
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.model import S_THRUST_SP, FlightLog
from sitl_bridge.flights.segments import Segment, find_segments

#: Largest roll/pitch setpoint written, deg (the autopilot refuses steeper setpoints).
MAX_TILT_DEG = 60.0
#: Our vehicle's hover collective, fraction of the four rotors' maximum thrust.
OUR_HOVER_THRUST = NOMINAL.mass_kg * G_M_S2 / (4.0 * NOMINAL.rotor_max_thrust_n)


@dataclass(frozen=True)
class Window:
    """The part of a log to fly.

    Attributes
    ----------
    start_s, end_s : float
        s from the log start.
    segment : Segment or None
        The in-air segment it came from (None for ``--from/--to``).
    """

    start_s: float
    end_s: float
    segment: Segment | None = None

    @property
    def label(self) -> str:
        """``segment N (MODE)`` or ``A..B s``."""
        if self.segment is not None:
            mode = f" ({self.segment.mode})" if self.segment.mode else ""
            return f"segment {self.segment.index}{mode}"
        return f"{self.start_s:.2f}..{self.end_s:.2f} s"


def choose_window(
    flight: FlightLog, segment: int | None = None, from_s: float | None = None, to_s: float | None = None
) -> Window:
    """The window a command asks for (default: the first attitude-controlled segment).

    Raises
    ------
    FlightLogError
        The log never flew, the segment does not exist, or the window is empty.
    """
    segments = find_segments(flight)
    if from_s is not None or to_s is not None:
        t0 = 0.0 if from_s is None else float(from_s)
        t1 = flight.duration_s if to_s is None else float(to_s)
        if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1 <= flight.duration_s + 1e-9):
            raise FlightLogError(f"{flight.path}: window {t0:g}..{t1:g} s is not inside the log (0..{flight.duration_s:.2f} s)")
        inside = [s for s in segments if s.start_s <= t0 and t1 <= s.end_s]
        return Window(t0, t1, inside[0] if inside else None)
    if not segments:
        raise FlightLogError(f"{flight.path}: the vehicle never flew (no in-air segment): nothing to replay")
    if segment is None:
        attitude = [s for s in segments if s.control == "attitude"]
        chosen = attitude[0] if attitude else segments[0]
    else:
        if not 0 <= segment < len(segments):
            raise FlightLogError(f"{flight.path}: no segment {segment} (the log has {len(segments)}: 0..{len(segments) - 1})")
        chosen = segments[segment]
    return Window(chosen.start_s, chosen.end_s, chosen)


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def licence_from_readme(path: str | Path) -> str:
    """The licence a README.md beside the log gives for it in a table ('' if none)."""
    log_path = Path(path)
    readme = log_path.parent / "README.md"
    try:
        lines = readme.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    header: list[str] = []
    for line in lines:
        if not line.startswith("|"):
            header = []
            continue
        cells = [c.strip().lower() for c in line.strip().strip("|").split("|")]
        if not header:
            header = cells
            continue
        if log_path.name.lower() in cells and any(h.startswith("licen") for h in header):
            col = next(i for i, h in enumerate(header) if h.startswith("licen"))
            raw = [c.strip() for c in line.strip().strip("|").split("|")]
            return raw[col] if col < len(raw) else ""
    return ""


def safe_name(text: str) -> str:
    """A scenario name (file-name safe, at most 64 characters) from free text."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "-", text).strip("-")[:64]
    return name or "replay"


def write_scenario(
    flight: FlightLog, window: Window, out_toml: str | Path, name: str | None = None, collective: str = "hold"
) -> Path:
    """Write the window's setpoints as ``out_toml`` plus a side CSV ``<stem>.csv``.

    ``collective="hold"`` (default) lets our altitude hold fly the collective;
    ``"logged"`` flies the log's collective open loop, scaled so that the log's hover maps to
    ours. Open loop, any mismatch integrates into height: on the ArduCopter LOITER log the
    vehicle reached the ground 2.5 s into the window, so it is not the default.

    Returns
    -------
    Path
        The scenario file.

    Raises
    ------
    FlightLogError
        The log has no attitude setpoint or attitude (the replay needs both).
    """
    sp = flight.setpoint_euler()
    if sp is None:
        raise FlightLogError(f"{flight.path}: no attitude setpoint in the log: attitude replay unavailable")
    att = flight.attitude_euler()
    if att is None:
        raise FlightLogError(f"{flight.path}: no attitude in the log: attitude replay unavailable")
    t0, t1 = window.start_s, window.end_s
    inside = (sp.t_s > t0) & (sp.t_s < t1)
    t_rel = np.concatenate([[0.0], sp.t_s[inside] - t0])
    euler = np.vstack([sp.at(np.array([t0])), sp.values[inside]])
    euler = wrap_pi_array(euler)
    euler_deg = np.degrees(euler)
    euler_deg[:, :2] = np.clip(euler_deg[:, :2], -MAX_TILT_DEG, MAX_TILT_DEG)
    if collective not in ("hold", "logged"):
        raise ValueError(f"collective must be 'hold' or 'logged', got {collective!r}")
    thrust = _scaled_thrust(flight, t0, t_rel) if collective == "logged" else None
    out_toml = Path(out_toml)
    out_toml.parent.mkdir(parents=True, exist_ok=True)
    csv_path = out_toml.with_suffix(".csv")
    check_output_file(out_toml)  # both names before either file is written
    check_output_file(csv_path)
    with atomic_writer(csv_path, newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "roll_deg", "pitch_deg", "yaw_deg", "thrust"])
        for k in range(t_rel.size):
            th = "" if thrust is None else f"{thrust[k]:.6f}"
            writer.writerow([f"{t_rel[k]:.6f}", f"{euler_deg[k, 0]:.6f}", f"{euler_deg[k, 1]:.6f}", f"{euler_deg[k, 2]:.6f}", th])
    a0 = np.degrees(wrap_pi_array(att.at(np.array([t0]))[0]))
    a0[:2] = np.clip(a0[:2], -MAX_TILT_DEG, MAX_TILT_DEG)
    stem = Path(flight.path).stem
    name = safe_name(name or f"replay-{stem}-{window.label}")
    if thrust is not None:
        source = flight.get(S_THRUST_SP).source
        ratio = f"our hover {OUR_HOVER_THRUST:.3f} / the log's {flight.hover_thrust:.3f}"
        thrust_note = f"collective: logged {source}, scaled by {ratio}"
    elif collective == "logged":
        thrust_note = "collective: altitude hold (the log gives no usable collective or hover thrust)"
    else:
        thrust_note = "collective: altitude hold (our controller holds the start height)"
    licence = licence_from_readme(flight.path)
    lines = [
        f"# Made by sitl-bridge {__version__} log to-scenario from {_toml_str(str(flight.path))}",
        f"# {_toml_str(thrust_note)}",
        f'name = "{name}"',
        f'description = "Setpoints of {_toml_str(Path(flight.path).name)} {window.label}, {t0:.3f}..{t1:.3f} s"',
        f"duration_s = {t1 - t0:.6f}",
        "",
        "[sim]",
        "physics_rate_hz = 1000",
        "control_rate_hz = 1000",
        f"initial_attitude_deg = [{a0[0]:.6f}, {a0[1]:.6f}, {a0[2]:.6f}]",
        "",
    ]
    csv_ref = _toml_str(csv_path.name)
    for axis in ("roll", "pitch", "yaw"):
        lines += ["[[command]]", f'axis = "{axis}"', 'kind = "series"', f'file = "{csv_ref}"', f'column = "{axis}_deg"', ""]
    if thrust is not None:
        lines += ["[[command]]", 'axis = "thrust"', 'kind = "series"', f'file = "{csv_ref}"', 'column = "thrust"', ""]
    lines += [
        "[provenance]",
        f'source = "{_toml_str(str(flight.path))}"',
        f'sha256 = "{file_sha256(flight.path)}"',
        f'format = "{flight.format}"',
        f'segment = "{_toml_str(window.label)}"',
        f'from_s = "{t0:.6f}"',
        f'to_s = "{t1:.6f}"',
        f'tool = "sitl-bridge {__version__}"',
    ]
    if licence:
        lines.append(f'licence = "{_toml_str(licence)}"')
    write_text(out_toml, "\n".join(lines) + "\n")
    return out_toml


def _toml_str(text: str) -> str:
    """``text`` for a TOML basic string (or a comment): backslash, quote and control characters escaped."""
    out = []
    for ch in str(text):
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04X}")
        else:
            out.append(ch)
    return "".join(out)


def _scaled_thrust(flight: FlightLog, t0: float, t_rel: np.ndarray) -> np.ndarray | None:
    """The logged collective on the setpoint stamps, scaled to our hover (None if unusable)."""
    th = flight.get(S_THRUST_SP)
    if th is None or not flight.hover_thrust or not (0.05 < flight.hover_thrust < 0.95):
        return None
    values = th.at(t_rel + t0).astype(float) * (OUR_HOVER_THRUST / flight.hover_thrust)
    if not np.all(np.isfinite(values)):
        return None
    return np.clip(values, 0.0, 1.0)
