"""MAVProxy connects to a running ``up --no-pilot``: heartbeat, parameters, modes, missions (real processes).

MAVProxy reads its commands from a pipe (its ordinary console), as a user types them.
Only the parameter download is timed (the issue's 3 s); the other waits are generous, since
MAVProxy's console lags by many seconds on a loaded machine. Its ``mode NAME`` command
cannot set a PX4 mode with MAVProxy 1.8.75 / pymavlink 2.4.50: it
hands pymavlink's ``set_mode_px4`` the already looked-up (base, main, sub) tuple
(MAVProxy/modules/mavproxy_mode.py:40-41) and fails with "required argument is not a float"
before anything is sent (checked here with the real MAVProxy, and where in
test_px4_mode_encoding.py). ``long DO_SET_MODE 1 MAIN SUB`` is the MAVProxy way that works
(what ``mode`` would send).
"""

from __future__ import annotations

import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_bridge.sim.sensors import ned_to_lat_lon_deg
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.params import default_specs

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parents[2]
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


class Console:
    """MAVProxy's console on pipes, its output lines time-stamped."""

    def __init__(self, port: int, tmp_path: Path) -> None:
        exe = str(MAVPROXY) if MAVPROXY.exists() else "mavproxy.py"
        self.proc = subprocess.Popen([exe, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}"], cwd=tmp_path,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     bufsize=1)  # fmt: skip
        assert self.proc.stdout is not None
        self.fd = self.proc.stdout.fileno()  # read raw: select() cannot see lines a buffered reader already holds
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.fd, selectors.EVENT_READ)
        self.partial = b""
        self.eof = False
        self.lines: list[tuple[float, str]] = []  # every line read, time-stamped
        self.seen = 0  # lines wait_for has already looked at

    def _read(self, timeout_s: float) -> None:
        """Append the complete lines that arrive within ``timeout_s`` (or at once, if any)."""
        if self.eof or not self.sel.select(timeout_s):
            return
        chunk = os.read(self.fd, 1 << 16)
        if not chunk:
            self.eof = True
            chunk = b"\n" if self.partial else b""
        *complete, self.partial = (self.partial + chunk).split(b"\n")
        now = time.monotonic()
        self.lines += [(now, ln.decode(errors="replace").rstrip()) for ln in complete]

    def wait_for(self, text: str, timeout_s: float) -> float:
        """Read lines until one not looked at before contains ``text``; returns its time (monotonic)."""
        t_end = time.monotonic() + timeout_s
        while True:
            while self.seen < len(self.lines):
                t, ln = self.lines[self.seen]
                self.seen += 1
                if text in ln:
                    return t
            left = t_end - time.monotonic()
            if left <= 0 or self.eof:
                break
            self._read(min(left, 0.1))
        raise AssertionError(f"MAVProxy did not print {text!r} within {timeout_s} s:\n" + "\n".join(ln for _, ln in self.lines))

    def do(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None, reason="MAVProxy not installed")
def test_mavproxy_parameters_modes_and_mission(tmp_path) -> None:
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "sitl_bridge", "up", "hover", "--no-pilot", "--realtime",
         "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--sim-port", str(sim_port), "--duration", "120",
         "--out", str(tmp_path / "run"), "--controller", "adrc"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    mp = Console(gcs_port, tmp_path)
    try:
        t_online = mp.wait_for("online system 1", 60)
        mp.do("param fetch")  # at once (MAVProxy's own periodic check may come seconds later)
        # Parameters: the parameter protocol completes within 3 s of the heartbeat (MAVProxy tries MAVFTP
        # first, answered with a NAK at once; its line says "(ftp)" then, not when its own periodic fetch
        # came first, so only the prefix is matched).
        mp.wait_for("Requested parameter list", 5)
        t_params = mp.wait_for(f"Received {len(default_specs())} parameters", 10)
        assert t_params - t_online < 3.0, "\n".join(f"{t - t_online:6.2f} {ln}" for t, ln in mp.lines)
        # The mode name from the HEARTBEAT (PX4's custom mode), no "fence breach".
        assert any("Mode LOITER" in ln for _, ln in mp.lines)
        parm = tmp_path / "mav.parm"  # MAVProxy saves what it received
        t_end = time.monotonic() + 10
        saved: dict[str, str] = {}
        while len(saved) < len(default_specs()) and time.monotonic() < t_end:
            time.sleep(0.2)
            if parm.is_file():
                saved = dict(ln.split()[:2] for ln in parm.read_text().splitlines() if len(ln.split()) >= 2)
        assert set(saved) == {s.name for s in default_specs()} and float(saved["ADRC_P_WC"]) == pytest.approx(22.2, rel=1e-6)
        # MAVProxy 1.8.75's own bug (test_px4_mode_encoding.py): `mode NAME` fails before sending
        mp.do("mode POSCTL")
        mp.wait_for("required argument is not a float", 30)
        mp.do("long DO_SET_MODE 1 3 0")  # POSCTL: what `mode POSCTL` would send
        mp.wait_for("Mode POSCTL", 30)
        mp.do("long DO_SET_MODE 1 4 3")  # AUTO LOITER
        mp.wait_for("Mode LOITER", 30)
        # wp load: a mission file in QGC WPL 110 (three waypoints 10 m up), then fly it.
        wps = [(8.0, 0.0), (8.0, 8.0), (0.0, 8.0)]
        lines = ["QGC WPL 110"]
        for i, (n, e) in enumerate(wps):
            lat, lon = ned_to_lat_lon_deg(n, e)
            lines.append(f"{i}\t0\t3\t16\t0\t1\t0\t0\t{lat:.8f}\t{lon:.8f}\t10.000000\t1")
        (tmp_path / "square.txt").write_text("\n".join(lines) + "\n")
        mp.do(f"wp load {tmp_path / 'square.txt'}")
        mp.wait_for("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 30)
        for attempt in range(3):  # a reply lost on a loaded machine: list again, as a user would
            mp.do("wp list")
            try:
                mp.wait_for("Saved 3 waypoints", 10)
                break
            except AssertionError:
                if attempt == 2:
                    raise
        mp.do("long MISSION_START")
        mp.wait_for("Mode MISSION", 60)
        mp.wait_for("waypoint 2", 90)  # MISSION_CURRENT
        mp.wait_for("AP: mission complete", 90)
        mp.wait_for("Mode LOITER", 60)  # the mission's end: hold
        text = "\n".join(ln for _, ln in mp.lines)
        assert "fence breach" not in text and "ALT_HOLD" not in text, text
    finally:
        mp.close()
        up.send_signal(signal.SIGTERM)
        up.wait(30)
    assert (tmp_path / "run" / "flight.tlog").is_file()
