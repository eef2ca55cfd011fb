"""Effort, smoothness, saturation and sustained-oscillation measures: closed forms, then the slow-rotors check.

The oscillation detector is validated on the runs that motivated it (issue 17): ``slow-rotors``
flown through the CLI with the scenario's fixed ADRC (b 12, w_c 22.2: rings, then settles),
the best constant ADRC (b 18, w_c 45) and the shipped policy (both oscillate for the whole run).
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from sitl_bridge.core.metrics import (
    band_power,
    control_rate_rms,
    quiet_oscillation,
    quiet_windows,
    settled_from_s,
    sustained_oscillation,
    time_at_limit,
)

DT = 1e-3


def test_control_rate_rms_of_a_ramp_and_a_sine():
    t = np.arange(2000) * DT
    assert control_rate_rms(3.0 * t, DT) == pytest.approx([3.0])
    a, w = 0.5, 2 * math.pi * 10.0
    u = np.column_stack([a * np.sin(w * t), np.zeros_like(t)])
    r = control_rate_rms(u, DT)
    assert r[0] == pytest.approx(a * w / math.sqrt(2), rel=1e-3)  # 22.2 per s
    assert r[1] == 0.0


def test_band_power_above_10_hz_is_the_variance_of_the_fast_part():
    t = np.arange(5000) * DT
    slow, fast = 2.0 * np.sin(2 * math.pi * 3.0 * t), 0.3 * np.sin(2 * math.pi * 47.0 * t)
    p = band_power(np.column_stack([slow + fast, slow]), DT, 10.0)
    assert p[0] == pytest.approx(0.3**2 / 2, rel=0.02)
    assert p[1] < 1e-4 * 0.3**2
    # white noise: the band's share of the variance is the band's share of the bandwidth
    noise = np.random.default_rng(0).standard_normal(50_000)
    assert band_power(noise, DT, 10.0)[0] == pytest.approx(490.0 / 500.0, rel=0.03)


def test_time_at_limit_counts_samples_at_either_limit():
    x = np.array([[0.0, 400.0], [10.0, 800.0], [400.0, 799.5], [800.0, 400.0]])
    per, anyc = time_at_limit(x, 0.0, 800.0)
    assert per.tolist() == [0.5, 0.25] and anyc == 0.75
    per, anyc = time_at_limit(x, 0.0, 800.0, tolerance=1.0)
    assert per.tolist() == [0.5, 0.5] and anyc == 1.0
    assert time_at_limit(np.full(10, 400.0), 0.0, 800.0)[1] == 0.0


def test_settled_from_is_the_last_command_change_plus_the_settling_time():
    t = np.arange(5000) * DT
    cmd = np.where(t < 2.0, 0.17, 0.14)
    assert settled_from_s(t, cmd, 1.0) == pytest.approx(3.0)
    assert settled_from_s(t, np.zeros_like(t), 0.5) == pytest.approx(0.5)


def test_a_steady_sine_is_flagged_with_its_amplitude_and_frequency():
    t = np.arange(5000) * DT
    x = math.radians(1.0) * np.sin(2 * math.pi * 7.3 * t) + 0.01  # plus an offset
    o = sustained_oscillation(t, x, 3.0)
    assert o.detected
    assert o.amplitude == pytest.approx(math.radians(1.0), rel=0.03)
    assert o.frequency_hz == pytest.approx(7.3, abs=0.1)
    assert o.decay_ratio == pytest.approx(1.0, abs=0.05)
    assert o.start_s == pytest.approx(3.0) and o.end_s == pytest.approx(4.999)


def test_decaying_ringing_noise_drift_and_small_tones_are_not_flagged():
    t = np.arange(5000) * DT
    ring = math.radians(2.0) * np.exp(-(t - 3.0) / 0.3) * np.sin(2 * math.pi * 10 * t)
    o = sustained_oscillation(t, ring, 3.0)
    assert not o.detected and o.decay_ratio < 0.3  # exp(-1 s / (2 * 0.3 s)) = 0.19
    noise = math.radians(1.0) * np.random.default_rng(1).standard_normal(len(t))
    o = sustained_oscillation(t, noise, 3.0)
    assert not o.detected and o.amplitude > math.radians(1.0) and o.peak_share < 0.3
    drift = 0.05 * t
    assert not sustained_oscillation(t, drift, 3.0).detected
    small = math.radians(0.1) * np.sin(2 * math.pi * 10 * t)
    assert not sustained_oscillation(t, small, 3.0).detected


def test_too_short_a_window_is_not_judged():
    t = np.arange(5000) * DT
    o = sustained_oscillation(t, np.sin(60 * t), 4.7)
    assert not o.detected and math.isnan(o.amplitude)


def test_quiet_windows_open_after_each_change_and_close_at_the_next_break():
    t = np.arange(5000) * DT
    cmd = np.where(t < 2.0, 0.17, 0.14)  # realistic-gust: steps at 0 and 2 s
    wins = quiet_windows(t, cmd, [(1.0, 1.5), (3.5, 3.5)], 1.0)  # a gust 1-1.5 s, a rotor loss at 3.5 s
    assert wins == [pytest.approx((3.0, 3.5)), pytest.approx((4.5, 5.0))]
    # no break: settled 1 s after the start and after the step
    assert quiet_windows(t, cmd, (), 1.0) == [pytest.approx((1.0, 2.0)), pytest.approx((3.0, 5.0))]
    # a command change inside a disturbance window opens nothing before the window ends
    assert quiet_windows(t, cmd, [(1.8, 2.4)], 0.5) == [pytest.approx((0.5, 1.8)), pytest.approx((2.9, 5.0))]
    # a sweep changes every step: nothing is ever settled
    assert quiet_windows(t, np.sin(t), (), 1.0) == []


def test_an_oscillation_before_an_event_is_flagged_and_the_response_to_it_is_not():
    t = np.arange(5000) * DT
    cmd = np.where(t < 2.0, 0.17, 0.14)
    tone = np.where((t >= 2.5) & (t < 3.5), math.radians(3.0) * np.sin(2 * math.pi * 7.3 * t), 0.0)
    # what the settled-from-the-last-step window (3..5 s) sees: half of it tone, then silence
    assert not sustained_oscillation(t, tone, settled_from_s(t, cmd)).detected
    o = quiet_oscillation(t, tone, cmd, [(3.5, 3.5)])
    assert o.detected and o.frequency_hz == pytest.approx(7.3, abs=0.2)
    assert (o.start_s, o.end_s) == (pytest.approx(3.0), pytest.approx(3.499))
    # a disturbance's own ringing (an event at 3.5 s, ringing up to 4.2 s) is never judged
    ring = np.where((t >= 3.5) & (t < 4.2), math.radians(3.0) * np.sin(2 * math.pi * 7.3 * t), 0.0)
    o = quiet_oscillation(t, ring, cmd, [(3.5, 3.5)], 1.0)
    assert not o.detected and o.amplitude == 0.0  # every window judged is quiet (the longest: 1-2 s)


def test_half_a_second_of_samples_is_long_enough_to_judge():
    t = np.arange(5000) * DT
    x = math.radians(1.0) * np.sin(2 * math.pi * 7.3 * t)
    assert sustained_oscillation(t, x, 3.0, end_s=3.5).detected  # 500 samples: 0.5 s
    assert math.isnan(sustained_oscillation(t, x, 3.0, end_s=3.499).amplitude)  # 499


# ---------------------------------------------------------------- slow-rotors through the CLI


def _trace(path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in ("t_s", "pitch_rad", "pitch_cmd_rad", "u_pitch",
                                                                 "motor1_cmd_rad_s", "motor2_cmd_rad_s",
                                                                 "motor3_cmd_rad_s", "motor4_cmd_rad_s")}


@pytest.fixture(scope="module")
def slow_rotor_runs(tmp_path_factory):
    from sitl_bridge.cli import main

    root = tmp_path_factory.mktemp("slow-rotors")
    best = root / "best-constant.toml"
    best.write_text('[controller]\nname = "adrc"\nwc = 45.0\nb = 18.0\n')
    runs = {
        "fixed": ["--controller", "adrc"],
        "best-constant": ["--controller", "adrc", "--override", str(best)],
        "policy": ["--controller", "ddpg-adrc"],
    }
    out = {}
    for name, args in runs.items():
        main(["run", "slow-rotors", *args, "--out", str(root / name)])  # exit 0 or 1: both write the trace
        out[name] = _trace(root / name / "trace.csv")
    return out


def _oscillation(tr):
    t = tr["t_s"]
    return sustained_oscillation(t, tr["pitch_cmd_rad"] - tr["pitch_rad"], settled_from_s(t, tr["pitch_cmd_rad"]))


def test_the_fixed_adrc_rings_but_is_not_flagged(slow_rotor_runs):
    o = _oscillation(slow_rotor_runs["fixed"])
    assert not o.detected
    assert o.amplitude < math.radians(0.05) and o.decay_ratio < 0.5  # measured: 0.010 deg, 0.30
    assert 8.0 < o.frequency_hz < 11.0  # the ~10 Hz ringing of the scenario's description


@pytest.mark.parametrize("name", ["best-constant", "policy"])
def test_the_best_constant_adrc_and_the_policy_are_flagged(slow_rotor_runs, name):
    tr = slow_rotor_runs[name]
    o = _oscillation(tr)
    assert o.detected
    assert o.amplitude > math.radians(1.0) and o.decay_ratio > 0.8  # measured: 1.7 / 1.7 deg, 1.00 / 0.87
    assert 9.0 < o.frequency_hz < 14.0  # measured: 11.1 / 11.8 Hz
    motors = np.column_stack([tr[f"motor{i}_cmd_rad_s"] for i in range(1, 5)])
    _, anyc = time_at_limit(motors, 0.0, 800.0)
    assert anyc > 0.5  # a rotor command at 0 or 800 rad/s most of the time


def test_effort_measures_rank_the_chattering_runs_above_the_settling_one(slow_rotor_runs):
    fixed, best = slow_rotor_runs["fixed"], slow_rotor_runs["best-constant"]
    def motors(tr):
        return np.column_stack([tr[f"motor{i}_cmd_rad_s"] for i in range(1, 5)])
    assert time_at_limit(motors(fixed), 0.0, 800.0)[1] == 0.0
    assert control_rate_rms(best["u_pitch"], DT)[0] > 10 * control_rate_rms(fixed["u_pitch"], DT)[0]
    assert band_power(motors(best), DT).min() > 1000 * band_power(motors(fixed), DT).max()
