"""Ground-station ``udpin:`` clients and signed replays across flights (issue 21, items 5, 6),
attacked over real UDP sockets from many loopback source addresses."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.transport import link as link_mod
from sitl_bridge.transport import wire
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.link import MAX_UDP_CLIENTS, Link
from sitl_bridge.transport.signing import SigningKey

KEY = SigningKey.from_passphrase("correct horse battery staple")


def _from(addr: str, port: int, payload: bytes) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((addr, 0))
        s.sendto(payload, ("127.0.0.1", port))
    finally:
        s.close()


def _address(k: int) -> str:
    """The k-th loopback source address, 127.1.0.1 upwards (Linux routes all of 127/8 locally)."""
    return f"127.{1 + k // 65025}.{(k // 255) % 255}.{1 + k % 255}"


def _drain(link: Link, seconds: float = 0.3) -> list:
    out: list = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        got = link.poll(0.02)
        out.extend(got)
        if not got and not link.wait(0.02):
            break
    return out


def _heartbeat(mav: mavlink.MAVLink) -> bytes:
    buf = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


class _Listener:
    """A ground station's receive socket: counts telemetry datagrams."""

    def __init__(self, addr: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((addr, 0))
        self.sock.settimeout(0.2)

    def received(self) -> int:
        n = 0
        while True:
            try:
                self.sock.recv(65535)
                n += 1
            except TimeoutError:
                return n

    def send(self, port: int, buf: bytes) -> None:
        self.sock.sendto(buf, ("127.0.0.1", port))


def test_garbage_from_twenty_thousand_addresses_makes_no_client() -> None:
    port = free_udp_port()
    with Link(f"udpin:127.0.0.1:{port}", 1, 1, require_v2=True) as gcs:
        for k in range(20_000):
            _from(_address(k), port, b"\x00")
            if k % 500 == 499:
                _drain(gcs, 0.05)
        _drain(gcs)
        assert gcs.conn.clients == set()
        assert gcs.stats.rx_messages == 0 and gcs.stats.bad_data > 5_000  # counted (some merge into one)
        # a real ground station after the flood is the one client and gets the telemetry
        real = _Listener()
        real.send(port, _heartbeat(mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))
        assert [m.get_type() for m in _drain(gcs)] == ["HEARTBEAT"]
        assert gcs.conn.clients == {real.sock.getsockname()}
        gcs.send(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
        assert real.received() == 1
        real.sock.close()


def test_valid_frames_from_many_addresses_are_capped() -> None:
    port = free_udp_port()
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with Link(f"udpin:127.0.0.1:{port}", 1, 1, require_v2=True) as gcs:
        for k in range(100):
            _from(_address(k), port, _heartbeat(mav))
        msgs = _drain(gcs)
        assert len(msgs) == 100  # every frame is still read and counted as good
        assert len(gcs.conn.clients) == MAX_UDP_CLIENTS
        assert gcs.stats.clients_refused == 100 - MAX_UDP_CLIENTS


def test_silent_clients_expire(monkeypatch) -> None:
    monkeypatch.setattr(link_mod, "CLIENT_EXPIRY_S", 0.3)
    port = free_udp_port()
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    with Link(f"udpin:127.0.0.1:{port}", 1, 1, require_v2=True) as gcs:
        gone, stays = _Listener(), _Listener("127.0.0.2")
        gone.send(port, _heartbeat(mav))
        stays.send(port, _heartbeat(mav))
        _drain(gcs)
        assert len(gcs.conn.clients) == 2
        t_end = time.monotonic() + 1.6
        while time.monotonic() < t_end:  # only one of them keeps talking
            stays.send(port, _heartbeat(mav))
            _drain(gcs, 0.05)
            gcs.send(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
            time.sleep(0.1)
        assert gcs.conn.clients == {stays.sock.getsockname()}
        gone.received()
        gcs.send(mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
        assert gone.received() == 0
        gone.sock.close()
        stays.sock.close()


def test_with_signing_only_signed_frames_make_clients() -> None:
    port = free_udp_port()
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong.signing.secret_key = SigningKey.from_passphrase("wrong").secret
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = wire.signing_timestamp_now()
    good = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    good.signing.secret_key = KEY.secret
    good.signing.sign_outgoing = True
    good.signing.timestamp = wire.signing_timestamp_now() + 10
    with Link(f"udpin:127.0.0.1:{port}", 1, 1, require_v2=True, signing_key=KEY) as gcs:
        for k in range(200):
            _from(_address(k), port, _heartbeat(unsigned if k % 2 else wrong))
        assert _drain(gcs) == []
        assert gcs.conn.clients == set()
        assert gcs.stats.unsigned + gcs.stats.bad_signature >= 150
        real = _Listener()
        real.send(port, _heartbeat(good))
        assert [m.get_type() for m in _drain(gcs)] == ["HEARTBEAT"]
        assert gcs.conn.clients == {real.sock.getsockname()}
        real.sock.close()


def test_signed_frame_of_an_earlier_flight_is_refused_in_the_next(tmp_path) -> None:
    """A PARAM_SET captured in one flight and replayed 0.5 s into the next with the same key
    (pymavlink's new-stream rule alone accepts frames up to 60 s old)."""
    key_file = tmp_path / "key.txt"
    key_file.write_text("correct horse battery staple\n")
    key = SigningKey.from_file(key_file)
    gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs_mav.signing.secret_key = key.secret
    gcs_mav.signing.sign_outgoing = True
    gcs_mav.signing.timestamp = wire.signing_timestamp_now() - 5 * 100_000  # a clock 5 s behind ours
    port1 = free_udp_port()
    with Link(f"udpin:127.0.0.1:{port1}", 1, 1, require_v2=True, signing_key=key) as first:
        captured = bytes(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 80.0, 9).pack(gcs_mav))
        _from("127.0.0.1", port1, captured)
        assert [m.get_type() for m in _drain(first)] == ["PARAM_SET"]
    assert (tmp_path / "key.txt.streams.json").is_file()
    assert "correct horse" not in (tmp_path / "key.txt.streams.json").read_text()
    time.sleep(0.5)
    port2 = free_udp_port()
    with Link(f"udpin:127.0.0.1:{port2}", 1, 1, require_v2=True, signing_key=SigningKey.from_file(key_file)) as second:
        attacker = _Listener("127.0.0.9")
        attacker.send(port2, captured)
        assert _drain(second) == []
        assert second.stats.replayed == 1 and second.conn.clients == set()
        # the real ground station's next frame (its clock still 5 s behind ours) is accepted
        _from("127.0.0.1", port2, bytes(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, 9).pack(gcs_mav)))
        got = _drain(second)
        assert [m.get_type() for m in got] == ["PARAM_SET"] and got[0].param_value == 30.0
        attacker.sock.close()


def test_without_the_state_file_the_replay_was_accepted(tmp_path) -> None:
    """The attack itself, against a key without a state file (the behaviour before): accepted."""
    gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs_mav.signing.secret_key = KEY.secret
    gcs_mav.signing.sign_outgoing = True
    gcs_mav.signing.timestamp = wire.signing_timestamp_now()
    captured = bytes(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 80.0, 9).pack(gcs_mav))
    for _ in range(2):
        port = free_udp_port()
        with Link(f"udpin:127.0.0.1:{port}", 1, 1, require_v2=True, signing_key=KEY) as flight:
            _from("127.0.0.1", port, captured)
            assert [m.get_type() for m in _drain(flight)] == ["PARAM_SET"]


def test_up_with_a_udpin_ground_station_port_survives_the_flood(tmp_path) -> None:
    """The issue's attack on real processes: `up --gcs udpin:` flooded with one-byte datagrams
    from 20,000 loopback addresses. None of them receives telemetry (each was kept as a client
    before); a real ground station that then says HEARTBEAT gets ATTITUDE."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    port = free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(root))
    up = subprocess.Popen(
        [sys.executable, "-m", "sitl_bridge", "up", "hover", "--no-pilot", "--controller", "adrc", "--duration", "30",
         "--gcs", f"udpin:127.0.0.1:{port}", "--sim-port", str(free_udp_port()), "--out", str(tmp_path / "up")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=root,
    )  # fmt: skip
    watcher = _Listener("127.0.0.77")  # one of the flooding addresses, listening for telemetry
    try:
        time.sleep(4.0)  # the processes start and fly
        assert up.poll() is None, up.communicate()[0]
        watcher.send(port, b"\x00")
        for k in range(20_000):
            _from(_address(k), port, b"\x00")
        real = _Listener()
        mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        types: list[str] = []
        t_end = time.monotonic() + 6.0
        next_hb = 0.0
        while time.monotonic() < t_end:
            if time.monotonic() >= next_hb:
                real.send(port, _heartbeat(mav))
                next_hb = time.monotonic() + 1.0
            try:
                data = real.sock.recv(65535)
            except TimeoutError:
                continue
            types += [m.get_type() for m in (rx.parse_buffer(data) or [])]
        print("ATTITUDE in 6 s after the flood:", types.count("ATTITUDE"))
        assert types.count("ATTITUDE") > 60, types[:20]  # 50 Hz nominal; on main: 20 (3 Hz)
        assert watcher.received() == 0  # the flooder never became a client
        real.sock.close()
    finally:
        watcher.sock.close()
        up.terminate()
        try:
            up.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.communicate()
