"""MAVLink messages: everything that builds pymavlink's message classes, and MAVLink 2 signing.

On top of :mod:`sitl_bridge.transport.codec` (which owns every unit and field encoding and
imports no pymavlink):

* message builders (``encode_*``, :func:`heartbeat`, :func:`statustext`, ...) that turn SI
  values into pymavlink ``common`` (MAVLink 2) messages, for the ground-station links and
  as the reference the lockstep's fast framing (:mod:`sitl_bridge.transport.hil_frames`) is
  tested against byte for byte;
* signing of the ground-station links (:func:`install_signing`).
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState
from sitl_bridge.sim.sensors import (
    HOME,
    Home,
)
from sitl_bridge.transport import codec

_mav = mavlink


# ---------------------------------------------------------------- message builders


def encode_state(state: VehicleState, home: Home = HOME) -> tuple[Any, Any]:
    """VehicleState -> (HIL_STATE_QUATERNION, HIL_SENSOR) messages."""
    f = codec.state_fields(state, home)
    return fields_to_messages(f)


def fields_to_messages(f: codec.StateFields) -> tuple[Any, Any]:
    """Build the two pymavlink messages from wire-typed fields."""
    hsq = _mav.MAVLink_hil_state_quaternion_message(
        f.time_usec,
        list(f.q),
        f.rates[0],
        f.rates[1],
        f.rates[2],
        f.lat_e7,
        f.lon_e7,
        f.alt_mm,
        f.vel_cm_s[0],
        f.vel_cm_s[1],
        f.vel_cm_s[2],
        f.ground_speed_cm_s,
        f.ground_speed_cm_s,
        f.acc_mg[0],
        f.acc_mg[1],
        f.acc_mg[2],
    )
    sensor = _mav.MAVLink_hil_sensor_message(
        f.time_usec,
        f.acc_m_s2[0],
        f.acc_m_s2[1],
        f.acc_m_s2[2],
        f.rates[0],
        f.rates[1],
        f.rates[2],
        f.mag_gauss[0],
        f.mag_gauss[1],
        f.mag_gauss[2],
        f.abs_pressure_hpa,
        0.0,
        f.pressure_alt_m,
        f.temperature_c,
        codec.HIL_SENSOR_FIELDS_ALL,
        0,
    )
    return hsq, sensor


def encode_actuators(time_usec: int, motor_rad_s: tuple[float, ...], armed: bool, lockstep: bool = True) -> Any:
    """Rotor commands -> HIL_ACTUATOR_CONTROLS answering the state of ``time_usec``."""
    controls, mode, flags = codec.actuator_fields(motor_rad_s, armed, lockstep)
    return _mav.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, flags)


def encode_attitude_target_set(sp: AttitudeSetpoint, time_boot_ms: int, target_system: int = 1, target_component: int = 1) -> Any:
    """AttitudeSetpoint -> SET_ATTITUDE_TARGET (thrust None -> type_mask bit 64)."""
    q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
    mask = codec.ATT_IGNORE_ROLL_RATE | codec.ATT_IGNORE_PITCH_RATE | codec.ATT_IGNORE_YAW_RATE
    thrust = 0.0
    if sp.thrust is None:
        mask |= codec.ATT_IGNORE_THRUST
    else:
        thrust = sp.thrust
    return _mav.MAVLink_set_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, mask, list(q), 0.0, 0.0, 0.0, thrust
    )


def encode_attitude_target(sp: AttitudeSetpoint, time_boot_ms: int) -> Any:
    """Setpoint in use -> ATTITUDE_TARGET."""
    q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
    mask = codec.ATT_IGNORE_ROLL_RATE | codec.ATT_IGNORE_PITCH_RATE | codec.ATT_IGNORE_YAW_RATE
    if sp.thrust is None:
        mask |= codec.ATT_IGNORE_THRUST
    return _mav.MAVLink_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, mask, list(q), 0.0, 0.0, 0.0, 0.0 if sp.thrust is None else sp.thrust
    )


def encode_attitude(state: VehicleState, time_boot_ms: int) -> Any:
    """ATTITUDE (Euler angles rad, rates rad/s)."""
    return _mav.MAVLink_attitude_message(
        time_boot_ms & 0xFFFFFFFF, state.roll_rad, state.pitch_rad, state.yaw_rad, state.p_rad_s, state.q_rad_s, state.r_rad_s
    )


def encode_attitude_quaternion(state: VehicleState, time_boot_ms: int) -> Any:
    """ATTITUDE_QUATERNION (w, x, y, z; rates rad/s)."""
    return _mav.MAVLink_attitude_quaternion_message(
        time_boot_ms & 0xFFFFFFFF, state.qw, state.qx, state.qy, state.qz, state.p_rad_s, state.q_rad_s, state.r_rad_s, [0.0] * 4
    )


def encode_global_position(state: VehicleState, time_boot_ms: int, home: Home = HOME) -> Any:
    """GLOBAL_POSITION_INT (degE7, mm AMSL and relative, cm/s, heading cdeg)."""
    lat_e7, lon_e7 = codec.ned_to_lat_lon_e7(state.north_m, state.east_m, home)
    hdg = codec.heading_cdeg(state.yaw_rad)
    return _mav.MAVLink_global_position_int_message(
        time_boot_ms & 0xFFFFFFFF,
        lat_e7,
        lon_e7,
        codec.alt_to_mm(state.alt_m, home),
        codec.clamp_int(state.alt_m * 1000.0, -(2**31), 2**31 - 1),
        codec.m_s_to_cm_s(state.vn_m_s),
        codec.m_s_to_cm_s(state.ve_m_s),
        codec.m_s_to_cm_s(state.vd_m_s),
        hdg,
    )


def encode_local_position(state: VehicleState, time_boot_ms: int) -> Any:
    """LOCAL_POSITION_NED (m, m/s)."""
    return _mav.MAVLink_local_position_ned_message(
        time_boot_ms & 0xFFFFFFFF, state.north_m, state.east_m, state.down_m, state.vn_m_s, state.ve_m_s, state.vd_m_s
    )


def encode_servo_output(motor_rad_s: tuple[float, ...], time_usec: int) -> Any:
    """SERVO_OUTPUT_RAW: rotor commands as PWM 1000..2000 us on servos 1..4."""
    pwm = [codec.rotor_to_pwm_us(w) for w in motor_rad_s[:4]] + [0] * 12
    return _mav.MAVLink_servo_output_raw_message(time_usec & 0xFFFFFFFF, 0, *pwm)


def boot_ms(time_usec: int) -> int:
    """uint32 ``time_boot_ms`` of a simulation time stamp in us."""
    return (time_usec // 1000) & 0xFFFFFFFF


def statustext(severity: int, text: str) -> Any:
    """STATUSTEXT (text cut to the field's 50 ASCII characters)."""
    return _mav.MAVLink_statustext_message(severity, text[:50].encode("ascii", errors="replace"), 0, 0)


def heartbeat(mav_type: int, autopilot: int, base_mode: int, custom_mode: int, system_status: int) -> Any:
    """HEARTBEAT (MAVLink version 3)."""
    return _mav.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, system_status, 3)


def extended_sys_state(landed_state: int) -> Any:
    """EXTENDED_SYS_STATE (a multicopter: VTOL state undefined) with MAV_LANDED_STATE ``landed_state``."""
    return _mav.MAVLink_extended_sys_state_message(_mav.MAV_VTOL_STATE_UNDEFINED, landed_state)


def command_ack(command: int, result: int) -> Any:
    """COMMAND_ACK."""
    return _mav.MAVLink_command_ack_message(command, result, 0, 0, 0, 0)


def command_long(target_system: int, target_component: int, command: int, *params: float) -> Any:
    """COMMAND_LONG with up to seven params (missing ones 0)."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return _mav.MAVLink_command_long_message(target_system, target_component, command, 0, *p[:7])


def named_value_float(time_usec: int, name: str, value: float) -> Any:
    """NAMED_VALUE_FLOAT (name cut to 10 ASCII characters)."""
    return _mav.MAVLink_named_value_float_message(boot_ms(time_usec), name[:10].encode("ascii"), value)


def sys_status(sensors: int, dropped: int, received: int, voltage_mv: int = 12600, health: int | None = None) -> Any:
    """SYS_STATUS with the drop count in ``errors_comm`` and the drop rate (c%) in ``drop_rate_comm``.

    ``health`` (default: all present sensors healthy) is ``onboard_control_sensors_health``.
    """
    total = dropped + received
    rate = round(10000 * dropped / total) if total else 0
    return _mav.MAVLink_sys_status_message(
        sensors, sensors, sensors if health is None else health, 0, voltage_mv, -1, -1, min(rate, 10000),
        min(dropped, 65535), 0, 0, 0, 0,
    )  # fmt: skip


def autopilot_version(version: str, capabilities: int, uid: int) -> Any:
    """AUTOPILOT_VERSION with ``flight_sw_version`` from a ``major.minor.patch`` string (type DEV)."""
    major, minor, patch = (int(x) for x in (version.split(".") + ["0", "0"])[:3])
    sw = (major << 24) | (minor << 16) | (patch << 8) | _mav.FIRMWARE_VERSION_TYPE_DEV
    return _mav.MAVLink_autopilot_version_message(capabilities, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18)


# ---------------------------------------------------------------- MAVLink 2 signing

#: Signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC.
SIGNING_EPOCH_S = 1420070400
#: A stream never seen before is accepted only if its timestamp is at most this old, s.
SIGNING_NEW_STREAM_WINDOW_S = 60.0
_SIG_TS = struct.Struct("<Q")


def signing_timestamp_now() -> int:
    """The current signing timestamp: 10 us units since 2015-01-01 UTC."""
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def install_signing(mav: Any, secret: bytes, link_id: int = 0) -> None:
    """Sign every frame ``mav`` packs and accept only validly signed, fresh frames.

    pymavlink's own check updates a stream's timestamp *before* it compares the signature,
    so one forged frame with a far-future timestamp would lock the real sender out; the check
    installed here verifies the signature (constant time) first, then rejects a timestamp
    not newer than the last one of that (link, system, component) stream (a replay), and a
    new stream whose timestamp is more than :data:`SIGNING_NEW_STREAM_WINDOW_S` old. The
    verdict of the last rejected frame is kept for :func:`signature_verdict`.
    """
    sig = mav.signing
    sig.secret_key = bytes(secret)
    sig.sign_outgoing = True
    sig.allow_unsigned_callback = None
    sig.link_id = link_id & 0xFF
    sig.timestamp = signing_timestamp_now()
    if isinstance(sig.stream_timestamps, dict):  # emptied in place: a FrameSigner holds this dict
        sig.stream_timestamps.clear()
    else:
        sig.stream_timestamps = {}
    mav.sitl_sig_verdict = ""

    def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        key = sig.secret_key
        if key is None or len(msgbuf) < 13 + 12:
            mav.sitl_sig_verdict = "bad_signature"
            return False
        expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            mav.sitl_sig_verdict = "bad_signature"
            return False
        timestamp = _SIG_TS.unpack(bytes(msgbuf[-12:-6]) + b"\0\0")[0]
        stream = (msgbuf[-13], src_system, src_component)
        last = sig.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            mav.sitl_sig_verdict = "replayed"
            return False
        if last is None and timestamp + int(SIGNING_NEW_STREAM_WINDOW_S * 1e5) < max(sig.timestamp, signing_timestamp_now()):
            mav.sitl_sig_verdict = "replayed"
            return False
        sig.stream_timestamps[stream] = timestamp
        return True

    mav.check_signature = check_signature


def advance_signing_clock(mav: Any) -> None:
    """Keep the outgoing signing timestamp at least at wall-clock time (it must not go back)."""
    now = signing_timestamp_now()
    if mav.signing.timestamp < now:
        mav.signing.timestamp = now


def signature_verdict(mav: Any, frame_bytes: bytes | bytearray) -> str:
    """Why a signed link rejected a frame: ``mavlink1``, ``unsigned``, ``replayed`` or ``bad_signature``."""
    if not frame_bytes or frame_bytes[0] != mavlink.PROTOCOL_MARKER_V2:
        return "mavlink1"
    if len(frame_bytes) < 3 or not frame_bytes[2] & mavlink.MAVLINK_IFLAG_SIGNED:
        return "unsigned"
    return getattr(mav, "sitl_sig_verdict", "") or "bad_signature"
