"""Hostile but well-formed packets, MAVLink 1, signing: an autopilot on real loopback sockets.

The autopilot (:class:`AutopilotProcess`, no simulator needed) listens on a real UDP port;
a ground station built on pymavlink's own MAVLink object (a real signer) sends to it.
"""

from __future__ import annotations

import logging
import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.config import load_scenario
from sitl_bridge.transport import wire
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.autopilot_process import AutopilotProcess, ControllerOptions
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.signing import SigningKey

NAN, INF = math.nan, math.inf
HOSTILE = (NAN, INF, -INF, 1e38, -1e38, 3.4e38, -1.0, 0.5, 2.0, 16777216.0, -2.0**31)
KEY = SigningKey.from_passphrase("correct horse battery staple")


class Gcs:
    """A ground station on a raw socket with pymavlink's packer (optionally a signer)."""

    def __init__(self, port: int, key: SigningKey | None = None, sysid: int = 255, ts: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.addr = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=190)
        if key is not None:
            self.mav.signing.secret_key = key.secret
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = wire.signing_timestamp_now() if ts is None else ts
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            self.rx.signing.secret_key = key.secret
        self.sent: list[bytes] = []

    def send(self, msg, v1: bool = False) -> bytes:
        buf = bytes(msg.pack(self.mav, force_mavlink1=v1))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(buf, self.addr)
        self.sent.append(buf)
        return buf

    def raw(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.addr)

    def replies(self) -> list:
        out = []
        while True:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                return out
            out.extend(m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def autopilot():
    def make(key: SigningKey | None = None):
        port = free_udp_port()
        opts = ControllerOptions(sim_url=f"udpout:127.0.0.1:{free_udp_port()}", gcs_urls=(f"udpin:127.0.0.1:{port}",),
                                 setpoints="gcs", controller_name="adrc", signing_key=key)  # fmt: skip
        proc = AutopilotProcess(load_scenario("hover"), opts)
        made.append(proc)
        return proc, port

    made: list[AutopilotProcess] = []
    yield make
    for p in made:
        p.close()


def pump(proc: AutopilotProcess, gcs: Gcs, wait_s: float = 0.05) -> list:
    """Let the autopilot handle what arrived (as its loop does) and return the replies."""
    link = proc.gcs_links[0]
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        for m in link.poll(0.01):
            proc.autopilot.handle_gcs(link, m)
    return gcs.replies()


def acks(replies) -> list[int]:
    return [m.result for m in replies if m.get_type() == "COMMAND_ACK"]


def test_hostile_command_params_are_denied_and_counted(autopilot) -> None:
    proc, port = autopilot()
    gcs = Gcs(port)
    ap = proc.autopilot
    n = 0
    for bad in HOSTILE:
        gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, bad))
        if math.isinf(bad):  # (a disarm with a finite or NaN = default param2 on the ground is legitimate)
            gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, bad))
        gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, bad, 20000))
        gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, bad))
        gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, bad))
        gcs.send(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, bad, bad, bad,
                                                     bad, 2**31 - 1, -(2**31), bad))  # fmt: skip
        n += 6
        replies = pump(proc, gcs)
        results = acks(replies)
        assert len(results) >= 1
    assert ap.armed  # never disarmed by a hostile param (NaN >= 0.5 used to read as "disarm")
    assert ap.commands_rejected >= 4 * (len(HOSTILE) - 3)
    assert all(isinstance(v, int) and 0 <= v <= 100_000_000 for v in ap.intervals_us.values())
    # Well-formed commands still work afterwards.
    gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 10000))
    assert acks(pump(proc, gcs))[-1] == mavlink.MAV_RESULT_ACCEPTED
    assert ap.intervals_us[mavlink.MAVLINK_MSG_ID_ATTITUDE] == 10000
    assert ap.sys_status().errors_comm == ap.dropped_count() >= ap.commands_rejected
    gcs.close()


@pytest.mark.parametrize(
    ("name", "value", "ptype", "accepted"),
    [
        ("SR_ATT_HZ", 2.5, mavlink.MAV_PARAM_TYPE_REAL32, False),  # wrong type (was stored as 2)
        ("SR_ATT_HZ", 2.5, mavlink.MAV_PARAM_TYPE_INT32, False),  # not a whole number
        ("SR_ATT_HZ", 20.0, mavlink.MAV_PARAM_TYPE_INT32, True),
        ("ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_INT32, False),  # wrong type
        ("ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32, True),
        ("ADRC_P_WC", 30.0, 99, False),
        *[("ADRC_P_WC", v, mavlink.MAV_PARAM_TYPE_REAL32, False) for v in (NAN, INF, -INF, 1e38, -1.0, 0.0)],
        *[("SR_ATT_HZ", v, mavlink.MAV_PARAM_TYPE_INT32, False) for v in (NAN, INF, -INF, 1e38, -1.0, 16777217.0)],
        *[("COM_SP_LOSS_T", v, mavlink.MAV_PARAM_TYPE_REAL32, False) for v in (NAN, INF, -5.0, 1e9)],
    ],
)
def test_param_set_type_and_value_checks(autopilot, name, value, ptype, accepted) -> None:
    proc, port = autopilot()
    gcs = Gcs(port)
    before = proc.autopilot.params[name]
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    replies = [m for m in pump(proc, gcs) if m.get_type() == "PARAM_VALUE"]
    assert replies and replies[-1].param_id == name  # always answered with the value in force
    now = proc.autopilot.params[name]
    if accepted:
        assert now == pytest.approx(value) and replies[-1].param_value == pytest.approx(value)
        assert proc.autopilot.params.rejected == 0
    else:
        assert now == before and replies[-1].param_value == pytest.approx(before)
        assert proc.autopilot.params.rejected == 1
        assert proc.autopilot.dropped_count() >= 1
    gcs.close()


def test_hostile_setpoints_are_rejected_and_counted(autopilot) -> None:
    proc, port = autopilot()
    gcs = Gcs(port)
    bad = [
        ([NAN, 0, 0, 0], 0.5), ([INF, 0, 0, 0], 0.5), ([1e38, 1e38, 0, 0], 0.5), ([0, 0, 0, 0], 0.5), ([1, 0, 0, 0], NAN),
        ([1, 0, 0, 0], INF), ([1, 0, 0, 0], -0.1), ([1, 0, 0, 0], 1e38), ([0.5, 0.5, 0.5, 0.5], 0.5),  # 90 deg tilt
    ]
    for q, thrust in bad:
        gcs.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b0000_0111, q, NAN, INF, -INF, thrust))
    pump(proc, gcs, 0.1)
    assert proc.autopilot.setpoints_rejected == len(bad) and proc.autopilot.gcs_setpoint is None
    gcs.close()


def test_mavlink1_and_wrong_targets_are_refused(autopilot) -> None:
    proc, port = autopilot()
    gcs = Gcs(port)
    gcs.send(wire.command_long(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0), v1=True)
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32), v1=True)
    gcs.send(wire.command_long(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0))
    assert acks(pump(proc, gcs, 0.1)) == []
    st = proc.gcs_links[0].stats
    assert st.mavlink1 == 2 and st.wrong_target == 1 and proc.autopilot.armed
    assert proc.autopilot.params["ADRC_P_WC"] == pytest.approx(22.2)
    gcs.close()


def test_handler_failure_is_counted_not_raised(autopilot) -> None:
    proc, port = autopilot()
    link = proc.gcs_links[0]

    class Weird:  # a message whose field access fails: the handler must survive it
        def get_type(self):
            return "COMMAND_LONG"

        def get_srcSystem(self):  # noqa: N802
            return 255

        def get_srcComponent(self):  # noqa: N802
            return 190

    proc.autopilot.handle_gcs(link, Weird())
    assert proc.autopilot.handler_errors == 1


# ---------------------------------------------------------------- signing


COMMANDS = {
    "SET_ATTITUDE_TARGET": lambda: mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b0100_0111, [1, 0, 0, 0], 0, 0, 0, 0),
    "PARAM_SET": lambda: mavlink.MAVLink_param_set_message(1, 1, b"ADRC_P_WC", 30.0, mavlink.MAV_PARAM_TYPE_REAL32),
    "COMMAND_LONG": lambda: wire.command_long(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 12345),
}


def _effect(proc: AutopilotProcess, kind: str) -> bool:
    ap = proc.autopilot
    if kind == "SET_ATTITUDE_TARGET":
        return ap.setpoints_received > 0
    if kind == "PARAM_SET":
        return ap.params["ADRC_P_WC"] == pytest.approx(30.0)
    return ap.intervals_us.get(30) == 12345


@pytest.mark.parametrize("kind", sorted(COMMANDS))
def test_signing_rejects_unsigned_wrong_key_replayed_stale_and_v1(autopilot, kind) -> None:
    proc, port = autopilot(KEY)
    st = proc.gcs_links[0].stats
    attackers = {
        "unsigned": Gcs(port),
        "bad_signature": Gcs(port, SigningKey.from_passphrase("wrong")),
        "replayed": Gcs(port, KEY, sysid=254, ts=wire.signing_timestamp_now() - 200 * 100_000),  # a 200 s old new stream
    }
    for counter, g in attackers.items():
        g.send(COMMANDS[kind]())
        pump(proc, g)
        assert not _effect(proc, kind), counter
        assert getattr(st, counter) == 1, (counter, st)
        g.close()
    legit = Gcs(port, KEY)
    legit.send(COMMANDS[kind](), v1=True)  # MAVLink 1 cannot be signed: refused
    pump(proc, legit)
    assert not _effect(proc, kind) and st.mavlink1 + st.unsigned >= 2
    frame = legit.send(COMMANDS[kind]())
    pump(proc, legit, 0.1)
    proc.autopilot.service(time.monotonic() + 3600.0)  # HEARTBEAT and SYS_STATUS now
    replies = pump(proc, legit, 0.1)
    assert _effect(proc, kind), st
    assert replies and all(m.get_signed() for m in replies)  # telemetry and answers are signed (and verified)
    before = st.replayed
    legit.raw(frame)  # the same frame again: replayed timestamp
    pump(proc, legit)
    assert st.replayed == before + 1
    # A forged frame with a far-future timestamp does not lock the real sender out.
    forger = Gcs(port, SigningKey.from_passphrase("wrong"), sysid=255, ts=wire.signing_timestamp_now() + 10**12)
    forger.send(COMMANDS[kind]())
    pump(proc, forger)
    n_rx = st.rx_messages
    legit.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    pump(proc, legit)
    assert st.rx_messages == n_rx + 1
    assert proc.autopilot.dropped_count() >= 5
    legit.close()
    forger.close()


def test_signing_key_never_shows(autopilot, caplog, tmp_path) -> None:
    caplog.set_level(logging.DEBUG)
    key_file = tmp_path / "key"
    key_file.write_text("0123456789abcdef" * 4 + "\n")
    key = SigningKey.from_file(key_file)
    assert key.secret == bytes.fromhex("0123456789abcdef" * 4)
    proc, port = autopilot(key)
    gcs = Gcs(port)
    gcs.send(COMMANDS["PARAM_SET"]())
    pump(proc, gcs)
    gcs.close()
    text = caplog.text + repr(proc.opts) + str(proc.opts) + repr(key)
    for secret in ("0123456789abcdef", key.secret.hex(), repr(key.secret)):
        assert secret not in text
    assert "SigningKey(<secret>)" in repr(proc.opts)


@pytest.mark.parametrize("content", [b"", b"\n", b"two\nlines\n", b"\xff\xfe\x00binary", b"x" * 5000])
def test_bad_key_files_are_refused(tmp_path, content) -> None:
    from sitl_bridge.transport.addresses import LinkError

    p = tmp_path / "key"
    p.write_bytes(content)
    with pytest.raises(LinkError, match="--signing-key"):
        SigningKey.from_file(p)


# ---------------------------------------------------------------- exposure


def test_sockets_bind_loopback_and_udpout_accepts_its_peer_only() -> None:
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with Link(f"udpout:127.0.0.1:{peer.getsockname()[1]}", 1, 1) as lk:
        assert lk.local_address()[0] == "127.0.0.1"
        hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 255, 190))
        stranger.sendto(hb, lk.local_address())
        peer.sendto(hb, lk.local_address())
        time.sleep(0.05)
        assert len(lk.poll(0.1)) == 1  # the stranger's datagram never reaches us
    with Link("udpin:127.0.0.1:0", 1, 1) as lk:
        assert lk.local_address()[0] == "127.0.0.1"
    peer.close()
    stranger.close()


def test_remote_addresses_need_allow_remote(caplog) -> None:
    from sitl_bridge.transport.addresses import LinkError

    with pytest.raises(LinkError, match="--allow-remote"):
        Link("udpin:0.0.0.0:0", 1, 1)
    caplog.set_level(logging.WARNING)
    with Link("udpin:0.0.0.0:0", 1, 1, allow_remote=True) as lk:
        assert lk.local_address()[0] == "0.0.0.0"
    assert "NOT signed" in caplog.text


def test_a_paired_link_ignores_and_counts_other_senders() -> None:
    port = free_udp_port()
    tx = mavlink.MAVLink(None, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    with Link(f"udpin:127.0.0.1:{port}", 1, 51, pair=True, repair_after_s=0.3) as sim:
        first, second = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        first.bind(("127.0.0.1", 0))
        second.bind(("127.0.0.1", 0))
        first.sendto(hb.pack(tx), ("127.0.0.1", port))
        assert len(sim.poll(0.2)) == 1 and sim.peer == first.getsockname()
        for _ in range(10):
            second.sendto(hb.pack(tx), ("127.0.0.1", port))
        time.sleep(0.05)
        assert sim.poll(0.05) == [] and sim.stats.foreign == 10
        sim.send_bytes(b"to-peer")
        first.settimeout(0.5)
        assert first.recv(100) == b"to-peer"
        time.sleep(0.35)  # the peer went silent: a new partner (a restarted autopilot) may take over
        second.sendto(hb.pack(tx), ("127.0.0.1", port))
        assert len(sim.poll(0.2)) == 1 and sim.peer == second.getsockname()
        first.close()
        second.close()
