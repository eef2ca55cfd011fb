"""Replay of recorded setpoints and log -> scenario conversion, on the shipped real logs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import ARDU_BIN, PX4_HANDHELD, PX4_S250, PX4_SITL, log_path

from sitl_bridge.cli import main
from sitl_bridge.config import load_scenario
from sitl_bridge.flights.export import choose_window, write_scenario
from sitl_bridge.flights.replay import replay


def test_to_scenario_holds_the_logged_setpoints(flight, tmp_path) -> None:
    fl = flight(PX4_SITL)
    window = choose_window(fl)
    path = write_scenario(fl, window, tmp_path / "px4.toml")
    sc = load_scenario(path)
    assert sc.duration_s == pytest.approx(window.end_s - window.start_s, abs=1e-6)
    prov = dict(sc.provenance)
    assert len(prov["sha256"]) == 64 and prov["format"] == "ulog" and prov["licence"] == "BSD-3"
    # the scenario's pitch command at the logged setpoint stamps equals the log's setpoint
    from sitl_bridge.stages import ScenarioTables

    tables = ScenarioTables.from_scenario(sc)
    sp = fl.setpoint_euler()
    inside = (sp.t_s > window.start_s + 0.01) & (sp.t_s < window.end_s - 0.01)
    k = np.floor((sp.t_s[inside] - window.start_s) * 1000.0 + 1e-6).astype(int) + 1
    np.testing.assert_allclose(tables.commands_rad[k, 1], sp.values[inside, 1], atol=1e-6)
    att = fl.attitude_euler()
    assert sc.sim.initial_attitude_rad[1] == pytest.approx(float(att.at(np.array([window.start_s]))[0, 1]), abs=1e-5)


def test_replay_of_the_px4_sitl_flight(flight, tmp_path) -> None:
    fl = flight(PX4_SITL)
    rep = replay(fl, choose_window(fl), ["adrc"], tmp_path)
    assert rep.recorded.kind == "attitude"
    run = rep.controllers[0]
    assert not run.diverged
    # a gentle take-off: our ADRC tracks the logged setpoints to within a degree, and its
    # attitude follows the logged one (both track the same setpoints)
    for axis in ("roll", "pitch"):
        assert run.axes[axis].sim_rms_deg < 1.0
        assert run.axes[axis].vs_log_rms_deg < 1.0
    assert rep.log_attitude_rate_hz == pytest.approx(20.0, rel=0.05)


@pytest.mark.slow
def test_replay_cli_on_the_arducopter_loiter_segment(tmp_path, capsys) -> None:
    path = log_path(ARDU_BIN)
    out = tmp_path / "rep"
    assert main(["replay", str(path), "--segment", "0", "--from", "80", "--to", "100"]) == 2  # exclusive options
    assert main(["replay", str(path), "--from", "80", "--to", "100", "--controller", "adrc", "--controller", "pid",
                 "--out", str(out)]) == 0  # fmt: skip
    data = json.loads((out / "results.json").read_text())
    assert set(data["controllers"]) == {"adrc", "pid"}
    assert data["rates_hz"]["log_attitude"] == pytest.approx(9.9, abs=0.2)
    rec = data["recorded_tracking"]
    assert all(math.isfinite(rec[a]["rms_deg"]) for a in ("roll", "pitch", "yaw"))
    for c in data["controllers"].values():
        assert c["axes"]["pitch"]["vs_log_corr"] > 0.9  # LOITER: the simulation follows the real vehicle
    assert (out / "replay-pitch.png").stat().st_size > 1000
    assert "Recorded vehicle" in (out / "report.md").read_text()


def test_rate_segment_gets_rate_comparisons_only(flight, tmp_path) -> None:
    fl = flight(PX4_S250)
    rep = replay(fl, choose_window(fl), ["adrc"], tmp_path)
    assert rep.recorded.kind == "rate" and rep.controllers == []
    assert any("rate" in n for n in rep.notes)


def test_replay_refuses_a_log_that_never_flew(tmp_path, capsys) -> None:
    path = log_path(PX4_HANDHELD)
    assert main(["replay", str(path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "never flew" in err and len(err.splitlines()) == 1


@pytest.mark.slow
def test_replay_inprocess_equals_mavlink(flight, tmp_path) -> None:
    fl = flight(PX4_SITL)
    window = choose_window(fl)
    short = type(window)(window.start_s, window.start_s + 1.0, window.segment)
    a = replay(fl, short, ["adrc"], tmp_path / "a").controllers[0]
    b = replay(fl, short, ["adrc"], tmp_path / "b", transport="mavlink").controllers[0]
    for axis in ("roll", "pitch", "yaw"):
        assert a.axes[axis] == b.axes[axis]
