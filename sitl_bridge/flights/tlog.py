"""MAVLink telemetry log (.tlog) adapter (on pymavlink's ``mavlogfile``): ``read_tlog(path)``.

Owns the telemetry-specific knowledge:

- a .tlog holds every system on the link: the ground station's HEARTBEAT (sysid 255, type
  GCS) too, so the vehicle's system id is found first (the most frequent non-GCS heartbeat)
  and only its messages are used;
- MAVLink 1 (0xFE) and 2 (0xFD) frames both occur (old tlogs are MAVLink 1);
- time: the vehicle's own ``time_boot_ms`` / ``time_usec`` where a message has one, mapped
  onto the log's receive clock for messages without (HEARTBEAT, EXTENDED_SYS_STATE);
- armed from HEARTBEAT.base_mode bit 7, mode from custom_mode (ArduCopter numbers, PX4
  main/sub mode), landed from EXTENDED_SYS_STATE.landed_state;
- ATTITUDE (Euler, rates), ATTITUDE_QUATERNION, ATTITUDE_TARGET (q, body rates, thrust,
  honouring type_mask), SERVO_OUTPUT_RAW / ACTUATOR_OUTPUT_STATUS (PWM) or
  HIL_ACTUATOR_CONTROLS (0..1), gyro from HIGHRES_IMU / HIL_SENSOR / SCALED_IMU;
- ArduPilot sends no ATTITUDE_TARGET: its attitude target is NAV_CONTROLLER_OUTPUT
  nav_roll / nav_pitch (deg) and nav_bearing (deg, int16: 1 deg resolution, the target yaw);
- height from GLOBAL_POSITION_INT.relative_alt (mm above home) or VFR_HUD.alt, and the
  throttle output from VFR_HUD.throttle (%): with armed state and servo outputs they tell
  in-air when there is no EXTENDED_SYS_STATE (ArduCopter sends none);
- STATUSTEXT: the firmware banner (name, version: "unknown" when it has none) and our own
  frame text are read from them; a frame text that does not parse (no rotor limit) is
  counted and ignored (``missing``: "STATUSTEXT"), never the end of the import.
"""

from __future__ import annotations

import logging
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np

from sitl_bridge.core.frames import wrap_pi_array
from sitl_bridge.flights.dataflash import COPTER_MODES
from sitl_bridge.flights.dataflash import RATE_MODES as COPTER_RATE_MODES
from sitl_bridge.flights.errors import FlightLogError, one_line, quiet
from sitl_bridge.flights.model import (
    S_ALTITUDE,
    S_ARMED,
    S_ATTITUDE_EULER,
    S_ATTITUDE_Q,
    S_ATTITUDE_SP_EULER,
    S_ATTITUDE_SP_Q,
    S_GYRO,
    S_LANDED,
    S_MODE,
    S_MOTORS,
    S_RATES,
    S_RATES_SP,
    S_THROTTLE,
    S_THRUST_SP,
    FlightLog,
    Series,
    make_series,
    quad_x_frame,
    sitl_bridge_frame,
)
from sitl_bridge.flights.ulog import MAV_TYPES

#: STATUSTEXT our own autopilot sends (``transport.autopilot.FRAME_TEXT_PREFIX``; equality tested).
FRAME_TEXT_PREFIX = "sitl-bridge frame: quad X"

log = logging.getLogger(__name__)

TYPES = [
    "HEARTBEAT",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "ATTITUDE_TARGET",
    "SERVO_OUTPUT_RAW",
    "ACTUATOR_OUTPUT_STATUS",
    "HIL_ACTUATOR_CONTROLS",
    "HIGHRES_IMU",
    "HIL_SENSOR",
    "SCALED_IMU",
    "EXTENDED_SYS_STATE",
    "PARAM_VALUE",
    "STATUSTEXT",
    "AUTOPILOT_VERSION",
    "GLOBAL_POSITION_INT",
    "VFR_HUD",
    "NAV_CONTROLLER_OUTPUT",
]

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_SAFETY_ARMED = 128

PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STAB", 8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET", 9: "PRECLAND"}


def _mode_name(autopilot: int, base_mode: int, custom_mode: int) -> str:
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return COPTER_MODES.get(int(custom_mode), f"MODE_{custom_mode}")
    if autopilot == MAV_AUTOPILOT_PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MAIN_{main}")
        return f"AUTO_{PX4_AUTO_SUB.get(sub, sub)}" if main == 4 else name
    return f"custom {custom_mode}" if base_mode & 1 else "base"


def read_tlog(path: str | Path) -> FlightLog:
    """Import a MAVLink telemetry log.

    Parameters
    ----------
    path : str or Path
        ``.tlog`` file (8-byte big-endian receive time in us before every frame).

    Returns
    -------
    FlightLog

    Raises
    ------
    FlightLogError
        When pymavlink reads no MAVLink message, or no vehicle heartbeat.
    """
    path = str(path)
    try:
        from pymavlink import mavutil

        mlog = mavutil.mavlogfile(path, robust_parsing=True)
    except Exception as exc:
        raise FlightLogError(f"{path}: not a readable MAVLink log ({one_line(exc)})") from None
    try:
        with quiet(log):
            msgs = _read_all(mlog)
    except Exception as exc:
        raise FlightLogError(f"{path}: MAVLink log is corrupt ({one_line(exc)})") from None
    finally:
        try:
            mlog.close()
        except Exception:  # noqa: S110 - closing is best effort
            pass
    try:
        return _convert(msgs, path)
    except FlightLogError:
        raise
    except Exception as exc:
        raise FlightLogError(f"{path}: MAVLink content could not be interpreted ({one_line(exc)})") from None


def _read_all(mlog) -> list:
    """Every wanted message of the log, bad data skipped."""
    msgs = []
    while True:
        m = mlog.recv_match(type=TYPES)
        if m is None:
            break
        if m.get_type() != "BAD_DATA":
            msgs.append(m)
    return msgs


#: A STATUSTEXT naming the firmware (its banner).
_BANNER = re.compile(r"(APM:|Ardu)(Copter|Plane|Rover|Sub)|PX4")


def _text(value: object) -> str:
    """A STATUSTEXT's text as str (bytes decoded with replacement)."""
    return value.decode("utf-8", errors="replace") if isinstance(value, (bytes, bytearray)) else str(value)


def _banner_version(text: str) -> str:
    """The version of a firmware banner (``ArduCopter V3.3.3 (...)`` -> ``V3.3.3 (...)``), "unknown" if it has none.

    Only the words count: a banner of one word with spaces around it (``"PX4 "``) has no
    version (it used to end the import with an IndexError).
    """
    parts = text.split(maxsplit=1)
    return parts[1] if len(parts) == 2 else "unknown"


def _own_rotor_max(text: str) -> float | None:
    """The rotor limit of our own frame text (``... w800``), rad/s; None when it has none or it is not a positive number."""
    head, sep, tail = text.rpartition(" w")
    if not sep:
        return None
    try:
        w = float(tail)
    except ValueError:
        return None
    return w if math.isfinite(w) and w > 0.0 else None


def _convert(msgs: list, path: str) -> FlightLog:
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.type != MAV_TYPE_GCS and m.autopilot != MAV_AUTOPILOT_INVALID]
    if not hbs:
        raise FlightLogError(f"{path}: no vehicle HEARTBEAT in the MAVLink log (only a ground station, or not a tlog)")
    sysid = Counter(m.get_srcSystem() for m in hbs).most_common(1)[0][0]
    mine = [m for m in msgs if m.get_srcSystem() == sysid]
    hbs = [m for m in hbs if m.get_srcSystem() == sysid]
    # clock: the vehicle's boot time where a message has it, else the receive time mapped onto it
    recv = np.array([float(m._timestamp) for m in mine])
    boot = np.full(len(mine), np.nan)
    for i, m in enumerate(mine):
        if hasattr(m, "time_boot_ms"):
            boot[i] = float(np.int64(m.time_boot_ms)) * 1e-3
        elif hasattr(m, "time_usec") and int(m.time_usec) < 10**14:  # since boot, not UNIX time
            boot[i] = float(np.int64(m.time_usec)) * 1e-6
    have = np.isfinite(boot)
    clock = "vehicle time_boot_ms / time_usec"
    if have.sum() >= 2 and np.all(np.diff(boot[have]) > -1.0):
        tb = np.interp(recv, recv[have], boot[have])
        tb[have] = boot[have]
    else:
        tb = recv.copy()
        clock = "tlog receive time"
    t0 = float(np.min(tb)) if tb.size else 0.0
    t = tb - t0
    duration = float(np.max(t)) if t.size else 0.0
    idx_of = {id(m): i for i, m in enumerate(mine)}

    def pick(name: str) -> tuple[list, np.ndarray]:
        sel = [m for m in mine if m.get_type() == name]
        return sel, np.array([t[idx_of[id(m)]] for m in sel], dtype=float)

    series: dict[str, Series] = {}
    missing: list[tuple[str, str]] = []
    params: dict[str, float] = {}
    for m in mine:
        if m.get_type() == "PARAM_VALUE":
            pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
            params.setdefault(pid.rstrip("\x00"), float(m.param_value))
    messages = []
    banner, version = "", "unknown"
    for m in mine:
        if m.get_type() == "STATUSTEXT":
            text = _text(m.text)
            messages.append((float(t[idx_of[id(m)]]), text))
            if not banner and _BANNER.search(text):
                banner, version = text, _banner_version(text)

    hb0 = hbs[-1]
    autopilot = int(hb0.autopilot)
    mav_type = int(hb0.type)
    vehicle = MAV_TYPES.get(mav_type, f"MAV_TYPE {mav_type}")
    evidence = f"HEARTBEAT of sysid {sysid}: type={mav_type}, autopilot={autopilot}"
    firmware = {MAV_AUTOPILOT_ARDUPILOTMEGA: "ArduPilot", MAV_AUTOPILOT_PX4: "PX4", 0: "generic MAVLink"}.get(
        autopilot, f"autopilot {autopilot}"
    )
    if banner.startswith(("APM:Copter", "ArduCopter")):
        firmware = "ArduCopter"

    # heartbeat: armed, mode
    hsel, ht = pick("HEARTBEAT")
    hsel2 = [(m, tt) for m, tt in zip(hsel, ht) if m.type != MAV_TYPE_GCS]
    if hsel2:
        hm, htt = zip(*hsel2)
        series[S_ARMED] = make_series(
            S_ARMED,
            np.array(htt),
            np.array([bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) for m in hm]),
            "bool",
            f"HEARTBEAT.base_mode bit 7 (sysid {sysid})",
        )
        series[S_MODE] = make_series(
            S_MODE,
            np.array(htt),
            np.array([_mode_name(autopilot, m.base_mode, m.custom_mode) for m in hm], dtype=object),
            "name",
            f"HEARTBEAT.custom_mode (sysid {sysid})",
        )
    ext, et = pick("EXTENDED_SYS_STATE")
    if ext:
        series[S_LANDED] = make_series(
            S_LANDED, et, np.array([m.landed_state == 1 for m in ext]), "bool", "EXTENDED_SYS_STATE.landed_state == ON_GROUND"
        )
    else:
        missing.append((S_LANDED, "no EXTENDED_SYS_STATE: in-air found from armed and thrust, throttle, height or motors"))

    att, at = pick("ATTITUDE")
    if att:
        e = np.array([[m.roll, m.pitch, m.yaw] for m in att], dtype=float)
        series[S_ATTITUDE_EULER] = make_series(
            S_ATTITUDE_EULER, at, wrap_pi_array(e), "rad", "ATTITUDE.roll/pitch/yaw", ("roll", "pitch", "yaw")
        )
        r = np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in att], dtype=float)
        series[S_RATES] = make_series(S_RATES, at, r, "rad/s", "ATTITUDE.rollspeed/pitchspeed/yawspeed", ("p", "q", "r"))
    aq, aqt = pick("ATTITUDE_QUATERNION")
    if aq:
        q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in aq], dtype=float)
        series[S_ATTITUDE_Q] = make_series(S_ATTITUDE_Q, aqt, q, "quaternion", "ATTITUDE_QUATERNION.q1..q4", ("w", "x", "y", "z"))
        if S_RATES not in series:
            r = np.array([[m.rollspeed, m.pitchspeed, m.yawspeed] for m in aq], dtype=float)
            series[S_RATES] = make_series(
                S_RATES, aqt, r, "rad/s", "ATTITUDE_QUATERNION.rollspeed/pitchspeed/yawspeed", ("p", "q", "r")
            )
    if not att and not aq:
        missing.append((S_ATTITUDE_Q, "no ATTITUDE or ATTITUDE_QUATERNION from the vehicle: attitude replay unavailable"))
    tg, tgt = pick("ATTITUDE_TARGET")
    if tg:
        mask = np.array([int(m.type_mask) for m in tg])
        q = np.array([list(m.q) for m in tg], dtype=float)
        use_q = (mask & 128) == 0
        if use_q.any():
            series[S_ATTITUDE_SP_Q] = make_series(
                S_ATTITUDE_SP_Q, tgt[use_q], q[use_q], "quaternion", "ATTITUDE_TARGET.q", ("w", "x", "y", "z")
            )
        else:
            missing.append((S_ATTITUDE_SP_Q, "ATTITUDE_TARGET.type_mask ignores the attitude"))
        use_r = (mask & 7) == 0
        if use_r.any():
            r = np.array([[m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate] for m in tg], dtype=float)
            series[S_RATES_SP] = make_series(
                S_RATES_SP, tgt[use_r], r[use_r], "rad/s", "ATTITUDE_TARGET.body_*_rate", ("p", "q", "r")
            )
        else:
            missing.append((S_RATES_SP, "ATTITUDE_TARGET.type_mask ignores the body rates"))
        use_t = (mask & 64) == 0
        if use_t.any():
            th = np.array([m.thrust for m in tg], dtype=float)
            series[S_THRUST_SP] = make_series(S_THRUST_SP, tgt[use_t], th[use_t], "1", "ATTITUDE_TARGET.thrust")
        else:
            missing.append((S_THRUST_SP, "ATTITUDE_TARGET.type_mask ignores the thrust"))
    else:
        nav, navt = pick("NAV_CONTROLLER_OUTPUT")
        if nav:
            e = np.radians(np.array([[m.nav_roll, m.nav_pitch, m.nav_bearing] for m in nav], dtype=float))
            series[S_ATTITUDE_SP_EULER] = make_series(
                S_ATTITUDE_SP_EULER, navt, wrap_pi_array(e), "rad",
                "NAV_CONTROLLER_OUTPUT.nav_roll/nav_pitch deg, nav_bearing deg (int16, 1 deg steps)",
                ("roll", "pitch", "yaw"),
            )  # fmt: skip
            missing.append((S_ATTITUDE_SP_Q, "no ATTITUDE_TARGET: attitude target from NAV_CONTROLLER_OUTPUT (Euler)"))
        else:
            missing.append((S_ATTITUDE_SP_Q, "no ATTITUDE_TARGET or NAV_CONTROLLER_OUTPUT from the vehicle"))
        missing.append((S_RATES_SP, "no ATTITUDE_TARGET from the vehicle"))
        missing.append((S_THRUST_SP, "no ATTITUDE_TARGET from the vehicle"))

    gp, gpt = pick("GLOBAL_POSITION_INT")
    hud, hudt = pick("VFR_HUD")
    if gp:
        h = np.array([m.relative_alt for m in gp], dtype=float) * 1e-3
        series[S_ALTITUDE] = make_series(S_ALTITUDE, gpt, h, "m", "GLOBAL_POSITION_INT.relative_alt mm (above home)")
    elif hud:
        h = np.array([m.alt for m in hud], dtype=float)
        series[S_ALTITUDE] = make_series(S_ALTITUDE, hudt, h, "m", "VFR_HUD.alt m (MSL or relative, firmware dependent)")
    if hud:
        thr = np.array([m.throttle for m in hud], dtype=float) / 100.0
        series[S_THROTTLE] = make_series(S_THROTTLE, hudt, np.clip(thr, 0.0, 1.0), "1", "VFR_HUD.throttle % (output)")

    # gyro: highest-rate IMU message
    cands = []
    for name, fields, scale in (
        ("HIGHRES_IMU", ("xgyro", "ygyro", "zgyro"), 1.0),
        ("HIL_SENSOR", ("xgyro", "ygyro", "zgyro"), 1.0),
        ("SCALED_IMU", ("xgyro", "ygyro", "zgyro"), 1e-3),
    ):
        sel, st = pick(name)
        if sel:
            g = np.array([[getattr(m, f) for f in fields] for m in sel], dtype=float) * scale
            cands.append(make_series(S_GYRO, st, g, "rad/s", f"{name}.x/y/zgyro", ("p", "q", "r")))
    if cands:
        series[S_GYRO] = max(cands, key=lambda s: s.rate_hz)
    elif S_RATES in series:
        s = series[S_RATES]
        series[S_GYRO] = Series(S_GYRO, s.t_s, s.values, s.unit, s.source, s.rate_hz, s.columns)
    else:
        missing.append((S_GYRO, "no IMU or ATTITUDE messages"))

    # frame and motors
    frame = None
    own, w_max = None, 800.0
    not_understood = 0
    for _, text in messages:
        if text.startswith(FRAME_TEXT_PREFIX):
            w = _own_rotor_max(text)
            if w is None:
                not_understood += 1  # our frame text, cut or garbled: counted, ignored
            elif own is None:
                own, w_max = text, w
    if not_understood:
        missing.append(("STATUSTEXT", f"{not_understood} frame STATUSTEXT not understood, ignored"))
    if own is not None:
        frame = sitl_bridge_frame(f"STATUSTEXT '{own}'")
    elif mav_type == 2:
        frame = quad_x_frame("HEARTBEAT type=2 (quadrotor): default quad X, unit arm (no geometry in telemetry)")
        missing.append(("frame geometry", "telemetry carries no rotor positions: quad X on a unit arm assumed"))
    else:
        missing.append(("frame geometry", f"MAV_TYPE {mav_type}: frame unknown"))
    n_mot = frame.n_motors if frame is not None else 4
    lo, hi, rsrc = 1000.0, 2000.0, "assumed 1000..2000"
    for a, b in (
        ("MOT_PWM_MIN", "MOT_PWM_MAX"),
        ("RC3_MIN", "RC3_MAX"),
        ("PWM_MAIN_MIN", "PWM_MAIN_MAX"),
        ("PWM_MIN", "PWM_MAX"),
    ):
        if params.get(a, 0) > 0 and params.get(b, 0) > params.get(a, 0):
            lo, hi, rsrc = params[a], params[b], f"{a}/{b[-3:]}"
            break
    so, sot = pick("SERVO_OUTPUT_RAW")
    hc, hct = pick("HIL_ACTUATOR_CONTROLS")
    ao, aot = pick("ACTUATOR_OUTPUT_STATUS")
    cols = tuple(f"m{i + 1}" for i in range(n_mot))
    if so:
        so_p0 = [(m, tt) for m, tt in zip(so, sot) if getattr(m, "port", 0) == 0]
        pwm = np.array([[getattr(m, f"servo{i + 1}_raw") for i in range(n_mot)] for m, _ in so_p0], dtype=float)
        norm = np.clip((pwm - lo) / (hi - lo), 0.0, 1.0)
        if frame is not None and frame.own_mixer:  # sitl-bridge: PWM linear in rotor speed
            what = f"SERVO_OUTPUT_RAW.servo1..{n_mot}_raw PWM 1000..2000 = 0..{w_max:g} rad/s"
            series[S_MOTORS] = make_series(S_MOTORS, np.array([tt for _, tt in so_p0]), norm * w_max, "rad/s", what, cols)
        else:
            series[S_MOTORS] = make_series(
                S_MOTORS,
                np.array([tt for _, tt in so_p0]),
                norm,
                "1",
                f"SERVO_OUTPUT_RAW.servo1..{n_mot}_raw PWM {lo:.0f}..{hi:.0f} ({rsrc})",
                cols,
            )
    elif ao:
        pwm = np.array([list(m.actuator)[:n_mot] for m in ao], dtype=float)
        norm = np.clip((pwm - lo) / (hi - lo), 0.0, 1.0)
        series[S_MOTORS] = make_series(
            S_MOTORS, aot, norm, "1", f"ACTUATOR_OUTPUT_STATUS.actuator PWM {lo:.0f}..{hi:.0f} ({rsrc})", cols
        )
    elif hc:
        u = np.array([list(m.controls)[:n_mot] for m in hc], dtype=float)
        series[S_MOTORS] = make_series(S_MOTORS, hct, u, "1", "HIL_ACTUATOR_CONTROLS.controls", cols)
    else:
        missing.append((S_MOTORS, "no SERVO_OUTPUT_RAW, ACTUATOR_OUTPUT_STATUS or HIL_ACTUATOR_CONTROLS"))

    hover, hover_src = None, ""
    if params.get("MOT_THST_HOVER", 0) > 0:
        hover, hover_src = params["MOT_THST_HOVER"], "MOT_THST_HOVER"
    elif params.get("MPC_THR_HOVER", 0) > 0:
        hover, hover_src = params["MPC_THR_HOVER"], "MPC_THR_HOVER"
    elif params.get("THR_MID", 0) > 0:
        hover, hover_src = params["THR_MID"] / 1000.0, "THR_MID/1000"
    rate_modes = COPTER_RATE_MODES if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA else frozenset({"ACRO", "RATTITUDE"})
    if clock != "vehicle time_boot_ms / time_usec":
        missing.append(("time base", "no vehicle time stamps: tlog receive time used (link jitter included)"))
    return FlightLog(
        path=path,
        format="tlog",
        firmware=firmware,
        firmware_version=version,
        vehicle_type=vehicle,
        vehicle_evidence=evidence + (f", banner '{banner}'" if banner else ""),
        frame=frame,
        parameters=params,
        series=series,
        missing=tuple(missing),
        duration_s=duration,
        hover_thrust=hover,
        hover_source=hover_src,
        rate_modes=rate_modes,
        messages=tuple(messages),
        gyro_range_rad_s=None,
    )
