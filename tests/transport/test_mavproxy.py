"""MAVProxy (non-interactive) connects to a running ``up --no-pilot``, sees it and fetches params."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.params import default_specs

pytestmark = pytest.mark.slow  # real processes and sockets for seconds each: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parents[2]
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


@pytest.mark.skipif(not MAVPROXY.exists() and shutil.which("mavproxy.py") is None, reason="MAVProxy not installed")
def test_mavproxy_fetches_params_and_sees_heartbeat(tmp_path) -> None:
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "sitl_bridge", "up", "paper-step", "--no-pilot", "--realtime",
         "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--sim-port", str(sim_port), "--duration", "60",
         "--out", str(tmp_path / "run"), "--controller", "adrc"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        proc = subprocess.Popen(
            [str(MAVPROXY) if MAVPROXY.exists() else "mavproxy.py", f"--master=udpin:127.0.0.1:{gcs_port}",
             "--non-interactive", f"--state-basedir={tmp_path}", "--cmd=param fetch"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL,
        )  # fmt: skip
        lines: list[str] = []
        assert proc.stdout is not None
        import selectors
        import time

        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        t_end = time.monotonic() + 25
        while time.monotonic() < t_end and not any("Received" in ln and "parameters" in ln for ln in lines):
            if sel.select(0.2):
                ln = proc.stdout.readline()
                if not ln:
                    break
                lines.append(ln)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        text = "".join(lines)
        assert "online system 1" in text, text
        assert f"Received {len(default_specs())} parameters" in text, text
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(30)
    assert (tmp_path / "run" / "flight.tlog").is_file()
