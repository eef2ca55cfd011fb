"""PX4 ULog adapter (on pyulog): ``read_ulog(path) -> FlightLog``.

Owns the PX4-specific knowledge: topic and field names across PX4 versions, and the traps

- time stamps are uint64 and some samples (land detector) predate ``start_timestamp``: cast
  to int64 before subtracting; ``timestamp_sample`` is preferred where it exists;
- collective thrust is ``thrust`` in old logs and ``-thrust_body[2]`` in new ones;
- ``actuator_controls_0`` holds normalised torque/thrust demands, not motor outputs; motor
  outputs are ``actuator_motors`` (0..1, new) or ``actuator_outputs`` (PWM, old);
- ``vehicle_status.arming_state``: old firmware 1 standby, 2 armed, 3 armed-error; new
  firmware 1 disarmed, 2 armed;
- geometry from ``CA_ROTORn_PX/PY/KM`` (PX4 >= 1.14), else a default from ``MAV_TYPE``.

A hostile file can nest formats (``t1:t0[65535] a;`` inside ``t2:t1[65535] b;``) so that
flattening one subscription makes billions of fields: the formats are read first (pyulog's
header-only pass, which flattens nothing) and bounded in nesting depth, flattened fields and
message size before any data is parsed; subscriptions to topics not read are never
flattened, and all flattening in one file has a budget.
"""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from sitl_bridge.flights.errors import FlightLogError, one_line, quiet
from sitl_bridge.flights.model import (
    S_ALTITUDE,
    S_ARMED,
    S_ATTITUDE_Q,
    S_ATTITUDE_SP_EULER,
    S_ATTITUDE_SP_Q,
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

#: Topics read (pyulog parses only these).
TOPICS = [
    "vehicle_attitude",
    "vehicle_attitude_setpoint",
    "vehicle_rates_setpoint",
    "vehicle_angular_velocity",
    "vehicle_thrust_setpoint",
    "sensor_gyro",
    "sensor_combined",
    "actuator_motors",
    "actuator_outputs",
    "actuator_controls_0",
    "actuator_armed",
    "vehicle_status",
    "vehicle_land_detected",
    "vehicle_local_position",
]

#: vehicle_status.nav_state names (PX4; 6-9, 16 differ between versions, named as of 1.15
#: with the old meaning after a slash).
NAV_STATES = {
    0: "MANUAL",
    1: "ALTCTL",
    2: "POSCTL",
    3: "AUTO_MISSION",
    4: "AUTO_LOITER",
    5: "AUTO_RTL",
    6: "POSITION_SLOW/AUTO_RCRECOVER",
    7: "AUTO_RTGS",
    8: "AUTO_LANDENGFAIL",
    9: "AUTO_LANDGPSFAIL",
    10: "ACRO",
    11: "UNUSED",
    12: "DESCEND",
    13: "TERMINATION",
    14: "OFFBOARD",
    15: "STAB",
    16: "RATTITUDE",
    17: "AUTO_TAKEOFF",
    18: "AUTO_LAND",
    19: "AUTO_FOLLOW_TARGET",
    20: "AUTO_PRECLAND",
    21: "ORBIT",
    22: "AUTO_VTOL_TAKEOFF",
}

#: Modes in which PX4 multicopters fly on rate setpoints from the sticks.
RATE_MODES = frozenset({"ACRO", "RATTITUDE"})

#: MAV_TYPE -> vehicle class.
MAV_TYPES = {
    1: "fixed wing",
    2: "multicopter",
    3: "multicopter",
    4: "helicopter",
    13: "multicopter",
    14: "multicopter",
    15: "multicopter",
    19: "VTOL",
    20: "VTOL",
    21: "VTOL",
    22: "VTOL",
    10: "ground rover",
    12: "submarine",
}


#: Bounds on the message formats of a file, checked before its data is parsed. PX4's own
#: formats nest one level and flatten to at most about 260 fields and 400 bytes.
MAX_FORMAT_DEPTH = 8
#: Flattened fields (and nested-format expansions) of one format.
MAX_FORMAT_FIELDS = 65535
#: A data message carries at most 65535 - 2 bytes (a uint16 size holds the message id too).
MAX_FORMAT_BYTES = 65533
#: Fields flattened over all the subscriptions of one file (of the topics read; about 0.5 s
#: and 40 MB of pyulog objects; a real log needs a few thousand).
MAX_TOTAL_FIELDS = 100_000

_SCALAR_BYTES = {
    "int8_t": 1,
    "uint8_t": 1,
    "int16_t": 2,
    "uint16_t": 2,
    "int32_t": 4,
    "uint32_t": 4,
    "int64_t": 8,
    "uint64_t": 8,
    "float": 4,
    "double": 8,
    "bool": 1,
    "char": 1,
}


class _FormatTooLargeError(Exception):
    """A format, or the file's flattening, exceeds the bounds (not a pyulog-caught type)."""


def format_costs(formats: dict) -> dict[str, int]:
    """Flattened size of every message format, refusing those beyond the bounds.

    Parameters
    ----------
    formats : dict
        pyulog's ``message_formats``: name -> format with ``fields`` as
        (type name, array size or 0, field name).

    Returns
    -------
    dict of str to int
        Per format name, the work of flattening it once (fields plus nested expansions).
        A format naming an undefined type costs what it can reach (pyulog skips it).

    Raises
    ------
    FlightLogError
        Naming the first format nested deeper than :data:`MAX_FORMAT_DEPTH`, referring to
        itself, flattening to more than :data:`MAX_FORMAT_FIELDS` fields or to more than
        :data:`MAX_FORMAT_BYTES` bytes.
    """
    done: dict[str, tuple[int, int, int]] = {}
    busy: set[str] = set()

    def cost(name: str, top: str) -> tuple[int, int, int]:
        """(work, bytes, nesting height) of one format; recursion at most MAX_FORMAT_DEPTH deep."""
        if name in done:
            return done[name]
        if name in busy:
            raise FlightLogError(f"format '{top}' refers to itself")
        if len(busy) >= MAX_FORMAT_DEPTH:
            raise FlightLogError(f"format '{top}' nests deeper than {MAX_FORMAT_DEPTH} levels")
        busy.add(name)
        work, size, height = 1, 0, 0
        for type_name, array_size, _ in formats[name].fields:
            n = max(int(array_size), 1)
            if type_name in _SCALAR_BYTES:
                work += n
                size += n * _SCALAR_BYTES[type_name]
            elif type_name in formats:
                sub_work, sub_size, sub_height = cost(type_name, top)
                work += n * sub_work
                size += n * sub_size
                height = max(height, sub_height + 1)
            if height > MAX_FORMAT_DEPTH:
                raise FlightLogError(f"format '{top}' nests deeper than {MAX_FORMAT_DEPTH} levels")
            if work > MAX_FORMAT_FIELDS:
                raise FlightLogError(f"format '{top}' flattens to more than {MAX_FORMAT_FIELDS} fields")
            if size > MAX_FORMAT_BYTES:
                raise FlightLogError(f"format '{top}' is larger than a ULog message can be ({MAX_FORMAT_BYTES} bytes)")
        busy.discard(name)
        done[name] = (work, size, height)
        return done[name]

    for name in formats:
        cost(name, name)
    return {name: w for name, (w, _, _) in done.items()}


def _bounded_ulog(path: str, costs: dict[str, int]):
    """A pyulog ``ULog`` of :data:`TOPICS` whose subscriptions are flattened within a budget."""
    from pyulog import ULog

    class BoundedULog(ULog):
        _budget = MAX_TOTAL_FIELDS

        def _MessageAddLogged(self, data, header, message_formats):  # noqa: N802 - pyulog's name
            name = ULog.parse_string(data[3:])
            if name not in TOPICS:
                # never flattened: pyulog only needs the ids of a filtered subscription
                return SimpleNamespace(
                    multi_id=data[0], msg_id=int.from_bytes(data[1:3], "little"), message_name=name
                )
            self._budget -= costs.get(name, 1)
            if self._budget < 0:
                raise _FormatTooLargeError(f"subscriptions flatten to more than {MAX_TOTAL_FIELDS} fields")
            return ULog._MessageAddLogged(data, header, message_formats)

    return BoundedULog(path, message_name_filter_list=TOPICS, disable_str_exceptions=True)


def _dataset(ulog, name: str):
    """First instance (multi_id 0) of a topic, or None."""
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d
    return None


def _time(d, t0: np.int64, prefer_sample: bool = True) -> np.ndarray:
    """Time stamps of dataset ``d`` in s from ``t0`` (int64 arithmetic)."""
    key = "timestamp_sample" if prefer_sample and "timestamp_sample" in d.data else "timestamp"
    ts = d.data[key].astype(np.int64)
    return (ts - t0).astype(np.float64) * 1e-6


def _cols(d, names: list[str]) -> np.ndarray | None:
    if not all(n in d.data for n in names):
        return None
    return np.column_stack([d.data[n].astype(np.float64) for n in names])


def _version(info: dict) -> str:
    rel = info.get("ver_sw_release")
    git = str(info.get("ver_sw", ""))[:8]
    if isinstance(rel, (int, np.integer)) and rel > 0:
        major, minor, patch, kind = (rel >> 24) & 0xFF, (rel >> 16) & 0xFF, (rel >> 8) & 0xFF, rel & 0xFF
        tag = "" if kind == 0xFF else (" dev" if kind == 0 else f" rc{kind}")
        return f"v{major}.{minor}.{patch}{tag} ({git})" if git else f"v{major}.{minor}.{patch}{tag}"
    return f"git {git}" if git else "unknown"


def _frame(params: dict, mav_type: int | None) -> tuple[Frame | None, str]:
    n = int(params.get("CA_ROTOR_COUNT", 0) or 0)
    if n > 0 and all(f"CA_ROTOR{i}_PX" in params for i in range(n)):
        pos = tuple((float(params[f"CA_ROTOR{i}_PX"]), float(params[f"CA_ROTOR{i}_PY"])) for i in range(n))
        km = tuple(float(params.get(f"CA_ROTOR{i}_KM", 0.05)) for i in range(n))
        return Frame(pos, km, f"{n}-rotor (CA_ROTOR_COUNT={n})", "CA_ROTORn_PX/PY/KM parameters"), ""
    auto = params.get("SYS_AUTOSTART")
    if mav_type == 2:
        src = f"MAV_TYPE=2 (quadrotor), SYS_AUTOSTART={int(auto) if auto is not None else '?'}: default quad X assumed"
        return quad_x_frame(src), "no CA_ROTOR* geometry in the log (PX4 < 1.14): quad X on a unit arm assumed"
    return None, "no CA_ROTOR* geometry and not a quadrotor MAV_TYPE: frame unknown"


def read_ulog(path: str | Path) -> FlightLog:
    """Import a PX4 ULog file.

    Parameters
    ----------
    path : str or Path
        ``.ulg`` file.

    Returns
    -------
    FlightLog

    Raises
    ------
    FlightLogError
        When pyulog cannot parse the file or it holds no usable data.
    """
    path = str(path)
    try:
        from pyulog import ULog

        with quiet(log):
            header = ULog(path, disable_str_exceptions=True, parse_header_only=True)
        costs = format_costs(header.message_formats)
        with quiet(log):
            u = _bounded_ulog(path, costs)
    except FlightLogError as exc:
        raise FlightLogError(f"{path}: ULog refused: {exc}") from None
    except _FormatTooLargeError as exc:
        raise FlightLogError(f"{path}: ULog refused: {exc}") from None
    except Exception as exc:  # pyulog raises many kinds on corrupt input
        raise FlightLogError(f"{path}: not a readable ULog ({one_line(exc)})") from None
    try:
        return _convert(u, path)
    except FlightLogError:
        raise
    except Exception as exc:
        raise FlightLogError(f"{path}: ULog content could not be interpreted ({one_line(exc)})") from None


def _attitude(u, t0: np.int64, series: dict[str, Series], missing: list[tuple[str, str]]) -> float | None:
    """Attitude, body rates and the highest-rate gyro into ``series``; returns the gyro range, rad/s."""
    att = _dataset(u, "vehicle_attitude")
    if att is not None and (q := _cols(att, [f"q[{i}]" for i in range(4)])) is not None:
        series[S_ATTITUDE_Q] = make_series(
            S_ATTITUDE_Q, _time(att, t0), q, "quaternion", "vehicle_attitude.q[0..3]", ("w", "x", "y", "z")
        )
    else:
        missing.append((S_ATTITUDE_Q, "no vehicle_attitude topic: attitude replay unavailable"))
    av = _dataset(u, "vehicle_angular_velocity")
    if av is not None and (r := _cols(av, [f"xyz[{i}]" for i in range(3)])) is not None:
        series[S_RATES] = make_series(S_RATES, _time(av, t0), r, "rad/s", "vehicle_angular_velocity.xyz[0..2]", ("p", "q", "r"))
    elif att is not None and (r := _cols(att, ["rollspeed", "pitchspeed", "yawspeed"])) is not None:
        series[S_RATES] = make_series(
            S_RATES, _time(att, t0), r, "rad/s", "vehicle_attitude.rollspeed/pitchspeed/yawspeed", ("p", "q", "r")
        )
    # gyro: highest-rate sensor topic
    gyro_range = None
    candidates: list[Series] = []
    sg = _dataset(u, "sensor_gyro")
    if sg is not None and (g := _cols(sg, ["x", "y", "z"])) is not None:
        candidates.append(make_series(S_GYRO, _time(sg, t0), g, "rad/s", "sensor_gyro.x/y/z", ("p", "q", "r")))
        if "range_rad_s" in sg.data and np.nanmax(sg.data["range_rad_s"]) > 0:
            gyro_range = float(np.nanmax(sg.data["range_rad_s"]))
    sc = _dataset(u, "sensor_combined")
    if sc is not None and (g := _cols(sc, [f"gyro_rad[{i}]" for i in range(3)])) is not None:
        candidates.append(make_series(S_GYRO, _time(sc, t0), g, "rad/s", "sensor_combined.gyro_rad[0..2]", ("p", "q", "r")))
    if S_RATES in series:
        candidates.append(
            Series(S_GYRO, *[getattr(series[S_RATES], f) for f in ("t_s", "values", "unit", "source", "rate_hz", "columns")])
        )
    if candidates:
        series[S_GYRO] = max(candidates, key=lambda s: s.rate_hz)
    else:
        missing.append((S_GYRO, "no sensor_gyro, sensor_combined or vehicle_angular_velocity topic"))
    if S_RATES not in series:
        if S_GYRO in series:
            g = series[S_GYRO]
            series[S_RATES] = Series(S_RATES, g.t_s, g.values, g.unit, g.source, g.rate_hz, g.columns)
        else:
            missing.append((S_RATES, "no body rate topic"))

    return gyro_range


def _setpoints(u, t0: np.int64, series: dict[str, Series], missing: list[tuple[str, str]]) -> None:
    """Attitude and rate setpoints and the collective thrust into ``series``."""
    sp = _dataset(u, "vehicle_attitude_setpoint")
    thrust_src = None
    if sp is not None:
        tsp = _time(sp, t0, prefer_sample=False)
        qd = _cols(sp, [f"q_d[{i}]" for i in range(4)])
        valid = qd is not None and np.all(np.linalg.norm(qd, axis=1) > 0.5)
        if "q_d_valid" in sp.data and qd is not None:
            valid = valid and bool(np.any(sp.data["q_d_valid"]))
        if valid:
            series[S_ATTITUDE_SP_Q] = make_series(
                S_ATTITUDE_SP_Q, tsp, qd, "quaternion", "vehicle_attitude_setpoint.q_d[0..3]", ("w", "x", "y", "z")
            )
        else:
            missing.append((S_ATTITUDE_SP_Q, "vehicle_attitude_setpoint.q_d absent or not valid"))
        e = _cols(sp, ["roll_body", "pitch_body", "yaw_body"])
        if e is not None and np.all(np.isfinite(e)):
            series[S_ATTITUDE_SP_EULER] = make_series(
                S_ATTITUDE_SP_EULER,
                tsp,
                e,
                "rad",
                "vehicle_attitude_setpoint.roll_body/pitch_body/yaw_body",
                ("roll", "pitch", "yaw"),
            )
        if "thrust_body[2]" in sp.data:
            series[S_THRUST_SP] = make_series(
                S_THRUST_SP, tsp, -sp.data["thrust_body[2]"].astype(float), "1", "-vehicle_attitude_setpoint.thrust_body[2]"
            )
        elif "thrust" in sp.data:
            series[S_THRUST_SP] = make_series(
                S_THRUST_SP, tsp, sp.data["thrust"].astype(float), "1", "vehicle_attitude_setpoint.thrust"
            )
        thrust_src = "vehicle_attitude_setpoint"
    else:
        missing.append((S_ATTITUDE_SP_Q, "no vehicle_attitude_setpoint topic"))
    rs = _dataset(u, "vehicle_rates_setpoint")
    if rs is not None and (r := _cols(rs, ["roll", "pitch", "yaw"])) is not None:
        trs = _time(rs, t0, prefer_sample=False)
        series[S_RATES_SP] = make_series(S_RATES_SP, trs, r, "rad/s", "vehicle_rates_setpoint.roll/pitch/yaw", ("p", "q", "r"))
        if thrust_src is None:
            if "thrust_body[2]" in rs.data:
                series[S_THRUST_SP] = make_series(
                    S_THRUST_SP, trs, -rs.data["thrust_body[2]"].astype(float), "1", "-vehicle_rates_setpoint.thrust_body[2]"
                )
            elif "thrust" in rs.data:
                series[S_THRUST_SP] = make_series(
                    S_THRUST_SP, trs, rs.data["thrust"].astype(float), "1", "vehicle_rates_setpoint.thrust"
                )
    else:
        missing.append((S_RATES_SP, "no vehicle_rates_setpoint topic"))
    if S_THRUST_SP not in series:
        ts_ = _dataset(u, "vehicle_thrust_setpoint")
        if ts_ is not None and "xyz[2]" in ts_.data:
            series[S_THRUST_SP] = make_series(
                S_THRUST_SP, _time(ts_, t0), -ts_.data["xyz[2]"].astype(float), "1", "-vehicle_thrust_setpoint.xyz[2]"
            )
        else:
            missing.append((S_THRUST_SP, "no thrust field in the attitude or rate setpoint"))


def _status(
    u, t0: np.int64, params: dict[str, float], series: dict[str, Series], missing: list[tuple[str, str]]
) -> tuple[str, list[str], int | None]:
    """Mode, armed and landed into ``series``; returns (vehicle class, evidence, MAV_TYPE)."""
    vs = _dataset(u, "vehicle_status")
    mav_type = int(params["MAV_TYPE"]) if "MAV_TYPE" in params else None
    evidence = []
    vehicle = "unknown"
    new_enum = False
    if vs is not None:
        tvs = _time(vs, t0, prefer_sample=False)
        new_enum = "armed_time" in vs.data or "latest_arming_reason" in vs.data
        if "system_type" in vs.data:
            st = int(vs.data["system_type"][-1])
            mav_type = st
            evidence.append(f"vehicle_status.system_type={st}")
        if "vehicle_type" in vs.data:
            vt = int(vs.data["vehicle_type"][-1])
            evidence.append(
                f"vehicle_status.vehicle_type={vt} ({'rotary wing' if vt == 1 else 'fixed wing' if vt == 2 else 'other'})"
            )
        elif "is_rotary_wing" in vs.data:
            evidence.append(f"vehicle_status.is_rotary_wing={int(vs.data['is_rotary_wing'][-1])}")
        if "nav_state" in vs.data:
            names = np.array([NAV_STATES.get(int(n), f"NAV_{int(n)}") for n in vs.data["nav_state"]], dtype=object)
            series[S_MODE] = make_series(S_MODE, tvs, names, "name", "vehicle_status.nav_state")
        if "arming_state" in vs.data:
            a = vs.data["arming_state"].astype(int)
            armed = (a == 2) if new_enum else np.isin(a, (2, 3))
            enum = "new enum (1 disarmed, 2 armed)" if new_enum else "old enum (2 armed, 3 armed-error)"
            series[S_ARMED] = make_series(S_ARMED, tvs, armed, "bool", f"vehicle_status.arming_state, {enum}")
    else:
        missing.append((S_MODE, "no vehicle_status topic"))
    aa = _dataset(u, "actuator_armed")
    if aa is not None and "armed" in aa.data:
        series[S_ARMED] = make_series(
            S_ARMED, _time(aa, t0, False), aa.data["armed"].astype(bool), "bool", "actuator_armed.armed"
        )
    if S_ARMED not in series:
        missing.append((S_ARMED, "no vehicle_status.arming_state or actuator_armed"))
    if "MAV_TYPE" in params:
        evidence.append(f"MAV_TYPE={int(params['MAV_TYPE'])}")
    if mav_type is not None:
        vehicle = MAV_TYPES.get(mav_type, f"MAV_TYPE {mav_type}")
    ld = _dataset(u, "vehicle_land_detected")
    if ld is not None and "landed" in ld.data:
        series[S_LANDED] = make_series(
            S_LANDED, _time(ld, t0, False), ld.data["landed"].astype(bool), "bool", "vehicle_land_detected.landed"
        )
    else:
        missing.append((S_LANDED, "no vehicle_land_detected topic: in-air found from armed and thrust"))
    return vehicle, evidence, mav_type



def _local_height(u, t0: np.int64, series: dict[str, Series]) -> None:
    """Height above the local origin (``-vehicle_local_position.z``), where the estimate is valid."""
    lp = _dataset(u, "vehicle_local_position")
    if lp is not None and "z" in lp.data:
        z = lp.data["z"].astype(float)
        ok = lp.data["z_valid"].astype(bool) if "z_valid" in lp.data else np.isfinite(z)
        if ok.any():
            series[S_ALTITUDE] = make_series(
                S_ALTITUDE, _time(lp, t0, False)[ok], -z[ok], "m", "-vehicle_local_position.z (up from the local origin)"
            )

def _motors(
    u, t0: np.int64, params: dict[str, float], n_mot: int, series: dict[str, Series], missing: list[tuple[str, str]]
) -> None:
    """Motor outputs (0..1) into ``series``: actuator_motors, else actuator_outputs PWM."""
    am = _dataset(u, "actuator_motors")
    ao = _dataset(u, "actuator_outputs")
    if am is not None and (m := _cols(am, [f"control[{i}]" for i in range(n_mot)])) is not None:
        series[S_MOTORS] = make_series(
            S_MOTORS, _time(am, t0), m, "1", f"actuator_motors.control[0..{n_mot - 1}]", tuple(f"m{i + 1}" for i in range(n_mot))
        )
    elif ao is not None and (m := _cols(ao, [f"output[{i}]" for i in range(n_mot)])) is not None:
        lo = params.get("PWM_MAIN_MIN", params.get("PWM_MIN", 1000.0))
        hi = params.get("PWM_MAIN_MAX", params.get("PWM_MAX", 2000.0))
        src_rng = "PWM_MIN/PWM_MAX" if "PWM_MIN" in params else "assumed 1000..2000"
        norm = np.clip((m - lo) / max(hi - lo, 1.0), 0.0, 1.0)
        series[S_MOTORS] = make_series(
            S_MOTORS,
            _time(ao, t0),
            norm,
            "1",
            f"actuator_outputs.output[0..{n_mot - 1}] PWM {lo:.0f}..{hi:.0f} ({src_rng})",
            tuple(f"m{i + 1}" for i in range(n_mot)),
        )
    else:
        why = "no actuator_motors or actuator_outputs topic"
        if _dataset(u, "actuator_controls_0") is not None:
            why += " (actuator_controls_0 holds torque demands, not motor outputs)"
        missing.append((S_MOTORS, why))


def _convert(u, path: str) -> FlightLog:
    if not u.data_list:
        raise FlightLogError(f"{path}: ULog holds no data messages (truncated or empty log)")
    t0 = np.int64(u.start_timestamp)
    last = np.int64(u.last_timestamp)
    duration = max(float(last - t0) * 1e-6, 0.0)
    params = {k: float(v) for k, v in u.initial_parameters.items()}
    info = dict(u.msg_info_dict)
    series: dict[str, Series] = {}
    missing: list[tuple[str, str]] = []
    if getattr(u, "file_corruption", False):
        missing.append(("integrity", "pyulog reported corruption: data after the damage may be lost"))

    gyro_range = _attitude(u, t0, series, missing)
    _setpoints(u, t0, series, missing)
    vehicle, evidence, mav_type = _status(u, t0, params, series, missing)
    _local_height(u, t0, series)
    frame, frame_note = _frame(params, mav_type)
    if frame_note:
        missing.append(("frame geometry", frame_note))
    n_mot = frame.n_motors if frame is not None else 4
    _motors(u, t0, params, n_mot, series, missing)

    hover = params.get("MPC_THR_HOVER")
    msgs = tuple(((float(np.int64(m.timestamp) - t0) * 1e-6), str(m.message)) for m in u.logged_messages)
    fw_name = str(info.get("sys_name", "PX4"))
    hw = info.get("ver_hw")
    if hw:
        evidence.append(f"hardware {hw}")
    return FlightLog(
        path=path,
        format="ulog",
        firmware=fw_name,
        firmware_version=_version(info),
        vehicle_type=vehicle,
        vehicle_evidence=", ".join(evidence) or "no vehicle_status or MAV_TYPE",
        frame=frame,
        parameters=params,
        series=series,
        missing=tuple(missing),
        duration_s=duration,
        hover_thrust=float(hover) if hover is not None else None,
        hover_source="MPC_THR_HOVER" if hover is not None else "",
        rate_modes=RATE_MODES,
        messages=msgs,
        gyro_range_rad_s=gyro_range,
    )
