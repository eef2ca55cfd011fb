"""Modes, outer loops, commands and missions of the autopilot, flown on real JSBSim in one process.

The autopilot (:class:`Autopilot`) runs its real control step against the real FDM
(:class:`SimulatorStage`) with the MAVLink field quantisation of the simulator link; the
ground station's messages are real pymavlink messages handed to ``handle_gcs`` and the
answers are collected from an outbox link. The same behaviour over real sockets and
processes is in ``test_gcs_modes.py``.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.builders import resolve_controller, with_duration
from sitl_bridge.config import load_scenario
from sitl_bridge.sim.sensors import HOME, ned_to_lat_lon_deg
from sitl_bridge.stages import ControllerStage, SimulatorStage
from sitl_bridge.transport import codec, modes, wire
from sitl_bridge.transport.autopilot import Autopilot
from sitl_bridge.transport.link import LinkStats

NAN = math.nan


class Outbox:
    """A ground-station link that keeps what the autopilot sends."""

    def __init__(self) -> None:
        self.stats = LinkStats()
        self.sent: list = []

    def send(self, msg) -> None:
        self.sent.append(msg)

    def of(self, mtype: str) -> list:
        return [m for m in self.sent if m.get_type() == mtype]


class Bench:
    """Autopilot + FDM in one loop (what the two processes do in lockstep)."""

    def __init__(self, scenario: str = "hover", controller: str = "adrc", ground: bool = False, armed: bool = True,
                 params: dict | None = None) -> None:  # fmt: skip
        sc = load_scenario(scenario)
        if ground:
            sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, initial_altitude_m=0.0))
        self.scenario = with_duration(sc, 3600.0)
        self.stage = ControllerStage(self.scenario, resolve_controller(self.scenario, controller, None))
        self.sim = SimulatorStage(self.scenario)
        self.out = Outbox()
        self.ap = Autopilot(self.stage, [self.out], setpoint_source="gcs", armed=armed, params=params)
        self.s = self.sim.reset()
        self.k = 0
        self.dt = self.scenario.sim.control_dt_s

    def run(self, seconds: float, each=None) -> None:
        for _ in range(round(seconds / self.dt)):
            out = self.ap.on_state(round(self.k * self.dt * 1e6), codec.quantize_state(self.s))
            self.s = self.sim.advance(self.k, out.motor_rad_s)
            self.k += 1
            if each is not None:
                each(self)

    def send(self, msg) -> list:
        n = len(self.out.sent)
        self.ap.handle_gcs(self.out, msg)
        return self.out.sent[n:]

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        acks = [m for m in self.send(wire.command_long(1, 1, cmd, *p)) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd
        return acks[0].result

    def horizontal_m(self, n: float = 0.0, e: float = 0.0) -> float:
        return math.hypot(self.s.north_m - n, self.s.east_m - e)

    def close(self) -> None:
        self.sim.close()


def test_hover_holds_position_within_1_m_in_its_wind() -> None:
    b = Bench("hover")
    worst = [0.0, 0.0]

    def track(b: Bench) -> None:
        worst[0] = max(worst[0], b.horizontal_m())
        worst[1] = max(worst[1], abs(b.s.alt_m - 10.0))

    b.run(40.0, track)
    assert b.ap.mode is modes.LOITER
    # Without the outer loops the 3 m/s wind carried the vehicle 591 m in 186 s.
    assert worst[0] < 1.0, worst
    assert worst[1] < 0.3, worst
    assert b.horizontal_m() < 0.1
    assert math.degrees(b.s.pitch_rad) < -1.0  # leaning into the wind from the north
    b.close()


def test_takeoff_hold_land_from_the_ground_with_nan_defaults() -> None:
    b = Bench("hover", ground=True, armed=False)
    b.run(0.5)
    assert b.s.alt_m < 0.2
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_DENIED
    # MAVSDK's arm(): param2 NaN = default (not forced).
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    b.run(1.0)
    assert b.s.alt_m < 0.2  # armed on the ground: idle until a takeoff
    # Takeoff with param7 NaN: MIS_TAKEOFF_ALT above home.
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert b.ap.mode is modes.TAKEOFF
    b.run(8.0)
    assert b.ap.mode is modes.LOITER and b.s.alt_m == pytest.approx(2.5, abs=0.3)
    # Takeoff to 5 m (param7 is AMSL, as PX4).
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, HOME.alt_m + 5.0) == mavlink.MAV_RESULT_ACCEPTED
    b.run(8.0)
    assert b.s.alt_m == pytest.approx(5.0, abs=0.3) and b.horizontal_m() < 0.3
    landed = [m.landed_state for m in b.out.of("EXTENDED_SYS_STATE")]
    assert mavlink.MAV_LANDED_STATE_TAKEOFF in landed and landed[-1] == mavlink.MAV_LANDED_STATE_IN_AIR
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, NAN) == mavlink.MAV_RESULT_DENIED  # in the air
    assert b.command(mavlink.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN) == mavlink.MAV_RESULT_ACCEPTED
    b.run(12.0)
    assert not b.ap.armed and b.s.alt_m < 0.2 and b.horizontal_m() < 0.5
    assert b.out.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert "landed, disarmed" in b.ap.statustexts
    b.close()


def test_offboard_position_and_velocity_targets() -> None:
    b = Bench("hover")
    b.run(0.2)
    pos_only = 0b1101_1111_1000  # ignore velocity, acceleration, yaw rate; yaw given
    b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_only,
                                                                 8.0, -4.0, -12.0, 0, 0, 0, 0, 0, 0, 0.0, 0))  # fmt: skip
    assert b.ap.mode is modes.OFFBOARD

    def stream(b: Bench) -> None:  # a ground station sends setpoints at 20 Hz
        if b.k % 50 == 0:
            b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_only,
                                                                         8.0, -4.0, -12.0, 0, 0, 0, 0, 0, 0, 0.0, 0))  # fmt: skip

    b.run(15.0, stream)
    assert b.horizontal_m(8.0, -4.0) < 0.3 and b.s.alt_m == pytest.approx(12.0, abs=0.2)
    # Velocity north 2 m/s, height held.
    vel_only = 0b1101_1100_0111

    def stream_v(b: Bench) -> None:
        if b.k % 50 == 0:
            b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, vel_only,
                                                                         0, 0, 0, 2.0, 0.0, 0.0, 0, 0, 0, 0.0, 0))  # fmt: skip

    b.run(6.0, stream_v)
    assert b.s.vn_m_s == pytest.approx(2.0, abs=0.2) and abs(b.s.ve_m_s) < 0.2 and abs(b.s.vd_m_s) < 0.2
    # Setpoints stop: failsafe holds position.
    b.run(1.0)
    assert b.ap.mode is modes.LOITER and b.ap.failsafe
    hb = b.out.of("HEARTBEAT")[-1]  # sent at the mode change, not only at 1 Hz
    assert modes.from_custom_mode(hb.custom_mode) is modes.LOITER and hb.system_status == mavlink.MAV_STATE_CRITICAL
    here = (b.s.north_m, b.s.east_m)
    b.run(8.0)
    assert b.horizontal_m(*here) < 2.5 and abs(b.s.vn_m_s) < 0.1
    # Refused: body frames, accelerations, NaN where not ignored, a yaw rate.
    n0 = b.ap.setpoints_rejected
    for frame, mask, x in ((mavlink.MAV_FRAME_BODY_NED, pos_only, 1.0), (mavlink.MAV_FRAME_LOCAL_NED, 0b1100_0000_0000, 1.0),
                           (mavlink.MAV_FRAME_LOCAL_NED, pos_only, NAN), (mavlink.MAV_FRAME_LOCAL_NED, 0b0101_1111_1000, 1.0)):
        b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0.5))
    assert b.ap.setpoints_rejected == n0 + 4
    b.close()


def _item(seq: int, cmd: int, n: float, e: float, alt: float, p2: float = 0.0):
    lat, lon = ned_to_lat_lon_deg(n, e) if not (n == 0 and e == 0) else (0.0, 0.0)
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1,
                                                    0.0, p2, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt, 0)  # fmt: skip


def test_mission_upload_download_and_flight() -> None:
    b = Bench("hover", ground=True, armed=False)
    b.run(0.2)
    items = [
        _item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 6.0),
        _item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 15.0, 0.0, 6.0, 1.0),
        _item(2, mavlink.MAV_CMD_NAV_WAYPOINT, 15.0, 10.0, 8.0, 1.0),
        _item(3, mavlink.MAV_CMD_NAV_LAND, 15.0, 10.0, 0.0),
    ]
    # Upload: each item requested by seq, then ACCEPTED.
    replies = b.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    for it in items:
        assert replies[-1].get_type() == "MISSION_REQUEST_INT" and replies[-1].seq == it.seq
        replies = b.send(it)
    acks = [m for m in replies if m.get_type() == "MISSION_ACK"]
    assert len(acks) == 1 and acks[0].type == mavlink.MAV_MISSION_ACCEPTED
    # Download gives the same items back.
    assert b.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))[-1].count == 4
    for it in items:
        got = b.send(mavlink.MAVLink_mission_request_int_message(1, 1, it.seq, 0))[-1]
        assert (got.command, got.x, got.y, got.z) == (it.command, it.x, it.y, pytest.approx(it.z))
    # A bad upload is refused and leaves the mission as it was.
    b.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    bad = b.send(_item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, -5.0))[-1]
    assert bad.get_type() == "MISSION_ACK" and bad.type == mavlink.MAV_MISSION_INVALID_PARAM7
    assert len(b.ap.mission.items) == 4
    unsupported = mavlink.MAVLink_mission_item_int_message(1, 1, 0, 2, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1, 1500, 0, 0,
                                                           0, 0, 0, 0)  # fmt: skip
    b.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    assert b.send(unsupported)[-1].type == mavlink.MAV_MISSION_UNSUPPORTED
    # Mission mode needs an armed vehicle; then it flies the four items.
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_MISSION) == mavlink.MAV_RESULT_DENIED
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN) == mavlink.MAV_RESULT_ACCEPTED
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_MISSION) == mavlink.MAV_RESULT_ACCEPTED
    seen = set()

    def watch(b: Bench) -> None:
        if b.horizontal_m(15.0, 0.0) < 1.0 and abs(b.s.alt_m - 6.0) < 0.8:
            seen.add(1)
        if b.horizontal_m(15.0, 10.0) < 1.0 and abs(b.s.alt_m - 8.0) < 0.8:
            seen.add(2)

    b.run(45.0, watch)
    assert seen == {1, 2}
    assert [m.seq for m in b.out.of("MISSION_ITEM_REACHED")] == [0, 1, 2, 3]
    assert {m.seq for m in b.out.of("MISSION_CURRENT")} >= {0, 1, 2, 3}
    assert not b.ap.armed and b.s.alt_m < 0.2 and b.horizontal_m(15.0, 10.0) < 1.0
    assert "mission complete" in b.ap.statustexts
    # Clear.
    assert b.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))[-1].type == mavlink.MAV_MISSION_ACCEPTED
    assert b.ap.mission.items == []
    b.close()


def test_return_to_launch() -> None:
    b = Bench("hover", params={"RTL_RETURN_ALT": 15.0})
    b.run(0.2)
    mask = 0b1101_1111_1000

    def stream(b: Bench) -> None:
        if b.k % 50 == 0:
            b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, mask, 10.0, 10.0, -10.0,
                                                                         0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip

    b.run(10.0, stream)
    assert b.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH) == mavlink.MAV_RESULT_ACCEPTED
    top = [0.0]

    def watch(b: Bench) -> None:
        top[0] = max(top[0], b.s.alt_m)

    b.run(45.0, watch)
    assert top[0] == pytest.approx(15.0, abs=0.5)
    assert not b.ap.armed and b.horizontal_m() < 1.0 and b.s.alt_m < 0.2
    b.close()


def test_manual_control_stabilized_and_altitude_modes() -> None:
    b = Bench("hover")
    b.run(0.2)
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_STABILIZED, 0) == mavlink.MAV_RESULT_DENIED  # no sticks yet
    b.send(mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_STABILIZED, 0) == mavlink.MAV_RESULT_ACCEPTED

    def sticks(x: int, y: int, z: int, r: int):
        def each(b: Bench) -> None:
            if b.k % 20 == 0:  # 50 Hz, as QGroundControl's virtual joystick
                b.send(mavlink.MAVLink_manual_control_message(1, x, y, z, r, 0))

        return each

    b.run(2.0, sticks(400, -200, 500, 0))
    assert math.degrees(b.s.pitch_rad) == pytest.approx(-0.4 * 35.0, abs=1.0)  # stick forward: nose down
    assert math.degrees(b.s.roll_rad) == pytest.approx(-0.2 * 35.0, abs=1.0)
    assert b.s.vn_m_s > 1.0
    yaw0 = b.s.yaw_rad
    b.run(1.0, sticks(0, 0, 500, 300))  # yaw stick: 0.3 * 150 deg/s
    assert math.degrees(b.s.yaw_rad - yaw0) == pytest.approx(45.0, abs=8.0)
    # ALTCTL: throttle centred holds the height, up stick climbs.
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ALTCTL, 0) == mavlink.MAV_RESULT_ACCEPTED
    b.run(4.0, sticks(0, 0, 500, 0))
    alt = b.s.alt_m
    b.run(3.0, sticks(0, 0, 500, 0))
    assert abs(b.s.alt_m - alt) < 0.3
    b.run(2.0, sticks(0, 0, 1000, 0))
    assert b.s.vd_m_s == pytest.approx(-3.0, abs=0.3)
    # POSCTL: sticks centred hold the position.
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_POSCTL, 0) == mavlink.MAV_RESULT_ACCEPTED
    b.run(6.0, sticks(0, 0, 500, 0))
    here = (b.s.north_m, b.s.east_m)
    b.run(5.0, sticks(0, 0, 500, 0))
    assert b.horizontal_m(*here) < 0.3
    # Sticks stop: failsafe holds position.
    b.run(1.0)
    assert b.ap.mode is modes.LOITER and b.ap.failsafe
    assert "failsafe: manual control lost, holding position" in b.ap.statustexts
    # Hostile sticks are counted and dropped.
    n = b.ap.manual_rejected
    b.send(mavlink.MAVLink_manual_control_message(1, 5000, 0, 500, 0, 0))
    b.send(mavlink.MAVLink_manual_control_message(1, 0, 0, -500, 0, 0))
    assert b.ap.manual_rejected == n + 2
    b.close()


def test_modes_and_results_of_every_command() -> None:
    b = Bench("hover")
    b.run(0.2)
    hb = b.ap.heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and modes.from_custom_mode(hb.custom_mode) is modes.LOITER
    from pymavlink import mavutil

    for mode in modes.MODES:
        hb = wire.heartbeat(2, 12, modes.base_mode(mode, True), mode.custom_mode, 4)
        assert mavutil.mode_string_v10(hb) == mode.name  # how MAVProxy shows it
    C = mavlink
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_POSCTL, NAN) == C.MAV_RESULT_ACCEPTED  # NaN sub mode: default 0
    assert b.ap.mode is modes.POSCTL
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_OFFBOARD, 0) == C.MAV_RESULT_DENIED  # no setpoints yet
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_MISSION) == C.MAV_RESULT_DENIED  # no mission
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ACRO, 0) == C.MAV_RESULT_UNSUPPORTED
    assert b.command(C.MAV_CMD_DO_SET_MODE, 0, 0, 0) == C.MAV_RESULT_UNSUPPORTED  # no custom mode
    assert b.command(C.MAV_CMD_DO_SET_MODE, NAN, modes.MAIN_POSCTL, 0) == C.MAV_RESULT_DENIED  # base mode has no default
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_LOITER) == C.MAV_RESULT_ACCEPTED
    b.send(mavlink.MAVLink_set_mode_message(1, 1, modes.RTL.custom_mode))
    assert b.ap.mode is modes.RTL
    b.send(mavlink.MAVLink_set_mode_message(1, 1, modes.LOITER.custom_mode))
    assert b.ap.mode is modes.LOITER
    lat, lon = ned_to_lat_lon_deg(5.0, 5.0)
    assert b.command(C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, HOME.alt_m + 11.0) == C.MAV_RESULT_ACCEPTED
    b.run(10.0)
    assert b.horizontal_m(5.0, 5.0) < 0.3 and b.s.alt_m == pytest.approx(11.0, abs=0.2)
    assert b.command(C.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1) == C.MAV_RESULT_ACCEPTED
    assert b.ap.position.limits.vel_max_xy_m_s == 2.0
    assert b.command(C.MAV_CMD_DO_CHANGE_SPEED, 1, math.inf, -1) == C.MAV_RESULT_DENIED
    assert b.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, math.inf) == C.MAV_RESULT_DENIED
    assert b.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_HOME_POSITION) == C.MAV_RESULT_ACCEPTED
    home = b.out.of("HOME_POSITION")[-1]
    assert (home.latitude, home.longitude, home.altitude) == (round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7), 488000)
    assert b.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_GPS_RAW_INT, 200000) == C.MAV_RESULT_ACCEPTED
    assert b.command(C.MAV_CMD_DO_SET_SERVO, 1, 1500) == C.MAV_RESULT_UNSUPPORTED
    b.run(1.0)
    gps = b.out.of("GPS_RAW_INT")[-1]
    assert gps.fix_type == C.GPS_FIX_TYPE_3D_FIX and gps.alt == codec.alt_to_mm(b.s.alt_m)
    # COMMAND_INT with INT32_MAX x/y: position default (here).
    b.send(mavlink.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL, C.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, NAN,
                                               2**31 - 1, 2**31 - 1, NAN))  # fmt: skip
    assert b.out.sent[-1].get_type() == "COMMAND_ACK" and b.out.sent[-1].result == C.MAV_RESULT_ACCEPTED
    b.close()


def test_timesync_and_mavftp_nak() -> None:
    b = Bench("hover")
    b.run(0.5)
    r = b.send(mavlink.MAVLink_timesync_message(0, 123456789))
    assert len(r) == 1 and r[0].ts1 == 123456789 and r[0].tc1 == b.ap.t_us * 1000
    assert b.send(mavlink.MAVLink_timesync_message(5, 6)) == []  # an answer, not a request
    import struct

    req = struct.pack("<HBBBBBBI", 7, 0, 4, 14, 0, 0, 0, 0) + b"@PARAM/param.pck"
    r = b.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req.ljust(251, b"\0"))))
    seq, _, opcode, size, req_op = struct.unpack_from("<HBBBB", bytes(r[0].payload))
    assert (seq, opcode, size, req_op, r[0].payload[12]) == (8, 129, 1, 4, 10)  # NAK, ERR_FileNotFound
    b.close()


def test_parameters_say_what_flies_under_the_policy() -> None:
    b = Bench("paper-step", controller="ddpg-adrc")
    b.run(0.5)
    ctrl = b.stage.controller
    for name, axis in (("ADRC_R_WC", 0), ("ADRC_P_WC", 1)):
        pv = b.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))[-1]
        assert pv.param_value == pytest.approx(ctrl.axes[axis].wc_rad_s, rel=1e-6)  # the policy's live w_c
        assert pv.param_value != pytest.approx(22.2)
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert r[-1].get_type() == "PARAM_VALUE" and r[-1].param_value == pytest.approx(ctrl.axes[1].wc_rad_s)
    assert "policy" in b.ap.statustexts[-1]
    # Yaw is not driven by the policy: its gains can be set and fly.
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_Y_WC", 8.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert r[-1].param_value == pytest.approx(8.0) and ctrl.axes[2].wc_rad_s == 8.0
    # Settings read at start say so.
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"CTRL_TYPE", 0, mavlink.MAV_PARAM_TYPE_INT32))
    assert r[-1].param_value == 2 and "read at start" in b.ap.statustexts[-1]
    b.close()


def test_mpc_has_its_own_ctrl_type_and_no_nan_telemetry() -> None:
    b = Bench("paper-step", controller="mpc")
    b.run(0.3)
    assert b.ap.params["CTRL_TYPE"] == 3
    gains = b.out.of("NAMED_VALUE_FLOAT")
    assert gains and all(math.isfinite(m.value) for m in gains)
    assert {m.name for m in gains} == {"b_roll", "b_pitch", "b_yaw"}
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert r[-1].param_value == pytest.approx(22.2) and "no w_c" in b.ap.statustexts[-1]
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_B", 14.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert r[-1].param_value == pytest.approx(14.0) and b.stage.controller.axes[1].b == 14.0
    b.close()


def test_a_failed_change_cannot_leave_table_and_controller_disagreeing() -> None:
    b = Bench("hover")
    ctrl = b.stage.controller
    calls = []

    def breaks_half_way(name: str, value: float) -> bool:
        calls.append((name, value))
        raise RuntimeError("applied half, then failed")

    b.ap.params.on_change(breaks_half_way)
    # The autopilot's callback applies w_c = 30, the next one raises: the rollback sets 22.2 back.
    r = b.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32))
    assert r[-1].param_value == pytest.approx(22.2) and ctrl.axes[1].wc_rad_s == pytest.approx(22.2)
    assert calls == [("ADRC_P_WC", 30.0), ("ADRC_P_WC", pytest.approx(22.2))]
    assert b.ap.params.faults == 1  # the broken callback's own rollback raised too, and was counted
    # If the rollback cannot undo the controller, the table still reports what flies.
    ctrl.axes[1].set_gains(ctrl.axes[1].b, 27.0)
    pv = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"ADRC_P_WC", -1))[-1]
    assert pv.param_value == pytest.approx(27.0) and b.ap.params["ADRC_P_WC"] == pytest.approx(27.0)
    b.close()
