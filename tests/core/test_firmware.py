"""The logged vehicle's own controllers (core/firmware.py): gains read per firmware, one step
of the cascaded P / PID against hand-computed values, the ADRC wrapper equal to AdrcAxis."""

from __future__ import annotations

import math

import pytest

from sitl_bridge.core.adrc import AdrcAxis
from sitl_bridge.core.firmware import (
    BF_DTERM_SCALE,
    BF_PTERM_SCALE,
    PidAxis,
    PidGains,
    ardupilot_controller,
    betaflight_controller,
    own_adrc_controller,
    px4_controller,
)


def test_px4_gains_with_the_k_multiplier_and_limits() -> None:
    params = {"MC_ROLL_P": 6.5, "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003,
              "MC_ROLLRATE_K": 1.05, "MC_ROLLRATE_FF": 0.0, "MC_ROLLRATE_MAX": 220.0, "MC_RR_INT_LIM": 0.3}  # fmt: skip
    c = px4_controller(params, "roll")
    g = c.gains
    assert (c.firmware, c.kind, c.output_unit) == ("PX4", "pid", "normalized")
    assert g.angle_p == 6.5 and g.rate_p == pytest.approx(0.1575) and g.rate_i == pytest.approx(0.21)
    assert g.rate_d == pytest.approx(0.00315) and g.rate_max_rad_s == pytest.approx(math.radians(220.0))
    assert px4_controller({}, "pitch") is None


def test_ardupilot_names_of_3_4_and_3_3() -> None:
    new = ardupilot_controller({"ATC_ANG_PIT_P": 4.5, "ATC_RAT_PIT_P": 0.135, "ATC_RAT_PIT_I": 0.09,
                                "ATC_RAT_PIT_D": 0.0036, "ATC_RAT_PIT_IMAX": 0.5}, "pitch")  # fmt: skip
    assert new.gains.angle_p == 4.5 and new.gains.rate_p == 0.135 and new.gains.i_limit == 0.5
    old = ardupilot_controller({"STB_PIT_P": 4.5, "RATE_PIT_P": 0.15, "RATE_PIT_IMAX": 4500.0}, "pitch")
    assert old.gains.rate_p == 0.15 and old.gains.i_limit == pytest.approx(1.0)  # 4500 / 4500
    assert "3.3" in old.notes


def test_betaflight_term_scales_per_rad_s() -> None:
    c = betaflight_controller({"rollPID[0]": 35.0, "rollPID[1]": 75.0, "rollPID[2]": 35.0}, "roll")
    deg = 180.0 / math.pi
    assert c.gains.angle_p == 0.0  # acro: the rate setpoint comes from the log
    assert c.gains.rate_p == pytest.approx(BF_PTERM_SCALE * 35.0 * deg / 1000.0)
    assert c.gains.rate_d == pytest.approx(BF_DTERM_SCALE * 35.0 * deg / 1000.0)
    # 100 deg/s of rate error: P-term 35 x 0.032029 x 100 = 112 PID units = 0.112 at the mixer
    ax = PidAxis(c.gains, 0.001)
    ax.reset(0.0)
    out = ax.update(None, math.radians(100.0), 0.0, 0.0)
    i_term = c.gains.rate_i * math.radians(100.0) * 0.001
    ff = c.gains.rate_ff * math.radians(100.0) / 0.001
    assert out == pytest.approx(min(1.0, 0.11210 + i_term + ff), rel=1e-3)


def test_one_cascaded_step_by_hand() -> None:
    g = PidGains(angle_p=5.0, rate_p=0.2, rate_i=1.0, rate_d=0.01, rate_ff=0.1, rate_max_rad_s=1.0, i_limit=0.05)
    ax = PidAxis(g, 0.01)
    ax.reset(0.0)
    # angle error 0.1 rad -> rate setpoint 0.5 rad/s; measured rate 0.2 rad/s (was 0)
    out = ax.update(0.1, None, 0.0, 0.2)
    err = 0.5 - 0.2
    assert out == pytest.approx(0.2 * err + 1.0 * err * 0.01 - 0.01 * 0.2 / 0.01 + 0.1 * 0.5)
    # a large angle error: the rate setpoint limit, the integrator limit, the output limit
    for _ in range(200):
        out = ax.update(3.0, None, 0.0, 0.2)
    assert ax.i == pytest.approx(0.05) and out == pytest.approx(0.2 * 0.8 + 0.05 + 0.1 * 1.0)


def test_own_adrc_is_the_papers_axis() -> None:
    c = own_adrc_controller("pitch")
    assert c.adrc == (12.0, 22.2) and c.output_unit == "N"
    mine, ref = c.make(0.001), AdrcAxis(12.0, 22.2, 0.001)
    mine.reset(0.0)
    ref.reset(0.0)
    for k in range(50):
        u = mine.update(math.radians(10.0), None, 0.001 * k, 0.0)
        assert u == ref.update(math.radians(10.0), 0.001 * k)
