"""quantize_state / quantize_motors are bit for bit the message path, edge cases included."""

from __future__ import annotations

import math
import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat, quat_to_euler
from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.sensors import Home
from sitl_bridge.transport import codec, wire


def _bits(values) -> tuple[bytes, ...]:
    return tuple(struct.pack("<d", float(v)) for v in values)


def _state(r: random.Random, **over: float) -> VehicleState:
    roll, pitch, yaw = r.uniform(-1.5, 1.5), r.uniform(-1.5, 1.5), r.uniform(-3.14, 3.14)
    q = euler_to_quat(roll, pitch, yaw)
    alt = r.uniform(-5, 3000)
    s = VehicleState(
        r.uniform(0, 1e5), r.uniform(-5e4, 5e4), r.uniform(-5e4, 5e4), -alt,
        r.uniform(-400, 400), r.uniform(-400, 400), r.uniform(-400, 400), *q, *quat_to_euler(*q),
        r.uniform(-30, 30), r.uniform(-30, 30), r.uniform(-30, 30),
        r.uniform(-100, 100), r.uniform(-100, 100), r.uniform(-100, 100),
        r.uniform(0, 800), r.uniform(0, 800), r.uniform(0, 800), r.uniform(0, 800), alt,
    )  # fmt: skip
    return s._replace(**over)


EDGES = [
    {},
    {"vn_m_s": math.nan, "ve_m_s": math.inf, "vd_m_s": -math.inf},
    {"vn_m_s": 327.675, "ve_m_s": -327.685, "vd_m_s": -0.0},
    {"vn_m_s": 0.005, "ve_m_s": -0.015, "vd_m_s": 0.025},  # halfway cases of round()
    {"p_rad_s": 1e-40, "q_rad_s": -0.0, "r_rad_s": 3.4e38},
    {"qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0},
    {"qw": 0.7071067811865476, "qx": 0.0, "qy": 0.7071067811865476, "qz": 0.0},  # pitch +90 deg
    {"qw": 2.0, "qx": -0.3, "qy": 0.1, "qz": 0.5},  # not unit length
    {"t_s": 0.0015, "north_m": 0.0, "east_m": -0.0, "alt_m": 0.0},
    {"t_s": 2.5e-6, "alt_m": 0.0025, "vn_m_s": -0.025, "ve_m_s": 327.665, "vd_m_s": -327.675},  # ties: half to even
    {"t_s": 3e9, "north_m": -1e7, "east_m": 1e6},  # beyond 2**51 us: round() itself
]


@pytest.mark.parametrize("bad", [{"north_m": math.nan}, {"t_s": math.inf}, {"alt_m": -math.inf}])
def test_quantize_state_fails_like_the_encoder_on_non_finite_integers(bad: dict) -> None:
    s = _state(random.Random(2), **bad)
    with pytest.raises((ValueError, OverflowError)) as wire_exc:
        codec.state_fields(s)
    with pytest.raises(type(wire_exc.value)):
        codec.quantize_state(s)


@pytest.mark.parametrize("home", [codec.HOME, Home(-33.9, 151.2, -12.5)])
def test_quantize_state_is_bitwise_the_message_path(home: Home) -> None:
    r = random.Random(11)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    rx = mavlink.MAVLink(None)
    for i in range(400):
        s = _state(r, **EDGES[i % len(EDGES)])
        q = codec.quantize_state(s, home)
        assert type(q) is VehicleState
        assert _bits(q) == _bits(codec.fields_to_state(codec.state_fields(s, home), home))
        if i < 60:
            hsq, sensor = wire.encode_state(s, home)
            d = codec.decode_state(*rx.parse_buffer(hsq.pack(tx) + sensor.pack(tx)), home)
            assert _bits(q) == _bits(d)


def test_quantize_state_refuses_a_zero_quaternion_like_the_decoder() -> None:
    s = _state(random.Random(1), qw=0.0, qx=0.0, qy=0.0, qz=0.0)
    with pytest.raises(ValueError, match="quaternion"):
        codec.quantize_state(s)


def test_quantize_motors_is_bitwise_the_message_path() -> None:
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    r = random.Random(5)
    specials = [(math.nan, -0.0, 800.0, 800.0000001), (-1.0, math.inf, -math.inf, 1e-320), (0.0, 799.99999, 400.0, 1e-3)]
    for i in range(300):
        w = specials[i] if i < len(specials) else tuple(r.uniform(-50, 900) for _ in range(4))
        d = codec.decode_actuators(rx.parse_buffer(wire.encode_actuators(7, w, armed=True).pack(tx))[0])
        assert _bits(codec.quantize_motors(w)) == _bits(d.motor_rad_s)
