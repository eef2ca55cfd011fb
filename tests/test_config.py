"""Scenario files: every shipped file loads; malformed files give one clear line."""

import math
import subprocess
import sys

import pytest

from sitl_bridge.config import ScenarioError, load_scenario
from sitl_bridge.paths import scenarios_dir

SHIPPED = sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def test_the_issue_list_of_scenarios_is_shipped():
    assert {"paper-step", "paper-gust", "paper-sweep", "hover", "heavy-payload", "three-axis"} <= set(SHIPPED)


def test_paper_step_values_in_si():
    sc = load_scenario("paper-step")
    assert sc.duration_s == 5.0 and sc.sim.control_rate_hz == 1000 and sc.sim.substeps == 1
    (cmd,) = sc.commands
    assert cmd.axis == 1 and cmd.steps == ((0.0, math.radians(10.0)), (2.0, math.radians(8.0)))
    assert sc.controller.wc == 22.2 and sc.controller.b == 12.0
    gust = load_scenario("paper-gust")
    assert gust.disturbances[0].torque_nm[1] > 0 and gust.disturbances[0].start_s == 1.0
    assert load_scenario("heavy-payload").payload.mass_scale == 1.5


BASE = """
name = "t"
duration_s = 1.0
[sim]
physics_rate_hz = 1000
control_rate_hz = 500
[[command]]
axis = "pitch"
steps = [[0.0, 5.0]]
"""


@pytest.mark.parametrize(
    ("patch", "needle"),
    [
        ("bogus = 1\n", "bogus: unknown key"),
        ('duration_s = "long"\n', "duration_s: expected float"),
        ("duration_s = -1.0\n", "duration_s: must be > 0"),
        ('[wind]\nturbulence = "hurricane"\n', "wind.turbulence: must be one of"),
        ("[payload]\nmass_scale = 9.0\n", "payload.mass_scale: must be in"),
        ("[[disturbance]]\nstart_s = 1.0\nend_s = 0.5\ntorque_nm = [0, 0.1, 0]\n", "disturbance[0].end_s: must be >"),
        ("[[disturbance]]\nstart_s = 1.0\nend_s = 1.5\ntorque_nm = [0, 0.1]\n", "disturbance[0].torque_nm: expected 3 numbers"),
        ('[controller]\nname = "lqr"\n', "controller.name: must be one of"),
        ("[controller]\nmpc_horizon = 0\n", "controller.mpc_horizon: must be an integer in 1..200"),
        ("[controller]\nmpc_horizon = 20.5\n", "controller.mpc_horizon: expected int"),
        ("[controller]\nmpc_r = 0.0\n", "controller.mpc_r: must be in"),
        ("[controller]\nmpc_q_angle = 0.0\n", "controller.mpc_q_angle: must be > 0"),
        ("[controller]\nmpc_q_rate = -1.0\n", "controller.mpc_q_rate: must be in 0..1e9"),
        ("[controller]\nmpc_pred_dt_s = 0.0001\n", "controller.mpc_pred_dt_s: must be in control step"),
        ('[controller]\nmpc_td = "yes"\n', "controller.mpc_td: expected bool"),
        (
            '[[command]]\naxis = "pitch"\nkind = "sweep"\nduration_s = 1.0\nf0_hz = 0.1\nf1_hz = 1.0\n',
            "command[1].amplitude_deg: required",
        ),
        ('[[command]]\naxis = "heave"\nsteps = [[0.0, 1.0]]\n', "command[1].axis: must be roll"),
    ],
)
def test_bad_scenarios_name_file_and_key(tmp_path, patch, needle):
    # Patches that start a table go at the end; top-level keys replace or go first.
    if patch.startswith("duration_s"):
        text = BASE.replace("duration_s = 1.0\n", patch)
    else:
        text = patch + BASE if not patch.startswith("[") else BASE + patch
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert str(f) in msg and needle in msg and "\n" not in msg


def test_mpc_keys_are_read(tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(BASE + '[controller]\nname = "mpc"\nb = 14.0\nmpc_horizon = 30\nmpc_q_angle = 50\nmpc_r = 2.0\nmpc_td = true\n')
    c = load_scenario(f).controller
    assert (c.name, c.b, c.mpc_horizon, c.mpc_q_angle, c.mpc_r, c.mpc_td) == ("mpc", 14.0, 30, 50.0, 2.0, True)
    assert c.mpc_pred_dt_s is None and c.mpc_q_rate > 0


def test_physics_rate_must_be_a_multiple_of_control_rate(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text(BASE.replace("control_rate_hz = 500", "control_rate_hz = 300"))
    with pytest.raises(ScenarioError, match="sim.control_rate_hz: physics_rate_hz .* must be a multiple"):
        load_scenario(f)


def test_invalid_toml_and_missing_file(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("name = \n")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(f)
    with pytest.raises(ScenarioError, match="not a shipped scenario"):
        load_scenario("no-such-scenario")


def test_cli_bad_scenario_exits_2_with_one_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(BASE + "[sim]\n")  # duplicate table: invalid TOML
    p = subprocess.run(
        [sys.executable, "-m", "sitl_bridge", "run", str(f), "--out", str(tmp_path / "o")], capture_output=True, text=True
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and str(f) in p.stderr
