"""Codec round trips: encode -> bytes -> decode equals quantize_*, units and failure cases."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat, quat_to_euler
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState
from sitl_bridge.transport import codec, wire


def _random_state(r: random.Random) -> VehicleState:
    roll, pitch, yaw = r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-3.1, 3.1)
    q = euler_to_quat(roll, pitch, yaw)
    e = quat_to_euler(*q)
    alt = r.uniform(0, 200)
    return VehicleState(
        r.uniform(0, 1000), r.uniform(-900, 900), r.uniform(-900, 900), -alt,
        r.uniform(-30, 30), r.uniform(-30, 30), r.uniform(-30, 30), *q, *e,
        r.uniform(-8, 8), r.uniform(-8, 8), r.uniform(-8, 8),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-30, 5),
        r.uniform(0, 800), r.uniform(0, 800), r.uniform(0, 800), r.uniform(0, 800), alt,
    )  # fmt: skip


def _same(a: VehicleState, b: VehicleState) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def test_state_bytes_round_trip_equals_quantize_state() -> None:
    r = random.Random(7)
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    rx = mavlink.MAVLink(None)
    for _ in range(300):
        s = _random_state(r)
        hsq, sensor = wire.encode_state(s)
        msgs = rx.parse_buffer(hsq.pack(tx) + sensor.pack(tx))
        assert [m.get_type() for m in msgs] == ["HIL_STATE_QUATERNION", "HIL_SENSOR"]
        d = codec.decode_state(*msgs)
        assert _same(d, codec.quantize_state(s))
        # Resolution of the wire formats.
        assert abs(d.t_s - s.t_s) <= 0.5e-6
        assert abs(d.alt_m - s.alt_m) <= 0.5e-3 + 1e-9
        assert abs(d.north_m - s.north_m) < 0.01 and abs(d.east_m - s.east_m) < 0.01
        assert abs(d.vn_m_s - s.vn_m_s) <= 0.005 + 1e-12
        assert abs(d.pitch_rad - s.pitch_rad) < 1e-6 and abs(d.q_rad_s - s.q_rad_s) < 1e-6
        assert math.isnan(d.motor1_rad_s)


def test_wire_units_follow_px4_conventions() -> None:
    s = VehicleState(1.234567, 0.0, 0.0, -10.0, 1.0, -2.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                     0.1, 0.2, 0.3, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, 0.0, 10.0)  # fmt: skip
    hsq, sensor = wire.encode_state(s)
    assert hsq.time_usec == 1234567 and sensor.time_usec == 1234567
    assert hsq.lat == round(codec.HOME.lat_deg * 1e7) and hsq.lon == round(codec.HOME.lon_deg * 1e7)
    assert hsq.alt == round((codec.HOME.alt_m + 10.0) * 1000)
    assert (hsq.vx, hsq.vy, hsq.vz) == (100, -200, 50)
    assert hsq.zacc == -1000  # mG
    assert sensor.zacc == pytest.approx(-9.80665, rel=1e-6)  # m/s^2
    assert sensor.abs_pressure == pytest.approx(1013.25 * (1 - 2.25577e-5 * 498.0) ** 5.25588, rel=1e-6)  # hPa
    assert 0.1 < math.hypot(sensor.xmag, sensor.ymag, sensor.zmag) < 1.0  # gauss


def test_flat_earth_inverse() -> None:
    lat, lon = codec.ned_to_lat_lon_e7(1234.5, -678.9)
    n, e = codec.lat_lon_e7_to_ned(lat, lon)
    assert abs(n - 1234.5) < 0.012 and abs(e + 678.9) < 0.012


def test_actuators_round_trip_and_quantize_motors() -> None:
    tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    r = random.Random(3)
    for _ in range(200):
        w = tuple(r.uniform(-50, 900) for _ in range(4))
        m = wire.encode_actuators(4242, w, armed=True)
        assert m.flags & codec.FLAG_LOCKSTEP
        assert all(0.0 <= c <= 1.0 for c in m.controls)
        d = codec.decode_actuators(rx.parse_buffer(m.pack(tx))[0])
        assert d.time_usec == 4242 and d.armed and d.lockstep
        assert d.motor_rad_s == codec.quantize_motors(w)
        for a, b in zip(d.motor_rad_s, w):
            assert abs(a - min(max(b, 0.0), 800.0)) < 1e-4
    disarmed = codec.decode_actuators(rx.parse_buffer(wire.encode_actuators(1, (500.0,) * 4, armed=False).pack(tx))[0])
    assert disarmed.motor_rad_s == (0.0, 0.0, 0.0, 0.0) and not disarmed.armed


def test_set_attitude_target_decoding() -> None:
    sp = AttitudeSetpoint(0.0, math.radians(10.0), 0.3, None)
    m = wire.encode_attitude_target_set(sp, 100)
    assert m.type_mask & codec.ATT_IGNORE_THRUST
    d = codec.decode_attitude_target_set(m)
    assert d is not None and d.thrust is None
    assert d.pitch_rad == pytest.approx(sp.pitch_rad, abs=1e-9) and d.yaw_rad == pytest.approx(0.3, abs=1e-9)
    with_thrust = codec.decode_attitude_target_set(wire.encode_attitude_target_set(sp._replace(thrust=0.4), 0))
    assert with_thrust is not None and with_thrust.thrust == pytest.approx(0.4)
    bad_q = wire.encode_attitude_target_set(sp, 0)
    bad_q.q = [math.nan, 0.0, 0.0, 0.0]
    assert codec.decode_attitude_target_set(bad_q) is None
    bad_thrust = wire.encode_attitude_target_set(sp._replace(thrust=0.5), 0)
    bad_thrust.thrust = 1.5
    assert codec.decode_attitude_target_set(bad_thrust) is None
    too_steep = wire.encode_attitude_target_set(AttitudeSetpoint(0.0, math.radians(80.0), 0.0), 0)
    assert codec.decode_attitude_target_set(too_steep) is None


def test_servo_pwm_range() -> None:
    m = wire.encode_servo_output((0.0, 400.0, 800.0, 1000.0), 5)
    assert (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw) == (1000, 1500, 2000, 2000)


def test_mode_flag_constants_match_pymavlink() -> None:
    assert codec.MODE_FLAG_SAFETY_ARMED == mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert codec.MODE_FLAG_HIL_ENABLED == mavlink.MAV_MODE_FLAG_HIL_ENABLED
    assert codec.MODE_FLAG_CUSTOM_MODE_ENABLED == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert codec.MODE_FLAG_STABILIZE_ENABLED == mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED


def test_the_decoders_state_layout_is_checked_by_name() -> None:
    from sitl_bridge.core.types import STATE_LAYOUT, VehicleState, check_state_layout

    assert STATE_LAYOUT == VehicleState._fields and len(STATE_LAYOUT) == 25
    check_state_layout(tuple(STATE_LAYOUT), "codec")
    moved = (STATE_LAYOUT[1], STATE_LAYOUT[0], *STATE_LAYOUT[2:])
    with pytest.raises(ImportError, match="codec: written for the VehicleState fields"):
        check_state_layout(moved, "codec")
    with pytest.raises(ImportError):
        check_state_layout((*STATE_LAYOUT, "extra_m"), "codec")
