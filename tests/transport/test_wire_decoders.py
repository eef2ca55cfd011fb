"""The live lean decoders against pymavlink's own parsing, on good and on hostile datagrams.

``hil_frames.decode_state_datagram`` (the autopilot) and ``hil_frames.decode_actuators_datagram`` (the
simulator) run every lockstep step. Whatever they accept must decode bit for bit as
pymavlink's parser followed by ``codec.decode_state`` / ``codec.decode_actuators`` (the
general path) decodes the same bytes; what they refuse (None) goes to that general path,
which counts and drops what is bad. They must never raise.
"""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat, quat_to_euler
from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.sensors import HOME, Home
from sitl_bridge.transport import codec, hil_frames, wire

F32 = st.one_of(
    st.floats(width=32, allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4e38, -3.4e38, 1e-45, 0.5, 1.0, 2.0]),
)
HYPOTHESIS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _bits(values) -> tuple:
    """Values compared bit for bit (NaN payloads and the sign of zero included)."""
    return tuple(struct.pack("<d", v) if isinstance(v, float) else v for v in values)


def _state(r: random.Random) -> VehicleState:
    return VehicleState(
        r.uniform(0, 100), r.uniform(-500, 500), r.uniform(-500, 500), r.uniform(-100, 0),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-5, 5),
        *euler_to_quat(r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-3, 3)),
        0.0, 0.0, 0.0, r.uniform(-3, 3), r.uniform(-3, 3), r.uniform(-3, 3),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-30, 5), 0.0, 0.0, 0.0, 0.0, r.uniform(0, 100),
    )  # fmt: skip


def _frames(hsq: list, sensor: list) -> bytes:
    """A state datagram framed from any flat field values (good CRCs)."""
    first = hil_frames.frame(hil_frames.HIL_STATE_QUATERNION, hsq, 0, 1, 51)
    return first + hil_frames.frame(hil_frames.HIL_SENSOR, sensor, 1, 1, 51)


def _parsed(data: bytes, types: list[str]) -> list | None:
    """pymavlink's messages of ``data`` if it is exactly unsigned MAVLink 2 frames of ``types``, else None."""
    mav = mavlink.MAVLink(None)
    try:
        msgs = mav.parse_buffer(bytes(data))
    except Exception:  # noqa: BLE001 - whatever pymavlink raises on bad bytes: the general path drops it
        return None
    if not msgs or [m.get_type() for m in msgs] != types:
        return None
    bufs = [bytes(m.get_msgbuf()) for m in msgs]
    if b"".join(bufs) != bytes(data) or any(b[0] != 0xFD or b[2] != 0 for b in bufs):
        return None
    return msgs


def _reference_state(data: bytes, home: Home = HOME) -> tuple | None:
    """The general path's ``(time_usec, observed or None)`` of a lone state pair, else None."""
    msgs = _parsed(data, ["HIL_STATE_QUATERNION", "HIL_SENSOR"])
    if msgs is None or msgs[0].time_usec != msgs[1].time_usec:
        return None
    hsq, sensor = msgs
    return hsq.time_usec, codec.decode_state(hsq, sensor, home) if codec.state_is_valid(hsq) else None


def _reference_actuators(data: bytes) -> tuple | None:
    """The general path's ``(time_usec, motor_rad_s)`` of a lone HIL_ACTUATOR_CONTROLS, else None."""
    msgs = _parsed(data, ["HIL_ACTUATOR_CONTROLS"])
    return None if msgs is None else (msgs[0].time_usec, codec.decode_actuators(msgs[0]).motor_rad_s)


def _check_state(data: bytes, home: Home = HOME) -> tuple | None:
    got, ref = hil_frames.decode_state_datagram(data, home=home), _reference_state(data, home)
    if ref is None or ref[1] is None:
        assert got == ref
    else:
        assert got is not None and got[0] == ref[0]
        assert type(got[1]) is VehicleState and _bits(got[1]) == _bits(ref[1])
        # what the controller is handed is physical: a unit quaternion's angles, finite rates
        assert all(math.isfinite(v) for v in (got[1].roll_rad, got[1].pitch_rad, got[1].yaw_rad))
        assert abs(got[1].roll_rad) <= math.pi and abs(got[1].pitch_rad) <= math.pi / 2
        assert all(math.isfinite(v) for v in (got[1].p_rad_s, got[1].q_rad_s, got[1].r_rad_s))
    return got


def _check_actuators(data: bytes) -> tuple | None:
    got, ref = hil_frames.decode_actuators_datagram(data), _reference_actuators(data)
    assert (got is None) == (ref is None)
    if got is not None:
        assert got[0] == ref[0] and _bits(got[1]) == _bits(ref[1])
        assert all(0.0 <= w <= codec.ROTOR_MAX_RAD_S for w in got[1])  # the rotor clamp: NaN, inf, < 0 never pass
    return got


@pytest.mark.parametrize("home", [HOME, Home(-33.9, 151.2, -12.5)])
def test_decode_state_datagram_is_pymavlinks_decoding(home: Home) -> None:
    r = random.Random(11)
    invalid = 0
    for k in range(400):
        s = _state(r)
        if k % 40 == 0:  # saturated integer fields, zero trailing bytes
            s = s._replace(vn_m_s=1e4, ve_m_s=-1e4, vd_m_s=math.nan, az_m_s2=0.0, ax_m_s2=1e6)
        if k % 40 == 1:  # not valid: no quaternion, or a non-finite rate
            s = s._replace(qw=0.0, qx=0.0, qy=0.0, qz=0.0) if k % 80 == 1 else s._replace(q_rad_s=math.inf)
        got = _check_state(hil_frames.pack_state(s, k % 256, 1, 51, home), home)
        assert got is not None and got[0] == round(s.t_s * 1e6)  # every datagram the simulator sends is taken
        invalid += got[1] is None
        if got[1] is not None:  # the attitude survives the float32 wire to about 1e-7 rad
            roll, pitch, yaw = quat_to_euler(s.qw, s.qx, s.qy, s.qz)
            assert abs(got[1].roll_rad - roll) < 1e-6 and abs(got[1].pitch_rad - pitch) < 1e-6
            assert abs(got[1].alt_m - s.alt_m) <= 0.5e-3 and got[1].down_m == -got[1].alt_m
    assert invalid == 10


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
        data = _frames(hsq, sensor)
        if sensor_tail >= 3 or hsq_tail >= 6:
            assert data[1] < 54 or data[data[1] + 13] < 20  # the cut reaches into what is read
        got = _check_state(data)
        assert got is not None and got[1] is not None


def test_decode_state_datagram_refuses_anything_else() -> None:
    s = _state(random.Random(12))
    good = hil_frames.pack_state(s, 0, 1, 51)
    hsq_len = good[1] + 12
    other = hil_frames.pack_state(s._replace(t_s=s.t_s + 0.001), 2, 1, 51)
    act = hil_frames.pack_actuators(1, (400.0,) * 4, True, 0, 1, 1)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    signed = mavlink.MAVLink(None, 1, 51)
    signed.signing.secret_key, signed.signing.sign_outgoing = b"k" * 32, True
    hsq_msg, sensor_msg = wire.encode_state(s)
    for data in (
        good[:hsq_len],  # one half only
        good[hsq_len:],
        good + hb,  # something more
        good + good,
        good[:-1],  # cut
        good[:-1] + bytes([good[-1] ^ 1]),  # bad CRCs
        bytes([good[0], good[1], good[2], good[3], good[4] ^ 1]) + good[5:],
        good[hsq_len:] + good[:hsq_len],  # the wrong order
        good[:hsq_len] + other[other[1] + 12 :],  # halves of two states
        bytes([good[0], good[1], 1]) + good[3:],  # an incompat flag
        hsq_msg.pack(signed) + sensor_msg.pack(signed),  # signed
        act,
        hb,
        b"",
        b"\xfd" * 40,
    ):
        assert hil_frames.decode_state_datagram(data) is None
        _check_state(data)


@given(
    q=st.tuples(F32, F32, F32, F32),
    rates=st.tuples(F32, F32, F32),
    ints=st.tuples(
        st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1),
        st.integers(-32768, 32767), st.integers(-32768, 32767), st.integers(-32768, 32767),
    ),
    acc=st.tuples(F32, F32, F32),
    t_us=st.integers(0, 2**64 - 1),
)
@HYPOTHESIS
def test_hostile_state_fields_decode_as_pymavlink_or_are_refused(q, rates, ints, acc, t_us) -> None:
    # Well-framed datagrams (good CRCs) carrying any wire values: NaN, inf, zero or huge
    # quaternions, extreme integers; both paths take or refuse the same and decode the same.
    hsq = [t_us, *q, *rates, *ints, 0, 0, 0, 0, 0]
    sensor = [t_us, *acc, *rates, 0.0, 0.0, 0.0, 1000.0, 0.0, 0.0, 15.0, 0x1FFF, 0]
    data = _frames(hsq, sensor)
    got = _check_state(data)
    assert got is not None and got[0] == t_us
    n2 = sum(float(v) ** 2 for v in q)
    usable = math.isfinite(n2) and n2 > 0.5 and all(math.isfinite(v) for v in rates)
    assert (got[1] is not None) == usable


def _mutated(data: bytes, draw) -> bytes:
    kind = draw(st.sampled_from(["flip", "cut", "append", "splice", "length", "random"]))
    if kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :]
    if kind == "cut":
        return data[: draw(st.integers(0, len(data) - 1))]
    if kind == "append":
        return data + draw(st.binary(min_size=1, max_size=40))
    if kind == "splice":
        i = draw(st.integers(0, len(data)))
        return data[:i] + draw(st.binary(min_size=1, max_size=8)) + data[i:]
    if kind == "length":  # a payload length byte that lies
        return data[:1] + bytes([draw(st.integers(0, 255))]) + data[2:]
    return draw(st.binary(max_size=200))


@given(data=st.data())
@HYPOTHESIS
def test_hostile_state_bytes_never_raise_and_agree_with_pymavlink(data) -> None:
    s = _state(random.Random(data.draw(st.integers(0, 50))))
    _check_state(_mutated(hil_frames.pack_state(s, 3, 1, 51), data.draw))


@pytest.mark.parametrize("armed", [True, False])
def test_decode_actuators_datagram_is_pymavlinks_decoding(armed: bool) -> None:
    r = random.Random(13)
    for k in range(300):
        motors = tuple(r.choice([0.0, 800.0, 1e9, -5.0, -0.0, r.uniform(0, 900), math.nan, math.inf]) for _ in range(4))
        t_us = r.randrange(0, 2**40)
        got = _check_actuators(hil_frames.pack_actuators(t_us, motors, armed, k % 256, 1, 1, lockstep=k % 2 == 0))
        assert got is not None and got[0] == t_us
        if armed:  # the rotor clamp: 0..ROTOR_MAX, NaN -> 0, within float32 of the command
            for w, c in zip(got[1], motors):
                want = min(max(c, 0.0), codec.ROTOR_MAX_RAD_S) if not math.isnan(c) else 0.0
                assert abs(w - want) <= 1e-7 * codec.ROTOR_MAX_RAD_S
        else:
            assert got[1] == (0.0, 0.0, 0.0, 0.0)
    # payload cut inside the controls (trailing zeros): zero-filled
    short = hil_frames.frame(hil_frames.HIL_ACTUATOR_CONTROLS, [7, 0, 0.5, 0.0, 0.0, 0.0] + [0.0] * 12 + [0], 0, 1, 1)
    assert short[1] < 28
    assert _check_actuators(short) == (7, (0.0, 0.0, 0.0, 0.0))
    armed_short = hil_frames.frame(hil_frames.HIL_ACTUATOR_CONTROLS, [7, 0, 0.5, 0.25, 0.0, 0.0] + [0.0] * 12 + [128], 0, 1, 1)
    assert _check_actuators(armed_short) == (7, (400.0, 200.0, 0.0, 0.0))


def test_decode_actuators_datagram_refuses_anything_else() -> None:
    act = hil_frames.pack_actuators(1, (400.0,) * 4, True, 0, 1, 1)
    good = hil_frames.pack_state(_state(random.Random(14)), 0, 1, 51)
    hb = mavlink.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 1, 1))
    signed = mavlink.MAVLink(None, 1, 1)
    signed.signing.secret_key, signed.signing.sign_outgoing = b"k" * 32, True
    for data in (act + act, act[:-1], act[:-1] + bytes([act[-1] ^ 1]), bytes([act[0], act[1], 1]) + act[3:], good, hb, b"",
                 act[:5], b"\xfd" * 40, wire.encode_actuators(1, (400.0,) * 4, True).pack(signed)):  # fmt: skip
        assert hil_frames.decode_actuators_datagram(data) is None
        _check_actuators(data)


@given(controls=st.lists(F32, min_size=16, max_size=16), mode=st.integers(0, 255), flags=st.integers(0, 2**64 - 1),
       t_us=st.integers(0, 2**64 - 1))  # fmt: skip
@HYPOTHESIS
def test_hostile_actuator_fields_decode_as_pymavlink(controls, mode, flags, t_us) -> None:
    got = _check_actuators(hil_frames.frame(hil_frames.HIL_ACTUATOR_CONTROLS, [t_us, flags, *controls, mode], 0, 1, 1))
    assert got is not None and got[0] == t_us
    if not mode & codec.MODE_FLAG_SAFETY_ARMED:
        assert got[1] == (0.0, 0.0, 0.0, 0.0)


@given(data=st.data())
@HYPOTHESIS
def test_hostile_actuator_bytes_never_raise_and_agree_with_pymavlink(data) -> None:
    act = hil_frames.pack_actuators(data.draw(st.integers(0, 2**40)), (400.0, 0.0, 800.0, 123.0), True, 0, 1, 1)
    _check_actuators(_mutated(act, data.draw))
