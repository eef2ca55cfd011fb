"""Betaflight blackbox import (issue 19 item 1) on the two shipped real logs: several flights
per file, headers (looptime, PID gains, motor protocol and range), SI series in FRD, segments,
``log info``, replay (rate tracking) and identify."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import BF_AR8, BF_GECKO, PX4_SITL, log_path

from sitl_bridge.cli import main
from sitl_bridge.flights import FlightLogError, detect_format, find_segments, load_flight
from sitl_bridge.flights.blackbox import blackbox_log_count
from sitl_bridge.flights.commands import log_info
from sitl_bridge.flights.export import choose_window
from sitl_bridge.flights.identify import identify_flight
from sitl_bridge.flights.loader import flight_count
from sitl_bridge.flights.replay import replay


@pytest.fixture(scope="module")
def two_flights(tmp_path_factory):
    """One file holding both shipped flights, as a flight controller appends them."""
    p = tmp_path_factory.mktemp("bb") / "two.bbl"
    p.write_bytes(log_path(BF_AR8).read_bytes() + log_path(BF_GECKO).read_bytes())
    return p


@pytest.mark.parametrize(
    ("name", "version", "rate", "roll_pid"),
    [(BF_GECKO, "4.2.8", 500.0, (35, 75, 35)), (BF_AR8, "4.2.0", 1000.0, (77, 119, 83))],
)
def test_headers_and_rates(flight, name, version, rate, roll_pid) -> None:
    f = flight(name)
    assert (f.format, f.firmware, f.vehicle_type) == ("blackbox", "Betaflight", "multicopter")
    assert f.firmware_version.startswith(version)
    p = f.parameters
    assert p["looptime"] == 125.0 and p["motor_pwm_protocol"] == 7.0  # 8 kHz gyro, DShot600
    assert tuple(p[f"rollPID[{i}]"] for i in range(3)) == roll_pid
    assert (p["motorOutput[0]"], p["motorOutput[1]"]) == (158.0, 2047.0)
    for s in ("gyro", "rates_sp", "motors", "thrust_sp", "battery_v", "pid_p"):
        assert f.has(s), s
    assert f.get("gyro").rate_hz == pytest.approx(rate, rel=0.01)
    assert "DShot600" in f.get("motors").source and "158..2047" in f.get("motors").source
    m = f.get("motors").values
    assert m.min() >= 0.0 and m.max() <= 1.0
    v = f.get("battery_v").values
    assert 10.0 < np.median(v) < 26.0  # a 4S-6S pack, V
    assert not f.has("attitude_q") and "rate comparisons only" in f.why_missing("attitude_q")


def test_gyro_is_si_and_frd_and_tracks_the_setpoint(flight) -> None:
    f = flight(BF_GECKO)
    g, sp = f.get("gyro"), f.get("rates_sp")
    # the README: roll up to 732 deg/s in this acro flight
    assert np.degrees(np.max(np.abs(g.values[:, 0]))) == pytest.approx(732, abs=15)
    for i in range(3):  # setpoint and gyro in the same (FRD) convention
        assert np.corrcoef(g.values[:, i], sp.values[:, i])[0, 1] > 0.85, i


def test_several_flights_in_one_file(two_flights, flight) -> None:
    assert detect_format(two_flights) == "blackbox"
    assert blackbox_log_count(two_flights) == 2 and flight_count(two_flights) == 2
    a, b = load_flight(two_flights, 1), load_flight(two_flights, 2)
    assert a.firmware_version.startswith("4.2.0") and b.firmware_version.startswith("4.2.8")
    alone = flight(BF_GECKO)
    assert len(b.get("gyro")) == len(alone.get("gyro"))
    np.testing.assert_array_equal(b.get("gyro").values, alone.get("gyro").values)
    assert b.parameters["rollPID[0]"] == 35.0 and a.parameters["rollPID[0]"] == 77.0
    with pytest.raises(FlightLogError, match="no flight 3 .the file holds 2"):
        load_flight(two_flights, 3)
    with pytest.raises(FlightLogError, match="holds one flight"):
        load_flight(log_path(PX4_SITL), 2)
    text = log_info(str(two_flights))
    assert text.startswith("flights   2 in the file")
    assert "## flight 2 of 2" in text and "rollPID = 35/75/35" in text and "DShot600" in text


def test_segments_are_rate_controlled_acro(flight) -> None:
    f = flight(BF_AR8)
    segs = find_segments(f)
    assert segs and all(s.control == "rate" and s.mode == "ACRO" for s in segs)
    assert sum(s.duration_s for s in segs) > 15.0  # 17 s log, flown throughout


def test_replay_compares_the_rate_setpoints(flight, tmp_path) -> None:
    f = flight(BF_AR8)
    rep = replay(f, choose_window(f), ["adrc"], tmp_path)
    assert rep.recorded.kind == "rate" and rep.controllers == []
    assert rep.recorded.native_rate_hz == pytest.approx(1000.0, rel=0.01)
    for a in ("roll", "pitch", "yaw"):
        assert math.isfinite(rep.recorded.axes[a].rms) and rep.recorded.axes[a].rms < 20.0  # deg/s
    assert any("rate" in n for n in rep.notes)


def test_identify_gives_reasons_not_tracebacks(flight) -> None:
    r = identify_flight(flight(BF_AR8))
    for a in ("roll", "pitch", "yaw"):
        ax = r.axes[a]
        assert ax.rate_hz == pytest.approx(1000.0, rel=0.01)
        assert ax.identifiable or ax.reason.startswith("not identifiable")


def test_cli_log_info_and_refusals(two_flights, tmp_path, capsys) -> None:
    assert main(["log", "info", str(log_path(BF_AR8))]) == 0
    out = capsys.readouterr().out
    assert "Betaflight" in out and "looptime = 125 us (8000 Hz gyro loop)" in out and "pitchPID = 84/126/90" in out
    trunc = tmp_path / "header-only.bfl"
    trunc.write_bytes(log_path(BF_AR8).read_bytes()[:3000])
    assert main(["log", "info", str(trunc)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no decodable frame" in err and len(err.splitlines()) == 1
    assert main(["replay", str(two_flights), "--flight", "3", "--out", str(tmp_path / "r")]) == 2
    assert "no flight 3" in capsys.readouterr().err


@pytest.mark.parametrize("name", [BF_GECKO, BF_AR8])
def test_prop_direction_is_read_from_the_yaw_pid_sum(flight, name) -> None:
    """Betaflight 4.2 writes no yaw_motors_reversed header; the logged yaw PID sum against the
    motors' yaw mix says both shipped quads fly props out (the angular acceleration agrees:
    with props in, the yaw fit came out with the wrong sign)."""
    f = flight(name)
    assert "props out read from the log" in f.frame.source
    assert f.frame.yaw_moment == (0.05, -0.05, -0.05, 0.05)  # 1 and 4 counter-clockwise
    assert not f.why_missing("prop direction")
    r = float(f.frame.source.split("correlation ")[1].rstrip(")"))
    assert r < -0.95


def test_infer_yaw_reversed_on_a_synthetic_mixer() -> None:
    from sitl_bridge.flights.blackbox import BF_YAW_MIX_PROPS_IN, infer_yaw_reversed

    rng = np.random.default_rng(3)
    yaw = rng.normal(0.0, 100.0, 2000)
    base = 1000.0 + rng.normal(0.0, 20.0, (2000, 1))
    props_in = base + 0.5 * yaw[:, None] * BF_YAW_MIX_PROPS_IN
    assert infer_yaw_reversed(props_in, yaw)[0] is False
    assert infer_yaw_reversed(base - 0.5 * yaw[:, None] * BF_YAW_MIX_PROPS_IN, yaw)[0] is True
    # no relation between the sum and the motors: undecided, the caller assumes props in and says so
    assert infer_yaw_reversed(base + rng.normal(0.0, 5.0, (2000, 4)), yaw)[0] is None
