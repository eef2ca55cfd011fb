"""Scenarios holding recorded setpoint series (``kind = "series"``) and an initial attitude."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_bridge.builders import fdm_config, make_controller
from sitl_bridge.config import ScenarioError, load_scenario
from sitl_bridge.core.profiles import StepsCommand, hold
from sitl_bridge.loop import run_inprocess
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.stages import ScenarioTables

STEPS_TOML = """
name = "steps"
duration_s = 1.0
[[command]]
axis = "pitch"
kind = "steps"
steps = [[0.0, 2.0], [0.25, 5.0], [0.5, -3.0]]
"""

SERIES_TOML = """
name = "series"
duration_s = 1.0
[sim]
initial_attitude_deg = [0.0, 2.0, 30.0]
[[command]]
axis = "pitch"
kind = "series"
file = "setpoints.csv"
column = "pitch_deg"
[[command]]
axis = "yaw"
kind = "series"
file = "setpoints.csv"
column = "yaw_deg"
[[command]]
axis = "thrust"
kind = "series"
file = "setpoints.csv"
column = "thrust"
[provenance]
source = "flight.ulg"
sha256 = "00ff"
segment = "1"
"""

CSV = "t_s,roll_deg,pitch_deg,yaw_deg,thrust\n0.0,0,2,30,0.55\n0.25,0,5,179.5,0.56\n0.5,0,-3,-179.5,0.55\n"


def test_hold_is_previous_value_and_last_of_equal_times() -> None:
    t = np.array([-0.1, 0.0, 0.1, 0.25, 0.3, 0.5])
    steps = ((0.0, 1.0), (0.25, 2.0), (0.25, 3.0), (0.5, 4.0))
    np.testing.assert_array_equal(hold(steps, t), [0.0, 1.0, 1.0, 3.0, 3.0, 4.0])
    # the same as the mask-per-step definition it replaces
    ref = np.zeros_like(t)
    for t0, v in steps:
        ref[t >= t0 - 1e-12] = v
    np.testing.assert_array_equal(hold(steps, t), ref)


def test_series_file_equals_the_same_steps(tmp_path) -> None:
    (tmp_path / "setpoints.csv").write_text(CSV)
    (tmp_path / "series.toml").write_text(SERIES_TOML)
    (tmp_path / "steps.toml").write_text(STEPS_TOML)
    series = load_scenario(tmp_path / "series.toml")
    steps = load_scenario(tmp_path / "steps.toml")
    pitch = [c for c in series.commands if c.axis == 1][0]
    assert isinstance(pitch, StepsCommand)
    ts = ScenarioTables.from_scenario(series)
    tp = ScenarioTables.from_scenario(steps)
    np.testing.assert_array_equal(ts.commands_rad[:, 1], tp.commands_rad[:, 1])
    # yaw held at its previous value across the wrap, never interpolated through zero
    yaw_deg = np.degrees(ts.commands_rad[:, 2])
    assert set(np.round(yaw_deg, 6)) == {30.0, 179.5, -179.5}
    assert ts.thrust is not None and ts.thrust[300] == pytest.approx(0.56)
    assert dict(series.provenance) == {"source": "flight.ulg", "sha256": "00ff", "segment": "1"}


def test_initial_attitude_is_where_the_fdm_starts(tmp_path) -> None:
    (tmp_path / "setpoints.csv").write_text(CSV)
    (tmp_path / "series.toml").write_text(SERIES_TOML)
    sc = load_scenario(tmp_path / "series.toml")
    fdm = QuadrotorFDM(fdm_config(sc))
    try:
        s0 = fdm.reset()
    finally:
        fdm.close()
    assert math.degrees(s0.pitch_rad) == pytest.approx(2.0, abs=1e-6)
    assert math.degrees(s0.yaw_rad) == pytest.approx(30.0, abs=1e-6)
    res = run_inprocess(sc, make_controller(sc, "adrc"))
    assert not res.diverged
    # the yaw command crosses +-180 deg at 0.5 s (179.5 -> -179.5, 1 deg the short way): the
    # tracking error moves by about 1 deg there, not by 359
    e_yaw = res.errors_rad()[:, 2]
    k = int(round(0.5 / sc.sim.control_dt_s))
    assert abs(e_yaw[k] - e_yaw[k - 1]) == pytest.approx(math.radians(1.0), abs=math.radians(0.2))
    assert np.all(np.abs(e_yaw) <= math.pi)


@pytest.mark.parametrize(
    ("csv_text", "needle"),
    [
        ("time,pitch_deg\n0,1\n", "needs a header with t_s"),
        ("t_s,pitch_deg\n0,abc\n", ":2: not two numbers"),
        ("t_s,pitch_deg\n1,1\n0,2\n", "non-decreasing"),
        ("t_s,pitch_deg\n0,95\n", "within +-90"),
    ],
)
def test_bad_series_file_is_one_line_naming_the_key(tmp_path, csv_text, needle) -> None:
    (tmp_path / "setpoints.csv").write_text(csv_text)
    (tmp_path / "s.toml").write_text(
        'name = "s"\n[[command]]\naxis = "pitch"\nkind = "series"\nfile = "setpoints.csv"\ncolumn = "pitch_deg"\n'
    )
    with pytest.raises(ScenarioError) as err:
        load_scenario(tmp_path / "s.toml")
    assert needle in str(err.value) and "command[0]" in str(err.value) and "\n" not in str(err.value)


def test_missing_series_file_is_refused(tmp_path) -> None:
    (tmp_path / "s.toml").write_text(
        'name = "s"\n[[command]]\naxis = "pitch"\nkind = "series"\nfile = "nope.csv"\ncolumn = "pitch_deg"\n'
    )
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "s.toml")
