"""The multi-step prediction fit (flights/output_error.py) on data whose truth is known."""

from __future__ import annotations

import numpy as np
import pytest

from sitl_bridge.flights.output_error import fit_multistep, make_stretch, prediction_rms


def _plant(b: float, tau: float, d: float, dt: float = 0.001, t_end: float = 20.0, seed: int = 3):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, t_end, dt)
    u = np.repeat(rng.choice([-0.5, 0.0, 0.5], size=int(t_end / 0.25)), int(0.25 / dt))[: t.size]
    ul = np.zeros_like(u)
    a = 1.0 - np.exp(-dt / tau)
    for k in range(1, t.size):
        ul[k] = ul[k - 1] + a * (u[k - 1] - ul[k - 1])
    w = np.concatenate([[0.0], np.cumsum((b * ul[:-1] + d) * dt)])
    return t, u, w


def test_recovers_b_tau_and_disturbance_at_50_hz() -> None:
    t, u, w = _plant(b=20.0, tau=0.02, d=0.3)
    k = 20  # 50 Hz snapshots of rate and input
    st = make_stretch(t[::k], w[::k], np.ones(t[::k].size, bool), t, u)  # input known finely
    fit, why = fit_multistep([st], seed=1)
    assert not why
    assert fit.b == pytest.approx(20.0, rel=0.02) and fit.tau_s == pytest.approx(0.02, abs=0.0101)
    assert fit.disturbance == pytest.approx(0.3, abs=0.1)
    assert fit.ci95[0] <= fit.b <= fit.ci95[1] and fit.r2 > 0.99
    pred = prediction_rms([st], fit.b, fit.disturbance, fit.tau_s, fit.delay_s)
    assert set(pred) == {0.1, 0.5, 1.0}
    assert all(v < 0.02 * np.std(w) for v, _ in pred.values())  # near-exact model
    # the same data, the wrong b: the prediction error grows with the horizon
    bad = prediction_rms([st], 0.5 * fit.b, fit.disturbance, fit.tau_s, fit.delay_s)
    assert bad[0.1][0] < bad[0.5][0] < bad[1.0][0]


def test_no_variation_no_fit() -> None:
    t = np.arange(0.0, 5.0, 0.02)
    st = make_stretch(t, np.zeros_like(t), np.ones(t.size, bool), t, np.zeros_like(t))
    fit, why = fit_multistep([st])
    assert fit is None and "does not vary" in why
