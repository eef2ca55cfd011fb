"""MPC: against the unconstrained LQ solution, constraint handling, warm start, closed loop."""

import math

import numpy as np
import pytest

from sitl_bridge.core.controller import AttitudeController, ControllerSpec, MpcGains
from sitl_bridge.core.mpc import MpcAxis, double_integrator, input_limits
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState

DT = 1e-3
B_TRUE = NOMINAL.b_pitch  # 13.92


def riccati_first_gain(a, bv, q, r, p_terminal, n):
    """Finite-horizon LQ gain of the first move: backward Riccati from P_N, numpy only."""
    bm = bv.reshape(2, 1)
    p = p_terminal
    k = None
    for _ in range(n):
        k = np.linalg.solve(r + bm.T @ p @ bm, bm.T @ p @ a)
        p = q + a.T @ p @ (a - bm @ k)
    return k.ravel()


def stage_weights(ax: MpcAxis):
    h = ax.pred_dt_s
    return np.diag([ax.q_angle * h, ax.q_rate * h]), np.array([[ax.r * h / ax.u_max**2]])


def fly(ax: MpcAxis, command: float, n: int, b_true: float = B_TRUE, d: float = 0.0, u_clip: float = math.inf):
    """Exact ZOH simulation of y'' = b_true u + d under ``ax``; returns y, rate, u arrays."""
    y, v = 0.0, 0.0
    ax.reset(0.0)
    ys, vs, us = [], [], []
    for _ in range(n):
        u = ax.update(command, y, v)
        u = max(-u_clip, min(u_clip, u))
        ax.set_applied(u)
        acc = b_true * u + d
        y += v * DT + 0.5 * acc * DT * DT
        v += acc * DT
        ys.append(y)
        vs.append(v)
        us.append(u)
    return np.array(ys), np.array(vs), np.array(us)


@pytest.mark.parametrize("horizon", [1, 5, 20, 60])
def test_unconstrained_first_move_is_the_finite_horizon_lq_gain(horizon):
    # Bounds far away: the QP is the finite-horizon LQ problem with P_N = stage weight.
    ax = MpcAxis(12.0, DT, u_max=1e6, horizon=horizon, q_angle=30.0, q_rate=0.066, r=1.0, terminal="stage", eps=1e-9)
    a, bv = double_integrator(12.0, DT)
    q, r = stage_weights(ax)
    k = riccati_first_gain(a, bv, q, r, q, horizon)
    rng = np.random.default_rng(0)
    for _ in range(5):
        y, w, cmd = rng.uniform(-0.3, 0.3, 3)
        u = ax.update(cmd, y, w)
        expected = -float(k @ np.array([y - cmd, w]))
        assert u == pytest.approx(expected, rel=1e-4, abs=1e-6 * abs(expected) + 1e-9)


def test_lqr_terminal_gives_the_infinite_horizon_gain_for_any_horizon():
    a, bv = double_integrator(12.0, DT)
    for horizon in (3, 20):
        ax = MpcAxis(12.0, DT, u_max=1e6, horizon=horizon, eps=1e-9)
        q, r = stage_weights(ax)
        # Infinite-horizon gain by iterating the Riccati recursion to its fixed point.
        k_inf = riccati_first_gain(a, bv, q, r, q, 20000)
        assert np.allclose(riccati_first_gain(a, bv, q, r, ax.p_terminal, 5), k_inf, rtol=1e-6)
        u = ax.update(0.2, 0.05, -0.3)
        assert u == pytest.approx(-float(k_inf @ np.array([0.05 - 0.2, -0.3])), rel=1e-4)


def test_prediction_step_longer_than_control_step_is_the_lq_gain_at_that_step():
    ax = MpcAxis(12.0, DT, u_max=1e6, horizon=10, pred_dt_s=5 * DT, terminal="stage", eps=1e-9)
    a, bv = double_integrator(12.0, 5 * DT)
    q, r = stage_weights(ax)
    k = riccati_first_gain(a, bv, q, r, q, 10)
    assert ax.update(0.1, 0.0, 0.0) == pytest.approx(-float(k @ np.array([-0.1, 0.0])), rel=1e-4)


def test_large_step_saturates_at_the_bound_and_never_exceeds_it():
    u_max = 13.7
    ax = MpcAxis(12.0, DT, u_max=u_max, horizon=20)
    y, _, u = fly(ax, 1.0, 1500)  # 57 deg: the unconstrained move would be about 2.6 u_max
    assert u[0] == pytest.approx(u_max, abs=1e-4)
    assert np.sum(np.isclose(u, u_max, atol=1e-4)) > 20  # on the bound for a while
    assert np.all(np.abs(u) <= u_max + 1e-9)
    assert np.all(np.abs(ax._u_plan) <= u_max + 1e-9)
    assert y[-1] == pytest.approx(1.0, abs=2e-3)
    # negative direction too
    _, _, u = fly(ax, -1.0, 200)
    assert u[0] == pytest.approx(-u_max, abs=1e-4) and np.all(u >= -u_max - 1e-9)


def test_warm_start_gives_the_same_answer_as_a_cold_start():
    warm = MpcAxis(12.0, DT, u_max=13.7, horizon=20, eps=1e-8)
    cold = MpcAxis(12.0, DT, u_max=13.7, horizon=20, eps=1e-8, warm_start=False)
    _, _, uw = fly(warm, 0.8, 400)
    _, _, uc = fly(cold, 0.8, 400)
    assert np.max(np.abs(uw - uc)) < 1e-5 * 13.7
    assert warm.last_status == "solved"


def test_closed_loop_on_the_double_integrator_settles_with_the_wrong_b():
    ax = MpcAxis(12.0, DT, u_max=13.7)  # model b = 12, plant 13.92: the paper's baseline
    ref = math.radians(10.0)
    y, v, _ = fly(ax, ref, 1000)
    t = (np.arange(len(y)) + 1) * DT
    outside = np.abs(y - ref) > 0.02 * ref
    t_settle = t[np.nonzero(outside)[0][-1]] if outside.any() else 0.0
    assert t_settle < 0.3
    assert y.max() < 1.05 * ref
    assert abs(y[-1] - ref) < 1e-4 * ref and abs(v[-1]) < 1e-3


def test_no_integral_action_constant_disturbance_leaves_an_offset():
    # Documented limitation of the design model: offset = d / (b_true k_1).
    ax = MpcAxis(12.0, DT, u_max=13.7)
    y, _, _ = fly(ax, 0.0, 3000, d=20.0)
    assert y[-1] > 1e-3 and np.all(np.isfinite(y))


def test_set_gains_rebuilds_only_when_b_changes():
    ax = MpcAxis(12.0, DT, u_max=13.7)
    assert ax.build_count == 1
    ax.set_gains(12.0, math.nan)
    assert ax.build_count == 1
    ax.set_gains(14.0, 22.2)
    assert ax.build_count == 2 and ax.b == 14.0 and math.isnan(ax.wc_rad_s)
    fresh = MpcAxis(14.0, DT, u_max=13.7)
    _, _, u1 = fly(ax, 0.2, 50)
    _, _, u2 = fly(fresh, 0.2, 50)
    assert np.allclose(u1, u2, atol=1e-6)
    with pytest.raises(ValueError, match="b must be finite"):
        ax.set_gains(float("nan"), 1.0)


@pytest.mark.parametrize(
    "kwargs",
    [{"horizon": 0}, {"r": 0.0}, {"q_angle": -1.0}, {"q_rate": math.inf}, {"u_max": 0.0}, {"terminal": "x"}],
)
def test_bad_parameters_are_refused(kwargs):
    args = {"b": 12.0, "dt_s": DT, "u_max": 13.7, **kwargs}
    with pytest.raises(ValueError, match="MPC"):
        MpcAxis(**args)


def test_yaw_wraps_the_short_way_round():
    ax = MpcAxis(NOMINAL.b_yaw, DT, u_max=0.25, wrap=True)
    ax.reset(math.radians(179.0))
    u = ax.update(math.radians(-179.0), math.radians(179.0), 0.0)
    assert u > 0  # +2 deg, not -358 deg


def test_use_td_tracks_the_filtered_reference():
    ax = MpcAxis(12.0, DT, u_max=13.7, use_td=True)
    y, _, u = fly(ax, 0.2, 2000)
    raw = MpcAxis(12.0, DT, u_max=13.7)
    _, _, u_raw = fly(raw, 0.2, 2000)
    assert abs(u[0]) < 0.5 * abs(u_raw[0])  # the TD starts gently
    assert y[-1] == pytest.approx(0.2, abs=1e-3)


def test_input_limits_from_the_mixer_at_hover():
    ur, up, uy = input_limits(NOMINAL)
    f_hover = NOMINAL.mass_kg * 9.80665 / 4.0
    assert ur == up == pytest.approx(4.0 * f_hover)  # F_min = 0 and F_hover < F_max - F_hover
    assert uy == pytest.approx(ur * NOMINAL.cm_nm_per_rad2_s2 / NOMINAL.ct_n_per_rad2_s2)


def test_attitude_controller_runs_mpc():
    spec = ControllerSpec(name="mpc", mpc=MpcGains(b_pitch=13.0))
    ctrl = AttitudeController(spec, DT, NOMINAL)
    assert ctrl.name == "mpc" and ctrl.axes[1].b == 13.0
    w = NOMINAL.hover_rotor_rad_s
    st = VehicleState(*([0.0] * len(VehicleState._fields)))._replace(
        qw=1.0, alt_m=10.0, motor1_rad_s=w, motor2_rad_s=w, motor3_rad_s=w, motor4_rad_s=w
    )
    ctrl.reset(st)
    out = ctrl.update(st, AttitudeSetpoint(pitch_rad=math.radians(10.0)))
    assert out.u_pitch > 0 and abs(out.u_roll) < 1e-6
    assert math.isnan(out.wc[1]) and math.isnan(out.z3[1]) and out.b[1] == 13.0
    ctrl.set_gains(1, 14.0, math.nan)
    assert ctrl.axes[1].b == 14.0
