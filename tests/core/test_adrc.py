"""ADRC: closed loop against the analytic answer, observer convergence and stability."""

import math

import numpy as np
import pytest

from sitl_bridge.core.adrc import AdrcAxis, TrackingDifferentiator, observer_error_matrix

DT = 1e-3


def fly_double_integrator(axis: AdrcAxis, b_true: float, r: float, n: int, d: float = 0.0, u_max: float = math.inf):
    """Exact ZOH simulation of y'' = b_true u + d under ``axis``; returns t, y, z3."""
    y, v = 0.0, 0.0
    axis.reset(0.0)
    ys, z3s = [], []
    for _ in range(n):
        u = axis.update(r, y)
        u = max(-u_max, min(u_max, u))
        axis.set_applied(u)
        a = b_true * u + d
        y += v * DT + 0.5 * a * DT * DT
        v += a * DT
        ys.append(y)
        z3s.append(axis.z3)
    t = (np.arange(n) + 1) * DT
    return t, np.array(ys), np.array(z3s)


@pytest.mark.parametrize("wc", [5.0, 10.0, 22.2])
def test_double_integrator_matches_analytic_closed_loop(wc):
    # Without the TD (r' = 0) the loop is k_p / (s^2 + k_d s + k_p) = w_c^2 / (s + w_c)^2:
    # unit step response 1 - exp(-w_c t) (1 + w_c t).
    axis = AdrcAxis(b=13.92, wc_rad_s=wc, dt_s=DT, use_td=False)
    t, y, _ = fly_double_integrator(axis, 13.92, 1.0, int(6.0 / wc / DT) + 1000)
    analytic = 1.0 - np.exp(-wc * t) * (1.0 + wc * t)
    assert np.max(np.abs(y - analytic)) < 0.01
    assert y[-1] == pytest.approx(1.0, abs=1e-3)


def test_wrong_b_is_compensated_by_the_observer():
    # b = 12 against the true 13.92 (the paper's setting): still converges without error.
    axis = AdrcAxis(b=12.0, wc_rad_s=22.2, dt_s=DT, use_td=False)
    t, y, _ = fly_double_integrator(axis, 13.92, 0.1745, 3000)
    assert y[-1] == pytest.approx(0.1745, rel=1e-3)
    analytic = 0.1745 * (1.0 - np.exp(-22.2 * t) * (1.0 + 22.2 * t))
    assert np.max(np.abs(y - analytic)) < 0.05 * 0.1745


def test_eso_converges_to_constant_disturbance():
    axis = AdrcAxis(b=13.92, wc_rad_s=22.2, dt_s=DT, use_td=False)
    d = 3.0  # rad/s^2
    t, y, z3 = fly_double_integrator(axis, 13.92, 0.0, 2000, d=d)
    assert z3[-1] == pytest.approx(d, rel=1e-4)
    assert abs(y[-1]) < 1e-5


@pytest.mark.parametrize("dt", [1e-3, 4e-3, 1e-2])
def test_discrete_eso_poles_inside_unit_circle_for_all_wc(dt):
    for wc in np.linspace(1.0, 200.0, 400):
        wo = 5.0 * wc
        eig = np.linalg.eigvals(observer_error_matrix(wo, dt))
        assert np.all(np.abs(eig) < 1.0)
        # all three poles sit at beta = exp(-w_o dt) (triple pole: numerically spread ~1e-5)
        assert np.allclose(eig, math.exp(-wo * dt), atol=2e-4 * max(1.0, math.exp(-wo * dt)) + 1e-4)


def test_forward_euler_eso_would_be_unstable_where_ours_is_not():
    # Sanity check that the stability test has teeth: Euler's error matrix I + (A - L C) h
    # with L = (3 w_o, 3 w_o^2, w_o^3) leaves the unit circle at w_o h > 1.5 or so.
    h, wo = 1e-2, 5.0 * 60.0
    a = np.array([[-3 * wo, 1, 0], [-3 * wo**2, 0, 1], [-(wo**3), 0, 0]])
    assert np.max(np.abs(np.linalg.eigvals(np.eye(3) + a * h))) > 1.0
    assert np.max(np.abs(np.linalg.eigvals(observer_error_matrix(wo, h)))) < 1.0


def test_gains_change_without_resetting_observer():
    axis = AdrcAxis(12.0, 22.2, DT)
    axis.reset(0.0)
    axis.update(0.1, 0.0)
    axis.set_applied(0.5)
    axis.update(0.1, 0.001)
    z = axis.observer
    assert z != (0.0, 0.0, 0.0)
    axis.set_gains(14.0, 30.0)
    assert axis.observer == z
    assert (axis.b, axis.wc_rad_s, axis.observer_bandwidth_rad_s) == (14.0, 30.0, 150.0)
    with pytest.raises(ValueError):
        axis.set_gains(0.0, 10.0)
    with pytest.raises(ValueError):
        axis.set_gains(12.0, math.nan)


def test_td_is_the_critically_damped_second_order_filter():
    td = TrackingDifferentiator(20.0, 1.0, DT)
    td.reset(0.0)
    n = 1000
    r = np.array([td.update(1.0)[0] for _ in range(n)])
    t = (np.arange(n) + 1) * DT
    assert np.allclose(r, 1.0 - np.exp(-20.0 * t) * (1.0 + 20.0 * t), atol=1e-12)


def test_yaw_axis_takes_the_short_way_round():
    axis = AdrcAxis(40.0, 10.0, DT, wrap=True, use_td=False)
    axis.reset(math.radians(179.0))
    u = axis.update(math.radians(-179.0), math.radians(179.0))
    assert u > 0.0  # +2 deg, not -358 deg


def test_the_observer_step_is_the_current_discrete_eso():
    """One observer step of the axis equals prediction + correction of the documented ESO."""
    wc, b = 22.2, 12.0
    axis = AdrcAxis(b, wc, DT, use_td=False)
    axis.reset(0.0)
    axis.update(0.0, 0.0)
    u = 0.3
    axis.set_applied(u)
    y = 0.01
    z = np.array(axis.observer)
    phi = np.array([[1.0, DT, 0.5 * DT * DT], [0.0, 1.0, DT], [0.0, 0.0, 1.0]])
    gam = np.array([0.5 * DT * DT, DT, 0.0]) * b * u
    pred = phi @ z + gam
    from sitl_bridge.core.adrc import observer_gains

    expect = pred + np.array(observer_gains(5.0 * wc, DT)) * (y - pred[0])
    u_next = axis.update(0.0, y)
    assert np.allclose(axis.observer, expect, rtol=1e-12, atol=1e-15)
    # and the PD law on the new estimates, r = 0, r' = 0
    z1, z2, z3 = axis.observer
    assert u_next == pytest.approx((wc * wc * (0.0 - z1) + 2 * wc * (0.0 - z2) - z3) / b, rel=1e-12)
