"""A MAVLink telemetry log written with pymavlink's own encoder, shaped like an ArduCopter 3.5
AUTO mission as a ground station records it: armed, climbs to 20 m above home, VFR_HUD
throttle 36 % in the air, ATTITUDE at 10 Hz, attitude targets in NAV_CONTROLLER_OUTPUT, servo
outputs, no EXTENDED_SYS_STATE and no ATTITUDE_TARGET. Shorter than the 23-minute original
(the behaviour under test does not depend on the length)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np

#: Phases, s: disarmed on the ground, armed at idle, climb, mission, descent, landed, disarmed.
T_ARM, T_CLIMB, T_TOP, T_DESCEND, T_LAND, T_DISARM, T_END = 10.0, 15.0, 20.0, 100.0, 108.0, 111.0, 115.0
#: The vehicle's attitude follows the target this late, s.
LAG_S = 0.4
AUTO, STABILIZE = 3, 0


def write_ardu_auto_tlog(path: Path) -> Path:
    """Write the log; returns ``path``."""
    from pymavlink.dialects.v10 import ardupilotmega as m

    class _F:
        def write(self, b):  # pymavlink wants a file; the bytes are taken from pack()
            pass

    veh = m.MAVLink(_F(), srcSystem=1, srcComponent=1)
    gcs = m.MAVLink(_F(), srcSystem=255, srcComponent=190)
    out = bytearray()

    def put(t: float, mav, msg) -> None:
        out.extend(struct.pack(">Q", int(1.5e15 + t * 1e6)) + msg.pack(mav))

    def height(t: float) -> float:
        if t < T_CLIMB or t >= T_LAND:
            return 0.0
        if t < T_TOP:
            return 20.0 * (t - T_CLIMB) / (T_TOP - T_CLIMB)
        if t < T_DESCEND:
            return 20.0
        return 20.0 * (T_LAND - t) / (T_LAND - T_DESCEND)

    def target(t: float) -> tuple[float, float, float]:
        """Roll, pitch, yaw targets, deg."""
        if not (T_TOP <= t < T_DESCEND):
            return 0.0, 0.0, 90.0
        return 6.0 * math.sin(2 * math.pi * 0.2 * t), -8.0 * math.sin(2 * math.pi * 0.13 * t), 90.0

    put(0.0, veh, m.MAVLink_statustext_message(6, b"APM:Copter V3.5.0 (d9a3b0a4)"))
    for k in range(int(T_END * 10)):
        t = k / 10.0
        armed = T_ARM <= t < T_DISARM
        flying = T_CLIMB <= t < T_LAND
        if k % 10 == 0:
            base = 0x59 | (128 if armed else 0)
            put(t, veh, m.MAVLink_heartbeat_message(2, 3, base, AUTO if armed else STABILIZE, 4, 3))
            put(t + 0.01, gcs, m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        r, p, y = (math.radians(a) for a in target(t - LAG_S))
        put(t, veh, m.MAVLink_attitude_message(int(t * 1e3), r, p, y, 0.0, 0.0, 0.0))
        tr, tp, ty = target(t)
        put(t + 0.02, veh, m.MAVLink_nav_controller_output_message(tr, tp, int(ty), int(ty), 0, 0.0, 0.0, 0.0))
        thr = 36 if flying else (10 if armed else 0)
        h = height(t)
        put(t + 0.03, veh, m.MAVLink_vfr_hud_message(0.0, 0.0, 90, thr, 100.0 + h, 0.0))
        put(t + 0.04, veh, m.MAVLink_global_position_int_message(int(t * 1e3), 0, 0, int((100 + h) * 1e3), int(h * 1e3),
                                                                 0, 0, 0, 9000))  # fmt: skip
        pwm = 1000 + (400 if flying else (150 if armed else 0)) + np.array([10, -10, 5, -5]) * flying
        put(t + 0.05, veh, m.MAVLink_servo_output_raw_message(int(t * 1e6) & 0xFFFFFFFF, 0, *[int(v) for v in pwm],
                                                              1500, 1500, 1500, 1500))  # fmt: skip
    path.write_bytes(bytes(out))
    return path
