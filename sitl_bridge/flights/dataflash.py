"""ArduPilot DataFlash (.bin) adapter (on pymavlink's DFReader): ``read_dataflash(path)``.

Owns the ArduPilot-specific knowledge: message and field names across ArduCopter versions
and the traps

- ATT angles in deg with yaw 0..360 (wrapped here to (-pi, pi]);
- RATE in centideg/s in ArduCopter 3.3 (deg/s later); the version decides, with a check
  against the IMU gyro when the version is unknown;
- RCOU fields ``Ch1..`` (<= 3.4) or ``C1..`` (later); PWM range from MOT_PWM_MIN/MAX when
  set, else RC3_MIN/MAX; CTUN thrust 0..1000 (3.3) or 0..1;
- armed and landed from EV events (10 armed, 11 disarmed, 18 land complete, 28 not landed)
  and ARM messages (newer firmware);
- vehicle type from the firmware banner ("APM:Copter", "ArduCopter") and "Frame: QUAD".

Only the message types needed are decoded (DFReader type filter), for speed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re
from pathlib import Path

import numpy as np

from sitl_bridge.core.frames import wrap_pi_array
from sitl_bridge.flights.errors import FlightLogError, one_line, quiet, silence_fds
from sitl_bridge.flights.model import (
    S_ARMED,
    S_ATTITUDE_EULER,
    S_ATTITUDE_SP_EULER,
    S_GYRO,
    S_LANDED,
    S_MODE,
    S_MOTORS,
    S_RATES,
    S_RATES_SP,
    S_THRUST_SP,
    FlightLog,
    Frame,
    Series,
    make_series,
    quad_x_frame,
)

log = logging.getLogger(__name__)

#: ArduCopter flight mode numbers.
COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
}

#: Modes in which ArduCopter flies the sticks as body rates (angle targets follow the vehicle).
RATE_MODES = frozenset({"ACRO"})

TYPES = ["ATT", "RATE", "CTUN", "RCOU", "MODE", "MSG", "EV", "PARM", "IMU", "ARM"]

EV_ARMED, EV_DISARMED, EV_LAND_COMPLETE, EV_NOT_LANDED = 10, 11, 18, 28

#: Message header bytes, the FMT message's type and length (fixed by the format).
HEAD1, HEAD2, FMT_TYPE, FMT_LEN = 0xA3, 0x95, 0x80, 89
#: More bytes outside any message than this and the file is refused before indexing:
#: pymavlink's indexer walks (and prints about) garbage one byte at a time, about 4 us a byte.
MAX_GARBAGE_BYTES = 1 << 20
_SCAN_CHUNK = 1 << 24


def garbage_bytes(path: str | Path) -> tuple[int, int]:
    """Count the bytes of a DataFlash file that no message can cover, without indexing it.

    Every position holding the header ``A3 95`` and a type declared by some FMT message in
    the file (the longest length when declared twice) is taken as a message; bytes outside
    the union of those spans belong to no message, whatever the indexer makes of the rest.
    A lower bound on what pymavlink skips as "bad header", read in bounded chunks (numpy,
    about 0.1 s for 100 MB).

    Parameters
    ----------
    path : str or Path
        The file.

    Returns
    -------
    tuple of int
        (bytes outside any message, file size in bytes).

    Raises
    ------
    OSError
        When the file cannot be read.
    """
    starts: list[np.ndarray] = []
    types: list[np.ndarray] = []
    lengths = np.zeros(256, dtype=np.int64)
    lengths[FMT_TYPE] = FMT_LEN
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        offset = 0
        while offset < size:
            fh.seek(offset)
            buf = np.frombuffer(fh.read(_SCAN_CHUNK + 4), dtype=np.uint8)
            if len(buf) < 3:
                break
            hit = np.flatnonzero((buf[:-2] == HEAD1) & (buf[1:-1] == HEAD2))
            hit = hit[hit < _SCAN_CHUNK]
            kind = buf[hit + 2]
            fmt = hit[(kind == FMT_TYPE) & (hit + 4 < len(buf))]
            np.maximum.at(lengths, buf[fmt + 3], buf[fmt + 4].astype(np.int64))
            starts.append(hit.astype(np.int64) + offset)
            types.append(kind)
            offset += _SCAN_CHUNK
    if not starts:
        return size, size
    pos = np.concatenate(starts)
    span = lengths[np.concatenate(types)]
    ok = span >= 3
    pos, ends = pos[ok], np.minimum(pos[ok] + span[ok], size)
    if len(pos) == 0:
        return size, size
    reach = np.maximum.accumulate(ends)
    before = np.concatenate(([0], reach[:-1]))
    covered = int(np.maximum(0, ends - np.maximum(pos, before)).sum())
    return size - covered, size


def _version_tuple(text: str) -> tuple[int, int] | None:
    m = re.search(r"V(\d+)\.(\d+)", text)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _plus_frame(source: str) -> Frame:
    """ArduPilot quad + (1 right CCW, 2 left CCW, 3 front CW, 4 back CW), unit arm."""
    return Frame(((0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)), (0.05, 0.05, -0.05, -0.05), "quad +", source, True)


def read_dataflash(path: str | Path) -> FlightLog:
    """Import an ArduPilot DataFlash binary log.

    Parameters
    ----------
    path : str or Path
        ``.bin`` file.

    Returns
    -------
    FlightLog

    Raises
    ------
    FlightLogError
        When DFReader cannot parse the file or it holds no usable data.
    """
    path = str(path)
    try:
        bad, size = garbage_bytes(path)
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot read ({exc.strerror or one_line(exc)})") from None
    if bad > MAX_GARBAGE_BYTES:
        raise FlightLogError(
            f"{path}: not a usable DataFlash log: {bad} of {size} bytes belong to no message "
            f"(no A3 95 header of a declared type; more than {MAX_GARBAGE_BYTES} refused before indexing)"
        )
    try:
        from pymavlink import DFReader

        with quiet(log), silence_fds():
            reader = DFReader.DFReader_binary(path, zero_time_base=True)
    except Exception as exc:
        raise FlightLogError(f"{path}: not a readable DataFlash log ({one_line(exc)})") from None
    try:
        with quiet(log), silence_fds():
            rows = _collect(reader)
    except Exception as exc:
        raise FlightLogError(f"{path}: DataFlash log is corrupt ({one_line(exc)})") from None
    finally:
        try:
            reader.filehandle.close()
        except Exception:  # noqa: S110 - closing is best effort
            pass
    try:
        flight = _convert(rows, path)
    except FlightLogError:
        raise
    except Exception as exc:
        raise FlightLogError(f"{path}: DataFlash content could not be interpreted ({one_line(exc)})") from None
    if bad:
        note = ("integrity", f"{bad} of {size} bytes belong to no message (skipped by the reader)")
        flight = dataclasses.replace(flight, missing=(*flight.missing, note))
    return flight


def _collect(reader) -> dict[str, list]:
    """One pass over the wanted types: per type, (time_us or None, message) rows."""
    rows: dict[str, list] = {t: [] for t in TYPES}
    while True:
        m = reader.recv_match(type=TYPES)
        if m is None:
            break
        rows[m.get_type()].append(m)
    out: dict[str, list] = {}
    for t, msgs in rows.items():
        if not msgs:
            out[t] = []
            continue
        tus = _column(msgs, "TimeUS")
        if tus is None:
            tms = _column(msgs, "TimeMS")
            tus = None if tms is None else tms * 1000.0
        out[t] = [(None if tus is None else int(tus[k]), m) for k, m in enumerate(msgs)]
    return out


def _column(msgs: list, field: str) -> np.ndarray | None:
    """Numeric field of DFReader messages of one type as float64 (None if absent).

    Reads the unpacked elements and applies the format's multiplier, as
    ``DFMessage.__getattr__`` does, without its per-call cost.
    """
    fmt = msgs[0].fmt
    i = fmt.colhash.get(field)
    if i is None:
        return None
    try:
        v = np.fromiter((m._elements[i] for m in msgs), dtype=float, count=len(msgs))
    except (AttributeError, TypeError, ValueError):
        v = np.array([float(getattr(m, field, math.nan)) for m in msgs], dtype=float)
        return v
    mult = fmt.msg_mults[i]
    if mult is not None and getattr(msgs[0], "_apply_multiplier", True):
        v = v / (1.0 / mult) if 0.0 < mult < 1.0 else v * mult
    return v


class _Columns:
    """Time stamps and numeric fields of the collected rows, per message type."""

    def __init__(self, rows: dict[str, list], t0: np.int64) -> None:
        self.rows = rows
        self.t0 = t0

    def t(self, key: str) -> np.ndarray:
        """Time stamps of type ``key``, s from the log start (-1 us where a row has none)."""
        return (np.array([r[0] if r[0] is not None else -1 for r in self.rows[key]], dtype=np.int64) - self.t0) * 1e-6

    def col(self, key: str, field: str) -> np.ndarray:
        """Field ``field`` of type ``key`` as float64 (NaN when the type lacks it)."""
        v = _column([r[1] for r in self.rows[key]], field)
        return np.full(len(self.rows[key]), math.nan) if v is None else v


def _convert(rows: dict[str, list], path: str) -> FlightLog:
    timed = [r[0] for t in rows for r in rows[t][:1] if r[0] is not None]
    if not timed:
        raise FlightLogError(f"{path}: no timed ATT/RATE/CTUN/RCOU/IMU messages (truncated, empty or not a flight log)")
    t0 = np.int64(min(int(r[0]) for t in rows for r in rows[t] if r[0] is not None))
    t_last = max(int(r[0]) for t in rows for r in rows[t] if r[0] is not None)
    duration = float(np.int64(t_last) - t0) * 1e-6
    series: dict[str, Series] = {}
    missing: list[tuple[str, str]] = []
    tab = _Columns(rows, t0)
    params, messages, ident = _identity(rows, t0)
    firmware, firmware_version, vehicle, evidence, ver = ident
    frame = _frame(params, vehicle, _frame_message(messages), missing)
    _attitude_rates(tab, ver, series, missing)
    hover, hover_src = _thrust(tab, params, series, missing)
    _motors(tab, params, frame.n_motors if frame is not None else 4, series, missing)
    _modes(tab, firmware, series, missing)
    _armed_landed(rows, t0, series, missing)
    return FlightLog(
        path=path,
        format="dataflash",
        firmware=firmware,
        firmware_version=firmware_version,
        vehicle_type=vehicle,
        vehicle_evidence=", ".join(evidence) or "no firmware banner or frame parameter",
        frame=frame,
        parameters=params,
        series=series,
        missing=tuple(missing),
        duration_s=duration,
        hover_thrust=hover,
        hover_source=hover_src,
        rate_modes=RATE_MODES if firmware == "ArduCopter" else frozenset(),
        messages=tuple(messages),
        gyro_range_rad_s=None,
    )




def _identity(rows: dict[str, list], t0: np.int64) -> tuple[dict[str, float], list[tuple[float, str]], tuple]:
    """Parameters, text messages and (firmware, version, vehicle class, evidence, version tuple)."""
    params: dict[str, float] = {}
    for _, m in rows["PARM"]:
        name = str(getattr(m, "Name", ""))
        if name and name not in params:
            params[name] = float(getattr(m, "Value", math.nan))
    messages: list[tuple[float, str]] = []
    banner = ""
    frame_msg = ""
    last_t = 0.0
    for tu, m in rows["MSG"]:
        text = str(getattr(m, "Message", ""))
        tm = float(np.int64(tu) - t0) * 1e-6 if tu is not None else last_t
        last_t = tm
        messages.append((tm, text))
        if not banner and re.search(r"(APM:|Ardu)(Copter|Plane|Rover|Sub)", text):
            banner = text
        if text.startswith("Frame:") and not frame_msg:
            frame_msg = text
    ver = _version_tuple(banner) if banner else None
    firmware = "ArduPilot"
    vehicle, evidence = "unknown", []
    if banner:
        kind = re.search(r"(Copter|Plane|Rover|Sub)", banner).group(1)
        firmware = {"Copter": "ArduCopter", "Plane": "ArduPlane", "Rover": "ArduRover", "Sub": "ArduSub"}[kind]
        vehicle = {"Copter": "multicopter", "Plane": "fixed wing", "Rover": "ground rover", "Sub": "submarine"}[kind]
        evidence.append(f"banner '{banner}'")
    if frame_msg:
        evidence.append(f"message '{frame_msg}'")
    if "FRAME_CLASS" in params:
        evidence.append(f"FRAME_CLASS={int(params['FRAME_CLASS'])}, FRAME_TYPE={int(params.get('FRAME_TYPE', -1))}")
    elif "FRAME" in params:
        evidence.append(f"FRAME={int(params['FRAME'])}")
    firmware_version = banner.split(maxsplit=1)[1] if banner and " " in banner else (banner or "unknown")

    return params, messages, (firmware, firmware_version, vehicle, evidence, ver)


def _frame_message(messages: list[tuple[float, str]]) -> str:
    """The first "Frame: ..." message text ("" if none)."""
    return next((text for _, text in messages if text.startswith("Frame:")), "")


def _frame(params: dict[str, float], vehicle: str, frame_msg: str, missing: list[tuple[str, str]]) -> Frame | None:
    """The frame from the frame message and FRAME/FRAME_CLASS/FRAME_TYPE (None: not recognised)."""
    fr = params.get("FRAME_CLASS", params.get("FRAME"))
    frame = None
    is_quad = "QUAD" in frame_msg.upper() or params.get("FRAME_CLASS") == 1
    ftype = params.get("FRAME_TYPE") if "FRAME_CLASS" in params else params.get("FRAME")
    if vehicle == "multicopter" and is_quad and ftype in (1.0, None):
        src = (
            "FRAME_CLASS=1/FRAME_TYPE=1" if "FRAME_CLASS" in params else f"FRAME={fr}"
        ) + f" and '{frame_msg or 'no frame message'}'"
        frame = quad_x_frame(src + ": ArduPilot quad X, unit arm (no dimensions in the log)")
    elif vehicle == "multicopter" and is_quad and ftype == 0.0:
        frame = _plus_frame("FRAME(_TYPE)=0 (plus): ArduPilot quad +, unit arm")
    else:
        missing.append(("frame geometry", f"frame not recognised (FRAME/FRAME_CLASS={fr}, '{frame_msg}')"))
    if frame is not None:
        missing.append(("frame geometry", "ArduPilot logs no rotor positions: nominal layout on a unit arm"))

    return frame


def _attitude_rates(
    tab: _Columns, ver: tuple[int, int] | None, series: dict[str, Series], missing: list[tuple[str, str]]
) -> None:
    """Attitude and its target (ATT), gyro (IMU) and body rates (RATE) into ``series``."""
    rows = tab.rows
    if rows["ATT"]:
        t = tab.t("ATT")
        e = np.radians(np.column_stack([tab.col("ATT", "Roll"), tab.col("ATT", "Pitch"), tab.col("ATT", "Yaw")]))
        series[S_ATTITUDE_EULER] = make_series(
            S_ATTITUDE_EULER, t, wrap_pi_array(e), "rad", "ATT.Roll/Pitch/Yaw deg (yaw 0..360 wrapped)", ("roll", "pitch", "yaw")
        )
        d = np.radians(np.column_stack([tab.col("ATT", "DesRoll"), tab.col("ATT", "DesPitch"), tab.col("ATT", "DesYaw")]))
        series[S_ATTITUDE_SP_EULER] = make_series(
            S_ATTITUDE_SP_EULER, t, wrap_pi_array(d), "rad", "ATT.DesRoll/DesPitch/DesYaw deg", ("roll", "pitch", "yaw")
        )
    else:
        missing.append(("attitude_q", "no ATT messages: attitude replay unavailable"))
        missing.append(("attitude_sp_q", "no ATT messages (DesRoll/DesPitch/DesYaw)"))
    missing.append(("attitude_sp_q", "ArduPilot logs the attitude target as Euler angles (ATT.Des*), quaternion derived"))

    # gyro (IMU)
    gyro = None
    if rows["IMU"]:
        g = np.column_stack([tab.col("IMU", "GyrX"), tab.col("IMU", "GyrY"), tab.col("IMU", "GyrZ")])
        gyro = make_series(S_GYRO, tab.t("IMU"), g, "rad/s", "IMU.GyrX/GyrY/GyrZ", ("p", "q", "r"))
        series[S_GYRO] = gyro
    else:
        missing.append((S_GYRO, "no IMU messages"))

    # rates: centideg/s in 3.3
    if rows["RATE"]:
        t = tab.t("RATE")
        r = np.column_stack([tab.col("RATE", "R"), tab.col("RATE", "P"), tab.col("RATE", "Y")])
        rd = np.column_stack([tab.col("RATE", "RDes"), tab.col("RATE", "PDes"), tab.col("RATE", "YDes")])
        if ver is not None:
            centi = ver < (3, 4)
            why = f"firmware {ver[0]}.{ver[1]}"
        else:
            centi = _looks_centideg(t, r, gyro)
            why = "compared with IMU gyro"
        scale = math.radians(0.01 if centi else 1.0)
        unit = "centideg/s" if centi else "deg/s"
        series[S_RATES] = make_series(S_RATES, t, r * scale, "rad/s", f"RATE.R/P/Y {unit} ({why})", ("p", "q", "r"))
        series[S_RATES_SP] = make_series(
            S_RATES_SP, t, rd * scale, "rad/s", f"RATE.RDes/PDes/YDes {unit} ({why})", ("p", "q", "r")
        )
    elif gyro is not None:
        series[S_RATES] = Series(S_RATES, gyro.t_s, gyro.values, gyro.unit, gyro.source, gyro.rate_hz, gyro.columns)
        missing.append((S_RATES_SP, "no RATE messages"))
    else:
        missing.append((S_RATES, "no RATE or IMU messages"))
        missing.append((S_RATES_SP, "no RATE messages"))



def _thrust(tab: _Columns, params: dict[str, float], series: dict[str, Series], missing: list[tuple[str, str]]) -> tuple:
    """Collective (CTUN) into ``series``; returns (hover thrust or None, its source)."""
    rows = tab.rows
    if rows["CTUN"]:
        m0 = rows["CTUN"][0][1]
        fld = "ThrOut" if hasattr(m0, "ThrOut") else "ThO" if hasattr(m0, "ThO") else None
        if fld is not None:
            th = tab.col("CTUN", fld)
            per_mille = np.nanmax(np.abs(th)) > 1.5 if th.size else False
            if per_mille:
                th = th / 1000.0
            series[S_THRUST_SP] = make_series(
                S_THRUST_SP, tab.t("CTUN"), th, "1", f"CTUN.{fld} ({'0..1000' if per_mille else '0..1'})"
            )
        else:
            missing.append((S_THRUST_SP, "CTUN has no ThrOut/ThO field"))
    else:
        missing.append((S_THRUST_SP, "no CTUN messages"))
    hover, hover_src = None, ""
    if params.get("MOT_THST_HOVER", 0) > 0:
        hover, hover_src = params["MOT_THST_HOVER"], "MOT_THST_HOVER"
    elif params.get("THR_MID", 0) > 0:
        hover, hover_src = params["THR_MID"] / 1000.0, "THR_MID/1000"

    return hover, hover_src


def _motors(
    tab: _Columns, params: dict[str, float], n_mot: int, series: dict[str, Series], missing: list[tuple[str, str]]
) -> None:
    """Motor outputs (RCOU PWM, 0..1) into ``series``."""
    rows = tab.rows
    if rows["RCOU"]:
        m0 = rows["RCOU"][0][1]
        prefix = "C" if hasattr(m0, "C1") else "Ch"
        pwm = np.column_stack([tab.col("RCOU", f"{prefix}{i + 1}") for i in range(n_mot)])
        if params.get("MOT_PWM_MIN", 0) > 0 and params.get("MOT_PWM_MAX", 0) > params.get("MOT_PWM_MIN", 0):
            lo, hi, rsrc = params["MOT_PWM_MIN"], params["MOT_PWM_MAX"], "MOT_PWM_MIN/MAX"
        elif params.get("RC3_MAX", 0) > params.get("RC3_MIN", 0) > 0:
            lo, hi, rsrc = params["RC3_MIN"], params["RC3_MAX"], "RC3_MIN/MAX"
        else:
            lo, hi, rsrc = 1000.0, 2000.0, "assumed 1000..2000"
        norm = np.clip((pwm - lo) / (hi - lo), 0.0, 1.0)
        expo = params.get("MOT_THST_EXPO")
        note = f"RCOU.{prefix}1..{prefix}{n_mot} PWM {lo:.0f}..{hi:.0f} ({rsrc})"
        if expo:
            note += f"; MOT_THST_EXPO={expo:.2f} makes thrust nonlinear in this output"
        series[S_MOTORS] = make_series(S_MOTORS, tab.t("RCOU"), norm, "1", note, tuple(f"m{i + 1}" for i in range(n_mot)))
    else:
        missing.append((S_MOTORS, "no RCOU messages"))



def _modes(tab: _Columns, firmware: str, series: dict[str, Series], missing: list[tuple[str, str]]) -> None:
    """Flight mode names (MODE) into ``series``."""
    rows = tab.rows
    if rows["MODE"]:
        names = []
        for _, m in rows["MODE"]:
            num = getattr(m, "ModeNum", getattr(m, "Mode", None))
            try:
                names.append(COPTER_MODES.get(int(num), f"MODE_{int(num)}") if firmware == "ArduCopter" else f"MODE_{int(num)}")
            except (TypeError, ValueError):
                names.append(str(num))
        series[S_MODE] = make_series(S_MODE, tab.t("MODE"), np.array(names, dtype=object), "name", "MODE.ModeNum")
    else:
        missing.append((S_MODE, "no MODE messages"))



def _armed_landed(rows: dict[str, list], t0: np.int64, series: dict[str, Series], missing: list[tuple[str, str]]) -> None:
    """Armed and landed from EV events and ARM messages (disarmed and landed at log start)."""
    # armed / landed from events (initially disarmed and landed at log start)
    ev_t, ev_id = [], []
    for tu, m in rows["EV"]:
        ev_id.append(int(getattr(m, "Id", -1)))
        ev_t.append(float(np.int64(tu) - t0) * 1e-6 if tu is not None else None)
    # EV messages carry no time stamp in 3.3: use the reader's running clock (see below)
    ev_t = _fill_event_times(rows, ev_t, t0)
    arm_t, arm_v = [0.0], [False]
    land_t, land_v = [0.0], [True]
    for te, i in zip(ev_t, ev_id):
        if i == EV_ARMED:
            arm_t.append(te)
            arm_v.append(True)
        elif i == EV_DISARMED:
            arm_t.append(te)
            arm_v.append(False)
            land_t.append(te)
            land_v.append(True)
        elif i == EV_LAND_COMPLETE:
            land_t.append(te)
            land_v.append(True)
        elif i == EV_NOT_LANDED:
            land_t.append(te)
            land_v.append(False)
    for tu, m in rows["ARM"]:
        st = getattr(m, "ArmState", None)
        if st is not None and tu is not None:
            arm_t.append(float(np.int64(tu) - t0) * 1e-6)
            arm_v.append(bool(st))
    if len(arm_t) > 1:
        series[S_ARMED] = make_series(
            S_ARMED, np.array(arm_t), np.array(arm_v), "bool", "EV 10/11 (armed/disarmed), ARM.ArmState; disarmed at log start"
        )
    else:
        missing.append((S_ARMED, "no arming events (EV 10/11 or ARM) in the log"))
    if len(land_t) > 1:
        series[S_LANDED] = make_series(
            S_LANDED, np.array(land_t), np.array(land_v), "bool", "EV 18 (land complete), 28 (not landed), 11 (disarmed)"
        )
    else:
        missing.append((S_LANDED, "no land-detector events (EV 18/28)"))



def _fill_event_times(rows: dict[str, list], ev_t: list, t0: np.int64) -> list[float]:
    """Times for EV messages without their own stamp: the DFReader clock when they were read.

    pymavlink keeps a running ``_timestamp`` (s, zero-based) for every message, taken from the
    latest timed message before it; that is the best stamp an untimed event has.
    """
    out = []
    ts_att = [(r[1]._timestamp, r[0]) for r in rows["ATT"] if r[0] is not None]
    ref = None
    if ts_att:
        ref = (ts_att[0][0], float(np.int64(ts_att[0][1]) - t0) * 1e-6)
    for te, (_, m) in zip(ev_t, rows["EV"]):
        if te is not None:
            out.append(te)
        elif ref is not None:
            out.append(float(m._timestamp - ref[0] + ref[1]))
        else:
            out.append(0.0)
    return out


def _looks_centideg(t: np.ndarray, r: np.ndarray, gyro: Series | None) -> bool:
    """True when RATE values are 100x the IMU gyro in deg/s (ArduCopter 3.3 centideg/s)."""
    if gyro is None or r.size == 0:
        return bool(np.nanpercentile(np.abs(r), 99) > 1500.0)
    g = np.degrees(np.nanpercentile(np.abs(gyro.values), 99))
    v = np.nanpercentile(np.abs(r), 99)
    return bool(v > 20.0 * max(g, 1e-3))
