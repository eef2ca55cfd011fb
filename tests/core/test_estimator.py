"""The attitude estimator against closed forms: first-order tilt correction, bias learning, no NaN at 90 deg pitch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.core.estimator import AttitudeEstimator, EstimatorConfig, attitude_from_accel_mag
from sitl_bridge.core.frames import euler_to_quat, quat_error_angle
from sitl_bridge.core.params import G_M_S2

DT = 1.0 / 250.0  # the IMU rate of PX4 Gazebo classic
MAG_NED = (0.2145, 0.0094, 0.4290)  # gauss, the simulator's field (sim/sensors.py)
DECL = math.atan2(MAG_NED[1], MAG_NED[0])


def _to_body(q, v):
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return tuple(r.T @ np.asarray(v, dtype=float))


def _sensors(q):
    """Accelerometer (specific force of a vehicle at rest or hovering) and magnetometer in the body."""
    return _to_body(q, (0.0, 0.0, -G_M_S2)), _to_body(q, MAG_NED)


def _hold(est, q_true, seconds, bias=(0.0, 0.0, 0.0), use_mag=True):
    acc, mag = _sensors(q_true)
    out = None
    for _ in range(int(round(seconds / DT))):
        out = est.update(bias, acc, DT, mag if use_mag else None)
    return out


def _err_deg(est, q_true):
    return math.degrees(quat_error_angle(est.q, q_true)[0])


def test_defaults_are_px4_attitude_estimator_q():
    c = EstimatorConfig()
    assert (c.w_acc_rad_s, c.w_mag_rad_s, c.w_gyro_bias, c.bias_max_rad_s) == (0.2, 0.1, 0.1, 0.05)


@pytest.mark.parametrize("euler_deg", [(0, 0, 0), (20, -10, 135), (-70, 60, -100), (5, 85, 30), (170, 10, -170)])
def test_initial_attitude_from_accelerometer_and_magnetometer(euler_deg):
    q = euler_to_quat(*np.radians(euler_deg))
    acc, mag = _sensors(q)
    assert math.degrees(quat_error_angle(attitude_from_accel_mag(acc, mag, DECL), q)[0]) < 1e-6
    est = AttitudeEstimator(EstimatorConfig(mag_declination_rad=DECL))
    e = est.update((0.0, 0.0, 0.0), acc, DT, mag)
    assert math.degrees(quat_error_angle((e.qw, e.qx, e.qy, e.qz), q)[0]) < 1e-6


def test_tilt_error_decays_as_the_closed_form_of_a_first_order_correction():
    """Perfect gyro, no bias learning: e' = -w_acc sin e, so tan(e/2) = tan(e0/2) exp(-w_acc t)."""
    w_acc, e0 = 0.2, math.radians(30.0)
    est = AttitudeEstimator(EstimatorConfig(w_gyro_bias=0.0), initial_q=euler_to_quat(0.0, e0, 0.0))
    level = (1.0, 0.0, 0.0, 0.0)
    for t in (1.0, 5.0, 10.0):
        _hold(est, level, 1.0 if t == 1.0 else (4.0 if t == 5.0 else 5.0), use_mag=False)
        expected = 2 * math.atan(math.tan(e0 / 2) * math.exp(-w_acc * t))
        assert math.radians(_err_deg(est, level)) == pytest.approx(expected, rel=2e-3)
    # 1/e in 1 / w_acc = 5 s for small errors: the estimator's tilt time constant


def test_accelerometer_tilt_passes_a_first_order_low_pass_of_corner_w_acc():
    """A tilt seen only by the accelerometer (gyro still) at omega = w_acc: gain 1/sqrt(2), phase -45 deg."""
    w_acc = 2.0
    est = AttitudeEstimator(EstimatorConfig(w_acc_rad_s=w_acc, w_gyro_bias=0.0, w_mag_rad_s=0.0), initial_q=(1.0, 0.0, 0.0, 0.0))
    amp = math.radians(1.0)
    t = np.arange(int(30.0 / DT)) * DT
    pitch_est = np.empty_like(t)
    for k, tk in enumerate(t):
        acc, _ = _sensors(euler_to_quat(0.0, amp * math.sin(w_acc * tk), 0.0))
        pitch_est[k] = est.update((0.0, 0.0, 0.0), acc, DT).pitch_rad
    m = t > 10.0  # after the transient
    basis = np.column_stack([np.sin(w_acc * t[m]), np.cos(w_acc * t[m])])
    (s, c), *_ = np.linalg.lstsq(basis, pitch_est[m], rcond=None)
    assert math.hypot(s, c) / amp == pytest.approx(1 / math.sqrt(2), rel=0.01)
    assert math.degrees(math.atan2(c, s)) == pytest.approx(-45.0, abs=1.0)


def test_gyro_carries_fast_motion_without_lag():
    """Perfect sensors, a 20 deg roll oscillation at 1 Hz: the estimate stays on the truth."""
    est = AttitudeEstimator(EstimatorConfig(mag_declination_rad=DECL), initial_q=(1.0, 0.0, 0.0, 0.0))
    a, w = math.radians(20.0), 2 * math.pi
    worst = 0.0
    for k in range(int(5.0 / DT)):
        t = k * DT
        # the update uses the rate over the coming step: take it at mid-step
        p = a * w * math.cos(w * (t + DT / 2))
        q_next = euler_to_quat(a * math.sin(w * (t + DT)), 0.0, 0.0)
        acc, mag = _sensors(q_next)
        est.update((p, 0.0, 0.0), acc, DT, mag)
        worst = max(worst, _err_deg(est, q_next))
    assert worst < 0.05


def test_without_bias_learning_a_gyro_bias_leaves_the_steady_tilt_error_b_over_w_acc():
    b = 0.01  # rad/s on the pitch gyro
    est = AttitudeEstimator(EstimatorConfig(w_gyro_bias=0.0), initial_q=(1.0, 0.0, 0.0, 0.0))
    _hold(est, (1.0, 0.0, 0.0, 0.0), 60.0, bias=(0.0, b, 0.0), use_mag=False)
    assert math.radians(_err_deg(est, (1.0, 0.0, 0.0, 0.0))) == pytest.approx(math.asin(b / 0.2), rel=0.01)  # 2.87 deg


def test_a_steady_gyro_bias_is_learned():
    q_true = euler_to_quat(*np.radians((8.0, -5.0, 40.0)))
    bias = (0.012, -0.02, 0.015)
    est = AttitudeEstimator(EstimatorConfig(mag_declination_rad=DECL), initial_q=q_true)
    out = _hold(est, q_true, 200.0, bias=bias)
    np.testing.assert_allclose(est.gyro_bias_rad_s, bias, atol=2e-4)
    assert _err_deg(est, q_true) < 0.05
    assert max(abs(out.p_rad_s), abs(out.q_rad_s), abs(out.r_rad_s)) < 2e-4  # bias-corrected rates


def test_bias_estimate_is_limited_to_bias_max():
    est = AttitudeEstimator(EstimatorConfig(), initial_q=(1.0, 0.0, 0.0, 0.0))
    _hold(est, (1.0, 0.0, 0.0, 0.0), 100.0, bias=(0.0, 0.1, 0.0))
    assert est.gyro_bias_rad_s[1] == pytest.approx(0.05)


def test_converges_to_the_true_attitude_from_a_wrong_start():
    q_true = euler_to_quat(*np.radians((3.0, -4.0, 120.0)))
    est = AttitudeEstimator(EstimatorConfig(mag_declination_rad=DECL), initial_q=euler_to_quat(*np.radians((25.0, 20.0, 60.0))))
    assert _err_deg(est, q_true) > 50.0
    _hold(est, q_true, 120.0)
    assert _err_deg(est, q_true) < 0.1


@pytest.mark.parametrize("pitch_deg", [90.0, 89.99, -90.0])
def test_no_nan_at_ninety_degrees_pitch(pitch_deg):
    q_true = euler_to_quat(0.3, math.radians(pitch_deg), 0.7)
    start = euler_to_quat(0.0, math.radians(pitch_deg - 10.0), 0.0)
    est = AttitudeEstimator(EstimatorConfig(mag_declination_rad=DECL), initial_q=start)
    acc, mag = _sensors(q_true)
    assert _err_deg(est, q_true) > 20.0  # roll and yaw are one axis at 90 deg: the start is 25 deg off
    for _ in range(int(120.0 / DT)):
        e = est.update((0.001, -0.002, 0.0), acc, DT, mag)
        assert all(math.isfinite(v) for v in e)
    assert abs(math.degrees(e.pitch_rad)) == pytest.approx(abs(pitch_deg), abs=0.1)
    assert _err_deg(est, q_true) < 0.1


def test_non_finite_input_is_refused_and_counted():
    est = AttitudeEstimator(initial_q=(1.0, 0.0, 0.0, 0.0))
    acc, mag = _sensors((1.0, 0.0, 0.0, 0.0))
    good = est.update((0.0, 0.0, 0.0), acc, DT, mag)
    assert est.update((float("nan"), 0.0, 0.0), acc, DT, mag) == good
    assert est.update((0.0, 0.0, 0.0), acc, 0.0, mag) == good
    assert est.rejected == 2
    # free fall: the accelerometer is gated out, the gyro carries on
    e = est.update((0.0, 0.1, 0.0), (0.0, 0.0, 0.0), DT, None)
    assert e.pitch_rad == pytest.approx(0.1 * DT, rel=1e-6)


def test_bad_gains_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="w_acc_rad_s"):
        EstimatorConfig(w_acc_rad_s=-0.1)


def test_a_six_value_sample_is_fused_as_its_two_halves():
    cfg = EstimatorConfig()
    a, b = AttitudeEstimator(cfg), AttitudeEstimator(cfg)
    rng = np.random.default_rng(4)
    for k in range(3000):
        gyro = tuple(rng.normal(0.0, 0.3, 3).tolist())
        acc = tuple((np.array([0.0, 0.0, -G_M_S2]) + rng.normal(0.0, 0.5, 3)).tolist())
        acc_ned = tuple(rng.normal(0.0, 0.2, 3).tolist()) if k % 2 else None
        if k == 1000:
            gyro = (math.nan, 0.0, 0.0)  # refused by both, counted
        assert b.update_sample(gyro + acc, 0.004, acc_ned) == a.update(gyro, acc, 0.004, None, acc_ned)
    assert a.rejected == b.rejected == 1 and a.q == b.q and a.gyro_bias_rad_s == b.gyro_bias_rad_s
