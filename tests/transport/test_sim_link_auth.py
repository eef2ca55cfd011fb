"""The simulator link is authenticated and exclusive (issue 21 item 1): the attacks themselves.

Real processes (simulator and autopilot started by ``run_lockstep``), real UDP sockets on
127.0.0.1, and an attacker that is another local process's socket: it floods the simulator
port with HEARTBEATs while the flight starts (the race), tries to bind the simulator port
beside it (the co-bind), and injects fake states and actuator commands into both HIL ports.
With the per-flight key the flight is bit for bit the in-process one; without it the same
attacker wins the pairing (what was reported), so the test can fail.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.types import VehicleState
from sitl_bridge.loop import run_inprocess
from sitl_bridge.results import trace_difference
from sitl_bridge.transport import hil_frames, wire
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.signing import FrameSigner, SigningKey
from sitl_bridge.transport.sitl import run_lockstep

KEY = bytes(range(32))
STATE = VehicleState(0.25, 1.0, 2.0, -10.0, 0.1, 0.2, 0.3, 0.99, 0.1, 0.05, 0.02, 0.5, -0.4, 0.3, 0.01, 0.02, 0.03,
                     0.1, -0.2, -9.8, 528.0, 528.0, 528.0, 528.0, 10.0)  # fmt: skip


def _signed_mav(secret: bytes, sysid: int, compid: int) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, sysid, compid)
    wire.install_signing(mav, secret)
    return mav


# ---------------------------------------------------------------- the frames


def test_signed_hand_packed_frames_are_pymavlinks_signed_frames() -> None:
    tx = _signed_mav(KEY, 1, 51)
    signer = FrameSigner(tx)
    plain = hil_frames.pack_state(STATE, 7, 1, 51)
    signed = hil_frames.pack_state(STATE, 7, 1, 51, signer=signer)
    assert len(signed) == len(plain) + 2 * 13
    ts = int.from_bytes(signed[12 + signed[1] + 1 : 12 + signed[1] + 7], "little")
    ref = mavlink.MAVLink(None, 1, 51)
    ref.signing.secret_key, ref.signing.sign_outgoing, ref.signing.link_id, ref.signing.timestamp = KEY, True, 0, ts
    hsq, sensor = wire.encode_state(STATE)
    ref.seq = 7
    first = hsq.pack(ref)
    ref.seq = 8
    assert signed == first + sensor.pack(ref)  # byte for byte, both timestamps (ts, ts + 1)
    assert tx.signing.timestamp == ts + 2
    again = signer.restamp(signed)  # a re-sent state: the same frames, later timestamps
    ts2 = int.from_bytes(again[12 + again[1] + 1 : 12 + again[1] + 7], "little")
    assert ts2 >= ts + 2
    ref.signing.timestamp, ref.seq = ts2, 7
    first = hsq.pack(ref)
    ref.seq = 8
    assert again == first + sensor.pack(ref)
    act_signer = FrameSigner(_signed_mav(KEY, 1, 1))
    signed_act = hil_frames.pack_actuators(250_000, (510.0, 520.0, 530.0, 540.0), True, 9, 1, 1, signer=act_signer)
    ts = int.from_bytes(signed_act[-12:-6], "little")
    ref = mavlink.MAVLink(None, 1, 1)
    ref.signing.secret_key, ref.signing.sign_outgoing, ref.signing.link_id, ref.signing.timestamp = KEY, True, 0, ts
    ref.seq = 9
    assert signed_act == wire.encode_actuators(250_000, (510.0, 520.0, 530.0, 540.0), True).pack(ref)
    rx = _signed_mav(KEY, 1, 1)
    assert [m.get_type() for m in rx.parse_buffer(signed)] == ["HIL_STATE_QUATERNION", "HIL_SENSOR"]
    assert [m.get_type() for m in rx.parse_buffer(signed_act)] == ["HIL_ACTUATOR_CONTROLS"]
    # the decoders read the signed frames in place, as their unsigned twins
    act = hil_frames.pack_actuators(250_000, (510.0, 520.0, 530.0, 540.0), True, 9, 1, 1)
    assert hil_frames.decode_actuators_datagram(signed_act, True) == hil_frames.decode_actuators_datagram(act)
    assert hil_frames.decode_actuators_datagram(signed_act) is None and hil_frames.decode_actuators_datagram(act, True) is None
    parsed = hil_frames.parse_datagram(signed + signed_act, True)
    cut = 12 + signed[1] + 13  # the second frame
    assert [m.get_msgbuf() for m in parsed] == [signed[:cut], signed[cut:], signed_act]  # whole signed frames
    unsigned = hil_frames.parse_datagram(plain + act)
    assert [m.__dict__ for m in parsed] == [m.__dict__ for m in unsigned]
    assert hil_frames.parse_datagram(signed) is None and hil_frames.parse_datagram(plain, True) is None


def test_the_check_passes_fresh_signed_frames_once_and_refuses_everything_else() -> None:
    signer = FrameSigner(_signed_mav(KEY, 1, 51))
    plain = hil_frames.pack_state(STATE, 7, 1, 51)
    signed = hil_frames.pack_state(STATE, 7, 1, 51, signer=signer)
    rx = FrameSigner(_signed_mav(KEY, 1, 1))
    assert rx.verify(signed) is True and rx.pending[0] == (0, 1, 51)
    assert hil_frames.decode_state_datagram(signed, True) == hil_frames.decode_state_datagram(plain)
    # each decoder reads only the kind of frame it is asked for
    assert hil_frames.decode_state_datagram(signed) is None and hil_frames.decode_state_datagram(plain, True) is None
    assert rx.verify(signed) and rx.streams == {}  # not used yet: checking commits nothing
    passed = rx.pending
    rx.commit()
    assert rx.streams == {passed[0]: passed[1]} and rx.pending is None
    assert rx.verify(signed) is False and rx.pending is None  # used: the same bytes again are a replay
    rx.commit()  # after a failed check: records nothing
    assert rx.verify(signer.restamp(signed))  # a re-sent state is signed anew
    wrong = hil_frames.pack_state(STATE, 7, 1, 51, signer=FrameSigner(_signed_mav(b"\x01" * 32, 1, 51)))
    flipped = bytearray(signer.restamp(signed))
    flipped[20] ^= 1
    second_flipped = bytearray(signer.restamp(signed))
    second_flipped[len(signed) - 20] ^= 1  # in the second frame
    old = mavlink.MAVLink(None, 1, 52)  # a stream never seen, with a timestamp a minute old
    old.signing.secret_key, old.signing.sign_outgoing = KEY, True
    old.signing.timestamp = wire.signing_timestamp_now() - int(61 * 1e5)
    stale = b"".join(m.pack(old) for m in wire.encode_state(STATE))
    old.signing.timestamp = wire.signing_timestamp_now() - int(59 * 1e5)
    recent = b"".join(m.pack(old) for m in wire.encode_state(STATE))
    other = FrameSigner(_signed_mav(KEY, 1, 53))
    cut = 12 + signed[1] + 13  # the second frame
    mixed = signer.restamp(signed)[:cut] + hil_frames.pack_state(STATE, 7, 1, 53, signer=other)[cut:]  # two streams
    bad = (plain, wrong, bytes(flipped), bytes(second_flipped), stale, signer.restamp(signed)[:-1], mixed, b"", b"\xfd" * 40)
    for data in bad:
        assert rx.verify(data) is False
    assert rx.verify(recent)


def test_the_frames_of_a_datagram_must_be_one_stream_in_time_order() -> None:
    signer = FrameSigner(_signed_mav(KEY, 1, 51))
    rx_mav = _signed_mav(KEY, 1, 1)
    rx = FrameSigner(rx_mav)
    assert rx.streams is rx_mav.signing.stream_timestamps  # pymavlink's dict itself: one record of the streams
    a = hil_frames.pack_state(STATE, 7, 1, 51, signer=signer)
    cut = 12 + a[1] + 13
    first, second = a[:cut], a[cut:]
    ts1 = int.from_bytes(first[-12:-6], "little")
    assert int.from_bytes(second[-12:-6], "little") == ts1 + 1
    assert rx.verify(first + second) and rx.pending == ((0, 1, 51), ts1 + 1)  # the stream, the last frame's timestamp
    assert rx.verify(second + first) is False  # each validly signed, but the second is older
    assert rx.verify(first + first) is False  # the same timestamp twice
    rx_mav.signing.stream_timestamps[(0, 1, 51)] = ts1  # pymavlink's path used the first frame
    assert rx.verify(first + second) is False  # its first frame is no newer than what was used
    assert rx.verify(second) and rx.pending == ((0, 1, 51), ts1 + 1)
    rx.commit()
    assert rx_mav.signing.stream_timestamps == {(0, 1, 51): ts1 + 1}
    assert rx.verify(second) is False
    with pytest.raises(TypeError):
        hil_frames._finish(signer, bytearray(first[: 10 + first[1]]), 0)  # bytes only
    with pytest.raises(ValueError):
        signer.restamp(hil_frames.pack_state(STATE, 7, 1, 51))  # restamp takes signed frames only
    with pytest.raises(ValueError):
        signer.restamp(a[:-1])



def test_commit_never_rolls_a_stream_back_and_a_new_key_keeps_the_signers_dict() -> None:
    signer = FrameSigner(_signed_mav(KEY, 1, 51))
    rx_mav = _signed_mav(KEY, 1, 1)
    rx = FrameSigner(rx_mav)
    older = hil_frames.pack_state(STATE, 7, 1, 51, signer=signer)
    newer = hil_frames.pack_state(STATE, 9, 1, 51, signer=signer)
    assert rx.verify(older)
    rx_mav.signing.stream_timestamps[(0, 1, 51)] = int.from_bytes(newer[-12:-6], "little")  # pymavlink's path used newer
    rx.commit()  # what verify passed is older than what is recorded now: nothing goes back
    assert rx.streams[(0, 1, 51)] == int.from_bytes(newer[-12:-6], "little")
    assert rx.verify(newer) is False  # still a replay
    with pytest.raises(TypeError):
        rx.verify(None)
    assert rx.pending is None  # a check that failed (even by raising) leaves nothing to commit
    # a key installed again on the same codec empties the dict the signer holds, in place
    wire.install_signing(rx_mav, KEY)
    assert rx.streams is rx_mav.signing.stream_timestamps and rx.streams == {}


def test_finish_and_restamp_refuse_what_they_cannot_sign() -> None:
    signer = FrameSigner(_signed_mav(KEY, 1, 51))
    plain = hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1)
    signed = hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1, signer=signer)
    with pytest.raises(TypeError):
        hil_frames._finish(None, None, 0)
    with pytest.raises(TypeError):
        signer.restamp(None)
    with pytest.raises(ValueError, match="signed flag"):
        hil_frames._finish(signer, plain[:-2], 0)  # an unsigned frame handed to a signer
    with pytest.raises(ValueError, match="signed flag"):
        hil_frames._finish(None, signed[: -2 - 13], 0)  # a signed frame without one


# ---------------------------------------------------------------- the sockets


def test_a_listening_port_cannot_be_bound_beside_it() -> None:
    with Link("udpin:127.0.0.1:0", 1, 51, pair=True, fast_hil=True) as sim:
        port = sim.local_address()[1]
        for host in ("127.0.0.1", "0.0.0.0"):
            for opt in (socket.SO_REUSEADDR, socket.SO_REUSEPORT):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, opt, 1)
                with pytest.raises(OSError) as exc:
                    s.bind((host, port))
                assert exc.value.errno == errno.EADDRINUSE
                s.close()


def test_a_keyed_link_pairs_only_with_a_signed_hello_and_counts_the_rest() -> None:
    key = SigningKey(KEY)
    port = free_udp_port()
    hb = wire.heartbeat(2, 8, 0, 0, 4)
    with Link(f"udpin:127.0.0.1:{port}", 1, 51, pair=True, fast_hil=True, signing_key=key) as sim, \
            Link(f"udpout:127.0.0.1:{port}", 1, 1, fast_hil=True, signing_key=key) as ap:  # fmt: skip
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        stranger.sendto(hb.pack(mavlink.MAVLink(None, 1, 1)), ("127.0.0.1", port))  # unsigned
        stranger.sendto(hb.pack(_signed_mav(b"\x02" * 32, 1, 1)), ("127.0.0.1", port))  # wrong key
        act = hil_frames.pack_actuators(0, (500.0,) * 4, True, 0, 1, 1)
        stranger.sendto(act, ("127.0.0.1", port))
        time.sleep(0.05)
        assert sim.poll(0.1) == [] and sim.peer is None
        assert sim.stats.unsigned >= 2 and sim.stats.bad_signature == 1
        ap.send(hb)
        assert [m.get_type() for m in sim.poll(1.0)] == ["HEARTBEAT"] and sim.peer == ap.local_address()
        sim.send_packed(hil_frames.pack_state(STATE, sim.next_seq(2), 1, 51, signer=sim.frame_signer), 2)
        got = ap.recv_hil(1.0, hil_frames.decode_state_datagram, 2)
        assert got is not None and got[0] == 250_000
        ap.send_packed(hil_frames.pack_actuators(got[0], (500.0,) * 4, True, ap.next_seq(), 1, 1, signer=ap.frame_signer))
        assert sim.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1) == (250_000, (500.0,) * 4)
        ap.send_packed(hil_frames.pack_actuators(got[0], (400.0,) * 4, True, ap.next_seq(), 1, 1))  # unsigned: refused
        assert sim.recv_hil(0.2, hil_frames.decode_actuators_datagram, 1) is None and sim.stats.unsigned >= 3
        stranger.close()


# ---------------------------------------------------------------- the attacks, on real processes


def _autopilot_ports(sim_port: int) -> list[int]:
    """The local ports of sockets connected to 127.0.0.1:``sim_port`` (any user can read /proc/net/udp)."""
    want = f"0100007F:{sim_port:04X}"
    out = []
    with open("/proc/net/udp") as fh:
        for line in fh.readlines()[1:]:
            fields = line.split()
            if fields[2] == want:
                out.append(int(fields[1].split(":")[1], 16))
    return out


class Attacker(threading.Thread):
    """A local process's socket attacking the simulator link of a flight on ``sim_port``.

    From before the simulator binds until stopped: HEARTBEATs to the simulator port (every
    0.5 ms), an answer with a full-roll HIL_ACTUATOR_CONTROLS to every state it receives,
    fake states (time going back: a "restart") to every autopilot port it finds, attempts
    to bind the simulator port beside it.
    """

    def __init__(self, sim_port: int) -> None:
        super().__init__(daemon=True)
        self.sim_port = sim_port
        self.stop = threading.Event()
        self.states_received = 0
        self.sent = 0
        self.cobind_refused = 0
        self.cobind_won = 0
        self.injected_states = 0

    def run(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        mav = mavlink.MAVLink(None, 1, 1)
        wrong = _signed_mav(b"\x03" * 32, 1, 1)
        hb = wire.heartbeat(2, 8, 0, 0, 4)
        fake = hil_frames.pack_state(STATE._replace(t_s=0.0, qw=0.866, qx=0.5, qy=0.0, qz=0.0), 0, 1, 51)
        next_cobind = 0.0
        while not self.stop.is_set():
            for frame in (hb.pack(mav), hb.pack(wrong)):
                try:
                    s.sendto(frame, ("127.0.0.1", self.sim_port))
                    self.sent += 1
                except OSError:
                    pass
            try:
                while True:
                    data = s.recv(65535)
                    got = hil_frames.decode_state_datagram(data)
                    if got is not None:
                        self.states_received += 1
                        s.sendto(hil_frames.pack_actuators(got[0], (0.0, 800.0, 0.0, 800.0), True, 0, 1, 1),
                                 ("127.0.0.1", self.sim_port))  # fmt: skip
            except OSError:
                pass
            now = time.monotonic()
            if now >= next_cobind:
                next_cobind = now + 0.05
                self._cobind()
                for port in _autopilot_ports(self.sim_port):
                    try:
                        s.sendto(fake, ("127.0.0.1", port))
                        self.injected_states += 1
                    except OSError:
                        pass
            time.sleep(0.0005)
        s.close()

    def _cobind(self) -> None:
        for opt in (socket.SO_REUSEADDR, socket.SO_REUSEPORT):
            c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            c.setsockopt(socket.SOL_SOCKET, opt, 1)
            try:
                c.bind(("127.0.0.1", self.sim_port))
            except OSError:
                self.cobind_refused += 1
            else:
                self.cobind_won += 1  # the port was free (the simulator not up yet, or gone)
            finally:
                c.close()


@pytest.fixture(scope="module")
def scenario():
    return dataclasses.replace(load_scenario("paper-step"), duration_s=2.0)


@pytest.fixture(scope="module")
def reference(scenario):
    return run_inprocess(scenario, make_controller(scenario, "adrc"))


@pytest.mark.slow
def test_an_attacker_racing_and_injecting_changes_nothing_of_an_authenticated_flight(scenario, reference) -> None:
    port = free_udp_port()
    attacker = Attacker(port)
    attacker.start()
    time.sleep(0.1)
    try:
        res = run_lockstep(scenario, "adrc", sim_port=port, sim_first=True)
    finally:
        attacker.stop.set()
        attacker.join(5)
    assert attacker.sent > 1000 and attacker.cobind_refused > 0 and attacker.injected_states > 0
    assert attacker.states_received == 0  # never paired: it saw no state
    assert len(res.trace["t_s"]) == scenario.n_control_steps
    assert trace_difference(res.trace, reference.trace) == 0.0  # the flight is the in-process one, bit for bit
    link = res.extra["sim_link"]
    assert link["unsigned"] + link["bad_signature"] + link["foreign"] > 100
    ctrl = res.extra["controller_report"]
    assert ctrl["restarts"] == 0 and ctrl["stale_states"] == 0 and res.extra["missing_controller_rows"] == 0


@pytest.mark.slow
def test_without_the_key_the_same_attacker_wins_the_pairing(scenario, reference) -> None:
    """What was reported (the attack reproduced on an unauthenticated link): the test above can fail.

    A race: the autopilot's hello may still come first on a loaded machine, so up to three flights.
    """
    for _ in range(3):
        port = free_udp_port()
        attacker = Attacker(port)
        attacker.start()
        time.sleep(0.1)
        try:
            res = run_lockstep(scenario, "adrc", sim_port=port, sim_first=True, authenticate=False)
        finally:
            attacker.stop.set()
            attacker.join(5)
        if attacker.states_received > 0:
            break
    assert attacker.states_received > 0  # it paired and flew states
    assert len(res.trace["t_s"]) != len(reference.trace["t_s"]) or trace_difference(res.trace, reference.trace) > 0.0


# ---------------------------------------------------------------- processes started by hand

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "sitl_bridge"]


def test_a_bad_sim_key_file_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    from sitl_bridge.cli import main

    empty = tmp_path / "empty.key"
    empty.write_text("")
    for bad in (str(tmp_path / "missing.key"), str(empty), str(tmp_path)):
        assert main(["sim", "paper-step", "--url", "udpin:127.0.0.1:0", "--sim-key-file", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--sim-key-file" in err and "Traceback" not in err, err


@pytest.mark.slow
def test_hand_started_processes_share_the_key_by_file_and_a_squatter_on_the_sim_port_flies_nothing(tmp_path) -> None:
    """A process holding the simulator port before the simulator starts gets the autopilot's hellos
    and feeds it fake states (time going back, a 'restart'): none is answered or flown; the real
    simulator started with the same key file then flies every step, with no restart."""
    key = tmp_path / "sim.key"
    key.write_text(os.urandom(32).hex() + "\n")
    key.chmod(0o600)
    port = free_udp_port()
    squatter = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    squatter.bind(("127.0.0.1", port))
    squatter.settimeout(0.2)
    ctrl = subprocess.Popen([*CLI, "controller", "--scenario", "paper-step", "--sim", f"udpout:127.0.0.1:{port}",
                             "--setpoints", "scenario", "--gcs", "udpin:127.0.0.1:0", "--controller", "adrc",
                             "--sim-key-file", str(key)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip
    sim = None
    try:
        reader = mavlink.MAVLink(None, 255, 1)  # no key: reads signed frames without checking them
        wrong = _signed_mav(b"\x04" * 32, 1, 51)
        hellos = answers = fakes = 0
        deadline = time.monotonic() + 60
        while hellos < 20 and time.monotonic() < deadline:
            try:
                data, addr = squatter.recvfrom(65535)
            except TimeoutError:
                continue
            types = [m.get_type() for m in reader.parse_buffer(data) or []]
            hellos += types.count("HEARTBEAT")
            answers += types.count("HIL_ACTUATOR_CONTROLS")
            t_s = 2.0 - 0.05 * hellos  # time going back on every state
            fake = hil_frames.pack_state(STATE._replace(t_s=t_s, qw=0.866, qx=0.5, qy=0.0, qz=0.0), 0, 1, 51)
            squatter.sendto(fake, addr)
            squatter.sendto(b"".join(m.pack(wrong) for m in wire.encode_state(STATE._replace(t_s=t_s))), addr)
            fakes += 2
        assert hellos >= 20, "the autopilot never said hello"
        squatter.close()
        sim = subprocess.run([*CLI, "sim", "paper-step", "--url", f"udpin:127.0.0.1:{port}", "--duration", "1",
                              "--sim-key-file", str(key)], cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
        ctrl.send_signal(signal.SIGINT)
        text = ctrl.communicate(timeout=30)[0]
    finally:
        if ctrl.poll() is None:
            ctrl.kill()
            ctrl.wait(5)
    assert answers == 0  # no fake state was answered
    assert sim.returncode == 0 and "sim: 1000 steps" in sim.stdout, sim.stdout + sim.stderr
    assert "not authenticated" not in sim.stdout + sim.stderr + text
    assert "controller: 1000 steps answered" in text and "0 simulator restarts" in text, text
    dropped = int(text.split(" simulator-link datagrams dropped")[0].rsplit(" ", 1)[1])
    assert dropped >= fakes * 0.9, (dropped, fakes, text)  # counted (the last few may still be in flight)


def _children_of(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except (OSError, IndexError, ValueError):
                pass
    return out


def test_each_flight_gets_its_own_key_and_a_callers_key_is_kept() -> None:
    from sitl_bridge.transport.autopilot_process import ControllerOptions
    from sitl_bridge.transport.launch import FlightPlan, with_flight_key
    from sitl_bridge.transport.sim_process import SimOptions

    sc = load_scenario("paper-step")
    plan = FlightPlan(sc, SimOptions(), ControllerOptions())
    a, b = with_flight_key(plan), with_flight_key(plan)
    assert a.sim_options.sim_key is a.controller_options.sim_key and a.sim_options.sim_key is not None
    assert a.sim_options.sim_key != b.sim_options.sim_key
    assert with_flight_key(a) is a
    assert with_flight_key(dataclasses.replace(plan, authenticate=False)).sim_options.sim_key is None
    assert "<secret>" in repr(a.sim_options) and a.sim_options.sim_key.secret.hex() not in repr(a)


@pytest.mark.slow
def test_the_flight_key_reaches_the_children_through_the_spawn_pipe_only(tmp_path, scenario) -> None:
    from sitl_bridge.transport.autopilot_process import ControllerOptions
    from sitl_bridge.transport.launch import FlightPlan, fly
    from sitl_bridge.transport.sim_process import SimOptions

    secret = os.urandom(32)
    key = SigningKey(secret)
    port = free_udp_port()
    plan = FlightPlan(scenario, SimOptions(url=f"udpin:127.0.0.1:{port}", sim_key=key),
                      ControllerOptions(sim_url=f"udpout:127.0.0.1:{port}", gcs_urls=(), setpoints="scenario",
                                        controller_name="adrc", exit_with_sim=True, sim_key=key),
                      record_dir=tmp_path)  # fmt: skip
    seen: dict[int, bytes] = {}
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            for pid in _children_of(os.getpid()):
                try:
                    with open(f"/proc/{pid}/cmdline", "rb") as c, open(f"/proc/{pid}/environ", "rb") as e:
                        seen[pid] = c.read() + b"\0" + e.read()
                except OSError:
                    pass
            time.sleep(0.01)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        res = fly(plan)
    finally:
        done.set()
        watcher.join(5)
    assert res is not None and len(res.trace["t_s"]) == scenario.n_control_steps
    assert res.extra["sim_link"]["unsigned"] == 0 and res.extra["controller_report"]["sim_link"]["unsigned"] == 0
    assert len(seen) >= 2  # the simulator and the autopilot
    for text in seen.values():
        for form in (secret, secret.hex().encode(), secret.hex().upper().encode()):
            assert form not in text


@pytest.mark.parametrize("entry", [[0, 1, 51, 1 << 64], [0, 1, 51, -1], [256, 1, 51, 5], [0, 1, 51, 1 << 48]])
def test_a_state_file_out_of_range_is_ignored_not_fatal(tmp_path, entry, caplog) -> None:
    # a tampered streams file must not reach the compiled check (a uint64 conversion would raise mid-flight)
    from sitl_bridge.transport.signing import StreamState

    path = tmp_path / "k.streams.json"
    path.write_text(json.dumps({"streams": [entry]}))
    streams: dict = {}
    StreamState(path).load_into(streams)
    assert streams == {}
    assert "out of range" in caplog.text
    rx_mav = _signed_mav(KEY, 1, 1)
    rx = FrameSigner(rx_mav)
    StreamState(path).load_into(rx_mav.signing.stream_timestamps)
    assert rx.verify(hil_frames.pack_state(STATE, 7, 1, 51, signer=FrameSigner(_signed_mav(KEY, 1, 51))))
