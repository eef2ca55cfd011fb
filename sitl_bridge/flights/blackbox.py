"""Betaflight / Cleanflight / INAV blackbox adapter (on orangebox 0.4): ``read_blackbox(path, index)``.

Owns the blackbox-specific knowledge:

- a file (``.bbl``, ``.bfl``, ``.txt``) holds several flights, each starting with its own
  ``H Product:Blackbox flight data recorder`` header block: :func:`blackbox_log_count`, and
  ``index`` (1-based) picks one;
- headers: ``looptime`` (gyro loop period, us), ``pid_process_denom`` and ``P interval``
  (the logged rate is 1e6 / (looptime x pid_process_denom x P-interval divisor)),
  ``rollPID`` / ``pitchPID`` / ``yawPID`` (P, I, D), ``feedforward_weight``, ``rates`` and
  ``rates_type``, ``motorOutput`` (motor command range), ``motor_pwm_protocol``
  (5 DShot150 .. 8 ProShot1000), ``dshot_bidir``, ``motor_poles``; all numeric headers
  become :attr:`FlightLog.parameters` (lists flattened as ``NAME[i]``);
- Betaflight's body axes are x forward, y left, z up (its pitch is positive nose down, its
  yaw positive nose left): gyro and rate setpoints are converted to FRD here (q and r
  negated); values are deg/s;
- ``setpoint[0..2]`` are the rate setpoints (deg/s), ``setpoint[3]`` the throttle (0..1000);
  ``motor[i]`` are motor commands in ``motorOutput`` (DShot: 158 idle .. 2047), normalised
  to 0..1 over that range; ``eRPM[i]`` (bidirectional DShot telemetry, x100 electrical rpm)
  becomes rotor speed in rad/s when ``motor_poles`` is given;
- motor order of the quad X: 1 rear-right, 2 front-right, 3 rear-left, 4 front-left;
  ``yaw_motors_reversed`` (props out) flips the yaw moments. Betaflight 4.2 does not write
  that header: the prop direction is then read from the log itself, by the sign of the
  correlation between the logged yaw PID sum (``axisP/I/D/F[2]``) and the motors' yaw mix
  (:func:`infer_yaw_reversed`: Betaflight's mixer adds ``+pidYaw`` to motors 1 and 4 with
  props in and ``-pidYaw`` with props out); only a log with neither is taken as props in
  (the default), and says so;
- the recorder writes while armed: armed is ``flightModeFlags`` bit 0 (BOXARM) where the
  slow frame has it, else the logged span; ANGLE (bit 1) and HORIZON (bit 2) are attitude
  modes, everything else is ACRO (rate mode: no attitude to replay).
"""

from __future__ import annotations

import contextlib
import logging
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sitl_bridge.flights.errors import FlightLogError, one_line
from sitl_bridge.flights.model import (
    S_ARMED,
    S_GYRO,
    S_MODE,
    S_MOTORS,
    S_RATES,
    S_RATES_SP,
    S_THRUST_SP,
    FlightLog,
    Frame,
    Series,
    make_series,
)

log = logging.getLogger(__name__)

#: First bytes of every blackbox flight (header block).
BLACKBOX_MAGIC = b"H Product:Blackbox flight data recorder"
#: Extra series: battery voltage (V), PID terms (Betaflight units), rotor speed (rad/s).
S_BATTERY_V = "battery_v"
S_PID_P, S_PID_I, S_PID_D, S_PID_F = "pid_p", "pid_i", "pid_d", "pid_f"
S_ROTOR_SPEED = "rotor_speed"

#: motor_pwm_protocol numbers (Betaflight 4.x motorPwmProtocolTypes_e).
MOTOR_PROTOCOLS = {
    0: "PWM",
    1: "OneShot125",
    2: "OneShot42",
    3: "MultiShot",
    4: "brushed",
    5: "DShot150",
    6: "DShot300",
    7: "DShot600",
    8: "ProShot1000",
    9: "disabled",
}
#: Body axes FLU (Betaflight) -> FRD: p kept, q and r negated.
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])
#: Modes in which the vehicle flies the sticks as body rates.
RATE_MODES = frozenset({"ACRO"})
BOX_ARM, BOX_ANGLE, BOX_HORIZON = 0, 1, 2


def is_blackbox(head: bytes) -> bool:
    """True when ``head`` (the first bytes of a file) starts a blackbox log."""
    return head.startswith(BLACKBOX_MAGIC[: len(head)]) and len(head) >= 16


@contextlib.contextmanager
def _quiet_orangebox() -> Iterator[None]:
    """orangebox logs a warning for every event type it does not know (15 = disarm in BF 4)."""
    lib = logging.getLogger("orangebox")
    level = lib.level
    lib.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lib.setLevel(level)


def _reader(path: str, index: int = 1):
    """A fresh orangebox Parser on flight ``index`` (its ``set_log_index`` keeps the previous
    flight's field definitions, so every flight gets its own parser)."""
    try:
        from orangebox import Parser
    except ImportError:  # pragma: no cover - a declared dependency
        raise FlightLogError(f"{path}: blackbox import needs orangebox (pip install orangebox==0.4.0)") from None
    try:
        with _quiet_orangebox():
            return Parser.load(path, log_index=index)
    except Exception as exc:
        raise FlightLogError(f"{path}: not a readable blackbox log ({one_line(exc)})") from None


def blackbox_log_count(path: str | Path) -> int:
    """Number of flights in a blackbox file."""
    try:
        from orangebox.reader import Reader

        with _quiet_orangebox():
            return int(Reader(str(path)).log_count)
    except Exception as exc:
        raise FlightLogError(f"{path}: not a readable blackbox log ({one_line(exc)})") from None


#: Motors' yaw mix with props in, per unit of Betaflight's yaw PID sum (mixer.c: the yaw sum is
#: negated unless ``yaw_motors_reversed``, then times the QUADX table's yaw column -1, +1, +1, -1).
BF_YAW_MIX_PROPS_IN = np.array([1.0, -1.0, -1.0, 1.0])
#: Smallest |correlation| between the yaw PID sum and the motors' yaw mix that decides the prop direction.
MIN_YAW_MIX_CORR = 0.8


def infer_yaw_reversed(motors: np.ndarray, yaw_pid_sum: np.ndarray) -> tuple[bool | None, float]:
    """Prop direction of a Betaflight quad X from the log: (reversed, correlation).

    Parameters
    ----------
    motors : ndarray (N, 4)
        Motor commands (any affine scaling), Betaflight order.
    yaw_pid_sum : ndarray (N,)
        The logged yaw PID sum (``axisP[2] + axisI[2] + axisD[2] + axisF[2]``), Betaflight units.

    Returns
    -------
    reversed : bool or None
        True (props out, ``yaw_motors_reversed`` on) when the motors' yaw mix moves against the
        yaw sum, False (props in) when with it; None when ``|correlation| < MIN_YAW_MIX_CORR``
        (saturated, no yaw activity or a mixer that is not Betaflight's).
    correlation : float
        Correlation of ``motors @ BF_YAW_MIX_PROPS_IN`` with the yaw sum (NaN when undefined).
    """
    m = np.asarray(motors, dtype=float)
    y = np.asarray(yaw_pid_sum, dtype=float)
    ok = np.all(np.isfinite(m), axis=1) & np.isfinite(y)
    if ok.sum() < 100:
        return None, math.nan
    mix = m[ok] @ BF_YAW_MIX_PROPS_IN
    ys = y[ok]
    if not (np.std(mix) > 0 and np.std(ys) > 0):
        return None, math.nan
    r = float(np.corrcoef(mix, ys)[0, 1])
    if abs(r) < MIN_YAW_MIX_CORR:
        return None, r
    return r < 0, r


def _bf_quad_x(reversed_yaw: bool | None, how: str = "") -> Frame:
    """Betaflight quad X on a unit arm: 1 rear-right, 2 front-right, 3 rear-left, 4 front-left."""
    s = math.sqrt(0.5)
    km = 0.05 if reversed_yaw else -0.05  # props in: 1 and 4 spin clockwise (nose-left torque)
    how = how or ("yaw_motors_reversed=1 (props out)" if reversed_yaw else (
        "yaw_motors_reversed=0 (props in)" if reversed_yaw is not None else "no yaw_motors_reversed header: props in assumed"))
    return Frame(
        positions_m=((-s, s), (s, s), (-s, -s), (s, -s)),
        yaw_moment=(km, -km, -km, km),
        name="quad X (Betaflight order)",
        source=f"Betaflight QUADX motor order 1 RR, 2 FR, 3 RL, 4 FL, unit arm; {how}",
        unit_arm=True,
    )


def _numeric_params(headers: dict) -> dict[str, float]:
    out: dict[str, float] = {}
    for k, v in headers.items():
        if isinstance(v, bool):
            out[k] = float(v)
        elif isinstance(v, (int, float)):
            out[k] = float(v)
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                if isinstance(x, (int, float)):
                    out[f"{k}[{i}]"] = float(x)
    return out


def _column(rows: list[tuple], i: int) -> np.ndarray:
    """Column ``i`` of decoded frames as float64 ('' for a not-yet-seen slow field -> NaN)."""
    try:
        return np.fromiter((r[i] for r in rows), dtype=np.float64, count=len(rows))
    except (TypeError, ValueError):
        return np.array([math.nan if r[i] == "" or r[i] is None else float(r[i]) for r in rows], dtype=np.float64)


def read_blackbox(path: str | Path, index: int = 1) -> FlightLog:
    """Import one flight of a Betaflight / Cleanflight / INAV blackbox file.

    Parameters
    ----------
    path : str or Path
        ``.bbl`` / ``.bfl`` file.
    index : int
        Flight in the file, 1-based (:func:`blackbox_log_count` gives how many).

    Returns
    -------
    FlightLog

    Raises
    ------
    FlightLogError
        Unreadable file, no such flight, or a flight without gyro frames.
    """
    path = str(path)
    n = blackbox_log_count(path)
    if n == 0:
        raise FlightLogError(f"{path}: blackbox header found but no flight in the file")
    if not 1 <= index <= n:
        raise FlightLogError(f"{path}: no flight {index} (the file holds {n}: 1..{n})")
    parser = _reader(path, index)
    rows: list[tuple] = []
    stopped = ""
    try:
        with _quiet_orangebox():
            names = parser.field_names
            headers = parser.headers
            for f in parser.frames():
                rows.append(f.data)
    except Exception as exc:
        if not rows:
            raise FlightLogError(
                f"{path}: blackbox flight {index} holds no decodable frame (truncated or corrupt; {one_line(exc, 80)})"
            ) from None
        stopped = f"the decoder stopped after {len(rows)} frames ({one_line(exc, 80)}): the frames before are kept"
        log.warning("%s flight %d: %s", path, index, stopped)
    try:
        flight = _convert(path, index, n, names, rows, headers)
    except FlightLogError:
        raise
    except Exception as exc:
        raise FlightLogError(f"{path}: blackbox flight {index} could not be interpreted ({one_line(exc)})") from None
    if stopped:
        from dataclasses import replace

        flight = replace(flight, missing=(*flight.missing, ("integrity", stopped)))
    return flight


def _convert(path: str, index: int, n_logs: int, names: list[str], rows: list[tuple], headers: dict) -> FlightLog:
    col = {nm: i for i, nm in enumerate(names)}
    where = f"{path} flight {index}/{n_logs}"
    if "time" not in col or not any(f"gyroADC[{i}]" in col for i in range(3)):
        raise FlightLogError(f"{where}: no time or gyroADC field in the blackbox header")
    rows = [r for r in rows if len(r) == len(names)]
    if len(rows) < 2:
        raise FlightLogError(f"{where}: fewer than 2 decodable frames (truncated log)")

    def c(name: str) -> np.ndarray:
        return _column(rows, col[name])

    t_us = c("time").astype(np.int64)
    t0 = t_us[0]
    t = (t_us - t0).astype(np.float64) * 1e-6
    # frames with a time going back (decoder resync) are dropped by make_series's sort; keep order
    params = _numeric_params(headers)
    series: dict[str, Series] = {}
    missing: list[tuple[str, str]] = []
    revision = str(headers.get("Firmware revision", ""))
    ftype = str(headers.get("Firmware type", ""))
    fw = revision.split()[0] if revision else (ftype or "unknown")
    version = revision.split(maxsplit=1)[1] if " " in revision else "unknown"
    looptime = float(headers.get("looptime", math.nan))
    denom = float(headers.get("pid_process_denom", 1) or 1)
    pint = str(headers.get("P interval", ""))
    rate_note = f"looptime {looptime:g} us, pid_process_denom {denom:g}, P interval {pint or '?'}"

    def xyz(prefix: str, k: int = 3) -> np.ndarray | None:
        cols = [f"{prefix}[{i}]" for i in range(k)]
        if not any(x in col for x in cols):
            return None
        return np.column_stack([c(x) if x in col else np.full(len(rows), math.nan) for x in cols])

    g = xyz("gyroADC")
    gyro = make_series(S_GYRO, t, np.radians(g) * FLU_TO_FRD, "rad/s",
                       f"gyroADC[0..2] deg/s, FLU -> FRD (q, r negated); {rate_note}", ("p", "q", "r"))  # fmt: skip
    series[S_GYRO] = gyro
    series[S_RATES] = Series(S_RATES, gyro.t_s, gyro.values, gyro.unit, gyro.source, gyro.rate_hz, gyro.columns)
    sp = xyz("setpoint", 4)
    if sp is not None and np.isfinite(sp[:, :3]).any():
        series[S_RATES_SP] = make_series(S_RATES_SP, t, np.radians(sp[:, :3]) * FLU_TO_FRD, "rad/s",
                                         "setpoint[0..2] deg/s, FLU -> FRD", ("p", "q", "r"))  # fmt: skip
        if np.isfinite(sp[:, 3]).any():
            series[S_THRUST_SP] = make_series(S_THRUST_SP, t, np.clip(sp[:, 3] / 1000.0, 0.0, 1.0), "1",
                                              "setpoint[3] throttle 0..1000")  # fmt: skip
    else:
        missing.append((S_RATES_SP, "no setpoint[] field (Betaflight < 3.2 logs rcCommand only)"))
    if S_THRUST_SP not in series:
        missing.append((S_THRUST_SP, "no setpoint[3] throttle"))

    reversed_yaw = bool(headers["yaw_motors_reversed"]) if "yaw_motors_reversed" in headers else None
    n_mot = sum(1 for i in range(8) if f"motor[{i}]" in col)
    frame = None
    if n_mot == 4:
        how = ""
        yaw_terms = [f"axis{k}[2]" for k in "PIDF" if f"axis{k}[2]" in col]
        if reversed_yaw is None and yaw_terms and fw in ("Betaflight", "Cleanflight"):
            yaw_sum = np.sum([np.nan_to_num(c(x)) for x in yaw_terms], axis=0)
            inferred, r = infer_yaw_reversed(np.column_stack([c(f"motor[{i}]") for i in range(4)]), yaw_sum)
            if inferred is not None:
                reversed_yaw = inferred
                how = (f"no yaw_motors_reversed header: props {'out' if inferred else 'in'} read from the log "
                       f"(motors' yaw mix against the yaw PID sum {'+'.join(yaw_terms)}: correlation {r:+.3f})")  # fmt: skip
        frame = _bf_quad_x(reversed_yaw, how)
        missing.append(("frame geometry", "the blackbox holds no rotor positions: Betaflight quad X on a unit arm assumed"))
        if reversed_yaw is None:
            missing.append(("prop direction", "no yaw_motors_reversed header and no decisive yaw PID sum: props in assumed "
                                              "(wrong yaw sign: props out)"))  # fmt: skip
    else:
        missing.append(("frame geometry", f"{n_mot} motors: only the quad X layout is known"))
    if n_mot:
        rng = headers.get("motorOutput", [0, 0])
        lo, hi = (float(rng[0]), float(rng[1])) if isinstance(rng, (list, tuple)) and len(rng) == 2 else (0.0, 0.0)
        proto = MOTOR_PROTOCOLS.get(int(headers.get("motor_pwm_protocol", -1)), "unknown protocol")
        if not hi > lo:
            lo, hi = (float(headers.get("minthrottle", 1000)), float(headers.get("maxthrottle", 2000)))
        m = np.column_stack([c(f"motor[{i}]") for i in range(n_mot)])
        bidir = " bidirectional" if headers.get("dshot_bidir") else ""
        series[S_MOTORS] = make_series(
            S_MOTORS, t, np.clip((m - lo) / (hi - lo), 0.0, 1.0), "1",
            f"motor[0..{n_mot - 1}] {proto}{bidir} commands {lo:.0f}..{hi:.0f} (motorOutput)",
            tuple(f"m{i + 1}" for i in range(n_mot)),
        )  # fmt: skip
    else:
        missing.append((S_MOTORS, "no motor[] fields"))
    erpm = [f"eRPM[{i}]" for i in range(n_mot)]
    if n_mot and all(x in col for x in erpm):
        poles = float(headers.get("motor_poles", 0) or 0)
        if poles > 0:
            rpm = np.column_stack([c(x) for x in erpm]) * 100.0 / (poles / 2.0)
            series[S_ROTOR_SPEED] = make_series(S_ROTOR_SPEED, t, rpm * 2.0 * math.pi / 60.0, "rad/s",
                                                f"eRPM[] x100 / (motor_poles {poles:g} / 2)",
                                                tuple(f"m{i + 1}" for i in range(n_mot)))  # fmt: skip
        else:
            missing.append((S_ROTOR_SPEED, "eRPM logged but no motor_poles header"))
    elif n_mot:
        why = "dshot_bidir on but eRPM not logged" if headers.get("dshot_bidir") else "no bidirectional DShot"
        missing.append((S_ROTOR_SPEED, f"no eRPM fields ({why})"))
    if "vbatLatest" in col:
        # Betaflight >= 4.0 logs centivolts, older firmware tenths of a volt
        v = c("vbatLatest")
        scale = 0.01 if np.nanmedian(v) > 100 else 0.1
        series[S_BATTERY_V] = make_series(S_BATTERY_V, t, v * scale, "V", f"vbatLatest x{scale:g} V")
    for name, prefix in ((S_PID_P, "axisP"), (S_PID_I, "axisI"), (S_PID_D, "axisD"), (S_PID_F, "axisF")):
        v = xyz(prefix)
        if v is not None:
            series[name] = make_series(name, t, v, "1", f"{prefix}[0..2] (Betaflight PID units, FLU)", ("roll", "pitch", "yaw"))

    if "flightModeFlags" in col:
        fm = c("flightModeFlags")
        known = np.isfinite(fm)
        flags = np.where(known, fm, 0).astype(np.int64)
        armed = np.where(known, (flags >> BOX_ARM) & 1 == 1, True)
        mode = np.where((flags >> BOX_ANGLE) & 1 == 1, "ANGLE", np.where((flags >> BOX_HORIZON) & 1 == 1, "HORIZON", "ACRO"))
        series[S_ARMED] = make_series(S_ARMED, t, armed.astype(bool), "bool",
                                      "flightModeFlags bit 0 (BOXARM); armed before the first slow frame")  # fmt: skip
        series[S_MODE] = make_series(S_MODE, t, mode.astype(object), "name",
                                     "flightModeFlags bits 1/2 (ANGLE/HORIZON), else ACRO")  # fmt: skip
    else:
        series[S_ARMED] = make_series(S_ARMED, t[[0, -1]], np.array([True, False]), "bool",
                                      "logged span (the recorder writes while armed)")  # fmt: skip
        series[S_MODE] = make_series(S_MODE, t[:1], np.array(["ACRO"], dtype=object), "name", "assumed ACRO (no flightModeFlags)")
    missing.append(("landed", "no land detector in a blackbox: in-air from armed and throttle or motors"))
    missing.append(("attitude_q", "the blackbox logs no attitude: rate comparisons only"))
    missing.append(("attitude_sp_q", "rate setpoints only (acro), no attitude setpoint"))

    craft = str(headers.get("Craft name", "")).strip()
    board = str(headers.get("Board information", "")).strip()
    evidence = f"firmware '{revision or ftype}'" + (f", craft '{craft}'" if craft else "")
    evidence += f", board '{board}'" if board else ""
    vehicle = "multicopter" if n_mot >= 3 else "unknown"
    return FlightLog(
        path=path,
        format="blackbox",
        firmware=fw,
        firmware_version=version,
        vehicle_type=vehicle,
        vehicle_evidence=evidence + f", {n_mot} motor fields",
        frame=frame,
        parameters=params,
        series=series,
        missing=tuple(missing),
        duration_s=float(t[-1] - t[0]),
        hover_thrust=None,
        hover_source="",
        rate_modes=RATE_MODES,
        messages=((0.0, f"blackbox flight {index} of {n_logs}"),),
        gyro_range_rad_s=None,
    )
