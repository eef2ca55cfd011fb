"""Process faults with real signals on real processes: a dead autopilot, simulator or ``up``.

Also checks, on the live processes, that every socket binds 127.0.0.1, that ``up --no-pilot``
flies past the scenario's end until stopped, and that trace.csv and flight.tlog are readable
after a SIGKILL.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from sitl_bridge.output import read_trace_csv
from sitl_bridge.transport.addresses import free_udp_port

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "sitl_bridge"]


def _udp_inodes() -> dict[int, tuple[str, int, str, int]]:
    """inode -> (local ip, port, remote ip, port) of every IPv4 UDP socket (from /proc/net/udp)."""
    out = {}
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        (lip, lport), (rip, rport) = (x.split(":") for x in (f[1], f[2]))

        def ip(h: str) -> str:
            return ".".join(str(b) for b in reversed(bytes.fromhex(h)))

        out[int(f[9])] = (ip(lip), int(lport, 16), ip(rip), int(rport, 16))
    return out


def udp_sockets(pid: int) -> list[tuple[str, int, str, int]]:
    """The UDP sockets a process holds: (local ip, port, remote ip, port)."""
    table = _udp_inodes()
    socks = []
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                inode = int(target[8:-1])
                if inode in table:
                    socks.append(table[inode])
    except FileNotFoundError:
        pass
    return socks


def children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return sorted(int(p) for p in out)


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def wait_for(cond, timeout_s: float, what: str):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


class Gcs:
    def __init__(self, port: int) -> None:
        os.environ["MAVLINK20"] = "1"
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                               dialect="common")  # fmt: skip
        self.texts: list[str] = []
        self.last_att_ms = -1
        self.last: dict = {}

    def pump(self, timeout_s: float = 0.05):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is not None:
            self.last[m.get_type()] = m
            if m.get_type() == "STATUSTEXT":
                self.texts.append(m.text)
            if m.get_type() == "ATTITUDE":
                self.last_att_ms = m.time_boot_ms
        return m

    def wait(self, mtype: str, timeout_s: float, cond=lambda m: True):
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = self.pump()
            if m is not None and m.get_type() == mtype and cond(m):
                return m
        raise AssertionError(f"no {mtype} within {timeout_s} s; texts {self.texts[-5:]}")


def _start(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([*CLI, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def _kill_all(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(5)


def test_up_survives_a_dead_autopilot_flies_past_the_end_and_ends_cleanly_when_the_sim_dies(tmp_path) -> None:
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    out = tmp_path / "run"
    up = _start(["up", "hover", "--no-pilot", "--speed", "2", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                 "--sim-port", str(sim_port), "--out", str(out), "--controller", "adrc"])  # fmt: skip
    try:
        gcs = Gcs(gcs_port)
        gcs.wait("ATTITUDE", 30)
        # Every socket of every process binds loopback (the udpout ones used to bind 0.0.0.0).
        kids = [k for k in children(up.pid) if udp_sockets(k)]
        assert len(kids) == 2
        socks = [s for k in kids for s in udp_sockets(k)]
        assert socks and all(s[0] == "127.0.0.1" for s in socks), socks
        sim_pid = next(k for k in kids if any(s[1] == sim_port for s in udp_sockets(k)))
        ctrl_pid = next(k for k in kids if k != sim_pid)
        # Past the scenario's 5 s: still flying (it used to end at the scenario's duration).
        gcs.wait("ATTITUDE", 20, lambda m: m.time_boot_ms > 5500)
        # kill -9 the autopilot: up starts another, the lockstep flight resumes where it paused.
        t_kill_ms = gcs.last_att_ms
        os.kill(ctrl_pid, signal.SIGKILL)
        t0 = time.monotonic()
        gcs.wait("STATUSTEXT", 10, lambda m: "controller adrc started" in m.text)
        gcs.wait("ATTITUDE", 10, lambda m: m.time_boot_ms > t_kill_ms + 500)
        resumed_after_s = time.monotonic() - t0
        assert resumed_after_s < 8.0
        # kill -9 the simulator: up ends by itself, writes what was flown, exit status 1, no traceback.
        last_ms = gcs.last_att_ms
        os.kill(sim_pid, signal.SIGKILL)
        text = up.communicate(timeout=30)[0]
    finally:
        _kill_all(up)
    assert up.returncode == 1, text
    assert "Traceback" not in text and "simulator died (killed by SIGKILL)" in text, text
    summary = json.loads((out / "summary.json").read_text())
    assert any("autopilot died" in f for f in summary["process_faults"])
    assert any("simulator died" in f for f in summary["process_faults"])
    assert "lockstep paused at t = " in text and "flight resumed after" in text
    tr = read_trace_csv(out / "trace.csv")
    # an open-ended up writes trace.csv at 100 Hz (--trace-hz); the summary counts every 1 kHz step
    assert summary["trace_rate_hz"] == 100.0 and abs(len(tr["t_s"]) - summary["steps"] / 10) <= 1
    assert np.allclose(np.diff(tr["t_s"]), 0.01)
    assert tr["t_s"][-1] > last_ms * 1e-3 - 0.6  # the sim's rows up to its last 0.25 s flush
    assert np.isfinite(tr["roll_cmd_rad"][: len(tr["t_s"]) // 2]).all()
    log = mavutil.mavlink_connection(str(out / "flight.tlog"), dialect="common")
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE"} <= types
    assert not list(out.glob(".*rows*")) and not list(out.glob(".*report*"))


@pytest.mark.parametrize("how", ["kill-9-parent", "kill-9-all", "sigint"])
def test_killed_or_interrupted_up_leaves_readable_files(tmp_path, how) -> None:
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    out = tmp_path / "run"
    up = _start(["up", "hover", "--no-pilot", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                 "--sim-port", str(sim_port), "--out", str(out), "--controller", "adrc"])  # fmt: skip
    try:
        gcs = Gcs(gcs_port)
        gcs.wait("ATTITUDE", 30, lambda m: m.time_boot_ms > 2000)
        kids = children(up.pid)
        last_ms = gcs.last_att_ms
        t0 = time.monotonic()
        if how == "sigint":
            up.send_signal(signal.SIGINT)
            text = up.communicate(timeout=30)[0]
            assert up.returncode == 0 and "Traceback" not in text, text
        else:
            up.kill()
            if how == "kill-9-all":
                for k in kids:
                    os.kill(k, signal.SIGKILL)
            up.wait(5)
        wait_for(lambda: not any(alive(k) for k in kids), 5.0, "the children to exit")
        exit_s = time.monotonic() - t0
    finally:
        _kill_all(up)
    print(f"\n{how}: children gone {exit_s:.2f} s after the signal; last ATTITUDE seen t = {last_ms} ms")
    assert exit_s < (6.0 if how == "sigint" else 2.0)  # an orphan stops within its parent poll plus its shutdown
    tr = read_trace_csv(out / "trace.csv")
    print(f"{how}: trace.csv ends at t = {tr['t_s'][-1]:.3f} s")
    assert tr["t_s"][-1] > last_ms * 1e-3 - 1.0, (tr["t_s"][-1], last_ms)
    assert math.isfinite(tr["pitch_rad"][-1])
    log = mavutil.mavlink_connection(str(out / "flight.tlog"), dialect="common")
    last_att = None
    while (m := log.recv_match()) is not None:
        if m.get_type() == "ATTITUDE":
            last_att = m.time_boot_ms
    print(f"{how}: flight.tlog ends at ATTITUDE t = {last_att} ms")
    assert last_att is not None and last_att > last_ms - 500
    if how == "sigint":
        summary = json.loads((out / "summary.json").read_text())
        assert abs(len(tr["t_s"]) - summary["steps"] / 10) <= 1 and summary["reason"] == "stopped by signal"
        # a stop by the user is no warning; the last line says what was written; no reward without a scenario command
        assert "WARNING" not in text and "stopped by the user" in text, text
        last = text.strip().splitlines()[-1]
        assert all(n in last for n in ("flight.tlog", "summary.json", "trace.csv", "response.png")), last
        assert "reward" not in summary["paper_metrics"] and summary["setpoints"] == "gcs"
        assert (out / "response.png").is_file()


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "realtime-no-lockstep"])
def test_a_dead_autopilot_is_noticed_and_a_restarted_one_resumes(tmp_path, lockstep) -> None:
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    pace = ["--realtime"] + ([] if lockstep else ["--no-lockstep"])
    sim = _start(["sim", "hover", "--url", f"udpin:127.0.0.1:{sim_port}", "--duration", "4", *pace])
    ctrl_args = ["controller", "--scenario", "hover", "--sim", f"udpout:127.0.0.1:{sim_port}", "--setpoints", "scenario",
                 "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--controller", "adrc"]  # fmt: skip
    ctrl = _start(ctrl_args)
    ctrl2 = None
    try:
        gcs = Gcs(gcs_port)
        gcs.wait("ATTITUDE", 30, lambda m: m.time_boot_ms > 1000)
        ctrl.kill()
        ctrl.wait(5)
        time.sleep(1.0)
        ctrl2 = _start(ctrl_args)
        text = sim.communicate(timeout=40)[0]
    finally:
        _kill_all(sim, ctrl, *([ctrl2] if ctrl2 else []))
    assert sim.returncode == 0, text
    assert "sim: 4000 steps" in text, text
    print("\n" + "\n".join(ln for ln in text.splitlines() if "WARNING" in ln))
    if lockstep:
        assert "lockstep paused at t = " in text and "flight resumed after" in text, text
    else:
        assert "no answer from the autopilot for 0.250 s (sim time)" in text and "failsafe ended" in text, text


def test_a_dead_simulator_is_reported_and_a_new_one_resumes(tmp_path) -> None:
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    sim_args = ["sim", "hover", "--url", f"udpin:127.0.0.1:{sim_port}", "--duration", "60", "--realtime"]
    sim = _start(sim_args)
    ctrl = _start(["controller", "--scenario", "hover", "--sim", f"udpout:127.0.0.1:{sim_port}",
                   "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--controller", "adrc"])  # fmt: skip
    sim2 = None
    try:
        gcs = Gcs(gcs_port)
        gcs.wait("ATTITUDE", 30, lambda m: m.time_boot_ms > 500)
        gcs.wait("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health & 1)  # gyro healthy
        sim.kill()
        t0 = time.monotonic()
        gcs.wait("STATUSTEXT", 5, lambda m: "telemetry lost" in m.text)
        noticed_s = time.monotonic() - t0
        print(f"\ndead simulator noticed after {noticed_s:.3f} s (wall)")
        gcs.wait("SYS_STATUS", 5, lambda m: not m.onboard_control_sensors_health & 1)
        gcs.wait("HEARTBEAT", 3)  # still serving the ground station
        gcs.conn.mav.param_request_read_send(1, 1, b"ADRC_P_WC", -1)
        gcs.wait("PARAM_VALUE", 5)
        sim2 = _start(sim_args)
        gcs.wait("STATUSTEXT", 30, lambda m: "telemetry back" in m.text)
        gcs.wait("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health & 1)
        gcs.wait("ATTITUDE", 5)
        assert ctrl.poll() is None
        ctrl.send_signal(signal.SIGINT)
        text = ctrl.communicate(timeout=20)[0]
    finally:
        _kill_all(sim, ctrl, *([sim2] if sim2 else []))
    assert noticed_s < 1.5
    assert ctrl.returncode == 0 and "Traceback" not in text, text
