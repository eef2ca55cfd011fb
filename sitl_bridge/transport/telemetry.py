"""Telemetry a map needs beyond the attitude streams: GPS_RAW_INT and HOME_POSITION.

The simulated GPS reports the simulator's true position (no GPS error model here): fix type
3D, 12 satellites, HDOP/VDOP 0.8, accuracies 0.5 m horizontal and 0.8 m vertical (what a
good u-blox M8 reports in open sky), ground speed and course from the NED velocity. Home is
the ground point below the start (the NED origin's level), as PX4 sets it at arming.
BATTERY_STATUS is not sent: this simulator has no battery model (SYS_STATUS carries no
battery state either: ``battery_remaining`` -1, unknown).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.sensors import HOME, Home
from sitl_bridge.transport import codec

#: GPS quality figures the simulated receiver reports (see the module docstring).
GPS_SATELLITES = 12
GPS_DOP = 0.8
GPS_H_ACC_M = 0.5
GPS_V_ACC_M = 0.8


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
