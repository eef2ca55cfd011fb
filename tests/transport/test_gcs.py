"""A pymavlink script as ground station against a running ``up --no-pilot`` (real processes)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.params import default_specs

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parents[2]


class Gcs:
    """Minimal ground station on pymavlink's own connection (not our Link)."""

    def __init__(self, port: int) -> None:
        os.environ["MAVLINK20"] = "1"
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
        )
        self.texts: list[str] = []
        self.last: dict[str, object] = {}

    def recv(self, timeout_s: float = 0.1):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is not None:
            self.last[m.get_type()] = m
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
        return m

    def wait(self, mtype: str, timeout_s: float = 10.0, cond=lambda m: True):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = self.recv()
            if m is not None and m.get_type() == mtype and cond(m):
                return m
        raise AssertionError(f"no {mtype} within {timeout_s} s")

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", 5.0, lambda m: m.command == cmd).result

    def setpoint(self, pitch_deg: float, t_ms: int = 0) -> None:
        from sitl_bridge.core.frames import euler_to_quat

        q = euler_to_quat(0.0, math.radians(pitch_deg), 0.0)
        self.conn.mav.set_attitude_target_send(t_ms, 1, 1, 0b0100_0111, list(q), 0, 0, 0, 0)

    def fly_to(self, pitch_deg: float, timeout_s: float = 15.0, tol_deg: float = 0.5) -> float:
        """Stream the setpoint until ATTITUDE is within tol; return the sim time taken, s."""
        t_start_ms = None
        next_sp = 0.0
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if time.monotonic() >= next_sp:
                self.setpoint(pitch_deg)
                next_sp = time.monotonic() + 0.02
            m = self.recv(0.02)
            if m is not None and m.get_type() == "ATTITUDE":
                if t_start_ms is None:
                    t_start_ms = m.time_boot_ms
                if abs(math.degrees(m.pitch) - pitch_deg) < tol_deg and m.time_boot_ms - t_start_ms > 100:
                    return (m.time_boot_ms - t_start_ms) * 1e-3
        raise AssertionError(f"pitch did not reach {pitch_deg} deg within {tol_deg} deg")


@pytest.fixture()
def up_no_pilot(tmp_path):
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "sitl_bridge", "up", "paper-step", "--no-pilot",
           "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--sim-port", str(sim_port), "--speed", "2",
           "--duration", "120", "--out", str(out), "--controller", "adrc"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc, gcs_port, out
    if proc.poll() is None:
        proc.kill()
        proc.wait(5)


def test_ground_station_session(up_no_pilot) -> None:
    proc, port, out = up_no_pilot
    gcs = Gcs(port)
    hb = gcs.wait("HEARTBEAT", 30.0)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert mavutil.mode_string_v10(hb) == "LOITER"  # before any setpoint: hold position
    assert hb.get_srcSystem() == 1 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED

    # Full parameter list with the right count and indices.
    gcs.conn.mav.param_request_list_send(1, 1)
    seen: dict[int, str] = {}
    t_end = time.monotonic() + 10
    while len(seen) < len(default_specs()) and time.monotonic() < t_end:
        m = gcs.recv()
        if m is not None and m.get_type() == "PARAM_VALUE":
            assert m.param_count == len(default_specs())
            seen[m.param_index] = m.param_id
    assert sorted(seen) == list(range(len(default_specs())))
    assert {"ADRC_P_WC", "ADRC_P_B", "COM_SP_LOSS_T", "SR_ATT_HZ", "CTRL_TYPE", "TD_WN"} <= set(seen.values())
    gcs.conn.mav.param_request_read_send(1, 1, b"ADRC_P_WC", -1)
    pv = gcs.wait("PARAM_VALUE", 5, lambda m: m.param_id == "ADRC_P_WC")
    assert pv.param_value == pytest.approx(22.2, rel=1e-6) and pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    gcs.conn.mav.param_request_read_send(1, 1, b"", 0)
    assert gcs.wait("PARAM_VALUE", 5, lambda m: m.param_index == 0).param_id == seen[0]

    # Commands: always an ACK.
    gcs.wait("ATTITUDE", 30.0)  # the simulator is flying
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED  # in the air
    assert gcs.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == mavlink.MAV_RESULT_ACCEPTED
    gcs.wait("AUTOPILOT_VERSION", 5)
    assert (
        gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 10000) == mavlink.MAV_RESULT_ACCEPTED
    )

    # Pitch 10 deg is reached within 0.5 deg; with w_c lowered the response is slower.
    t_fast = gcs.fly_to(10.0)
    gcs.conn.mav.param_set_send(1, 1, b"ADRC_P_WC", 5.0, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = gcs.wait("PARAM_VALUE", 5, lambda m: m.param_id == "ADRC_P_WC")
    assert pv.param_value == pytest.approx(5.0)
    gcs.wait("NAMED_VALUE_FLOAT", 5, lambda m: m.name == "wc_pitch" and abs(m.value - 5.0) < 1e-6)
    t_slow = gcs.fly_to(0.0)
    assert t_slow > 1.3 * t_fast, (t_fast, t_slow)
    gcs.conn.mav.param_set_send(1, 1, b"ADRC_P_WC", 22.2, mavlink.MAV_PARAM_TYPE_REAL32)
    gcs.wait("PARAM_VALUE", 5, lambda m: m.param_id == "ADRC_P_WC")

    # Out-of-range setpoint: dropped and counted; garbage: counted in SYS_STATUS.
    gcs.conn.mav.set_attitude_target_send(0, 1, 1, 0b0000_0111, [1, 0, 0, 0], 0, 0, 0, 3.0)
    addr = next(iter(gcs.conn.clients))
    for _ in range(5):
        gcs.conn.port.sendto(b"\xfe\x09garbage-not-mavlink", addr)
    gcs.wait("SYS_STATUS", 5, lambda m: m.errors_comm >= 6)

    # Setpoint loss -> failsafe: hold position (LOITER), STATUSTEXT, mode and state in the heartbeat.
    gcs.fly_to(10.0)
    gcs.wait("STATUSTEXT", 5, lambda m: "failsafe" in m.text)
    gcs.wait("HEARTBEAT", 5, lambda m: mavutil.mode_string_v10(m) == "LOITER" and m.system_status == mavlink.MAV_STATE_CRITICAL)
    gcs.wait("ATTITUDE", 10, lambda m: abs(math.degrees(m.pitch)) < 0.5)

    # Clean shutdown on SIGTERM writes the run's files.
    proc.send_signal(signal.SIGTERM)
    proc.wait(30)
    assert proc.returncode == 0, proc.stdout.read()
    for name in ("flight.tlog", "summary.json", "trace.csv", "response.png"):
        assert (out / name).is_file(), name
    log = mavutil.mavlink_connection(str(out / "flight.tlog"), dialect="common")
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "PARAM_VALUE", "SET_ATTITUDE_TARGET", "ATTITUDE", "COMMAND_ACK", "STATUSTEXT"} <= types
