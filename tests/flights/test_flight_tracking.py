"""Recorded tracking figures of the shipped logs (setpoint held onto attitude stamps, wrapped)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ARDU_BIN, PX4_S250, PX4_SITL

from sitl_bridge.core.frames import wrap_pi_array
from sitl_bridge.flights import FlightLog, find_segments, in_air_windows
from sitl_bridge.flights.model import make_series
from sitl_bridge.flights.tracking import recorded_tracking


def test_arducopter_loiter_tracking_is_pinned(flight) -> None:
    f = flight(ARDU_BIN)
    seg = find_segments(f)[0]
    assert seg.mode == "LOITER"
    r = recorded_tracking(f, seg)
    rms = [r.axes[a].rms for a in ("roll", "pitch", "yaw")]
    # measured by hand (NOTES): 1.73 / 3.36 / 0.38 deg at 9.8 Hz; the window here starts at
    # the land detector's "not landed" (71.4 s), the hand figure at the LOITER mode change
    assert rms == pytest.approx([1.73, 3.36, 0.38], rel=0.03)
    assert rms == pytest.approx([1.722, 3.427, 0.376], abs=0.005)
    assert r.rate_hz == pytest.approx(9.8, abs=0.2)
    assert r.kind == "attitude" and r.n_samples > 1300
    assert r.quat_error_rms_deg >= max(rms)


def test_arducopter_acro_segment_compares_rates(flight) -> None:
    f = flight(ARDU_BIN)
    seg = find_segments(f)[1]
    r = recorded_tracking(f, seg)
    assert r.kind == "rate" and math.isnan(r.quat_error_rms_deg)
    assert "RATE" in r.sources["setpoint"]


def test_px4_sitl_flight_tracking_is_pinned(flight) -> None:
    f = flight(PX4_SITL)
    (window,) = in_air_windows(f)[0]
    r = recorded_tracking(f, window=window)
    rms = [r.axes[a].rms for a in ("roll", "pitch", "yaw")]
    assert rms == pytest.approx([0.09, 0.15, 0.03], abs=0.01)
    assert r.rate_hz == pytest.approx(20.0, abs=0.2)
    assert r.to_dict()["pitch"]["rms_deg"] == pytest.approx(rms[1])


def test_rate_case_tracks_rates(flight) -> None:
    f = flight(PX4_S250)
    (seg,) = find_segments(f)
    r = recorded_tracking(f, seg)
    assert r.kind == "rate" and r.rate_hz > 190


def _synthetic(yaw_deg: list[float], t: list[float]) -> FlightLog:
    e = np.radians(np.column_stack([np.zeros(len(t)), np.zeros(len(t)), yaw_deg]))
    s = make_series("attitude_sp_euler", np.array(t), wrap_pi_array(e), "rad", "test")
    th = make_series("thrust_sp", np.array(t), np.full(len(t), 0.5), "1", "test")
    return FlightLog("mem", "test", "none", "", "multicopter", "test", None, {}, {s.name: s, th.name: th}, (), t[-1])


def test_setpoints_on_grid_hold_previous_value_across_yaw_wrap() -> None:
    f = _synthetic([170.0, 179.0, -179.0, -170.0], [0.0, 1.0, 2.0, 3.0])
    g = f.setpoints_on_grid(0.0, 4.0, 10.0)
    yaw = np.degrees(g.euler_rad[:, 2])
    assert g.t_s.size == 40 and g.rate_hz == 10.0
    # held values only: nothing between 179 and -179 passes through 0
    assert set(np.round(yaw, 6)) == {170.0, 179.0, -179.0, -170.0}
    assert np.all(yaw[(g.t_s >= 1.0) & (g.t_s < 2.0)] == pytest.approx(179.0))
    assert np.all(g.thrust == 0.5) and g.rates_rad_s is None
    assert g.sources["euler"] == "test"


def test_attitude_euler_is_wrapped(flight) -> None:
    f = flight(ARDU_BIN)
    e = f.attitude_euler().values
    assert e[:, 2].min() < -1.0 and e[:, 2].max() <= math.pi  # ATT yaw 0..360 wrapped
