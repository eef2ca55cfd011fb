"""Telemetry beyond the attitude streams: GPS_RAW_INT, HOME_POSITION and BATTERY_STATUS.

The simulated GPS reports the simulator's true position (no GPS error model here): fix type
3D, 12 satellites, HDOP/VDOP 0.8, accuracies 0.5 m horizontal and 0.8 m vertical (what a
good u-blox M8 reports in open sky), ground speed and course from the NED velocity. Home is
the ground point below the start (the NED origin's level), as PX4 sets it at arming.

The battery: with a scenario's ``[realism.battery]`` the simulator measures its pack as a
power module or smart battery would and sends BATTERY_STATUS on the simulator link
(:func:`battery_status`, :data:`SIM_BATTERY_RATE_HZ` of sim time); the autopilot reads it
back (:func:`battery_from_message`) and reports it to the ground stations: BATTERY_STATUS
and SYS_STATUS ``voltage_battery``, ``current_battery``, ``battery_remaining``. The sag is
physics on the simulator's side (it lowers the rotors' top speed), so the one pack lives
there; PX4 SITL instead simulates a battery inside the autopilot, and a real HIL link has no
battery field. Without a battery nothing is sent and SYS_STATUS says "unknown" (current and
remaining -1).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.sensors import HOME, Home
from sitl_bridge.transport import codec

#: GPS quality figures the simulated receiver reports (see the module docstring).
GPS_SATELLITES = 12
GPS_DOP = 0.8
GPS_H_ACC_M = 0.5
GPS_V_ACC_M = 0.8

#: Rate at which the simulator sends BATTERY_STATUS to the autopilot, Hz of sim time.
SIM_BATTERY_RATE_HZ = 10
#: Charge-state thresholds of the remaining charge, 0..1: PX4's BAT_LOW_THR, BAT_CRIT_THR and
#: BAT_EMERGEN_THR defaults.
BATTERY_LOW = 0.15
BATTERY_CRITICAL = 0.07
BATTERY_EMERGENCY = 0.05
#: BATTERY_STATUS ``voltages``: unused cells (and ``temperature``: unknown).
_UINT16_MAX = 65535
_INT16_MAX = 32767


class BatteryReading(NamedTuple):
    """A pack as measured: terminal voltage V, current A, charge used A h, remaining 0..1."""

    voltage_v: float
    current_a: float
    consumed_ah: float
    remaining: float


def battery_status(b: BatteryReading, battery_id: int = 0) -> Any:
    """BATTERY_STATUS of a reading: pack voltage in cell 0 (mV, the cells are not modelled
    apart), current cA, consumed mAh, remaining %, the charge state from :data:`BATTERY_LOW`
    and the thresholds below it; temperature and energy unknown."""
    mv = codec.clamp_int(b.voltage_v * 1000.0, 0, _UINT16_MAX - 1)
    rest = codec.clamp_int(b.voltage_v * 1000.0 - mv, 0, _UINT16_MAX - 1)
    cells = [mv, rest if rest > 0 else _UINT16_MAX] + [_UINT16_MAX] * 8  # above 65.534 V cell 1 holds the rest
    r = b.remaining
    if r > BATTERY_LOW:
        state = mavlink.MAV_BATTERY_CHARGE_STATE_OK
    elif r > BATTERY_CRITICAL:
        state = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
    elif r > BATTERY_EMERGENCY:
        state = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
    else:
        state = mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    return mavlink.MAVLink_battery_status_message(
        battery_id, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, _INT16_MAX, cells,
        codec.clamp_int(b.current_a * 100.0, -1, _INT16_MAX), codec.clamp_int(b.consumed_ah * 1000.0, 0, 2**31 - 1), -1,
        codec.clamp_int(r * 100.0, 0, 100), 0, state, [0, 0, 0, 0], 0, 0,
    )  # fmt: skip


def battery_from_message(msg: Any) -> BatteryReading | None:
    """The reading a BATTERY_STATUS carries (:func:`battery_status`'s fields), or None when it has
    no usable voltage or remaining charge (a message from another sender: counted and dropped)."""
    v = msg.voltages
    if not v or v[0] in (_UINT16_MAX, 0) or not 0 <= msg.battery_remaining <= 100:
        return None
    mv = v[0] + (v[1] if len(v) > 1 and v[1] != _UINT16_MAX and v[0] == _UINT16_MAX - 1 else 0)
    current = msg.current_battery * 0.01 if msg.current_battery >= 0 else math.nan
    consumed = msg.current_consumed * 1e-3 if msg.current_consumed >= 0 else math.nan
    return BatteryReading(mv * 1e-3, current, consumed, msg.battery_remaining * 0.01)


def sys_status_battery(msg: Any, b: BatteryReading | None) -> Any:
    """SYS_STATUS ``msg`` with the battery fields of reading ``b`` (mV, cA, %): unknown without one."""
    if b is None:
        return msg
    msg.voltage_battery = codec.clamp_int(b.voltage_v * 1000.0, 0, _UINT16_MAX - 1)
    msg.current_battery = codec.clamp_int(b.current_a * 100.0, 0, _INT16_MAX) if b.current_a == b.current_a else -1
    msg.battery_remaining = codec.clamp_int(b.remaining * 100.0, 0, 100)
    return msg


def gps_raw_int(s: VehicleState, time_usec: int, home: Home = HOME) -> Any:
    """GPS_RAW_INT of the true position (degE7, mm AMSL, cm/s, cdeg, mm accuracies)."""
    lat_e7, lon_e7 = codec.ned_to_lat_lon_e7(s.north_m, s.east_m, home)
    speed = math.hypot(s.vn_m_s, s.ve_m_s)
    cog = round(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) * 100.0) % 36000 if speed > 0.1 else 65535
    dop = round(GPS_DOP * 100)
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec, mavlink.GPS_FIX_TYPE_3D_FIX, lat_e7, lon_e7, codec.alt_to_mm(s.alt_m, home), dop, dop,
        codec.clamp_int(speed * 100.0, 0, 65534), cog, GPS_SATELLITES, codec.alt_to_mm(s.alt_m, home),
        round(GPS_H_ACC_M * 1000), round(GPS_V_ACC_M * 1000), 100, 0, 0,
    )  # fmt: skip


def home_position(north_m: float, east_m: float, time_usec: int, home: Home = HOME) -> Any:
    """HOME_POSITION of the ground point (north_m, east_m) of the local frame (degE7, mm AMSL; local x, y, z in m)."""
    lat_e7, lon_e7 = codec.ned_to_lat_lon_e7(north_m, east_m, home)
    return mavlink.MAVLink_home_position_message(
        lat_e7, lon_e7, codec.alt_to_mm(0.0, home), north_m, east_m, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec
    )
