"""Fuzz the SITL's UDP ports during a lockstep flight (issue 10).

A lockstep flight (``run_lockstep``, ground-station link signed) flies while two fuzzer
processes send mutated and malformed MAVLink frames:

* at the ground-station port, acting as the ground station (it binds the port the autopilot
  streams to, so its datagrams are the ones the autopilot accepts from that address): random
  bytes, bit flips of real frames, CRC-valid mutations of real frames (payload bytes changed,
  CRC recomputed), truncated MAVLink 2 frames, MAVLink 1 frames, wrong targets, unsigned and
  wrongly signed frames, replays, and frames *validly signed with the key* whose fields are
  NaN, +-inf, huge, negative or of the wrong type, in every field of every message the
  autopilot handles (COMMAND_LONG, COMMAND_INT, PARAM_SET, PARAM_REQUEST_READ,
  PARAM_REQUEST_LIST, SET_ATTITUDE_TARGET, HEARTBEAT); 1 to 8 frames per datagram;
* at the simulator port, from another address: the same kinds plus hostile
  HIL_ACTUATOR_CONTROLS (the simulator is paired with its autopilot and must ignore them).

Then: the flight must end (no hang), the trace must equal the undisturbed in-process run bit
for bit, the drops must be counted in SYS_STATUS (seen by the fuzzing ground station) and in
the run summary. Prints one JSON document with the figures.

Run: ``.venv/bin/python benchmarks/fuzz_mavlink.py --frames 1000000`` (the CI test runs a
short version).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import random
import socket
import struct
import sys
import time

NAN, INF = math.nan, math.inf
SPECIAL_FLOATS = (NAN, INF, -INF, 3.4e38, -3.4e38, 1e30, -1.0, -1e9, 1e9, 0.5, 2.5)
#: Values no handled field accepts (the validly signed hostile frames use only these, so that
#: a frame the autopilot obeys cannot change the flight and the trace must stay identical).
INVALID_FLOATS = (NAN, INF, -INF, 3.4e38, -3.4e38, 1e30, -1e9, 1e9)
PASSPHRASE = "fuzz key (never shown)"


def _messages(mav_mod, values) -> list:
    """Every handled message with each numeric field set to each hostile value."""
    m = mav_mod
    out = []
    templates = [
        ("COMMAND_LONG", lambda **f: m.MAVLink_command_long_message(**f),
         dict(target_system=1, target_component=1, command=400, confirmation=0, param1=1.0, param2=0.0, param3=0.0,
              param4=0.0, param5=0.0, param6=0.0, param7=0.0)),
        ("COMMAND_LONG", lambda **f: m.MAVLink_command_long_message(**f),
         dict(target_system=1, target_component=1, command=511, confirmation=0, param1=30.0, param2=1000.0, param3=0.0,
              param4=0.0, param5=0.0, param6=0.0, param7=0.0)),
        ("COMMAND_LONG", lambda **f: m.MAVLink_command_long_message(**f),
         dict(target_system=1, target_component=1, command=512, confirmation=0, param1=148.0, param2=0.0, param3=0.0,
              param4=0.0, param5=0.0, param6=0.0, param7=0.0)),
        ("COMMAND_INT", lambda **f: m.MAVLink_command_int_message(**f),
         dict(target_system=1, target_component=1, frame=0, command=400, current=0, autocontinue=0, param1=1.0,
              param2=0.0, param3=0.0, param4=0.0, x=0, y=0, z=0.0)),
        ("PARAM_SET", lambda **f: m.MAVLink_param_set_message(**f),
         dict(target_system=1, target_component=1, param_id=b"ADRC_P_WC", param_value=NAN, param_type=9)),
        ("PARAM_SET", lambda **f: m.MAVLink_param_set_message(**f),
         dict(target_system=1, target_component=1, param_id=b"ADRC_P_B", param_value=NAN, param_type=9)),
        ("PARAM_SET", lambda **f: m.MAVLink_param_set_message(**f),
         dict(target_system=1, target_component=1, param_id=b"SR_ATT_HZ", param_value=50.0, param_type=6)),
        ("PARAM_REQUEST_READ", lambda **f: m.MAVLink_param_request_read_message(**f),
         dict(target_system=1, target_component=1, param_id=b"ADRC_P_WC", param_index=-1)),
        ("PARAM_REQUEST_LIST", lambda **f: m.MAVLink_param_request_list_message(**f),
         dict(target_system=1, target_component=1)),
        ("SET_ATTITUDE_TARGET", lambda **f: m.MAVLink_set_attitude_target_message(**f),
         dict(time_boot_ms=0, target_system=1, target_component=1, type_mask=7, q=[1.0, 0.0, 0.0, 0.0], body_roll_rate=0.0,
              body_pitch_rate=0.0, body_yaw_rate=0.0, thrust=0.5)),
        ("HEARTBEAT", lambda **f: m.MAVLink_heartbeat_message(**f),
         dict(type=6, autopilot=8, base_mode=0, custom_mode=0, system_status=4, mavlink_version=3)),
        ("HIL_ACTUATOR_CONTROLS", lambda **f: m.MAVLink_hil_actuator_controls_message(**f),
         dict(time_usec=0, controls=[0.5] * 16, mode=129, flags=1)),
    ]
    ints = (0, 1, -1, 2**31 - 1, -(2**31), 255, 65535, 2**32 - 1)
    for _, make, base in templates:
        out.append(make(**base))
        for key, v0 in base.items():
            if isinstance(v0, float):
                vals = values
            elif isinstance(v0, list):
                vals = values
            elif isinstance(v0, int):
                vals = ints
            else:
                vals = (b"", b"\xff" * 16, b"ADRC_P_WC\x00junk", b"X" * 16)
            for v in vals:
                f = dict(base)
                f[key] = [v] * len(v0) if isinstance(v0, list) else v
                if key == "param_type" or (key in ("type_mask", "mode", "flags") and isinstance(v, int)):
                    f[key] = v & 0xFF
                try:
                    out.append(make(**f))
                except Exception:  # noqa: BLE001 - a value the packer cannot hold: skip it
                    pass
    return out


def _pack(msg, mav, v1: bool = False) -> bytes | None:
    try:
        buf = bytes(msg.pack(mav, force_mavlink1=v1))
    except Exception:  # noqa: BLE001 - unpackable value (e.g. an int out of its field's range)
        return None
    mav.seq = (mav.seq + 1) % 256
    return buf


def _crc_valid_mutation(frame: bytes, rng: random.Random, crc_extra: dict[int, int]) -> bytes:
    """Change payload bytes of an unsigned MAVLink 2 frame and recompute its CRC."""
    from pymavlink.dialects.v20.common import x25crc

    if len(frame) < 13 or frame[0] != 0xFD:
        return frame
    b = bytearray(frame[: 10 + frame[1] + 2])
    plen = b[1]
    for _ in range(rng.randint(1, 4)):
        if plen:
            b[10 + rng.randrange(plen)] = rng.randrange(256)
    msgid = b[7] | (b[8] << 8) | (b[9] << 16)
    crc = x25crc(bytes(b[1 : 10 + plen]))
    crc.accumulate(bytes((crc_extra.get(msgid, 0),)))
    b[10 + plen : 12 + plen] = struct.pack("<H", crc.crc)
    if rng.random() < 0.3:  # also a wrong target now and then
        if plen >= 2 and b[10 + plen - 1] in (1, 0):
            b[10 + plen - 1] = rng.choice((2, 42, 255))
    return bytes(b)


def hostile_messages() -> list:
    """The handled messages with invalid values in each field (for fresh, validly signed frames)."""
    from pymavlink.dialects.v20 import common as m

    return [msg for msg in _messages(m, INVALID_FLOATS) if msg.get_type() != "HIL_ACTUATOR_CONTROLS"]


def build_pool(seed: int, n_random: int = 2000) -> list[tuple[bytes, int]]:
    """Datagrams (each 1..8 frames) of every kind; the fuzzer cycles through them with fresh noise."""
    from pymavlink.dialects.v20 import common as m

    from sitl_bridge.transport.signing import SigningKey

    rng = random.Random(seed)
    key = SigningKey.from_passphrase(PASSPHRASE)
    wrong = SigningKey.from_passphrase("not the key")
    plain = m.MAVLink(None, srcSystem=255, srcComponent=190)
    signed = m.MAVLink(None, srcSystem=250, srcComponent=190)
    signed.signing.secret_key, signed.signing.sign_outgoing = key.secret, True
    signed.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    forged = m.MAVLink(None, srcSystem=249, srcComponent=190)
    forged.signing.secret_key, forged.signing.sign_outgoing = wrong.secret, True
    forged.signing.timestamp = int((time.time() - 1420070400) * 1e5) + 10**12
    crc_extra = {cls.id: cls.crc_extra for cls in m.mavlink_map.values()}
    frames: list[bytes] = []
    for msg in _messages(m, SPECIAL_FLOATS):
        for mav, v1 in ((plain, False), (plain, True), (signed, False), (forged, False)):
            buf = _pack(msg, mav, v1)
            if buf is not None:
                frames.append(buf)
    real = list(frames)
    for f in real:  # mutations of real frames
        frames.append(_crc_valid_mutation(f, rng, crc_extra))
        flipped = bytearray(f)
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(flipped))
            flipped[i] ^= 1 << rng.randrange(8)
        frames.append(bytes(flipped))
        frames.append(f[: rng.randrange(1, len(f))])  # truncated
    for _ in range(n_random):
        frames.append(rng.randbytes(rng.randint(0, 300)))
        frames.append(b"\xfd" + rng.randbytes(rng.randint(0, 280)))  # looks like MAVLink 2
    pool = []
    for _ in range(len(frames)):
        k = rng.choice((1, 1, 2, 4, 8))
        pool.append((b"".join(rng.choice(frames) for _ in range(k)), k))
    return pool


def _pace(t0: float, frames: int, rate: float) -> None:
    """Sleep so that ``frames`` take at least ``frames / rate`` s since ``t0`` (spread over the flight)."""
    ahead = t0 + frames / rate - time.monotonic()
    if ahead > 0:
        time.sleep(ahead)


def fuzz_gcs(port: int, target_frames: int, seconds: float, seed: int, out: mp.Queue, flying, ready, rate: float) -> None:
    """Be the ground station on ``port``: learn the autopilot's address, then flood it."""
    from pymavlink.dialects.v20 import common as m

    from sitl_bridge.transport.signing import SigningKey

    pool = build_pool(seed)
    hostile = hostile_messages()
    signer = m.MAVLink(None, srcSystem=255, srcComponent=190)
    signer.signing.secret_key = SigningKey.from_passphrase(PASSPHRASE).secret
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    sock.settimeout(60.0)
    ready.release()
    rx = m.MAVLink(None)
    rx.robust_parsing = True
    while True:  # the autopilot's streams start with the simulator's first state: the flight is on
        data, peer = sock.recvfrom(65535)
        if any(msg.get_type() == "ATTITUDE" for msg in rx.parse_buffer(data) or []):
            break
    flying.set()
    t0 = time.monotonic()
    sock.setblocking(False)
    sent_frames = sent = 0
    max_errors_comm = 0
    t_end = time.monotonic() + seconds
    rng = random.Random(seed)
    i = 0
    while sent_frames < target_frames and time.monotonic() < t_end:
        buf, k = pool[i % len(pool)]
        i += 1
        if i % 7 == 0:
            buf, k = rng.randbytes(rng.randint(1, 120)), 1
        elif i % 3 == 0:  # freshly and validly signed, hostile fields: reaches the validators
            k = rng.randint(1, 4)
            buf = b"".join(_pack(rng.choice(hostile), signer) or b"" for _ in range(k))
        try:
            sock.sendto(buf, peer)
            sent += 1
            sent_frames += k
        except (BlockingIOError, ConnectionRefusedError):
            time.sleep(0.0005)
        if i % 64 == 0:
            _pace(t0, sent_frames, rate)
        if i % 256 == 0:
            while True:
                try:
                    data = sock.recv(65535)
                except (BlockingIOError, ConnectionRefusedError):
                    break
                for msg in rx.parse_buffer(data) or []:
                    if msg.get_type() == "SYS_STATUS":
                        max_errors_comm = max(max_errors_comm, msg.errors_comm)
                    elif msg.get_type() == "STATUSTEXT" and "simulator finished" in msg.text:
                        t_end = 0.0  # the flight is over
    t_stop = time.monotonic() + 2.5  # SYS_STATUS at 1 Hz: catch the last counts
    sock.setblocking(True)
    sock.settimeout(0.2)
    while time.monotonic() < t_stop:
        try:
            data = sock.recv(65535)
        except (TimeoutError, ConnectionRefusedError):
            continue
        for msg in rx.parse_buffer(data) or []:
            if msg.get_type() == "SYS_STATUS":
                max_errors_comm = max(max_errors_comm, msg.errors_comm)
    out.put({"port": "gcs", "frames": sent_frames, "datagrams": sent, "max_sys_status_errors_comm": max_errors_comm})


def fuzz_sim(port: int, target_frames: int, seconds: float, seed: int, flying, out: mp.Queue, ready, rate: float) -> None:
    """Flood the simulator's port from another address (once the flight has started)."""
    pool = build_pool(seed + 1, n_random=500)
    ready.release()
    flying.wait(120)
    t0 = time.monotonic()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    sent_frames = sent = 0
    t_end = time.monotonic() + seconds
    i = 0
    while sent_frames < target_frames and time.monotonic() < t_end:
        buf, k = pool[i % len(pool)]
        i += 1
        if i % 64 == 0:
            _pace(t0, sent_frames, rate)
        try:
            sock.sendto(buf, ("127.0.0.1", port))
            sent += 1
            sent_frames += k
        except (BlockingIOError, ConnectionRefusedError):
            time.sleep(0.0005)
    out.put({"port": "sim", "frames": sent_frames, "datagrams": sent})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1_000_000, help="frames to send in all (split GCS 3 : sim 1)")
    p.add_argument("--scenario", default="paper-gust")
    p.add_argument("--duration", type=float, default=None, help="flight duration, s (default: long enough)")
    p.add_argument("--seconds", type=float, default=600.0, help="fuzzing time limit, s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--realtime-factor", type=float, default=2.0,
                   help="expected lockstep speed: the frames are spread over duration / this of wall time")  # fmt: skip
    a = p.parse_args(argv)

    from sitl_bridge.builders import make_controller
    from sitl_bridge.config import load_scenario
    from sitl_bridge.loop import run_inprocess
    from sitl_bridge.results import trace_difference
    from sitl_bridge.transport.addresses import free_udp_port
    from sitl_bridge.transport.signing import SigningKey
    from sitl_bridge.transport.sitl import run_lockstep

    gcs_frames, sim_frames = (a.frames * 3) // 4, a.frames - (a.frames * 3) // 4
    duration = a.duration or max(1.5, a.frames / 25_000.0)
    sc = dataclasses.replace(load_scenario(a.scenario), duration_s=duration)
    ref = run_inprocess(sc, make_controller(sc, "adrc"))
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    flying = ctx.Event()
    ready = ctx.Semaphore(0)
    fuzzers = [
        ctx.Process(target=fuzz_gcs, args=(gcs_port, gcs_frames, a.seconds, a.seed, q, flying, ready,
                                           gcs_frames * a.realtime_factor / duration)),
        ctx.Process(target=fuzz_sim, args=(sim_port, sim_frames, a.seconds, a.seed, flying, q, ready,
                                           sim_frames * a.realtime_factor / duration)),
    ]
    for f in fuzzers:
        f.start()
    for _ in fuzzers:  # both have built their frames: the flood starts with the flight
        ready.acquire(timeout=120)
    t0 = time.perf_counter()
    res = run_lockstep(sc, "adrc", gcs_urls=(f"udpout:127.0.0.1:{gcs_port}",), signing_key=SigningKey.from_passphrase(PASSPHRASE),
                       sim_port=sim_port, pin_cpu=False)  # fmt: skip
    wall = time.perf_counter() - t0
    figures = [q.get(timeout=120) for _ in fuzzers]
    for f in fuzzers:
        f.join(10)
    diff = trace_difference(ref.trace, res.trace)  # inf for another length or a NaN on one side only
    rep = res.extra["controller_report"]
    gcs_link = rep["gcs_links"][0] if rep["gcs_links"] else {}
    doc = {
        "scenario": sc.name,
        "flight_s": duration,
        "wall_s": round(wall, 2),
        "steps": len(res.trace["t_s"]),
        "trace_max_abs_diff_vs_undisturbed": diff,
        "frames_sent": {f["port"]: f["frames"] for f in figures},
        "datagrams_sent": {f["port"]: f["datagrams"] for f in figures},
        "frames_sent_total": sum(f["frames"] for f in figures),
        "summary_dropped": res.extra["dropped"],
        "gcs_link": gcs_link,
        "commands_rejected": rep["commands_rejected"],
        "params_rejected": rep["params_rejected"],
        "setpoints_rejected": rep["setpoints_rejected"],
        "handler_errors": rep["handler_errors"],
        "max_sys_status_errors_comm": next(f for f in figures if f["port"] == "gcs")["max_sys_status_errors_comm"],
        "sim_link": res.extra["sim_link"],
    }
    failures = [what for what, bad in (
        ("trace differs from the undisturbed run", diff != 0.0),
        ("no drop counted in the summary", doc["summary_dropped"]["gcs"] == 0),
        ("no drop counted in SYS_STATUS", doc["max_sys_status_errors_comm"] == 0),
    ) if bad]  # fmt: skip
    doc["failures"] = failures
    print(json.dumps(doc, indent=1))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
