"""The fast lockstep framing against pymavlink: same bytes out, same fields in."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import VehicleState
from sitl_bridge.transport import codec, hil_frames, wire


def _state(r: random.Random) -> VehicleState:
    return VehicleState(
        r.uniform(0, 100), r.uniform(-500, 500), r.uniform(-500, 500), r.uniform(-100, 0),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-5, 5),
        *euler_to_quat(r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-3, 3)),
        0.0, 0.0, 0.0, r.uniform(-3, 3), r.uniform(-3, 3), r.uniform(-3, 3),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-30, 5), 0.0, 0.0, 0.0, 0.0, r.uniform(0, 100),
    )  # fmt: skip


def test_pack_state_is_byte_for_byte_pymavlink() -> None:
    r = random.Random(3)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    for k in range(200):
        s = _state(r)
        seq = k % 256
        mav.seq = seq
        hsq, sensor = wire.encode_state(s)
        ref = hsq.pack(mav)
        mav.seq = (seq + 1) % 256
        ref += sensor.pack(mav)
        assert hil_frames.pack_state(s, seq, 1, 51) == ref


@pytest.mark.parametrize("armed", [True, False])
def test_pack_actuators_is_byte_for_byte_pymavlink(armed: bool) -> None:
    r = random.Random(4)
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    for k in range(200):
        motors = tuple(r.choice([0.0, 800.0, r.uniform(0, 900), math.nan]) for _ in range(4))
        t_us = r.randrange(0, 2**40)
        mav.seq = k % 256
        ref = wire.encode_actuators(t_us, motors, armed).pack(mav)
        assert hil_frames.pack_actuators(t_us, motors, armed, k % 256, 7, 1) == ref


def _same_fields(fast, ref) -> None:
    assert fast.get_type() == ref.get_type()
    assert fast.get_srcSystem() == ref.get_srcSystem() and fast.get_srcComponent() == ref.get_srcComponent()
    assert fast.get_seq() == ref.get_seq()
    for name in ref.fieldnames:
        a, b = getattr(fast, name), getattr(ref, name)
        if isinstance(b, list):
            assert len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b)), name
        else:
            assert a == b or (isinstance(b, float) and math.isnan(a) and math.isnan(b)), name


def test_parse_gives_pymavlink_fields() -> None:
    r = random.Random(5)
    rx = mavlink.MAVLink(None)
    for k in range(200):
        data = hil_frames.pack_state(_state(r), k % 256, 1, 51)
        data += hil_frames.pack_actuators(k, (r.uniform(0, 800),) * 4, True, 9, 1, 1)
        fast = hil_frames.parse_datagram(data)
        ref = rx.parse_buffer(data)
        assert fast is not None and len(fast) == len(ref) == 3
        for a, b in zip(fast, ref):
            _same_fields(a, b)
            assert a.get_msgbuf() == bytes(b.get_msgbuf())
        st = codec.decode_state(fast[0], fast[1])
        assert st == codec.decode_state(ref[0], ref[1]) or all(
            x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(st, codec.decode_state(ref[0], ref[1]))
        )


def test_anything_else_falls_back_to_pymavlink() -> None:
    good = hil_frames.pack_actuators(1, (400.0,) * 4, True, 0, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    for data in (hb, good + hb, bad_crc, good[:-3], b"garbage!" * 3, b"", bytes([0xFE]) + good[1:]):
        assert hil_frames.parse_datagram(data) is None or data == b""
    assert hil_frames.parse_datagram(b"") == []
    assert [m.get_type() for m in hil_frames.parse_datagram(good + good)] == ["HIL_ACTUATOR_CONTROLS"] * 2


def test_the_frame_crc_is_pymavlinks_x25_over_any_length_and_extra() -> None:
    # the compiled CRC (eight bytes a table step, then byte by byte) against pymavlink's x25crc
    rng = random.Random(21)
    for n in [*range(0, 41), 64, 93, 255, 1000]:
        data = bytes(rng.randrange(256) for _ in range(n + 5))
        for extra in (0, 1, 104, 255):
            ref = mavlink.x25crc(data[2 : n + 2])
            ref.accumulate(bytes((extra,)))
            assert hil_frames._frame_crc(data, 2, n + 2, extra) == ref.crc
            assert hil_frames._frame_crc(bytearray(data), 2, n + 2, extra) == ref.crc
            assert hil_frames._frame_crc(memoryview(data), 2, n + 2, extra) == ref.crc
    for start, stop in ((-1, 3), (3, 2), (0, 6)):
        with pytest.raises(ValueError):
            hil_frames._frame_crc(b"\x01\x02\x03\x04\x05", start, stop, 0)


def test_finish_appends_each_frames_crc_as_pymavlink_does() -> None:
    # frame() is finish() of one frame: its CRC is the one pymavlink writes
    msg = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    ref = msg.pack(mavlink.MAVLink(None, 1, 1))
    spec = hil_frames.SPECS.get(0) or hil_frames._Spec(mavlink.MAVLink_heartbeat_message)
    body = ref[:-2]
    assert hil_frames._finish(None, body, spec.crc_extra) == ref
    two = hil_frames._finish(None, body, spec.crc_extra, body, spec.crc_extra)
    assert two == ref + ref
    with pytest.raises(ValueError):
        hil_frames._finish(None, body[:9], spec.crc_extra)  # shorter than a header
