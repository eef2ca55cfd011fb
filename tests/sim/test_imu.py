"""The IMU error model against its closed forms: noise density, Gauss-Markov bias, hold, vibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from sitl_bridge.sim.imu import BLOCK_SAMPLES, ImuConfig, ImuModel

QUIET = dict(
    gyro_noise_density_rad_s_sqrt_hz=0.0,
    gyro_random_walk_rad_s2_sqrt_hz=0.0,
    gyro_turn_on_bias_sigma_rad_s=0.0,
    accel_noise_density_m_s2_sqrt_hz=0.0,
    accel_random_walk_m_s3_sqrt_hz=0.0,
    accel_turn_on_bias_sigma_m_s2=0.0,
)
HOVER_ACCEL = (0.0, 0.0, -9.81)


def _fly(model: ImuModel, n: int, gyro=(0.0, 0.0, 0.0), accel=HOVER_ACCEL, rotors=None) -> tuple[np.ndarray, np.ndarray]:
    g = np.empty((n, 3))
    a = np.empty((n, 3))
    for k in range(n):
        gk, ak = model.step(gyro, accel, rotors)
        g[k] = gk
        a[k] = ak
    return g, a


def test_defaults_are_the_adis16448_values_of_the_gazebo_plugin():
    c = ImuConfig()
    assert c.gyro_noise_density_rad_s_sqrt_hz == pytest.approx(3.3937e-4, rel=1e-4)
    assert c.gyro_random_walk_rad_s2_sqrt_hz == pytest.approx(3.8785e-5, rel=1e-4)
    assert c.gyro_bias_correlation_time_s == 1000.0
    assert c.gyro_turn_on_bias_sigma_rad_s == pytest.approx(math.radians(0.5))
    assert c.accel_noise_density_m_s2_sqrt_hz == pytest.approx(4e-3)
    assert c.accel_random_walk_m_s3_sqrt_hz == pytest.approx(6e-3)
    assert c.accel_bias_correlation_time_s == 300.0
    assert c.accel_turn_on_bias_sigma_m_s2 == pytest.approx(0.196)
    assert c.sample_rate_hz == 250
    assert not c.vibration_on


def test_white_noise_has_the_configured_density():
    """One-sided PSD of white noise of density N sampled at fs: 2 N^2 (the plugin's two-sided N)."""
    cfg = ImuConfig(sample_rate_hz=1000, gyro_random_walk_rad_s2_sqrt_hz=0.0, gyro_turn_on_bias_sigma_rad_s=0.0,
                    accel_random_walk_m_s3_sqrt_hz=0.0, accel_turn_on_bias_sigma_m_s2=0.0)
    g, a = _fly(ImuModel(cfg, 1000, np.random.default_rng(1)), 60_000)
    _, pg = welch(g[:, 1], fs=1000.0, nperseg=1024)
    _, pa = welch(a[:, 2] + 9.81, fs=1000.0, nperseg=1024)
    n_g, n_a = cfg.gyro_noise_density_rad_s_sqrt_hz, cfg.accel_noise_density_m_s2_sqrt_hz
    assert np.median(pg[1:-1]) == pytest.approx(2 * n_g**2, rel=0.05)
    assert np.median(pa[1:-1]) == pytest.approx(2 * n_a**2, rel=0.05)
    # sigma per sample = N sqrt(fs)
    assert g[:, 0].std() == pytest.approx(n_g * math.sqrt(1000.0), rel=0.02)


def test_gauss_markov_bias_has_the_exact_discrete_statistics():
    """Short correlation time so that a test sees many of them: variance sigma_b^2 tau / 2, e^-1 at lag tau."""
    tau, rw = 0.05, 0.02
    cfg = ImuConfig(**{**QUIET, "gyro_random_walk_rad_s2_sqrt_hz": rw, "gyro_bias_correlation_time_s": tau}, sample_rate_hz=1000)
    g, _ = _fly(ImuModel(cfg, 1000, np.random.default_rng(2)), 200_000)
    b = g[:, 0]
    assert b.var() == pytest.approx(rw**2 * tau / 2, rel=0.06)
    lag = int(tau * 1000)
    r = np.corrcoef(b[:-lag], b[lag:])[0, 1]
    assert r == pytest.approx(math.exp(-1.0), abs=0.03)
    # the recursion is exact: b_k - phi b_{k-1} has the discrete drive's standard deviation
    d = cfg.discrete()
    drive = b[1:] - d["gyro_bias_phi"] * b[:-1]
    assert drive.std() == pytest.approx(d["gyro_bias_sigma"], rel=0.01)
    assert d["gyro_bias_sigma"] == pytest.approx(rw * math.sqrt(tau / 2 * (1 - math.exp(-2e-3 / tau))), rel=1e-12)


def test_long_correlation_time_is_a_random_walk():
    """tau = 1000 s (the default) over 10 s: the bias grows like sigma_b sqrt(t)."""
    cfg = ImuConfig(**{**QUIET, "gyro_random_walk_rad_s2_sqrt_hz": ImuConfig().gyro_random_walk_rad_s2_sqrt_hz})
    ends = []
    for seed in range(40):
        g, _ = _fly(ImuModel(cfg, 250, np.random.default_rng(seed)), 2500)
        ends.append(g[-1, 2])
    expected = cfg.gyro_random_walk_rad_s2_sqrt_hz * math.sqrt(10.0)
    assert np.std(ends) == pytest.approx(expected, rel=0.3)


def test_turn_on_bias_is_constant_and_has_its_sigma():
    cfg = ImuConfig(**{**QUIET, "gyro_turn_on_bias_sigma_rad_s": 0.01, "accel_turn_on_bias_sigma_m_s2": 0.2})
    biases = []
    for seed in range(400):
        m = ImuModel(cfg, 1000, np.random.default_rng(seed))
        g, a = _fly(m, 8)
        assert np.all(g == g[0]) and np.all(a == a[0])
        biases.append(np.concatenate([g[0], a[0] - HOVER_ACCEL]))
    biases = np.array(biases)
    assert biases[:, :3].std() == pytest.approx(0.01, rel=0.08)
    assert biases[:, 3:].std() == pytest.approx(0.2, rel=0.08)


def test_sample_and_hold_at_the_imu_rate():
    cfg = ImuConfig(**QUIET, sample_rate_hz=250)
    m = ImuModel(cfg, 1000, np.random.default_rng(0))
    out = []
    for k in range(12):
        g, _ = m.step((float(k), 0.0, 0.0), HOVER_ACCEL)
        out.append(g[0])
    # sampled at steps 0, 4, 8 and held for 4 ms
    assert out == [0.0] * 4 + [4.0] * 4 + [8.0] * 4


def test_physics_rate_must_be_a_multiple_of_the_sample_rate():
    with pytest.raises(ValueError, match="not a multiple"):
        ImuModel(ImuConfig(sample_rate_hz=400), 1000, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("field", "value"),
    [("gyro_noise_density_rad_s_sqrt_hz", -1.0), ("accel_bias_correlation_time_s", 0.0), ("sample_rate_hz", 250.0),
     ("gyro_vibration_1x_per_rad2_s2", (1.0, 2.0)), ("accel_turn_on_bias_sigma_m_s2", float("nan"))],
)
def test_bad_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ImuConfig(**{field: value})


def test_same_seed_same_numbers_and_block_draws_equal_per_sample_draws():
    cfg = ImuConfig(sample_rate_hz=1000)
    n = BLOCK_SAMPLES + 10
    g1, a1 = _fly(ImuModel(cfg, 1000, np.random.default_rng(7)), n)
    g2, a2 = _fly(ImuModel(cfg, 1000, np.random.default_rng(7)), n)
    assert np.array_equal(g1, g2) and np.array_equal(a1, a2)
    # The documented order, drawn one sample at a time, reproduces the model.
    rng = np.random.default_rng(7)
    d = cfg.discrete()
    on = np.concatenate([rng.standard_normal(3) * cfg.gyro_turn_on_bias_sigma_rad_s,
                         rng.standard_normal(3) * cfg.accel_turn_on_bias_sigma_m_s2])
    b = np.zeros(6)
    for k in range(n):
        z = rng.standard_normal(12)
        b[:3] = d["gyro_bias_phi"] * b[:3] + d["gyro_bias_sigma"] * z[0:3]
        b[3:] = d["accel_bias_phi"] * b[3:] + d["accel_bias_sigma"] * z[6:9]
        gk = b[:3] + d["gyro_white_sigma"] * z[3:6] + on[:3]
        ak = np.add(HOVER_ACCEL, b[3:] + d["accel_white_sigma"] * z[9:12] + on[3:])
        np.testing.assert_allclose(g1[k], gk, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a1[k], ak, rtol=0, atol=1e-13)


def test_vibration_at_the_rotor_frequency_and_twice_it():
    w = 528.7  # hover rotor speed of Table 1, rad/s
    a1 = ImuConfig.vibration_per_rad2_s2((0.02, 0.02, 0.01), w)
    a2 = ImuConfig.vibration_per_rad2_s2((0.0, 0.0, 0.005), w)
    cfg = ImuConfig(**QUIET, sample_rate_hz=1000, gyro_vibration_1x_per_rad2_s2=a1, gyro_vibration_2x_per_rad2_s2=a2)
    assert cfg.vibration_on
    n = 8000
    rotors = (w, 0.0, 0.0, 0.0)  # one rotor turning: one line of known amplitude
    g, _ = _fly(ImuModel(cfg, 1000, np.random.default_rng(3)), n, rotors=rotors)
    f = np.fft.rfftfreq(n, 1e-3)
    f_rot = w / (2 * math.pi)  # 84.1 Hz
    for axis, amp1, amp2 in ((0, 0.02, 0.0), (1, 0.02, 0.0), (2, 0.01, 0.005)):
        spec = np.abs(np.fft.rfft(g[:, axis] * np.hanning(n))) * 2 / (0.5 * n)
        k1 = int(np.argmin(np.abs(f - f_rot)))
        k2 = int(np.argmin(np.abs(f - 2 * f_rot)))
        assert spec[k1 - 2:k1 + 3].max() == pytest.approx(amp1, rel=0.1, abs=1e-4)
        assert spec[k2 - 2:k2 + 3].max() == pytest.approx(amp2, rel=0.1, abs=1e-4)
    # x and y are 90 degrees apart: the imbalance vector turns at constant length
    assert np.hypot(g[:, 0], g[:, 1]) == pytest.approx(0.02, rel=1e-9)


def test_vibration_needs_rotor_speeds():
    cfg = ImuConfig(**QUIET, accel_vibration_1x_per_rad2_s2=(1e-6, 0.0, 0.0))
    with pytest.raises(ValueError, match="rotor_rad_s"):
        ImuModel(cfg, 1000, np.random.default_rng(0)).step((0, 0, 0), HOVER_ACCEL)


def test_a_state_sampled_in_one_call_gives_the_samples_of_step():
    """``step_state`` (what the vehicle calls) and ``step`` are one model: the same draws, the same sums."""
    from sitl_bridge.core.types import VehicleState

    w = 528.7
    cfg = ImuConfig(sample_rate_hz=250, gyro_vibration_1x_per_rad2_s2=ImuConfig.vibration_per_rad2_s2((0.02, 0.02, 0.01), w))
    a, b = ImuModel(cfg, 1000, np.random.default_rng(5)), ImuModel(cfg, 1000, np.random.default_rng(5))
    fields = VehicleState._fields
    b.locate(fields.index("p_rad_s"), fields.index("ax_m_s2"), fields.index("motor1_rad_s"))
    rng = np.random.default_rng(9)
    for _ in range(2000):
        v = dict(zip(fields, rng.normal(size=len(fields)).tolist()))
        v.update(motor1_rad_s=w, motor2_rad_s=w + 1.0, motor3_rad_s=w - 2.0, motor4_rad_s=w)
        s = VehicleState(**v)
        gyro, acc = a.step((s.p_rad_s, s.q_rad_s, s.r_rad_s), (s.ax_m_s2, s.ay_m_s2, s.az_m_s2),
                           (s.motor1_rad_s, s.motor2_rad_s, s.motor3_rad_s, s.motor4_rad_s))  # fmt: skip
        assert b.step_state(s) == gyro + acc  # bit for bit, held samples included
    assert a.samples == b.samples == 500
    with pytest.raises(TypeError, match="VehicleState"):
        b.step_state([0.0] * len(fields))
    with pytest.raises(ValueError, match="locate"):
        ImuModel(cfg, 1000, np.random.default_rng(5)).step_state(s)
