"""The in-process loop end to end with the real JSBSim model."""

import dataclasses
import json
import math

import numpy as np
import pytest

from sitl_bridge.builders import make_controller
from sitl_bridge.cli import main
from sitl_bridge.config import load_scenario
from sitl_bridge.core.profiles import TorqueWindow
from sitl_bridge.loop import run_inprocess
from sitl_bridge.output import read_trace_csv, write_run
from sitl_bridge.paths import scenarios_dir
from sitl_bridge.results import TRACE_COLUMNS

SHIPPED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_runs_without_diverging(name):
    sc = load_scenario(name)
    for ctrl in ("adrc", "pid"):
        r = run_inprocess(sc, make_controller(sc, ctrl))
        assert not r.diverged, (ctrl, r.reason)
        assert len(r.trace["t_s"]) == sc.n_control_steps
        if sc.realism.active:
            # the paper's gains do not fly the realistic vehicle level (README, Realism: they
            # oscillate at the motor limits and the asymmetric rotor lag makes it climb);
            # tests/test_realism.py holds what it does
            continue
        # attitude scenarios fly level at altitude: height held within 0.5 m
        assert np.max(np.abs(r.trace["alt_m"] - sc.sim.initial_altitude_m)) < 0.5
        for i in sc.commanded_axes:
            a = ("roll", "pitch", "yaw")[i]
            err = r.trace[f"{a}_cmd_rad"][-200:] - r.trace[f"{a}_rad"][-200:]
            if name != "paper-sweep":
                assert np.max(np.abs(err)) < math.radians(0.5), (name, ctrl, a)


def test_paper_step_tracks_like_the_paper():
    r = run_inprocess(load_scenario("paper-step"))
    pm = r.paper_metrics()["pitch"]
    # Paper Table 2, fixed ADRC b = 12: ITAE 9.45, ITSE 0.194, IAE 18.9 (convention: NOTES).
    assert 7.0 < pm.itae < 12.0 and 0.15 < pm.itse < 0.4 and 15.0 < pm.iae < 28.0
    t, pitch = r.trace["t_s"], np.degrees(r.trace["pitch_rad"])
    assert np.max(pitch[t < 2.0]) < 11.0  # overshoot under 10 %
    assert abs(pitch[np.searchsorted(t, 1.9)] - 10.0) < 0.05
    assert r.summary()["paper_metrics"]["reward"] > 20000


def test_same_seed_same_trace_and_wind_blows_it_downwind():
    sc = load_scenario("paper-step")
    a = run_inprocess(sc).trace
    b = run_inprocess(sc).trace
    for c in TRACE_COLUMNS:
        np.testing.assert_array_equal(a[c], b[c])
    assert a["north_m"][-1] < -10.0  # 10 deg nose-up for 5 s: about g tan(10 deg) backwards
    windy = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, speed_m_s=5.0, from_rad=0.0))
    w = run_inprocess(windy).trace
    assert w["north_m"][-1] < a["north_m"][-1] - 0.5  # a north wind blows it south


def test_divergence_stops_early_and_still_writes_files(tmp_path):
    sc = load_scenario("paper-step")
    # 5 N m of pitch torque for 0.5 s: more than the rotors can answer (0.24 m x 2 x 7.85 N)
    bad = dataclasses.replace(sc, disturbances=(TorqueWindow(1.0, 1.5, "step", (0.0, 5.0, 0.0)),))
    r = run_inprocess(bad)
    assert r.diverged and "beyond 60 deg" in r.reason
    assert len(r.trace["t_s"]) < sc.n_control_steps
    s = write_run(r, tmp_path)
    assert s["diverged"] is True
    assert (tmp_path / "trace.csv").is_file() and (tmp_path / "response.png").is_file()


def test_cli_run_writes_summary_trace_and_plot(tmp_path):
    out = tmp_path / "o"
    assert main(["run", "paper-gust", "--controller", "adrc", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "controller", "sim_time_s", "wall_time_s", "realtime_factor", "diverged", "metrics", "paper_metrics"):
        assert key in s
    assert s["scenario"] == "paper-gust" and s["controller"] == "adrc" and s["sim_time_s"] == pytest.approx(5.0)
    assert set(s["metrics"]) == {"pitch"} and s["metrics"]["pitch"]["itae"] > 0
    assert s["paper_metrics"]["pitch"]["iae"] == pytest.approx(1000 * s["metrics"]["pitch"]["iae"])
    tr = read_trace_csv(out / "trace.csv")
    assert len(tr["t_s"]) == 5000
    for col in ("t_s", "roll_rad", "pitch_cmd_rad", "motor4_rad_s", "b_pitch", "wc_pitch", "z3_pitch", "u_pitch"):
        assert col in tr
    # the gust (0.25 N m on pitch, 1.0-1.5 s) is seen by the observer: z3 jumps by about M / Jyy
    t = tr["t_s"]
    dz3 = tr["z3_pitch"][np.searchsorted(t, 1.4)] - tr["z3_pitch"][np.searchsorted(t, 0.9)]
    assert dz3 == pytest.approx(0.25 / 0.01724, rel=0.15)
    assert (out / "response.png").stat().st_size > 10_000


def test_scenario_tables_rows_are_bitwise_the_arrays():
    import struct

    from sitl_bridge.stages import ScenarioTables

    t = np.arange(9) * 1e-3
    cmds = np.zeros((9, 3))
    cmds[2:5, 1] = 0.1
    cmds[5, 0] = -0.0  # -0.0 after 0.0 is a new row, not the same one
    cmds[6:8, 2] = np.nan
    tq = np.zeros((9, 3))
    tq[3:6] = (0.0, 0.05, -0.0)
    for thrust in (None, np.linspace(0.0, 1.0, 9)):
        tab = ScenarioTables(t, cmds, tq, thrust)
        for k in range(9):
            sp, want = tab.setpoint(k), (*cmds[k].tolist(), None if thrust is None else float(thrust[k]))
            assert struct.pack("<3d", *sp[:3]) == struct.pack("<3d", *want[:3]) and sp.thrust == want[3]
            assert struct.pack("<3d", *tab.torque(k)) == struct.pack("<3d", *tq[k].tolist())
        assert len(tab.setpoints) == 9
    empty = ScenarioTables(t[:0], cmds[:0], tq[:0], None)
    assert empty.setpoints == () and empty.torques == ()
