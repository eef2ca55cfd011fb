"""Each shipped real log imports, and is recognised for what it is."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ALL_LOGS, ARDU_BIN, ARDU_TLOG, PX4_HANDHELD, PX4_S250, PX4_SITL, log_path

from sitl_bridge.flights import detect_format, find_segments, in_air_windows
from sitl_bridge.flights.commands import log_info


@pytest.mark.parametrize("name", ALL_LOGS)
def test_every_series_is_si_and_sorted(flight, name) -> None:
    f = flight(name)
    assert f.vehicle_type == "multicopter", f.vehicle_evidence
    for s in f.channels():
        assert s.t_s.dtype == np.float64
        assert np.all(np.diff(s.t_s) >= 0), s.name
        assert s.source, s.name
        assert s.t_s.min() > -5.0 and s.t_s.max() <= f.duration_s + 5.0, s.name
        if s.name in ("attitude_euler", "attitude_sp_euler"):
            assert np.all(np.abs(s.values) <= math.pi + 1e-9), s.name
        if s.name == "attitude_q":
            assert np.allclose(np.linalg.norm(s.values, axis=1), 1.0, atol=1e-3)
        if s.name == "motors":
            assert np.nanmin(s.values) >= 0.0 and np.nanmax(s.values) <= 1.0


def test_arducopter_flies_loiter_then_acro(flight) -> None:
    f = flight(ARDU_BIN)
    assert (f.format, f.firmware) == ("dataflash", "ArduCopter")
    assert f.firmware_version.startswith("V3.3")
    assert "RC3_MIN/MAX" in f.get("motors").source and "Ch1" in f.get("motors").source
    assert "centideg/s" in f.get("rates").source
    # RATE in centideg/s converted: it agrees with the IMU gyro (rad/s)
    r, g = f.get("rates"), f.get("gyro")
    m = r.t_s > 206.0
    assert np.corrcoef(r.values[m, 0], g.at(r.t_s[m])[:, 0])[0, 1] > 0.98
    ratio = np.percentile(np.abs(r.values[m]), 99) / np.percentile(np.abs(g.at(r.t_s[m])), 99)
    assert 0.8 < ratio < 1.25
    segs = find_segments(f)
    assert [(s.mode, s.control) for s in segs] == [("LOITER", "attitude"), ("ACRO", "rate")]
    assert segs[0].start_s == pytest.approx(71.4, abs=0.5)  # EV 28 not landed
    assert segs[1].start_s == pytest.approx(205.75, abs=0.5)
    assert sum(s.duration_s for s in segs) == pytest.approx(171, abs=3)
    assert f.get("attitude_euler").rate_hz == pytest.approx(9.9, abs=0.2)
    assert f.get("motors").rate_hz == pytest.approx(50, abs=2)


def test_px4_sitl_is_a_simulated_flight_with_geometry(flight) -> None:
    f = flight(PX4_SITL)
    assert (f.format, f.firmware) == ("ulog", "PX4")
    assert f.firmware_version.startswith("v1.15")
    assert "PX4_SITL" in f.vehicle_evidence
    assert f.frame is not None and "CA_ROTOR" in f.frame.source and f.frame.n_motors == 4
    assert f.get("thrust_sp").source.startswith("-vehicle_attitude_setpoint.thrust_body[2]")
    assert f.get("motors").source.startswith("actuator_motors")
    windows, method = in_air_windows(f)
    assert "land detector" in method
    assert len(windows) == 1 and windows[0][1] - windows[0][0] == pytest.approx(11.4, abs=0.1)
    segs = find_segments(f)
    assert [s.mode for s in segs] == ["AUTO_TAKEOFF", "AUTO_RTL"]
    assert all(s.control == "attitude" for s in segs)


def test_px4_s250_has_no_attitude_and_is_a_rate_case(flight) -> None:
    f = flight(PX4_S250)
    assert not f.has("attitude_q")
    assert "no vehicle_attitude topic" in f.why_missing("attitude_q")
    assert "motors" in dict(f.missing)
    assert "old enum" in f.get("armed").source
    segs = find_segments(f)
    assert len(segs) == 1 and segs[0].control == "rate"
    assert segs[0].duration_s == pytest.approx(39.5, abs=1.0)
    assert f.get("gyro").rate_hz == pytest.approx(205, abs=5)
    text = log_info(str(log_path(PX4_S250)))
    assert "no vehicle_attitude topic: attitude replay unavailable" in text


def test_px4_handheld_is_not_flying(flight) -> None:
    f = flight(PX4_HANDHELD)
    assert f.has("attitude_q")
    roll = np.degrees(f.attitude_euler().values[:, 0])
    assert np.ptp(roll) > 20  # it moved, by hand
    windows, method = in_air_windows(f)
    assert windows == [] and method.startswith("not flying")
    assert find_segments(f) == []
    assert "not flying" in log_info(str(log_path(PX4_HANDHELD)))


def test_ground_tlog_filters_the_gcs_and_sat_on_the_ground(flight) -> None:
    f = flight(ARDU_TLOG)
    assert f.format == "tlog" and f.firmware == "ArduCopter"
    assert "sysid 1" in f.vehicle_evidence and "type=2" in f.vehicle_evidence
    assert "sysid 1" in f.get("armed").source
    assert not f.get("armed").values.any()
    assert set(f.get("mode").values) == {"DRIFT"}
    assert f.parameters["RC3_MIN"] == 968.0
    assert find_segments(f) == []
    assert in_air_windows(f)[1].startswith("not flying")


@pytest.mark.parametrize(("name", "fmt"), [(ARDU_BIN, "dataflash"), (ARDU_TLOG, "tlog"), (PX4_SITL, "ulog")])
def test_format_from_content_not_name(tmp_path, name, fmt) -> None:
    p = tmp_path / "renamed.dat"
    p.write_bytes(log_path(name).read_bytes())
    assert detect_format(p) == fmt


def test_log_info_summary(flight) -> None:
    text = log_info(str(log_path(ARDU_BIN)))
    for part in (
        "ArduPilot DataFlash",
        "ArduCopter V3.3",
        "multicopter",
        "LOITER",
        "ACRO",
        "attitude_euler",
        "9.9 Hz",
        "missing",
    ):
        assert part in text, part
