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
