"""The one-call lean paths (the autopilot's state, the simulator's actuators) against the lean unpacking,
checks and decoding they stand for."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import VehicleState
from sitl_bridge.transport import codec, wire


def _state(r: random.Random) -> VehicleState:
    return VehicleState(
        r.uniform(0, 100), r.uniform(-500, 500), r.uniform(-500, 500), r.uniform(-100, 0),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-5, 5),
        *euler_to_quat(r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-3, 3)),
        0.0, 0.0, 0.0, r.uniform(-3, 3), r.uniform(-3, 3), r.uniform(-3, 3),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-30, 5), 0.0, 0.0, 0.0, 0.0, r.uniform(0, 100),
    )  # fmt: skip


def _same(a: tuple, b: tuple) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b)) and len(a) == len(b)


def _reference(data: bytes) -> tuple | None:
    """What the autopilot computed before: unpack, check, decode."""
    values = wire.unpack_state_datagram(data)
    if values is None:
        return None
    if not wire.state_values_valid(values[0]):
        return values[0][0], None
    return values[0][0], codec.decode_state_values(*values)


def _check(data: bytes) -> None:
    got, ref = wire.decode_state_datagram(data), _reference(data)
    if ref is None or ref[1] is None:
        assert got == ref
        return
    assert got is not None and got[0] == ref[0] and type(got[1]) is VehicleState and _same(got[1], ref[1])


def test_decode_state_datagram_is_unpack_check_and_decode() -> None:
    r = random.Random(11)
    rx = mavlink.MAVLink(None)
    for k in range(400):
        s = _state(r)
        if k % 40 == 0:  # saturated integer fields, zero trailing bytes
            s = s._replace(vn_m_s=1e4, ve_m_s=-1e4, vd_m_s=math.nan, az_m_s2=0.0, ax_m_s2=1e6)
        if k % 40 == 1:  # not valid: no quaternion, or a non-finite rate
            s = s._replace(qw=0.0, qx=0.0, qy=0.0, qz=0.0) if k % 80 == 1 else s._replace(q_rad_s=math.inf)
        data = wire.pack_state(s, k % 256, 1, 51)
        _check(data)
        t_us, observed = wire.decode_state_datagram(data)
        hsq, sensor = rx.parse_buffer(data)
        if codec.state_is_valid(hsq):
            assert _same(observed, codec.decode_state(hsq, sensor))
        else:
            assert observed is None


def test_decode_state_datagram_reads_short_payloads() -> None:
    # Payloads cut (trailing zeros) inside the fields the decoding reads: zero-filled as MAVLink 2 says.
    q = euler_to_quat(0.1, -0.2, 0.3)
    for hsq_tail, sensor_tail in ((0, 0), (3, 1), (6, 2), (14, 3)):
        hsq = [123456, *q, 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]
        sensor = [123456, 1.0, 2.0, 3.0, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 1000.0, 0.0, 10.0, 15.0, 0x1FFF, 0]
        for i in range(len(hsq) - hsq_tail, len(hsq)):
            hsq[i] = 0
        for i in range(4 - sensor_tail, len(sensor)):
            sensor[i] = 0
        data = wire.frame(wire.HIL_STATE_QUATERNION, hsq, 0, 1, 51) + wire.frame(wire.HIL_SENSOR, sensor, 1, 1, 51)
        if sensor_tail >= 3 or hsq_tail >= 6:
            assert data[1] < 54 or data[data[1] + 13] < 20  # the cut reaches into what is read
        _check(data)
        assert wire.decode_state_datagram(data) is not None


def test_decode_state_datagram_refuses_what_unpack_refuses() -> None:
    s = _state(random.Random(12))
    good = wire.pack_state(s, 0, 1, 51)
    hsq_len = good[1] + 12
    other = wire.pack_state(s._replace(t_s=s.t_s + 0.001), 2, 1, 51)
    act = wire.pack_actuators(1, (400.0,) * 4, True, 0, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    for data in (
        good[:hsq_len],
        good[hsq_len:],
        good + hb,
        good[:-1],
        good[:-1] + bytes([good[-1] ^ 1]),
        bytes([good[0], good[1], good[2], good[3], good[4] ^ 1]) + good[5:],
        good[hsq_len:] + good[:hsq_len],
        good[:hsq_len] + other[other[1] + 12 :],  # halves of two states
        bytes([good[0], good[1], 1]) + good[3:],
        act,
        hb,
        b"",
        b"\xfd" * 40,
    ):
        assert wire.unpack_state_datagram(data) is None
        assert wire.decode_state_datagram(data) is None


@pytest.mark.parametrize("armed", [True, False])
def test_decode_actuators_datagram_is_unpack_and_decode(armed: bool) -> None:
    r = random.Random(13)
    rx = mavlink.MAVLink(None)
    for k in range(300):
        motors = tuple(r.choice([0.0, 800.0, 1e9, -5.0, r.uniform(0, 900), math.nan]) for _ in range(4))
        t_us = r.randrange(0, 2**40)
        data = wire.pack_actuators(t_us, motors, armed, k % 256, 1, 1, lockstep=k % 2 == 0)
        got = wire.decode_actuators_datagram(data)
        values = wire.unpack_actuators_datagram(data)
        assert got == (values[0], codec.decode_actuator_values(values))
        assert got == (t_us, codec.decode_actuators(rx.parse_buffer(data)[0]).motor_rad_s)
    # payload cut inside the controls (trailing zeros): zero-filled
    short = wire.frame(wire.HIL_ACTUATOR_CONTROLS, [7, 0, 0.5, 0.0, 0.0, 0.0] + [0.0] * 12 + [0], 0, 1, 1)
    assert short[1] < 28
    assert wire.decode_actuators_datagram(short) == (7, (0.0, 0.0, 0.0, 0.0))
    values = wire.unpack_actuators_datagram(short)
    assert values is not None and codec.decode_actuator_values(values) == (0.0, 0.0, 0.0, 0.0)


def test_decode_actuators_datagram_refuses_what_unpack_refuses() -> None:
    act = wire.pack_actuators(1, (400.0,) * 4, True, 0, 1, 1)
    good = wire.pack_state(_state(random.Random(14)), 0, 1, 51)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    for data in (act + act, act[:-1], act[:-1] + bytes([act[-1] ^ 1]), bytes([act[0], act[1], 1]) + act[3:], good, hb, b"",
                 act[:5], b"\xfd" * 40):  # fmt: skip
        assert wire.unpack_actuators_datagram(data) is None
        assert wire.decode_actuators_datagram(data) is None
