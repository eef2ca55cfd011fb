"""The twin of a logged vehicle as the airframe flown (``sitl_bridge/twin.py``): ``--twin`` and the
``twin`` key of scenario, campaign and training files.

A twin with b = l / (k J) is the paper's quadrotor with k times its inertia: flown in JSBSim it
must give exactly the flight of the scenario with ``[payload] inertia_scale = k`` (and the
controller must not be told), its rotor lag and delay must reach the plant, a scenario's payload
multiplies it, and a twin that is not in our units is one line, never a silent paper airframe.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.builders import fdm_config, make_controller, with_duration
from sitl_bridge.cli import main
from sitl_bridge.config import ScenarioError, load_scenario
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.loop import run_inprocess
from sitl_bridge.paths import scenarios_dir
from sitl_bridge.twin import TwinError, airframe_text, apply_twin, load_twin


def write_twin(path: Path, k_j: float = 1.5, tau_s: float | None = None, delay_s: float = 0.0,
               mass_kg: float | None = None, unit: str = "N") -> Path:  # fmt: skip
    """A twin file as ``identify`` writes it, of a vehicle with ``k_j`` times Table 1's inertia."""
    b = NOMINAL.b_pitch / k_j
    doc = {
        "log": "own-flight.tlog",
        "vehicle": {"firmware": "PX4 unknown", "frame": "sitl-bridge quad X, 4 motors", "mass_kg": mass_kg},
        "axes": {
            "roll": {"identifiable": False, "reason": "not identifiable: excitation too small on roll"},
            "pitch": {"identifiable": True, "b": b, "b_unit": unit, "b_ci95": [0.97 * b, 1.03 * b], "tau_s": tau_s,
                      "delay_s": delay_s, "disturbance": 0.0, "method": "closed-loop", "k_out": 1.0,
                      "validation": {"window_s": [0.0, 5.0], "held_out": False,
                                     "closed_loop": {"rate_corr": 0.98, "rate_rms_diff_rad_s": 0.04, "noise_level": False}}},
        },
        "in_our_units": unit == "N",
    }  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def test_the_twin_is_the_vehicle_not_the_controller(tmp_path) -> None:
    twin = load_twin(write_twin(tmp_path / "v.twin.json", k_j=1.5, tau_s=0.0125, delay_s=0.002, mass_kg=1.4 * 1.2))
    base = load_scenario("paper-step")
    sc = apply_twin(base, twin)
    cfg = fdm_config(sc)
    assert cfg.inertia_scale == pytest.approx(1.5) and cfg.mass_scale == pytest.approx(1.2)
    assert cfg.rotor_time_constant_s == 0.0125 and sc.realism.delay_steps == 2  # 2 ms at 1 kHz
    assert sc.controller == base.controller  # b stays the scenario's 12
    text = airframe_text(sc)
    assert text.startswith("the twin of `own-flight.tlog`") and "inertia x1.5" in text and "mass 1.680 kg" in text
    assert airframe_text(base) == "the paper's 1.4 kg quadrotor (Table 1), rotor lag 5.0 ms"
    # the realistic actuators replace the FDM's rotor lag: the line gives theirs
    assert airframe_text(load_scenario("realistic-step")).endswith("rotor lag 12.5 ms up, 25.0 ms down (realistic actuators)")


def test_flying_the_twin_is_flying_its_inertia(tmp_path) -> None:
    """JSBSim: a twin of b = l/(1.5 J) flies bit for bit like [payload] inertia_scale = 1.5,
    and not like the paper's airframe."""
    base = with_duration(load_scenario("paper-step"), 1.0)
    twin = load_twin(write_twin(tmp_path / "v.twin.json", k_j=1.5))
    on_twin = run_inprocess(apply_twin(base, twin), make_controller(base, "adrc"))
    heavy = dataclasses.replace(base, payload=dataclasses.replace(base.payload, inertia_scale=1.5))
    as_payload = run_inprocess(heavy, make_controller(heavy, "adrc"))
    paper = run_inprocess(base, make_controller(base, "adrc"))
    assert np.array_equal(on_twin.trace["pitch_rad"], as_payload.trace["pitch_rad"])
    assert np.max(np.abs(on_twin.trace["pitch_rad"] - paper.trace["pitch_rad"])) > np.radians(0.2)


def test_a_payload_rides_on_the_twin(tmp_path) -> None:
    twin = load_twin(write_twin(tmp_path / "v.twin.json", k_j=1.5, mass_kg=1.4))
    base = load_scenario("paper-step")
    sc = apply_twin(dataclasses.replace(base, payload=dataclasses.replace(base.payload, inertia_scale=2.0)), twin)
    assert fdm_config(sc).inertia_scale == pytest.approx(3.0)
    with pytest.raises(TwinError, match="outside the model's ranges"):
        apply_twin(dataclasses.replace(base, payload=dataclasses.replace(base.payload, inertia_scale=4.0)), twin)


def test_a_twin_not_in_our_units_is_refused_in_one_line(tmp_path) -> None:
    path = write_twin(tmp_path / "px4.twin.json", unit="unit arm x output")
    with pytest.raises(TwinError) as exc:
        load_twin(path)
    msg = str(exc.value)
    assert "not (rad/s^2)/N" in msg and "axis model" in msg and "\n" not in msg
    (tmp_path / "junk.twin.json").write_text("[1, 2]")
    with pytest.raises(TwinError, match="not a twin file"):
        load_twin(tmp_path / "junk.twin.json")
    with pytest.raises(TwinError, match="not found"):
        load_twin(tmp_path / "none.twin.json")


def test_a_scenario_names_its_twin_relative_to_itself(tmp_path) -> None:
    (tmp_path / "twins").mkdir()
    write_twin(tmp_path / "twins" / "v.twin.json", k_j=2.0)
    text = (scenarios_dir() / "paper-step.toml").read_text()
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "step-on-twin.toml").write_text('twin = "../twins/v.twin.json"\n' + text)
    sc = load_scenario(tmp_path / "sc" / "step-on-twin.toml")
    assert sc.twin is not None and fdm_config(sc).inertia_scale == pytest.approx(2.0)
    write_twin(tmp_path / "twins" / "v.twin.json", unit="unit arm x output")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(tmp_path / "sc" / "step-on-twin.toml")
    assert "step-on-twin.toml" in str(exc.value) and "twin" in str(exc.value)


def test_a_campaign_flies_its_twin_and_says_so(tmp_path, capsys) -> None:
    from sitl_bridge.evaluation.campaign import flight_task, load_campaign
    from sitl_bridge.evaluation.campaign_spec import sample_run

    write_twin(tmp_path / "v.twin.json", k_j=1.5)
    body = ('name = "tiny"\nruns = 1\nseed = 3\nduration_s = 1.0\ncontrollers = ["adrc-b12"]\n'
            '[payload]\ninertia_scale = 1.2\n')  # fmt: skip
    (tmp_path / "plain.toml").write_text(body)
    (tmp_path / "tiny.toml").write_text('twin = "v.twin.json"\n' + body)
    plain, spec = load_campaign(tmp_path / "plain.toml"), load_campaign(tmp_path / "tiny.toml")
    assert spec.twin == str((tmp_path / "v.twin.json").resolve()) and spec.fingerprint != plain.fingerprint
    choice = spec.choices()["adrc-b12"]
    from sitl_bridge.evaluation.campaign import base_tables

    task = flight_task(spec, sample_run(spec, 0), choice, base_tables(spec))
    assert fdm_config(task.scenario).inertia_scale == pytest.approx(1.8)  # the drawn 1.2 on the twin's 1.5
    out = tmp_path / "out"
    assert main(["campaign", str(tmp_path / "plain.toml"), "--twin", str(tmp_path / "v.twin.json"), "--out", str(out),
                 "--no-figures", "--no-progress"]) == 0  # fmt: skip
    summary = (out / "summary.md").read_text()
    assert "Airframe: the twin of `own-flight.tlog`" in summary
    assert json.loads((out / "stats.json").read_text())["airframe"].startswith("the twin of")


def test_evaluate_and_train_refuse_a_bad_twin_before_flying(tmp_path, capsys) -> None:
    bad = write_twin(tmp_path / "px4.twin.json", unit="unit arm x output")
    for argv in (["evaluate", "--suite", "quick", "--twin", str(bad), "--out", str(tmp_path / "e")],
                 ["train", "--twin", str(bad), "--timesteps", "10", "--out", str(tmp_path / "p")]):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "not (rad/s^2)/N" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "p").exists()


def test_the_training_environment_flies_the_twin(tmp_path) -> None:
    from sitl_bridge.rl.env import EnvConfig, QuadAttitudeEnv
    from sitl_bridge.rl.train_config import load_train_config

    write_twin(tmp_path / "v.twin.json", k_j=1.5)
    (tmp_path / "train.toml").write_text('[env]\ntwin = "v.twin.json"\n')
    cfg = load_train_config(tmp_path / "train.toml")
    assert cfg.env.twin == str((tmp_path / "v.twin.json").resolve())
    env = QuadAttitudeEnv(dataclasses.replace(EnvConfig(), twin=cfg.env.twin, randomize=False))
    try:
        env.reset(seed=0)
        assert env.base.twin is not None and fdm_config(env.base).inertia_scale == pytest.approx(1.5)
    finally:
        env.close()


def _pitch_column(path: Path) -> np.ndarray:
    import csv

    with path.open(newline="") as f:
        return np.array([float(row["pitch_rad"]) for row in csv.DictReader(f)])


def test_run_flies_the_twin_and_names_the_airframe(tmp_path, capsys) -> None:
    """``run --twin``: the trace is that of 1.5x the inertia (bit for bit the [payload] flight), not
    the paper airframe's, and summary.json, report.html and the printout say which airframe flew."""
    twin = write_twin(tmp_path / "v.twin.json", k_j=1.5)
    (tmp_path / "short.toml").write_text("duration_s = 1.0\n")
    (tmp_path / "heavy.toml").write_text("duration_s = 1.0\n[payload]\ninertia_scale = 1.5\n")
    short = ["--override", str(tmp_path / "short.toml")]
    assert main(["run", "paper-step", *short, "--twin", str(twin), "--out", str(tmp_path / "twin")]) == 0
    assert "airframe: the twin of `own-flight.tlog`" in capsys.readouterr().out
    assert main(["run", "paper-step", *short, "--out", str(tmp_path / "paper")]) == 0
    assert main(["run", "paper-step", "--override", str(tmp_path / "heavy.toml"), "--out", str(tmp_path / "heavy")]) == 0
    on_twin, paper, heavy = (_pitch_column(tmp_path / d / "trace.csv") for d in ("twin", "paper", "heavy"))
    assert np.array_equal(on_twin, heavy)
    assert np.max(np.abs(on_twin - paper)) > np.radians(0.2)
    s_twin = json.loads((tmp_path / "twin" / "summary.json").read_text())
    s_paper = json.loads((tmp_path / "paper" / "summary.json").read_text())
    assert s_twin["airframe"].startswith("the twin of `own-flight.tlog`") and "inertia x1.5" in s_twin["airframe"]
    assert s_paper["airframe"].startswith("the paper's 1.4 kg quadrotor")
    assert "Airframe: the twin of" in (tmp_path / "twin" / "report.html").read_text()


def test_run_and_up_refuse_a_bad_twin_in_one_line(tmp_path, capsys) -> None:
    bad = write_twin(tmp_path / "foreign.twin.json", unit="normalised output")
    for cmd in (["run", "paper-step"], ["up", "paper-step", "--gcs", ""]):
        out = tmp_path / cmd[0]
        assert main([*cmd, "--twin", str(bad), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not (rad/s^2)/N" in err[0] and "Traceback" not in err[0]
        assert not out.exists()  # refused before anything flew


def test_up_flies_the_twin_and_names_it(tmp_path) -> None:
    """Real processes over UDP: ``up --twin`` flies the twin's inertia (the pitch acceleration per N
    of the applied u, at its best-fitting lag, is the twin's b = l / (1.5 J), not Table 1's) and
    names it in its summary."""
    import socket

    twin = write_twin(tmp_path / "v.twin.json", k_j=1.5)
    out = tmp_path / "up"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port, not 4560 (other flights may hold it)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["up", "paper-step", "--duration", "0.5", "--gcs", "", "--sim-port", str(port), "--twin", str(twin),
                 "--out", str(out)]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    assert summary["airframe"].startswith("the twin of `own-flight.tlog`") and "inertia x1.5" in summary["airframe"]
    import csv

    with (out / "trace.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    t, q, u = (np.array([float(r[c]) for r in rows]) for c in ("t_s", "q_rad_s", "u_pitch"))
    qdot = np.gradient(q, t)
    fits = []
    for k in range(60):  # rotor lag: the lag (steps) at which u best explains qdot
        uu, qq = u[: len(u) - k], qdot[k:]
        fits.append((np.corrcoef(uu, qq)[0, 1], float(np.dot(uu, qq) / np.dot(uu, uu))))
    corr, b_seen = max(fits)
    assert corr > 0.99
    assert b_seen == pytest.approx(NOMINAL.b_pitch / 1.5, rel=0.05)  # measured 9.13 against 9.28; the paper's airframe gives 13.5


def write_axes_twin(path: Path, roll_b: float | None = None, yaw_b: float | None = None) -> Path:
    """A twin of the paper's pitch b with a roll and/or a yaw b identified apart."""
    doc = json.loads(write_twin(path, k_j=1.0).read_text())
    for axis, b, unit in (("roll", roll_b, "N"), ("yaw", yaw_b, "N m")):
        if b is not None:
            doc["axes"][axis] = {"identifiable": True, "b": b, "b_unit": unit, "b_ci95": [0.97 * b, 1.03 * b],
                                 "tau_s": None, "delay_s": 0.0, "disturbance": 0.0, "method": "closed-loop"}  # fmt: skip
    path.write_text(json.dumps(doc))
    return path


def test_each_axis_b_gives_its_own_moment_of_inertia(tmp_path) -> None:
    from sitl_bridge.sim.fdm import QuadrotorFDM

    twin = load_twin(write_axes_twin(tmp_path / "a.twin.json", roll_b=NOMINAL.b_roll / 1.25, yaw_b=NOMINAL.b_yaw / 2))
    assert twin.inertia_axis_scale == pytest.approx((1.25, 1.0, 2.0))
    sc = apply_twin(load_scenario("paper-step"), twin)
    fdm = QuadrotorFDM(fdm_config(sc))
    try:  # the JSBSim model itself carries the three moments
        jx, jy, jz = fdm.inertia_kg_m2
    finally:
        fdm.close()
    assert (jx, jy, jz) == pytest.approx((1.25 * NOMINAL.jxx_kg_m2, NOMINAL.jyy_kg_m2, 2.0 * NOMINAL.jzz_kg_m2), rel=1e-6)
    text = airframe_text(sc)
    assert "per axis Jxx/Jyy/Jzz 0.02155/0.01724/0.04586 kg m^2" in text
    assert not twin.rigid_body and "no rigid body has these moments" in text  # Jzz > Jxx + Jyy
    assert load_twin(write_axes_twin(tmp_path / "b.twin.json", yaw_b=NOMINAL.b_yaw / 1.2)).rigid_body
    with pytest.raises(TwinError, match="axes.yaw: b .* gives yaw inertia x10 of Table 1's"):
        load_twin(write_axes_twin(tmp_path / "c.twin.json", yaw_b=NOMINAL.b_yaw / 10))


def test_a_twin_with_half_the_yaw_b_flies_as_twice_the_yaw_inertia(tmp_path) -> None:
    """JSBSim: the twin's yaw b at half the paper's flies bit for bit like a scenario with
    ``[payload] inertia_axis_scale = [1, 1, 2]``, and not like the paper's airframe."""
    base = with_duration(load_scenario("three-axis"), 4.0)
    twin = load_twin(write_axes_twin(tmp_path / "y.twin.json", yaw_b=NOMINAL.b_yaw / 2))
    on_twin = run_inprocess(apply_twin(base, twin), make_controller(base, "adrc"))
    heavy = dataclasses.replace(base, payload=dataclasses.replace(base.payload, inertia_axis_scale=(1.0, 1.0, 2.0)))
    as_payload = run_inprocess(heavy, make_controller(heavy, "adrc"))
    paper = run_inprocess(base, make_controller(base, "adrc"))
    for col in ("roll_rad", "pitch_rad", "yaw_rad"):
        assert np.array_equal(on_twin.trace[col], as_payload.trace[col]), col
    assert np.max(np.abs(on_twin.trace["yaw_rad"] - paper.trace["yaw_rad"])) > np.radians(1.0)
    assert "Jxx/Jyy/Jzz x1/1/2 on top" in airframe_text(heavy)


def test_a_yaw_identification_round_trip_on_the_twin(tmp_path, capsys) -> None:
    """Fly the three-axis steps on a twin of half the paper's yaw b; identify yaw from the
    flight's trace: the twin's yaw b comes back within 10 % (the rotor drag torque, C_M w^2,
    is what the yaw differential in N m is; the rotors' own reaction torque is not modelled)."""
    from sitl_bridge.flights.identify import identify_trace_csv

    path = write_axes_twin(tmp_path / "y.twin.json", yaw_b=NOMINAL.b_yaw / 2)
    assert main(["run", "three-axis", "--controller", "adrc", "--twin", str(path), "--out", str(tmp_path / "run")]) == 0
    capsys.readouterr()
    y = identify_trace_csv(tmp_path / "run" / "trace.csv", ("yaw",)).axes["yaw"]
    assert y.identifiable and y.b_unit == "N m", y.reason
    assert y.b == pytest.approx(NOMINAL.b_yaw / 2, rel=0.10)
    assert abs(y.b - NOMINAL.b_yaw) > 0.4 * NOMINAL.b_yaw  # not the paper's
    # identify.toml carries the moment too: Jzz x about 2 over the pitch scale
    from sitl_bridge.flights.commands import override_toml

    ident = identify_trace_csv(tmp_path / "run" / "trace.csv")
    (tmp_path / "identify.toml").write_text(override_toml(ident, "trace.csv"))
    sc = load_scenario("three-axis", overrides=(str(tmp_path / "identify.toml"),))
    assert sc.payload.inertia_scale * sc.payload.inertia_axis_scale[2] == pytest.approx(2.0, rel=0.10)
