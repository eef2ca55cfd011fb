"""Fixes in the log path (issue 19 item 5): in-air without land detector, ArduPilot attitude
targets in NAV_CONTROLLER_OUTPUT, lag resolution and sign, noise-level flags, and segments
that start at lift-off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PX4_SITL
from synth_tlog import LAG_S, T_CLIMB, T_DISARM, T_LAND, write_ardu_auto_tlog

from sitl_bridge.flights import find_segments, in_air_windows, load_flight
from sitl_bridge.flights.commands import log_info
from sitl_bridge.flights.export import choose_window
from sitl_bridge.flights.replay import at_noise_level, format_report, replay
from sitl_bridge.flights.segments import liftoff_s


@pytest.fixture(scope="module")
def auto_tlog(tmp_path_factory):
    return write_ardu_auto_tlog(tmp_path_factory.mktemp("tlog") / "ardu-auto.tlog")


def test_ardupilot_auto_tlog_flies_from_throttle_height_and_motors(auto_tlog) -> None:
    f = load_flight(auto_tlog)
    assert not f.has("landed") and not f.has("thrust_sp")
    windows, method = in_air_windows(f)
    assert len(windows) == 1, method
    a, b = windows[0]
    assert a == pytest.approx(T_CLIMB, abs=0.15) and b == pytest.approx(T_LAND, abs=0.15)
    assert b < T_DISARM  # armed on the ground at idle after landing is not flying
    for part in ("VFR_HUD.throttle", "GLOBAL_POSITION_INT.relative_alt", "mean motor output"):
        assert part in method
    segs = find_segments(f)
    assert [(s.mode, s.control) for s in segs] == [("AUTO", "attitude")]
    assert "never flew" not in log_info(str(auto_tlog))


def test_in_air_from_height_alone(auto_tlog) -> None:
    """Without throttle and motors, the height above the disarmed level still tells."""
    from dataclasses import replace

    f = load_flight(auto_tlog)
    only_alt = replace(f, series={k: v for k, v in f.series.items() if k not in ("throttle", "motors")})
    windows, method = in_air_windows(only_alt)
    assert method.startswith("armed and (height > 1 m") and len(windows) == 1
    # 1 m of a 20 m climb in 5 s: 0.25 s after the climb starts
    assert windows[0][0] == pytest.approx(T_CLIMB + 0.25, abs=0.15)


def test_ardupilot_attitude_target_from_nav_controller_output(auto_tlog) -> None:
    f = load_flight(auto_tlog)
    sp = f.setpoint_euler()
    assert sp is not None and sp.source.startswith("NAV_CONTROLLER_OUTPUT.nav_roll/nav_pitch")
    assert np.degrees(sp.values[:, 2]).round().tolist().count(90.0) == len(sp)  # nav_bearing, deg
    assert np.degrees(np.ptp(sp.values[:, 1])) == pytest.approx(16.0, abs=0.5)


def test_lag_has_its_resolution_and_sign_and_noise_is_flagged(auto_tlog, tmp_path) -> None:
    f = load_flight(auto_tlog)
    window = choose_window(f, from_s=30.0, to_s=50.0)
    rep = replay(f, window, ["adrc"], tmp_path)
    run = rep.controllers[0]
    for axis in ("roll", "pitch"):
        m = run.axes[axis]
        assert m.lag_resolution_s == pytest.approx(0.1, rel=0.01)  # 10 Hz log
        assert not m.noise_level and m.vs_log_corr > 0.9
        # the logged vehicle is LAG_S (0.4 s) behind its target, ours about 0.1 s: the
        # simulation is ahead of the log, a negative lag, a whole number of samples
        assert -LAG_S - m.lag_resolution_s <= m.lag_s <= -0.2
        assert m.lag_s / m.lag_resolution_s == pytest.approx(round(m.lag_s / m.lag_resolution_s), abs=1e-6)
    # yaw held at 90 deg: both signals are flat, the correlation means nothing
    assert run.axes["yaw"].noise_level
    text = format_report(rep)
    assert "resolution 100 ms" in text and "> 0: the simulation is behind" in text
    assert "(noise)" in text
    assert "0.150" not in text.split("## Simulated")[1]  # no millisecond lag at 10 Hz


def test_noise_level_rule() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(200) * 0.1
    assert at_noise_level(0.3 * rng.standard_normal(200))  # white noise of any size
    assert at_noise_level(np.full(200, 3.0) + 0.01 * np.sin(t))  # under the floor
    assert not at_noise_level(5.0 * np.sin(2 * math.pi * 0.2 * t) + 0.3 * rng.standard_normal(200))


def test_px4_auto_takeoff_segment_starts_at_liftoff(flight) -> None:
    f = flight(PX4_SITL)
    windows, _ = in_air_windows(f)
    assert windows[0][0] == pytest.approx(16.74, abs=0.05)  # the land detector's "in air"
    alt = f.get("altitude")
    assert alt is not None and alt.source.startswith("-vehicle_local_position.z")
    t_lift, how = liftoff_s(f, *windows[0])
    segs = find_segments(f)
    assert segs[0].mode == "AUTO_TAKEOFF" and segs[0].start_s == t_lift
    assert 18.7 < t_lift < 19.1 and "lift-off" in how  # the height starts rising at 18.9-19.0 s
    # still on the ground at the land detector's start, 0.1 m up 0.6 s after lift-off
    h0 = float(alt.at(np.array([windows[0][0]]))[0])
    assert abs(float(alt.at(np.array([t_lift]))[0]) - h0) < 0.03
    assert float(alt.at(np.array([t_lift + 0.6]))[0]) - h0 > 0.1
    assert segs[1].start_s == pytest.approx(22.14, abs=0.05)  # a mode change in the air: unchanged
