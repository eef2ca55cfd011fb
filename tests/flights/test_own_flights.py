"""Our own SITL flights as recorded flights, where the truth is known.

``up --pilot`` of paper-step with the attitude and servo streams at 250 Hz
(``--param SR_ATT_HZ=250 --param SR_SERVO_HZ=250``) writes a ``flight.tlog``; read back as a
recorded flight it must (1) be recognised as our own quad (STATUSTEXT frame notice), in the
air by its land detector (EXTENDED_SYS_STATE), (2) replay with the same controller to the
logged attitude within 0.1 deg RMS at the log's rate, and (3) identify pitch b within 5 % of
the plant's l / Jyy = 13.92.
"""

from __future__ import annotations

import pytest

from sitl_bridge.config import load_scenario
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.flights import load_flight
from sitl_bridge.flights.export import Window
from sitl_bridge.flights.identify import identify_flight
from sitl_bridge.flights.replay import replay
from sitl_bridge.flights.segments import in_air_windows
from sitl_bridge.flights.tlog import FRAME_TEXT_PREFIX
from sitl_bridge.transport import autopilot
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.sitl import up

STREAMS = (("SR_ATT_HZ", 250.0), ("SR_SERVO_HZ", 250.0))


@pytest.fixture(scope="module")
def own_tlog_default_rates(tmp_path_factory):
    """``up --pilot`` of paper-step at the default stream rates (ATTITUDE 50 Hz, SERVO 10 Hz)."""
    out = tmp_path_factory.mktemp("own-default") / "up"
    res = up(load_scenario("paper-step"), out, gcs_url="", pilot=True, sim_url=f"udpin:127.0.0.1:{free_udp_port()}",
             controller_name="adrc")  # fmt: skip
    assert res is not None and not res.diverged
    return out / "flight.tlog"


@pytest.fixture(scope="module")
def own_tlog(tmp_path_factory):
    out = tmp_path_factory.mktemp("own") / "up"
    res = up(load_scenario("paper-step"), out, gcs_url="", pilot=True, sim_url=f"udpin:127.0.0.1:{free_udp_port()}",
             controller_name="adrc", params=STREAMS)  # fmt: skip
    assert res is not None and not res.diverged
    return out / "flight.tlog"


def test_frame_notice_is_the_one_the_reader_looks_for() -> None:
    assert autopilot.FRAME_TEXT_PREFIX == FRAME_TEXT_PREFIX
    assert autopilot.frame_text(NOMINAL).startswith(FRAME_TEXT_PREFIX)
    assert len(autopilot.frame_text(NOMINAL)) <= 50  # STATUSTEXT.text


@pytest.mark.slow
def test_own_tlog_is_our_quad_in_the_air(own_tlog) -> None:
    flight = load_flight(own_tlog)
    assert flight.frame is not None and flight.frame.own_mixer
    windows, method = in_air_windows(flight)
    assert "EXTENDED_SYS_STATE" in method
    assert windows and windows[0][1] - windows[0][0] > 4.5
    assert flight.attitude_euler().rate_hz == pytest.approx(250.0, rel=0.02)


@pytest.mark.slow
def test_replay_of_our_own_flight_gives_back_the_logged_attitude(own_tlog, tmp_path) -> None:
    flight = load_flight(own_tlog)
    rep = replay(flight, Window(0.0, flight.duration_s), ["adrc"], tmp_path)
    run = rep.controllers[0]
    assert rep.log_attitude_rate_hz == pytest.approx(250.0, rel=0.02)
    for axis in ("roll", "pitch", "yaw"):
        assert run.axes[axis].vs_log_rms_deg < 0.1, (axis, run.axes[axis])
    assert run.axes["pitch"].vs_log_corr > 0.999


@pytest.mark.slow
def test_identify_recovers_pitch_b_from_our_own_tlog(own_tlog) -> None:
    ident = identify_flight(load_flight(own_tlog), ("pitch",))
    pitch = ident.axes["pitch"]
    assert pitch.identifiable, pitch.reason
    assert pitch.b == pytest.approx(NOMINAL.b_pitch, rel=0.05)
    assert pitch.r2 > 0.9


def test_identify_at_the_default_stream_rates_within_10_percent(own_tlog_default_rates) -> None:
    """Issue 19 check: ATTITUDE at 50 Hz and SERVO_OUTPUT_RAW at 10 Hz. The open-loop multi-step
    fit cannot rebuild a 0.3 s step response from 10 Hz snapshots and is refused; the closed
    loop with the vehicle's own controller (our ADRC) gives b within 10 %."""
    flight = load_flight(own_tlog_default_rates)
    assert flight.get("motors").rate_hz == pytest.approx(10.0, rel=0.05)
    assert flight.get("rates").rate_hz == pytest.approx(50.0, rel=0.05)
    open_loop = identify_flight(flight, ("pitch",), closed_loop=False).axes["pitch"]
    assert open_loop.method == "multistep" and not open_loop.identifiable
    ident = identify_flight(flight, ("roll", "pitch"))
    pitch = ident.axes["pitch"]
    assert pitch.identifiable, pitch.reason
    assert pitch.method == "closed-loop" and "ADRC" in pitch.source
    assert pitch.b == pytest.approx(NOMINAL.b_pitch, rel=0.10)
    lo, hi = pitch.b_ci95
    assert lo < pitch.b < hi and lo < NOMINAL.b_pitch * 1.1 and hi > NOMINAL.b_pitch * 0.9
    assert pitch.tau_s == pytest.approx(NOMINAL.rotor_time_constant_s, abs=0.008)
    # paper-step does not move roll: refused, with why
    assert not ident.axes["roll"].identifiable and "excitation too small on roll" in ident.axes["roll"].reason


def test_identify_writes_a_validated_twin_that_replay_flies_and_names(own_tlog_default_rates, tmp_path) -> None:
    import json

    from sitl_bridge.flights.commands import identify_log, twin_path
    from sitl_bridge.flights.replay import format_report

    out = tmp_path / "identify.json"
    identify_log(str(own_tlog_default_rates), ("pitch",), out)
    twin = json.loads(twin_path(out).read_text())
    p = twin["axes"]["pitch"]
    assert p["method"] == "closed-loop" and twin["in_our_units"]
    val = p["validation"]
    assert set(val["prediction_rms_rad_s"]) == {"0.1", "0.5", "1"}
    assert not val["held_out"] and "in-sample" in val["note"]  # a 5 s flight: nothing to hold out
    assert val["closed_loop"]["rate_corr"] > 0.95 and not val["closed_loop"]["noise_level"]
    toml = (tmp_path / "identify.toml").read_text()
    assert "[sim]" in toml and "rotor_time_constant_s" in toml and "inertia_scale" in toml
    flight = load_flight(own_tlog_default_rates)
    window = Window(0.0, flight.duration_s)
    on_twin = replay(flight, window, ["adrc"], tmp_path / "twin", overrides=(str(tmp_path / "identify.toml"),))
    assert on_twin.airframe.startswith("the twin of") and "rate corr" in on_twin.airframe
    assert "Simulated airframe: the twin of" in format_report(on_twin)
    paper = replay(flight, window, ["adrc"], tmp_path / "paper")
    assert paper.airframe.startswith("the paper's 1.4 kg quadrotor") and "not the logged vehicle" in paper.airframe
    # --twin: the JSBSim flight flies the twin (inertia from b, identified mass and lag), and the
    # vehicle's own controller (our ADRC, b 12) on the twin's axis model gives the log back
    rep = replay(flight, window, ["adrc"], tmp_path / "on-twin", twin=str(twin_path(out)))
    assert rep.airframe.startswith("the twin of") and rep.controllers[0].result is not None
    logged, own, ours = (r for r in rep.on_twin if r.axis == "pitch")
    assert (logged.flown, own.flown, ours.flown) == ("logged vehicle", "sitl-bridge controller on the twin",
                                                     "our ADRC on the twin")  # fmt: skip
    assert own.vs_log_angle_rms_deg < 0.3 and own.rate_corr > 0.95  # of a 10 deg step
    assert own.tracking_rms == pytest.approx(logged.tracking_rms, rel=0.05)
    assert "## On the twin" in format_report(rep) and rep.controllers[0].axes["pitch"].vs_log_rms_deg < 0.3


def test_replay_twin_auto_identifies_the_log_and_flies_its_twin(own_tlog_default_rates, tmp_path, capsys) -> None:
    from sitl_bridge.cli import main

    out = tmp_path / "auto"
    assert main(["replay", str(own_tlog_default_rates), "--controller", "adrc", "--twin", "auto", "--out", str(out)]) == 0
    text = (out / "report.md").read_text()
    assert "Simulated airframe: the twin of `flight.tlog`" in text and "## On the twin" in text
    assert (out / "identify.twin.json").is_file()


def test_replay_twin_auto_on_a_log_without_a_twin_says_why(tmp_path) -> None:
    import argparse

    from conftest import ARDU_TLOG, log_path

    from sitl_bridge.cli.flights import _twin_for_replay

    args = argparse.Namespace(log=str(log_path(ARDU_TLOG)), flight=1, twin="auto")
    twin, why = _twin_for_replay(args, tmp_path)
    assert twin is None and "not identifiable" in why and "did not fly" in why


#: 20 s of pitch steps: long enough (0.3 x 20 s >= 5 s) for the twin to be validated on a held-out end.
LONG_STEPS = """name = "long-steps"
description = "pitch steps for 20 s"
duration_s = 20.0
seed = 0

[sim]
physics_rate_hz = 1000
control_rate_hz = 1000
initial_altitude_m = 10.0

[[command]]
axis = "pitch"
kind = "steps"
steps = [[0.0, 10.0], [2.0, -6.0], [4.0, 8.0], [6.0, -10.0], [8.0, 4.0], [10.0, -8.0], [12.0, 10.0], [14.0, -4.0],
         [16.0, 6.0], [18.0, -8.0]]

[controller]
name = "adrc"
wc = 22.2
b = 12.0
"""


@pytest.mark.slow
def test_the_twin_is_validated_on_the_part_of_the_flight_it_was_not_fitted_on(tmp_path) -> None:
    """``up --pilot`` for 20 s at the default stream rates: identify fits pitch on the first 70 %
    of the flight and validates on the rest (identify.json, twin.json and the line replay prints
    say so), with prediction errors at 0.1/0.5/1 s beside the no-change baseline and the
    vehicle's own controller flown on the twin over the held-out part."""
    import json

    from sitl_bridge.flights.commands import identify_log, twin_path
    from sitl_bridge.twin import load_twin

    (tmp_path / "long.toml").write_text(LONG_STEPS)
    out = tmp_path / "up"
    res = up(load_scenario(str(tmp_path / "long.toml")), out, gcs_url="", pilot=True,
             sim_url=f"udpin:127.0.0.1:{free_udp_port()}", controller_name="adrc")  # fmt: skip
    assert res is not None and not res.diverged
    ident_path = tmp_path / "identify.json"
    ident = identify_log(str(out / "flight.tlog"), ("pitch",), ident_path)
    twin = json.loads(twin_path(ident_path).read_text())
    val = twin["axes"]["pitch"]["validation"]
    assert val["held_out"] and val["note"] == ""
    start, end = val["window_s"]
    assert 5.0 <= end - start <= 7.0 and end > 19.0  # the last 30 % of about 20 s in the air
    fit_to = float(ident["pitch"]["source"].split(" ")[1].split("-")[1].rstrip(","))  # "PATH 0.0-14.0 s, ..."
    assert fit_to == pytest.approx(start, abs=0.05)  # the fit stops where the validation starts
    assert json.loads(ident_path.read_text())["pitch"]["validation"] == val  # in identify.json too
    assert ident["pitch"]["b"] == pytest.approx(NOMINAL.b_pitch, rel=0.10)
    pred, still = val["prediction_rms_rad_s"], val["no_change_rms_rad_s"]
    assert set(pred) == set(still) == {"0.1", "0.5", "1"}
    assert all(0.0 < v < 5.0 for v in (*pred.values(), *still.values()))
    assert min(val["prediction_starts"].values()) > 100  # one start per 50 Hz sample of the held-out 6 s
    clp = val["closed_loop"]
    assert clp["rate_corr"] > 0.9 and clp["rate_rms_diff_rad_s"] < 0.5 * val["logged_rate_std_rad_s"]
    assert not clp["noise_level"]
    assert f"on {start:.1f}-{end:.1f} s (held out)" in load_twin(twin_path(ident_path)).validation
