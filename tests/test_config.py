"""Scenario files: every shipped file loads; malformed files give one clear line."""

import math
import subprocess
import sys

import pytest

from sitl_bridge.config import ScenarioError, check_name, load_scenario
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
        ("duration_s = -1.0\n", "duration_s: must be in (0, 3600] s"),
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


# ---- hardening (issue 10): at least 50 malformed files, each one line naming file and key ----

GOOD = """
name = "t"
duration_s = 1.0
seed = 0
[sim]
physics_rate_hz = 1000
control_rate_hz = 500
initial_altitude_m = 10.0
[payload]
mass_scale = 1.0
inertia_scale = 1.0
cg_offset_m = [0.0, 0.0, 0.0]
[wind]
speed_m_s = 0.0
from_deg = 0.0
[[disturbance]]
start_s = 0.2
end_s = 0.4
torque_nm = [0.0, 0.1, 0.0]
[[command]]
axis = "pitch"
steps = [[0.0, 5.0], [0.5, 2.0]]
[[command]]
axis = "roll"
kind = "sweep"
duration_s = 1.0
f0_hz = 0.1
f1_hz = 1.0
amplitude_deg = 5.0
[controller]
name = "adrc"
wc = 22.2
b = 12.0
"""


def _sub(old: str, new: str) -> str:
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


NUMERIC_LINES = [  # every numeric field of GOOD, by its line
    "duration_s = 1.0",
    "initial_altitude_m = 10.0",
    "mass_scale = 1.0",
    "inertia_scale = 1.0",
    "speed_m_s = 0.0",
    "from_deg = 0.0",
    "start_s = 0.2",
    "end_s = 0.4",
    "f0_hz = 0.1",
    "f1_hz = 1.0",
    "amplitude_deg = 5.0",
    "wc = 22.2",
    "b = 12.0",
]
NUMERIC_KEYS = {
    "duration_s = 1.0": "duration_s",
    "initial_altitude_m = 10.0": "sim.initial_altitude_m",
    "mass_scale = 1.0": "payload.mass_scale",
    "inertia_scale = 1.0": "payload.inertia_scale",
    "speed_m_s = 0.0": "wind.speed_m_s",
    "from_deg = 0.0": "wind.from_deg",
    "start_s = 0.2": "disturbance[0].start_s",
    "end_s = 0.4": "disturbance[0].end_s",
    "f0_hz = 0.1": "command[1].f0_hz",
    "f1_hz = 1.0": "command[1].f1_hz",
    "amplitude_deg = 5.0": "command[1].amplitude_deg",
    "wc = 22.2": "controller.wc",
    "b = 12.0": "controller.b",
}

MALFORMED: list[tuple[str, str | bytes, str]] = []
for _line in NUMERIC_LINES:
    _key, _ = _line.split(" = ")
    for _bad in ("nan", "inf", "-inf"):
        MALFORMED.append((f"{_key}-{_bad}", _sub(_line, f"{_key} = {_bad}"), f"{NUMERIC_KEYS[_line]}: must be finite"))
MALFORMED += [
    ("vector-nan", _sub("torque_nm = [0.0, 0.1, 0.0]", "torque_nm = [0.0, nan, 0.0]"), "disturbance[0].torque_nm: every"),
    ("vector-inf", _sub("cg_offset_m = [0.0, 0.0, 0.0]", "cg_offset_m = [inf, 0.0, 0.0]"), "payload.cg_offset_m: every"),
    ("steps-nan", _sub("[0.5, 2.0]]", "[0.5, nan]]"), "command[0].steps: item 1 must be finite"),
    ("steps-inf-time", _sub("[[0.0, 5.0]", "[[-inf, 5.0]"), "command[0].steps: item 0 must be finite"),
    ("huge-int", _sub("duration_s = 1.0", "duration_s = 1" + "0" * 400), "duration_s: number too large"),
    ("duration-1e7", _sub("duration_s = 1.0", "duration_s = 1e7"), "duration_s: must be in (0, 3600] s"),
    (
        "duration-steps",
        _sub("duration_s = 1.0", "duration_s = 3600.0")
        .replace("= 500", "= 5000")
        .replace("physics_rate_hz = 1000", "physics_rate_hz = 10000"),
        "duration_s: 3600 s at 5000 Hz",
    ),  # fmt: skip
    ("misspelt-torque", _sub("torque_nm =", "torgue_nm ="), "disturbance[0].torgue_nm: unknown key (did you mean 'torque_nm'?)"),
    ("misspelt-top", _sub("duration_s =", "duratoin_s ="), "duratoin_s: unknown key (did you mean 'duration_s'?)"),
    ("misspelt-sim", _sub("physics_rate_hz", "physics_rate"), "sim.physics_rate: unknown key (did you mean 'physics_rate_hz'?)"),
    ("misspelt-axis", _sub('axis = "pitch"', 'axes = "pitch"'), "command[0].axes: unknown key (did you mean 'axis'?)"),
    ("misspelt-table", _sub("[wind]", "[wnid]"), "wnid: unknown key (did you mean 'wind'?)"),
    ("unknown-far", _sub("b = 12.0", "zzzz = 1"), "controller.zzzz: unknown key (known: name, wc"),
    ("name-slash", _sub('name = "t"', 'name = "../../etc"'), "name: must not start with a dot"),
    ("name-dotdot", _sub('name = "t"', 'name = "a..b"'), "name: must not contain '..'"),
    ("name-sep", _sub('name = "t"', 'name = "a/b"'), "name: must be a file-name component: no '/'"),
    ("name-backslash", _sub('name = "t"', 'name = "a\\\\b"'), "name: must be a file-name component"),
    ("name-nul", _sub('name = "t"', 'name = "a\\u0000b"'), "name: must be a file-name component"),
    ("name-newline", _sub('name = "t"', 'name = "a\\nb"'), "name: must be a file-name component"),
    ("name-hidden", _sub('name = "t"', 'name = ".hidden"'), "name: must not start with a dot"),
    ("name-long", _sub('name = "t"', f'name = "{"x" * 65}"'), "name: must be at most 64 characters"),
    ("name-empty", _sub('name = "t"', 'name = "  "'), "name: must not be empty"),
    ("name-missing", _sub('name = "t"', ""), "name: required key is missing"),
    ("name-int", _sub('name = "t"', "name = 3"), "name: expected str"),
    ("seed-negative", _sub("seed = 0", "seed = -1"), "seed: must be in 0..2^32-1"),
    ("seed-huge", _sub("seed = 0", "seed = 99999999999999999999"), "seed: must be in 0..2^32-1"),
    ("rate-bool", _sub("physics_rate_hz = 1000", "physics_rate_hz = true"), "sim.physics_rate_hz: expected int"),
    (
        "sim-not-table",
        _sub("[sim]\nphysics_rate_hz = 1000\ncontrol_rate_hz = 500\ninitial_altitude_m = 10.0\n", "sim = 3\n"),
        "sim: expected dict",
    ),  # fmt: skip
    ("command-not-list", "command = 1\n" + GOOD.split("[[command]]")[0], "command: expected list"),
    ("deep-arrays", _sub("seed = 0", "seed = " + "[" * 50 + "]" * 50), "seed[0][0][0][0][0][0][0]: nested deeper than 8 levels"),
    ("deep-inline-tables", _sub("seed = 0", "x = " + "{a = " * 30 + "1" + "}" * 30), "nested deeper than 8 levels"),
    ("very-deep", "x = " + "[" * 5000 + "]" * 5000 + "\n", "nested"),
    (
        "huge-array",
        _sub("[[0.0, 5.0], [0.5, 2.0]]", "[" + ", ".join(["[0.0, 1.0]"] * 10001) + "]"),
        "command[0].steps: array of 10001 items (at most 10000)",
    ),  # fmt: skip
    ("huge-string", _sub('name = "t"', 'description = "' + "x" * 5000 + '"\nname = "t"'), "description: string of 5000"),
    ("binary", b"\x00\x01\x02\x89PNG\r\n\x1a\n" * 10, "binary file (NUL byte at offset 0)"),
    ("non-utf8", GOOD.encode() + b'\ndescription = "caf\xe9"\n', "not UTF-8 text (byte 0xe9"),
    ("utf16", GOOD.encode("utf-16"), "not UTF-8 text (UTF-16/32 byte-order mark)"),
    ("too-big", b"# " + b"x" * (1 << 20) + b"\n", "file larger than 1048576 bytes"),
    ("invalid-toml", GOOD + "name = \n", "invalid TOML"),
    ("duplicate-key", GOOD + "[controller]\n", "invalid TOML"),
    ("torque-big", _sub("torque_nm = [0.0, 0.1, 0.0]", "torque_nm = [0.0, 9.0, 0.0]"), "disturbance[0].torque_nm: each"),
    ("steps-not-pairs", _sub("[[0.0, 5.0], [0.5, 2.0]]", "[[0.0, 5.0, 1.0]]"), "command[0].steps: item 0 must be a"),
    ("steps-empty", _sub("[[0.0, 5.0], [0.5, 2.0]]", "[]"), "command[0].steps: needs at least one"),
    ("mpc-horizon-huge", _sub('name = "adrc"', 'name = "mpc"\nmpc_horizon = 100000'), "controller.mpc_horizon: must be"),
    ("mpc-r-nan", _sub('name = "adrc"', 'name = "mpc"\nmpc_r = nan'), "controller.mpc_r: must be finite"),
]


def test_at_least_50_malformed_cases():
    assert len(MALFORMED) >= 50
    assert len({c[0] for c in MALFORMED}) == len(MALFORMED)


@pytest.mark.parametrize(("label", "content", "needle"), MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_file_is_one_line_naming_file_and_key(tmp_path, label, content, needle):
    f = tmp_path / f"{label}.toml"
    if isinstance(content, bytes):
        f.write_bytes(content)
    else:
        f.write_text(content, encoding="utf-8")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(f)
    msg = str(exc.value)
    assert msg.startswith(f"{f}: "), msg
    assert needle in msg, msg
    assert "\n" not in msg and "\r" not in msg and len(msg) < 400, msg


def test_the_good_base_file_loads(tmp_path):
    f = tmp_path / "good.toml"
    f.write_text(GOOD)
    sc = load_scenario(f)
    assert sc.name == "t" and len(sc.commands) == 2 and sc.disturbances[0].torque_nm == (0.0, 0.1, 0.0)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_scenario_loads(name):
    sc = load_scenario(name)
    assert sc.name and check_name(sc.name) is None and sc.n_control_steps > 0


@pytest.mark.parametrize("name", ["paper-step", "a_b.c+1", "x" * 64, "Über-flug"])
def test_safe_names_are_accepted(name):
    assert check_name(name) is None
