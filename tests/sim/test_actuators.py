"""Actuator model with numbers: lag time constants, slew, ESC quantisation, thrust curve, idle, battery sag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.core.params import NOMINAL
from sitl_bridge.sim.actuators import (
    ActuatorConfig,
    Actuators,
    Battery,
    BatteryConfig,
    lipo_ocv_cell_v,
    throttle_for_thrust,
    thrust_fraction,
)

DT = 1e-3
W_MAX = 800.0


def _run(act: Actuators, commands, n: int) -> np.ndarray:
    out = np.empty((n, 4))
    for k in range(n):
        out[k] = act.step(commands)
    return out


def test_spin_up_and_down_follow_their_time_constants_exactly():
    cfg = ActuatorConfig(tau_up_s=0.0125, tau_down_s=0.025)
    act = Actuators(cfg, DT, initial_rad_s=[0.0] * 4)
    up = _run(act, [1.0] * 4, 200)[:, 0]
    k = np.arange(1, 201)
    np.testing.assert_allclose(up, W_MAX * (1 - np.exp(-k * DT / 0.0125)), rtol=1e-12)
    # 63.2 % at t = tau
    assert up[12] == pytest.approx(W_MAX * (1 - math.exp(-13 / 12.5)), rel=1e-12)
    t63 = (np.argmax(up >= W_MAX * (1 - math.exp(-1))) + 1) * DT
    assert t63 == pytest.approx(0.0125, abs=DT)
    act = Actuators(cfg, DT, initial_rad_s=[W_MAX] * 4)
    down = _run(act, [0.0] * 4, 200)[:, 0]
    np.testing.assert_allclose(down, W_MAX * np.exp(-k * DT / 0.025), rtol=1e-12)


def test_zero_time_constant_is_no_lag():
    act = Actuators(ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0), DT, initial_rad_s=[0.0] * 4)
    assert act.step([0.25] * 4) == pytest.approx([W_MAX * 0.5] * 4)


def test_slew_limit_makes_a_ramp_of_that_slope():
    slew = 5000.0  # rad/s^2
    act = Actuators(ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0, slew_limit_rad_s2=slew), DT, initial_rad_s=[100.0] * 4)
    w = _run(act, [1.0] * 4, 200)[:, 1]
    np.testing.assert_allclose(np.diff(w[:100]), slew * DT, rtol=1e-9)  # 5 rad/s a step
    assert w[-1] == pytest.approx(W_MAX)  # reached after (800 - 100) / 5000 = 0.14 s
    assert np.argmax(w >= W_MAX) + 1 == 140


@pytest.mark.parametrize(("protocol", "steps"), [("pwm", 1000), ("dshot", 1999)])
def test_esc_quantisation_step(protocol, steps):
    act = Actuators(ActuatorConfig(esc_protocol=protocol), DT)
    u = np.linspace(0.0, 1.0, 20001)
    x = np.array([act.throttle(v) for v in u])
    levels = np.unique(x)
    assert len(levels) == steps + 1
    np.testing.assert_allclose(np.diff(levels), 1.0 / steps, rtol=1e-9)
    assert act.config.command_step == pytest.approx(1.0 / steps)
    # a PWM microsecond is 1/1000 of the range: 1500 us is 0.5 exactly
    assert act.throttle(0.5004) == pytest.approx(round(0.5004 * steps) / steps)


def test_ideal_protocol_is_not_quantised():
    act = Actuators(ActuatorConfig(), DT)
    assert act.throttle(0.123456789) == 0.123456789


@pytest.mark.parametrize("a", [0.0, 0.3, 0.65, 1.0])
def test_thrust_curve_endpoints_midpoint_and_inverse(a):
    assert thrust_fraction(0.0, a) == 0.0
    assert thrust_fraction(1.0, a) == pytest.approx(1.0)
    assert thrust_fraction(0.5, a) == pytest.approx(0.5 * (1 - a) + 0.25 * a)
    for t in np.linspace(0.0, 1.0, 101):
        assert thrust_fraction(throttle_for_thrust(t, a), a) == pytest.approx(t, abs=1e-12)
    assert throttle_for_thrust(2.0, a) == pytest.approx(1.0)  # clipped


def test_ardupilot_default_expo_hover_throttle():
    """MOT_THST_EXPO 0.65: the hover thrust fraction (528.7 / 800)^2 = 0.437 needs throttle 0.594 (linear: 0.437)."""
    t_hover = (NOMINAL.hover_rotor_rad_s / W_MAX) ** 2
    x = throttle_for_thrust(t_hover, 0.65)
    assert x == pytest.approx((-(0.35) + math.sqrt(0.35**2 + 4 * 0.65 * t_hover)) / (2 * 0.65), rel=1e-12)
    assert x == pytest.approx(0.594, abs=1e-3)


def test_idle_speed_and_mixer_round_trip():
    cfg = ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0, thrust_curve_factor=0.65, idle_throttle=0.15)
    # idle: throttle 0.15 -> T = 0.35 * 0.15 + 0.65 * 0.0225 = 0.067125 -> 800 sqrt(T)
    assert cfg.idle_speed_rad_s == pytest.approx(W_MAX * math.sqrt(0.067125))
    act = Actuators(cfg, DT, initial_rad_s=[0.0] * 4)
    assert act.step([0.0] * 4) == pytest.approx([cfg.idle_speed_rad_s] * 4)
    # the mixer's inverse gives back the wanted speed (ideal ESC, no battery)
    want = [250.0, 528.7, 700.0, 799.0]
    assert act.step_speed(want) == pytest.approx(want, rel=1e-12)
    # below idle is idle, above the top is the top
    assert act.step_speed([0.0, 10.0, 900.0, 800.0]) == pytest.approx([cfg.idle_speed_rad_s] * 2 + [W_MAX] * 2)


def test_nan_command_is_zero():
    act = Actuators(ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0), DT)
    assert act.step([float("nan"), 1.0, 0.0, 0.0])[0] == 0.0


def test_lipo_curve_and_battery_sag_under_load():
    assert lipo_ocv_cell_v(1.0) == pytest.approx(4.2)
    assert lipo_ocv_cell_v(0.5) == pytest.approx(3.82)
    assert lipo_ocv_cell_v(0.55) == pytest.approx(0.5 * (3.82 + 3.87))
    cfg = BatteryConfig(cells=4, capacity_ah=5.0, internal_resistance_ohm=0.04)
    b = Battery(cfg)
    v = b.step(200.0, 0.001)
    # V = E - R P / V with E = 16.8
    assert v == pytest.approx(16.8 - 0.04 * 200.0 / v, rel=1e-12)
    assert v == pytest.approx(16.3095, abs=1e-3)  # (16.8 + sqrt(16.8^2 - 4 * 0.04 * 200)) / 2
    assert b.current_a == pytest.approx(200.0 / v)
    # more load, more sag
    assert Battery(cfg).step(800.0, 0.001) < v
    # past the maximum power E^2 / 4R the voltage stays at E / 2
    assert Battery(cfg).step(16.8**2 / (4 * 0.04) * 2, 0.001) == pytest.approx(8.4)


def test_hover_discharge_lowers_the_top_speed():
    """Hover on Table 1's rotors from a full 4S 5 Ah pack: current, sag, charge used, top speed."""
    cfg = ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0)
    bat = BatteryConfig(cells=4, capacity_ah=5.0, internal_resistance_ohm=0.04, motor_efficiency=0.7)
    act = Actuators(cfg, 0.01, battery=bat)
    w_h = NOMINAL.hover_rotor_rad_s
    u = act.command_for_speed(w_h)
    act.step([u] * 4)
    p_elec = 4 * NOMINAL.cm_nm_per_rad2_s2 * w_h**3 / 0.7  # 187 W
    assert act.battery.current_a == pytest.approx(p_elec / act.battery.voltage_v, rel=1e-9)
    assert 10.0 < act.battery.current_a < 13.0
    top0 = act.max_speed_now_rad_s
    assert top0 == pytest.approx(W_MAX * act.battery.voltage_v / 16.8)
    # with the command of a fresh pack held, the rotors slow as the pack sags
    for _ in range(60_000):  # 600 s
        act.step([u] * 4)
    ah = 5.0 * (1.0 - act.battery.soc)
    assert 1.2 < ah < 2.2  # about 11 A for 600 s = 1.9 A h
    assert act.max_speed_now_rad_s < top0 - 15.0
    assert act.rotor_rad_s[0] < w_h * act.max_speed_now_rad_s / W_MAX * 1.0001


@pytest.mark.parametrize(
    ("kw", "field"),
    [({"tau_up_s": -1.0}, "tau_up_s"), ({"slew_limit_rad_s2": 0.0}, "slew_limit_rad_s2"),
     ({"esc_protocol": "oneshot"}, "esc_protocol"), ({"thrust_curve_factor": 1.5}, "thrust_curve_factor"),
     ({"idle_throttle": 1.0}, "idle_throttle"), ({"slew_limit_rad_s2": float("nan")}, "slew_limit_rad_s2")],
)
def test_bad_actuator_values_are_refused_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        ActuatorConfig(**kw)


@pytest.mark.parametrize(("kw", "field"), [({"cells": 0}, "cells"), ({"initial_soc": 1.2}, "initial_soc"),
                                           ({"motor_efficiency": 0.0}, "motor_efficiency")])
def test_bad_battery_values_are_refused_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        BatteryConfig(**kw)


@pytest.mark.parametrize(("protocol", "step_rad_s"), [("pwm", 0.605), ("dshot", 0.303)])
def test_rotor_speed_resolution_at_hover(protocol, step_rad_s):
    """Linear curve: w = 800 sqrt(x), dw/dx = 400 / sqrt(x); at hover (x = 0.437) one ESC step is 605 / N rad/s."""
    act = Actuators(ActuatorConfig(tau_up_s=0.0, tau_down_s=0.0, esc_protocol=protocol), DT)
    u = act.command_for_speed(NOMINAL.hover_rotor_rad_s)
    speeds = sorted({act.step([u + k * 1e-4] * 4)[0] for k in range(-40, 41)})
    steps = np.diff(speeds)
    assert steps.mean() == pytest.approx(step_rad_s, rel=0.02)
    # the hover speed itself is missed by at most half a step
    assert min(abs(s - NOMINAL.hover_rotor_rad_s) for s in speeds) <= step_rad_s / 2 * 1.02
