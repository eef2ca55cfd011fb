"""Ground stations fly ``up --no-pilot`` through the modes: MAVSDK, pymavlink, two vehicles (real processes).

Every step is asserted from the vehicle's own telemetry, as a ground station sees it.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.sim.sensors import HOME, lat_lon_deg_to_ned, ned_to_lat_lon_deg
from sitl_bridge.transport import modes
from sitl_bridge.transport.addresses import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
NAN = math.nan


def start_up(tmp_path: Path, gcs_port: int, *extra: str, ground: bool = True, name: str = "run") -> subprocess.Popen:
    override = tmp_path / "ground.toml"
    override.write_text("[sim]\ninitial_altitude_m = 0.0\n")
    cmd = [sys.executable, "-m", "sitl_bridge", "up", "hover", "--no-pilot", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
           "--duration", "600", "--out", str(tmp_path / name), "--controller", "adrc", *extra]  # fmt: skip
    if ground:
        cmd += ["--override", str(override)]
    if "--sim-port" not in extra and "--instance" not in extra:
        cmd += ["--sim-port", str(free_udp_port())]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def until(cond, timeout_s: float, what: str, poll_s: float = 0.1):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(poll_s)
    raise AssertionError(f"{what}: not within {timeout_s} s")


# ---------------------------------------------------------------- MAVSDK

def test_mavsdk_flies_the_whole_sequence(tmp_path) -> None:
    pytest.importorskip("mavsdk", reason="MAVSDK-Python (a test extra) is not installed")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    port = free_udp_port()
    up = start_up(tmp_path, port, "--speed", "2")
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = sdk.first_autopilot(60.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel, act, off, mis = Telemetry(system), Action(system), Offboard(system), Mission(system)

        def ned():
            p = tel.position()
            n, e = lat_lon_deg_to_ned(p.latitude_deg, p.longitude_deg)
            return n, e, p.relative_altitude_m

        until(lambda: math.isfinite(tel.position().latitude_deg), 60, "a position (the simulator flying)")
        until(lambda: tel.flight_mode() == FlightMode.HOLD, 30, "HOLD (LOITER) before anything")
        assert not tel.armed() and not tel.in_air()
        act.arm()  # COMPONENT_ARM_DISARM with param2 NaN
        until(tel.armed, 10, "armed")
        act.set_takeoff_altitude(5.0)  # the parameter MIS_TAKEOFF_ALT
        act.takeoff()
        until(lambda: abs(ned()[2] - 5.0) < 0.3 and tel.flight_mode() == FlightMode.HOLD, 30, "takeoff to 5 m")
        assert tel.in_air()
        n0, e0, _ = ned()
        time.sleep(2.0)  # hold position
        n, e, alt = ned()
        assert math.hypot(n - n0, e - e0) < 0.5 and abs(alt - 5.0) < 0.3
        # Goto in offboard: 10 m north, 5 m east, 8 m up.
        off.set_position_ned(PositionNedYaw(10.0, 5.0, -8.0, 0.0))
        off.start()
        until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 10, "OFFBOARD")
        until(lambda: math.hypot(ned()[0] - 10.0, ned()[1] - 5.0) < 0.5 and abs(ned()[2] - 8.0) < 0.3, 60, "offboard goto")
        off.stop()
        until(lambda: tel.flight_mode() == FlightMode.HOLD, 10, "HOLD after offboard")
        # A 4-waypoint mission.
        wps = [(20.0, 5.0, 8.0), (20.0, 20.0, 10.0), (5.0, 20.0, 10.0), (5.0, 5.0, 6.0)]
        items = []
        for wn, we, wa in wps:
            lat, lon = ned_to_lat_lon_deg(wn, we)
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=wa, speed_m_s=NAN,
                                     is_fly_through=False, acceptance_radius_m=1.0))  # fmt: skip
        mis.upload_mission(MissionPlan(items))
        assert len(mis.download_mission().mission_items) == 4
        mis.start_mission()
        until(lambda: tel.flight_mode() == FlightMode.MISSION, 10, "MISSION")
        until(mis.is_mission_finished, 120, "mission finished")
        n, e, alt = ned()
        assert math.hypot(n - 5.0, e - 5.0) < 1.5 and abs(alt - 6.0) < 1.0
        # Return, then land over home, disarm.
        act.return_to_launch()
        until(lambda: tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 10, "RTL")
        until(lambda: math.hypot(*ned()[:2]) < 2.0, 60, "back over home")
        act.land()
        until(lambda: tel.flight_mode() == FlightMode.LAND, 10, "LAND")
        until(lambda: not tel.in_air() and ned()[2] < 0.3, 60, "landed")
        until(lambda: not tel.armed(), 10, "disarmed after landing")
        act.disarm()  # already disarmed: accepted
        assert math.hypot(*ned()[:2]) < 2.0
    finally:
        sdk.destroy()
        stop(up)


# ---------------------------------------------------------------- pymavlink


class Gcs:
    """A ground station on a raw UDP socket with pymavlink's codec; answers go to each vehicle's address."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.addr: dict[int, tuple[str, int]] = {}
        self.last: dict[tuple[int, str], object] = {}
        self.acks: list = []
        self.texts: list[str] = []

    def pump(self, seconds: float = 0.05) -> None:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                sysid = m.get_srcSystem()
                self.addr[sysid] = addr
                self.last[(sysid, m.get_type())] = m
                if m.get_type() == "COMMAND_ACK":
                    self.acks.append((sysid, m))
                elif m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)

    def send(self, sysid: int, msg) -> None:
        self.sock.sendto(bytes(msg.pack(self.mav)), self.addr[sysid])
        self.mav.seq = (self.mav.seq + 1) % 256

    def command(self, sysid: int, cmd: int, *params: float) -> int:
        p = list(params) + [NAN] * (7 - len(params))  # unused params NaN, as MAVSDK sends them
        self.acks.clear()
        self.send(sysid, mavlink.MAVLink_command_long_message(sysid, 1, cmd, 0, *p))
        t_end = time.monotonic() + 5
        while time.monotonic() < t_end:
            self.pump()
            for s, a in self.acks:
                if s == sysid and a.command == cmd:
                    return a.result
        raise AssertionError(f"no COMMAND_ACK for {cmd} from {sysid}")

    def pos(self, sysid: int) -> tuple[float, float, float]:
        m = self.last[(sysid, "GLOBAL_POSITION_INT")]
        n, e = lat_lon_deg_to_ned(m.lat * 1e-7, m.lon * 1e-7)
        return n, e, m.relative_alt * 1e-3

    def mode(self, sysid: int) -> str:
        return mavutil.mode_string_v10(self.last[(sysid, "HEARTBEAT")])

    def wait(self, cond, timeout_s: float, what: str):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            self.pump(0.05)
            try:
                if cond():
                    return
            except KeyError:
                pass
        raise AssertionError(f"{what}: not within {timeout_s} s")

    def close(self) -> None:
        self.sock.close()


def test_manual_control_flight_in_stabilized_mode(tmp_path) -> None:
    os.environ["MAVLINK20"] = "1"
    port = free_udp_port()
    up = start_up(tmp_path, port, "--speed", "2", ground=False)
    gcs = Gcs(port)
    try:
        gcs.wait(lambda: gcs.mode(1) == "LOITER" and (1, "ATTITUDE") in gcs.last, 60, "flying in LOITER")
        # Hostile inputs of the hardening are still refused; NaN in unused params is the default.
        assert gcs.command(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == mavlink.MAV_RESULT_DENIED
        assert gcs.command(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, math.inf) == mavlink.MAV_RESULT_DENIED
        assert gcs.command(1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED  # params 2..7 NaN
        assert gcs.command(1, mavlink.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_STABILIZED) == mavlink.MAV_RESULT_DENIED

        def sticks(x: int, y: int, z: int, r: int, seconds: float, until=None) -> None:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                gcs.send(1, mavlink.MAVLink_manual_control_message(1, x, y, z, r, 0))  # 50 Hz, as QGC's joystick
                gcs.pump(0.02)
                if until is not None and until():
                    return
            assert until is None, "not within the time"

        sticks(0, 0, 500, 0, 0.3)
        gcs.send(1, mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, modes.MAIN_STABILIZED,
                                                         NAN, NAN, NAN, NAN, NAN))  # fmt: skip
        sticks(0, 0, 500, 0, 5.0, lambda: gcs.mode(1) == "STABILIZED")
        assert gcs.acks[-1][1].result == mavlink.MAV_RESULT_ACCEPTED
        sticks(-300, 250, 500, 0, 1.5)  # stick back and right: nose up, right side down
        att = gcs.last[(1, "ATTITUDE")]
        assert math.degrees(att.pitch) == pytest.approx(0.3 * 35.0, abs=1.5)
        assert math.degrees(att.roll) == pytest.approx(0.25 * 35.0, abs=1.5)
        sticks(0, 0, 500, 0, 1.0)
        att = gcs.last[(1, "ATTITUDE")]
        assert abs(math.degrees(att.pitch)) < 1.5 and abs(math.degrees(att.roll)) < 1.5
        gpi = gcs.last[(1, "GLOBAL_POSITION_INT")]
        assert gpi.vx < -50 and gpi.vy > 50  # it flew back (south) and right (east), cm/s
        # Sticks stop: failsafe, hold position.
        gcs.wait(lambda: gcs.mode(1) == "LOITER" and gcs.last[(1, "HEARTBEAT")].system_status == mavlink.MAV_STATE_CRITICAL,
                 10, "failsafe to LOITER")  # fmt: skip
        # (its STATUSTEXT is checked in test_outer_loops: one datagram, it may be lost on a loaded machine)
    finally:
        gcs.close()
        stop(up)


def test_two_vehicles_from_one_ground_station(tmp_path) -> None:
    port = free_udp_port()
    base = free_udp_port()
    ups = [start_up(tmp_path, port, "--instance", str(i), "--sim-port", str(base + i), name=f"v{i}") for i in (0, 1)]
    gcs = Gcs(port)
    try:
        gcs.wait(lambda: {gcs.mode(1), gcs.mode(2)} == {"LOITER"} and (2, "GLOBAL_POSITION_INT") in gcs.last
                 and (1, "GLOBAL_POSITION_INT") in gcs.last, 60, "two vehicles")  # fmt: skip
        # SYSID_THISMAV says who is who.
        for sysid in (1, 2):
            gcs.send(sysid, mavlink.MAVLink_param_request_read_message(sysid, 1, b"SYSID_THISMAV", -1))
        gcs.wait(lambda: gcs.last[(2, "PARAM_VALUE")].param_value == 2 and gcs.last[(1, "PARAM_VALUE")].param_value == 1,
                 5, "SYSID_THISMAV")  # fmt: skip
        for sysid, alt in ((1, 3.0), (2, 6.0)):
            assert gcs.command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
            assert gcs.command(sysid, mavlink.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, HOME.alt_m + alt) == \
                mavlink.MAV_RESULT_ACCEPTED  # fmt: skip
        gcs.wait(lambda: abs(gcs.pos(1)[2] - 3.0) < 0.3 and abs(gcs.pos(2)[2] - 6.0) < 0.3, 30, "each at its height")
        # Each goes its own way.
        lat, lon = ned_to_lat_lon_deg(-6.0, 4.0)
        assert gcs.command(2, mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, lat, lon, NAN) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: math.hypot(gcs.pos(2)[0] + 6.0, gcs.pos(2)[1] - 4.0) < 0.5, 30, "vehicle 2 repositioned")
        n1, e1, a1 = gcs.pos(1)
        assert math.hypot(n1, e1) < 0.5 and abs(a1 - 3.0) < 0.3  # vehicle 1 did not move
        assert gcs.command(1, mavlink.MAV_CMD_NAV_LAND) == mavlink.MAV_RESULT_ACCEPTED
        gcs.wait(lambda: gcs.pos(1)[2] < 0.3 and not gcs.last[(1, "HEARTBEAT")].base_mode & 128, 30, "vehicle 1 landed")
        # vehicle 2 still flies, armed, and holds its height (it may still be settling from its
        # reposition when vehicle 1 touches down: measured once 5.699 m at that instant)
        assert gcs.last[(2, "HEARTBEAT")].base_mode & 128
        gcs.wait(lambda: gcs.last[(2, "HEARTBEAT")].base_mode & 128 and abs(gcs.pos(2)[2] - 6.0) < 0.3, 10,
                 "vehicle 2 armed at its height")  # fmt: skip
    finally:
        gcs.close()
        for up in ups:
            stop(up)
