"""Fuzzing (issue 10): hypothesis-generated datagrams and fields on a real loopback link, and
the short version of the flood of ``benchmarks/fuzz_mavlink.py`` during a lockstep flight."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.config import load_scenario
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.autopilot_process import AutopilotProcess, ControllerOptions

ROOT = Path(__file__).resolve().parents[2]
FLOATS = st.one_of(st.floats(width=32, allow_nan=True, allow_infinity=True),
                   st.sampled_from([math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, -1.0, 0.5, 2.5, 1e9]))  # fmt: skip
U8 = st.integers(0, 255)


@pytest.fixture(scope="module")
def ap():
    port = free_udp_port()
    opts = ControllerOptions(sim_url=f"udpout:127.0.0.1:{free_udp_port()}", gcs_urls=(f"udpin:127.0.0.1:{port}",),
                             setpoints="gcs", controller_name="adrc")  # fmt: skip
    proc = AutopilotProcess(load_scenario("hover"), opts)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    yield proc, sock, port
    sock.close()
    proc.close()


def _deliver(ap, data: bytes) -> None:
    proc, sock, port = ap
    sock.sendto(data, ("127.0.0.1", port))
    link = proc.gcs_links[0]
    for m in link.poll(0.02):
        proc.autopilot.handle_gcs(link, m)
    while True:  # drain the replies
        try:
            sock.recv(65535)
        except BlockingIOError:
            break


def _check_alive(ap) -> None:
    proc = ap[0]
    ap_ = proc.autopilot
    assert all(math.isfinite(v) for v in ap_.params.values.values())
    assert all(isinstance(v, int) and 0 <= v <= 100_000_000 for v in ap_.intervals_us.values())
    assert ap_.handler_errors == 0
    proc.autopilot.sys_status()  # still builds its telemetry


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.binary(max_size=400))
def test_random_datagrams(ap, data) -> None:
    _deliver(ap, data)
    _check_alive(ap)


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    kind=st.sampled_from(["command_long", "command_int", "param_set", "setpoint", "param_read"]),
    p=st.lists(FLOATS, min_size=8, max_size=8),
    ints=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=3, max_size=3),
    cmd=st.sampled_from([400, 511, 512, 520, 22, 0, 65535]),
    ptype=U8,
    name=st.sampled_from([b"ADRC_P_WC", b"SR_ATT_HZ", b"COM_SP_LOSS_T", b"TD_WN", b"SYSID_THISMAV", b"CTRL_TYPE", b"x" * 16]),
    mask=U8,
    cut=st.integers(0, 60),
    v1=st.booleans(),
)
def test_hostile_fields_of_every_handled_message(ap, kind, p, ints, cmd, ptype, name, mask, cut, v1) -> None:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    if kind == "command_long":
        msg = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p[:7])
    elif kind == "command_int":
        msg = mavlink.MAVLink_command_int_message(1, 1, 0, cmd, 0, 0, p[0], p[1], p[2], p[3], ints[0], ints[1], p[4])
    elif kind == "param_set":
        msg = mavlink.MAVLink_param_set_message(1, 1, name, p[0], ptype)
    elif kind == "param_read":
        msg = mavlink.MAVLink_param_request_read_message(1, 1, name, max(-(2**15), min(2**15 - 1, ints[0])))
    else:
        msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, mask, p[:4], p[4], p[5], p[6], p[7])
    frame = bytes(msg.pack(mav, force_mavlink1=v1))
    _deliver(ap, frame)
    if cut:
        _deliver(ap, frame[: max(1, len(frame) - cut)])  # truncated
    _check_alive(ap)


@pytest.mark.slow
def test_flood_during_a_lockstep_flight_leaves_the_trace_identical() -> None:
    out = subprocess.run([sys.executable, "benchmarks/fuzz_mavlink.py", "--frames", "60000", "--duration", "3",
                          "--seconds", "60"], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    doc = json.loads(out.stdout[out.stdout.index("{"):])
    assert out.returncode == 0, (doc, out.stderr[-3000:])
    assert doc["trace_max_abs_diff_vs_undisturbed"] == 0.0
    assert doc["frames_sent_total"] >= 60000
    assert doc["summary_dropped"]["gcs"] > 1000 and doc["summary_dropped"]["sim_link_foreign"] > 100
    assert doc["max_sys_status_errors_comm"] > 0
    assert doc["handler_errors"] == 0
    link = doc["gcs_link"]
    assert min(link["unsigned"], link["bad_signature"], link["mavlink1"], link["bad_data"]) > 0
    assert doc["commands_rejected"] > 0 and doc["params_rejected"] > 0
