"""Links over real UDP sockets on 127.0.0.1: garbage dropped and counted, targets, tlog."""

from __future__ import annotations

import socket
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.transport.addresses import free_udp_port, normalize_url
from sitl_bridge.transport.link import Link


def _poll_until(link: Link, n: int, timeout_s: float = 2.0) -> list:
    out: list = []
    t_end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < t_end:
        out.extend(link.poll(0.05))
    return out


def test_normalize_url() -> None:
    assert normalize_url("udpin::4560") == "udpin:127.0.0.1:4560"
    assert normalize_url("udpout:14550") == "udpout:127.0.0.1:14550"
    assert normalize_url("tcp:10.0.0.1:5760") == "tcp:10.0.0.1:5760"


def test_garbage_bad_crc_unknown_id_and_wrong_target_are_dropped(tmp_path) -> None:
    port = free_udp_port()
    with Link(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1, tlog_path=tmp_path / "x.tlog") as rx:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        unknown = bytearray(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx))
        unknown[7:10] = (60001).to_bytes(3, "little")  # msgid no dialect knows
        other = mavlink.MAVLink_param_request_list_message(42, 1).pack(tx)
        for d in (b"\x00garbage\xff" * 5, bytes(bad_crc), bytes(unknown), other, b"\xfd", good):
            raw.sendto(d, ("127.0.0.1", port))
        msgs = _poll_until(rx, 1)
        time.sleep(0.05)
        msgs += rx.poll(0.05)
        raw.close()
        assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
        assert rx.stats.wrong_target == 1
        assert rx.stats.bad_data >= 2
        assert rx.stats.unknown_id + rx.stats.bad_data >= 3
        assert rx.stats.dropped >= 4


def test_two_links_talk_and_tlog_reads_back(tmp_path) -> None:
    port = free_udp_port()
    tlog = tmp_path / "flight.tlog"
    server = Link(f"udpin:127.0.0.1:{port}", 1, 1, tlog_path=tlog)
    client = Link(f"udpout:127.0.0.1:{port}", 255, 190)
    try:
        client.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        assert [m.get_type() for m in _poll_until(server, 1)] == ["HEARTBEAT"]
        server.send(mavlink.MAVLink_heartbeat_message(2, 0, 128, 0, 4, 3))
        server.send(mavlink.MAVLink_statustext_message(6, b"hello", 0, 0))
        got = _poll_until(client, 2)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "STATUSTEXT"]
    finally:
        server.close()
        client.close()
    log = mavutil.mavlink_connection(str(tlog))
    types = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        types.append(m.get_type())
    assert types == ["HEARTBEAT", "HEARTBEAT", "STATUSTEXT"]


def test_poll_without_peer_never_raises() -> None:
    port = free_udp_port()
    with Link(f"udpout:127.0.0.1:{port}", 1, 1) as lk:
        lk.send(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))  # nobody listens: ICMP refused
        assert lk.poll(0.05) == []
        assert lk.poll(0.0) == []


def test_recv_hil_lean_path_pairing_backlog_and_timeout() -> None:
    from sitl_bridge.core.types import VehicleState
    from sitl_bridge.transport import codec, hil_frames, wire

    port = free_udp_port()
    with Link(f"udpin:127.0.0.1:{port}", 1, 51, pair=True) as sim, Link(f"udpout:127.0.0.1:{port}", 1, 1) as ap:
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        act = hil_frames.pack_actuators(1000, (0.5 * codec.ROTOR_MAX_RAD_S,) * 4, True, 0, 1, 1)
        t0 = time.monotonic()
        assert sim.recv_hil(0.02, hil_frames.decode_actuators_datagram, 1) is None  # nothing: the timeout
        assert 0.015 <= time.monotonic() - t0 < 1.0
        ap.send_packed(act)  # before pairing: not accepted, counted
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) is None and sim.stats.foreign == 1
        ap.send(wire.heartbeat(2, 8, 0, 0, 4))  # the hello pairs, and goes to the backlog
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) is None
        assert [m.get_type() for m in sim.take_backlog()] == ["HEARTBEAT"] and sim.backlog == []
        assert sim.peer == ap.local_address()
        stranger.sendto(act, ("127.0.0.1", port))  # someone else: dropped, counted
        ap.send_packed(act)
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) is None and sim.stats.foreign == 2
        rx_before = sim.stats.rx_messages
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) == (1000, (0.5 * codec.ROTOR_MAX_RAD_S,) * 4)
        assert sim.stats.rx_messages == rx_before + 1
        ap.send_bytes(act[:-1] + bytes([act[-1] ^ 1]))  # bad CRC: the general parser counts it
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) is None and sim.backlog == []
        assert sim.stats.bad_data == 1
        sim.send_packed(hil_frames.pack_state(VehicleState(*([0.0] * 7), 1.0, *([0.0] * 17)), 0, 1, 51), 2)
        values = ap.recv_hil(1.0, hil_frames.decode_state_datagram, 2)
        assert values is not None and values[0] == 0 and values[1].qw == 1.0 and ap.stats.rx_messages == 2
        stranger.close()
