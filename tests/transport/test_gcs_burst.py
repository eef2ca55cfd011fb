"""Ground-station replies under load (issue 20): a burst of requests is answered in full.

Measured before the fix (``up hover --no-pilot``, 1 kHz lockstep, 2000 PARAM_REQUEST_READ
sent at once by a pymavlink GCS, the kernel's per-socket drops read from /proc/net/udp): half
the requests were dropped in the autopilot's socket (the kernel's default 208 KiB receive
buffer holds about 400 datagrams) and the replies overflowed the ground station's socket
in the same way, while the autopilot's report said 0 dropped. Now the ground-station socket
asks for 4 MiB buffers, the replies to one read go out 20 to a datagram, and what the
kernel still drops at our socket is counted (SO_MEMINFO), never silent.
"""

from __future__ import annotations

import json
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

from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.link import HELD_FRAMES_PER_DATAGRAM, Link

ROOT = Path(__file__).resolve().parents[2]


def test_the_kernels_drops_at_our_socket_are_counted() -> None:
    """A socket nobody reads, flooded: what the kernel threw away shows in the link's dropped count."""
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    link.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a tiny buffer: it must overflow
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frame = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 255, 190))
    for _ in range(500):
        tx.sendto(frame, ("127.0.0.1", port))
    tx.close()
    got = len(link.poll(0.2))
    drops = link.count_kernel_drops()
    assert got + drops == 500 and drops > 400 and link.stats.dropped >= drops
    link.close()


def test_held_replies_go_out_twenty_to_a_datagram_in_order() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    link = Link(f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    link.hold_sends()
    for i in range(45):
        link.send(mavlink.MAVLink_param_value_message(b"P%d" % i, float(i), 9, 45, i))
    assert link.stats.tx_messages == 0  # nothing sent while held
    link.flush_sends()
    parser = mavlink.MAVLink(None)
    sizes, order = [], []
    for _ in range(3):
        msgs = parser.parse_buffer(rx.recv(65535))
        sizes.append(len(msgs))
        order += [m.param_index for m in msgs]
    assert sizes == [HELD_FRAMES_PER_DATAGRAM, HELD_FRAMES_PER_DATAGRAM, 5] and order == list(range(45))
    assert link.stats.tx_messages == 45
    link.send(mavlink.MAVLink_param_value_message(b"X", 1.0, 9, 1, 0))  # not held any more
    assert len(parser.parse_buffer(rx.recv(65535))) == 1
    link.close()
    rx.close()


@pytest.mark.slow
def test_a_burst_of_requests_is_answered_in_full(tmp_path) -> None:
    """2000 PARAM_REQUEST_READ and 500 COMMAND_LONG at once, four times, while the loop flies 1 kHz
    lockstep: every one answered, nothing dropped on our side (the report says so)."""
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "sitl_bridge", "up", "hover", "--no-pilot", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
         "--sim-port", str(sim_port), "--duration", "60", "--out", str(tmp_path / "run"), "--controller", "adrc"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    os.environ["MAVLINK20"] = "1"
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190,
                                      dialect="common")  # fmt: skip  # the kernel's default buffers
    try:
        assert conn.wait_heartbeat(timeout=60) is not None
        conn.mav.param_request_read_send(1, 1, b"", 0)
        count = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=10).param_count
        for burst in range(4):
            for i in range(2000):
                conn.mav.param_request_read_send(1, 1, b"", i % count)
                if i % 4 == 0:
                    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                               mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)  # fmt: skip
            values = acks = 0
            t_end = time.monotonic() + 30  # generous: the machine is loaded; the count is the test
            while (values < 2000 or acks < 500) and time.monotonic() < t_end:
                m = conn.recv_match(type=["PARAM_VALUE", "COMMAND_ACK"], blocking=True, timeout=0.5)
                if m is None:
                    continue
                if m.get_type() == "PARAM_VALUE":
                    values += 1
                elif m.command == mavlink.MAV_CMD_REQUEST_MESSAGE and m.result == mavlink.MAV_RESULT_ACCEPTED:
                    acks += 1
            assert (values, acks) == (2000, 500), f"burst {burst}: {values} PARAM_VALUE, {acks} COMMAND_ACK"
    finally:
        conn.close()
        up.send_signal(signal.SIGINT)
        _, err = up.communicate(timeout=60)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    gcs = summary["controller_report"]["gcs_links"][0]
    assert gcs["kernel_dropped"] == 0 and gcs["tx_dropped"] == 0, gcs
    assert gcs["rx_messages"] >= 4 * 2500
    assert "Traceback" not in err
