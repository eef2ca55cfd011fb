"""The setpoint-instrumented fit (flights/instrumental.py) on a simulated closed loop of known b:
least squares of d(omega)/dt on the differential is biased by the controller's answer to the
disturbance; the instrument is not."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_bridge.flights import instrumental as iv

B_TRUE, TAU_TRUE, RATE_HZ = 300.0, 0.02, 500.0


def _closed_loop(seed: int = 4, t_end: float = 40.0, dist_rad_s2: float = 200.0):
    """A rate PID loop (with feed-forward) on d(omega)/dt = b u_lag + disturbance, 500 Hz.

    The disturbance is slow coloured noise (propwash, trims) strong enough to make the
    controller's output largely an answer to it (``dist_rad_s2`` scales it)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / RATE_HZ
    n = int(t_end / dt)
    t = np.arange(n) * dt
    hold = int(0.3 / dt)
    steps = np.repeat(rng.normal(0.0, 3.0, n // hold + 1), hold)[:n]
    sp = np.convolve(steps, np.ones(15) / 15, mode="same")  # the radio's smoothing, rad/s
    dist = np.cumsum(rng.normal(0.0, 1.0, n))
    dist = dist_rad_s2 * (dist - np.convolve(dist, np.ones(400) / 400, mode="same")) / np.std(dist)
    kp, ki, kd, kff = 0.02, 0.2, 0.004, 1.0 / B_TRUE * 8.0
    a = 1.0 - np.exp(-dt / TAU_TRUE)
    w = np.zeros(n)
    u = np.zeros(n)
    ul, integ, prev_sp = 0.0, 0.0, 0.0
    for k in range(n - 1):
        e = sp[k] - w[k]
        integ += ki * e * dt
        wdot = (w[k] - w[k - 1]) / dt if k else 0.0  # the D term answers the disturbance at once
        u[k] = kp * e + integ - kd * wdot + kff * (sp[k] - prev_sp) / dt * 0.01 + rng.normal(0.0, 0.002)
        prev_sp = sp[k]
        ul += a * (u[k] - ul)
        w[k + 1] = w[k] + (B_TRUE * ul + dist[k]) * dt
    u[-1] = u[-2]
    return t, w + rng.normal(0.0, 0.01, n), u, sp


def _piece(t, w, u, sp):
    return iv.make_piece(t, t, w, t, u, np.zeros(t.size, bool), t, sp)


def test_recovers_b_where_least_squares_is_biased() -> None:
    t, w, u, sp = _closed_loop()
    fit, why, _ = iv.fit_instrumental([_piece(t, w, u, sp)], seed=1)
    assert not why
    assert fit.b == pytest.approx(B_TRUE, rel=0.1)
    assert fit.ci95[0] <= B_TRUE <= fit.ci95[1]
    assert fit.tau_s == pytest.approx(TAU_TRUE, abs=0.0101)
    assert fit.first_stage_r2 >= iv.MIN_FIRST_STAGE_R2 and fit.r2 >= iv.R2_MIN
    # ordinary least squares on the same band-limited signals, at the true lag: biased low
    from scipy.signal import butter, sosfiltfilt

    sos = butter(iv.BAND_ORDER, iv.BAND_HZ, btype="bandpass", fs=RATE_HZ, output="sos")
    y = np.gradient(sosfiltfilt(sos, w), 1.0 / RATE_HZ)
    x = sosfiltfilt(sos, iv._lag(u, 1.0 / RATE_HZ, TAU_TRUE))
    b_ls = float(x @ y / (x @ x))
    assert b_ls < 0.6 * B_TRUE


def test_decimated_to_50_hz_gives_the_same_b() -> None:
    t, w, u, sp = _closed_loop()
    full, _, _ = iv.fit_instrumental([_piece(t, w, u, sp)], seed=1)
    k = 10
    low, why, _ = iv.fit_instrumental([_piece(t[::k], w[::k], u[::k], sp[::k])], seed=1)
    assert not why and low.rate_hz == pytest.approx(50.0)
    assert low.b == pytest.approx(full.b, rel=0.15)


def test_a_differential_mostly_answering_disturbances_is_a_weak_instrument() -> None:
    """As on the Betaflight Gecko log: the pilot's setpoint explains little of the differential."""
    t, w, u, sp = _closed_loop(dist_rad_s2=600.0)
    fit, why, _ = iv.fit_instrumental([_piece(t, w, u, sp)], seed=1)
    assert not why and fit.first_stage_r2 < iv.MIN_FIRST_STAGE_R2


def test_too_low_a_rate_and_too_little_data_are_refused() -> None:
    t, w, u, sp = _closed_loop(t_end=10.0)
    fit, why, _ = iv.fit_instrumental([_piece(t[::20], w[::20], u[::20], sp[::20])])
    assert fit is None and "25.0 Hz" in why and ">= 45 Hz" in why
    fit, why, _ = iv.fit_instrumental([_piece(t[:500], w[:500], u[:500], sp[:500])])
    assert fit is None and "no contiguous stretch" in why
