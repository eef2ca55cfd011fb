"""Mixer: exact allocation when feasible, prioritised saturation when not."""

import pytest

from sitl_bridge.core.mixer import Mixer
from sitl_bridge.core.params import NOMINAL

MIX = Mixer(NOMINAL)


def forces(m):
    return [NOMINAL.ct_n_per_rad2_s2 * w * w for w in m.motor_rad_s]


def test_hover_is_equal_speeds_at_hover_rotor_speed():
    m = MIX.mix(NOMINAL.mass_kg * 9.80665, 0.0, 0.0, 0.0)
    assert m.motor_rad_s == pytest.approx((NOMINAL.hover_rotor_rad_s,) * 4, rel=1e-12)
    # 528.7 rad/s with the paper's g = 9.8; 528.90 with standard gravity
    assert NOMINAL.hover_rotor_rad_s == pytest.approx(528.90, abs=0.01)
    assert not m.saturated


def test_unsaturated_mix_applies_exactly_what_was_asked():
    m = MIX.mix(14.0, 0.3, -0.7, 0.02)
    f1, f2, f3, f4 = forces(m)
    assert f1 + f2 + f3 + f4 == pytest.approx(14.0)
    assert (f2 + f3) - (f1 + f4) == pytest.approx(0.3)
    assert (f3 + f4) - (f1 + f2) == pytest.approx(-0.7)
    assert NOMINAL.cm_nm_per_rad2_s2 / NOMINAL.ct_n_per_rad2_s2 * (f2 + f4 - f1 - f3) == pytest.approx(0.02)
    assert (m.thrust_n, m.u_roll, m.u_pitch, m.u_yaw) == pytest.approx((14.0, 0.3, -0.7, 0.02))


def test_saturation_keeps_attitude_before_thrust_and_yaw():
    # Full thrust demand plus a pitch demand: the collective gives way, pitch is kept.
    m = MIX.mix(4 * MIX.f_max_n, 0.0, 2.0, 0.5)
    assert m.saturated
    assert m.u_pitch == pytest.approx(2.0)
    assert m.thrust_n < 4 * MIX.f_max_n
    assert all(MIX.f_min_n - 1e-9 <= f <= MIX.f_max_n + 1e-9 for f in forces(m))
    assert abs(m.u_yaw) < 0.5  # yaw gets only the headroom left


def test_impossible_attitude_demand_is_scaled_keeping_direction():
    m = MIX.mix(14.0, 40.0, 40.0, 0.0)
    assert m.saturated
    assert m.u_roll == pytest.approx(m.u_pitch)
    # rotors 1 and 3 (the diagonal both axes load) end at f_min and f_max: u = F3 - F1
    assert m.u_roll == pytest.approx(MIX.f_max_n - MIX.f_min_n)
