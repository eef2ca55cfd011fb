"""Flight modes: PX4's custom-mode convention, emulated faithfully.

Why PX4's and not our own table: a HEARTBEAT's ``custom_mode`` means nothing by itself;
each ground station decodes it by the ``autopilot`` field. With MAV_AUTOPILOT_GENERIC
pymavlink (MAVProxy) reads it as an ArduCopter mode number (custom mode 0 shows as
"STABILIZE", 2 as "ALT_HOLD") and MAVSDK and QGroundControl have no table at all. PX4's
encoding (MAV_AUTOPILOT_PX4, ``custom_mode = main << 16 | sub << 24``) is decoded and *set*
by all three (MAVProxy's ``mode`` command sends MAV_CMD_DO_SET_MODE with main and sub mode in
param2 and param3, MAVSDK's ``offboard.start()``, ``action.hold()`` and ``mission.start_mission()``
do the same), so we declare MAV_AUTOPILOT_PX4 and implement the modes it names with their
PX4 meaning:

==================  ===========  ===========================================================
mode                main / sub   here
==================  ===========  ===========================================================
STABILIZED          7 / 0        MANUAL_CONTROL sticks to roll, pitch, yaw rate and collective
ALTCTL              2 / 0        sticks to roll, pitch, yaw rate; throttle stick to climb rate
POSCTL              3 / 0        sticks to horizontal velocity, climb rate, yaw rate; centred: hold
OFFBOARD            6 / 0        SET_ATTITUDE_TARGET (the ADRC under study, "attitude") or
                                 SET_POSITION_TARGET_LOCAL_NED (position, velocity or both)
AUTO_TAKEOFF        4 / 2        climb to the takeoff altitude above the takeoff point, then LOITER
AUTO_LOITER         4 / 3        hold position ("Hold"; the mode before any setpoint, failsafe)
AUTO_MISSION        4 / 4        fly the uploaded mission
AUTO_RTL            4 / 5        climb to RTL_RETURN_ALT, fly home, land
AUTO_LAND           4 / 6        descend at MPC_LAND_SPEED, disarm on the ground
==================  ===========  ===========================================================

MANUAL (1), ACRO (5) and the other AUTO sub-modes are refused (MAV_RESULT_UNSUPPORTED for
DO_SET_MODE). Base-mode flags are PX4's (``pymavlink.mavutil.px4_map``). The lockstep ``run``
(scenario command profile) reports OFFBOARD: it is the attitude-setpoint mode.
"""

from __future__ import annotations

from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink

MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_TAKEOFF = 2
SUB_LOITER = 3
SUB_MISSION = 4
SUB_RTL = 5
SUB_LAND = 6


class Mode(NamedTuple):
    """One flight mode: PX4 main and sub mode and its name as pymavlink and QGC show it."""

    main: int
    sub: int
    name: str

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode (PX4's ``px4_custom_mode`` union as uint32)."""
        return (self.main << 16) | (self.sub << 24)


STABILIZED = Mode(MAIN_STABILIZED, 0, "STABILIZED")
ALTCTL = Mode(MAIN_ALTCTL, 0, "ALTCTL")
POSCTL = Mode(MAIN_POSCTL, 0, "POSCTL")
OFFBOARD = Mode(MAIN_OFFBOARD, 0, "OFFBOARD")
TAKEOFF = Mode(MAIN_AUTO, SUB_TAKEOFF, "TAKEOFF")
LOITER = Mode(MAIN_AUTO, SUB_LOITER, "LOITER")
MISSION = Mode(MAIN_AUTO, SUB_MISSION, "MISSION")
RTL = Mode(MAIN_AUTO, SUB_RTL, "RTL")
LAND = Mode(MAIN_AUTO, SUB_LAND, "LAND")

MODES = (STABILIZED, ALTCTL, POSCTL, OFFBOARD, TAKEOFF, LOITER, MISSION, RTL, LAND)
BY_NAME = {m.name: m for m in MODES}
_BY_IDS = {(m.main, m.sub): m for m in MODES}
#: Modes flown by MANUAL_CONTROL sticks.
MANUAL_MODES = (STABILIZED, ALTCTL, POSCTL)
#: Modes that need the position controller.
POSITION_MODES = (POSCTL, TAKEOFF, LOITER, MISSION, RTL, LAND)

_F = mavlink
_AUTO_FLAGS = _F.MAV_MODE_FLAG_AUTO_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED | _F.MAV_MODE_FLAG_GUIDED_ENABLED
_MANUAL_FLAGS = _F.MAV_MODE_FLAG_STABILIZE_ENABLED | _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode of ``mode`` as PX4 sends it (plus HIL_ENABLED: we are a simulation)."""
    flags = _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _F.MAV_MODE_FLAG_HIL_ENABLED
    flags |= _MANUAL_FLAGS if mode in MANUAL_MODES else _AUTO_FLAGS
    if armed:
        flags |= _F.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def from_ids(main: int, sub: int) -> Mode | None:
    """The mode of PX4 main/sub ids (None: not one we fly). AUTO with sub 0 is LOITER (as PX4)."""
    if main == MAIN_AUTO and sub == 0:
        return LOITER
    if main != MAIN_AUTO:
        sub = 0
    return _BY_IDS.get((main, sub))


def from_custom_mode(custom_mode: int) -> Mode | None:
    """The mode of a SET_MODE/HEARTBEAT ``custom_mode`` (None: not one we fly)."""
    return from_ids((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
