"""Realism in the one step: the [realism] table, its models around the FDM, the autopilot's view."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl_bridge.builders import make_controller
from sitl_bridge.config import ScenarioError, load_scenario, scenario_from_dict
from sitl_bridge.loop import ScenarioLoop, run_inprocess
from sitl_bridge.results import Recorder

ROOT = Path(__file__).resolve().parents[1]

BASE = {
    "name": "t",
    "duration_s": 1.0,
    "sim": {"initial_altitude_m": 10.0},
    "command": [{"axis": "pitch", "steps": [[0.0, 5.0]]}],
    "controller": {"name": "adrc", "wc": 22.2, "b": 12.0},
}


def scenario(realism: dict, **top) -> object:
    d = {**BASE, **top, "realism": realism}
    return scenario_from_dict(d, "test.toml")


def fly(sc, controller: str = "adrc") -> dict:
    return run_inprocess(sc, make_controller(sc, controller)).trace


def test_no_realism_table_is_the_ideal_vehicle_and_an_empty_one_too() -> None:
    a = scenario_from_dict(dict(BASE), "t.toml")
    b = scenario({})
    assert not a.realism.active and not b.realism.active
    ta, tb = fly(a), fly(b)
    assert all(np.array_equal(ta[k], tb[k]) for k in ta)


@pytest.mark.parametrize(
    ("realism", "message"),
    [
        ({"imu": {"sample_rat_hz": 100}}, "realism.imu.sample_rat_hz: unknown key (did you mean 'sample_rate_hz'?)"),
        ({"estimator": {}}, "realism.estimator: needs [realism.imu]"),
        ({"battery": {}}, "realism.battery: needs [realism.actuators]"),
        ({"delay_steps": 1000}, "realism.delay_steps: must be in 0..100"),
        ({"delay_steps": 1.5}, "realism.delay_steps: expected int, got float 1.5"),
        ({"actuators": {"tau_up_s": float("nan")}}, "realism.actuators.tau_up_s: must be finite"),
        ({"actuators": {"esc_protocol": "oneshot"}}, "realism.actuators:"),
        ({"event": [{"t_s": 1.0, "kind": "explode"}]}, "realism.event[0].kind: must be one of"),
        ({"event": [{"t_s": 1.0, "kind": "rotor_loss", "rotor": 5, "fraction": 0.2}]}, "rotor in 1..4"),
        ({"imu": {"sample_rate_hz": 300}}, "control_rate_hz (1000) must be a multiple of it"),
        ({"event": [{"t_s": 1.0, "kind": "payload"}]}, "realism.event[0].mass_kg: a payload event needs mass_kg"),
        ({"event": [{"t_s": 1.0, "kind": "payload", "mass_kg": -0.1}]}, "realism.event[0].mass_kg: must be in 0..10 kg"),
        ({"event": [{"t_s": 1.0, "kind": "payload", "mass_kg": 0.2, "offset_m": [2.0, 0, 0]}]}, "offset_m: each component"),
        ({"event": [{"t_s": 1.0, "kind": "payload", "mass_kg": 0.2, "offset_m": [0, 0]}]}, "offset_m: expected 3 numbers"),
        ({"event": [{"t_s": 1.0, "kind": "wind", "mass_kg": 0.2}]}, "realism.event[0].mass_kg: only a payload event"),
    ],
)
def test_bad_realism_tables_name_the_file_and_key(realism: dict, message: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario(realism)
    assert str(exc.value).startswith("test.toml: ")
    assert message in str(exc.value)


def test_include_merges_the_fragment_under_the_file(tmp_path: Path) -> None:
    (tmp_path / "frag.toml").write_text('[realism]\ndelay_steps = 2\n[realism.actuators]\ntau_up_s = 0.02\n')
    (tmp_path / "s.toml").write_text(
        'name = "s"\ninclude = "frag.toml"\n[realism]\ndelay_steps = 4\n[[command]]\naxis = "pitch"\nsteps = [[0.0, 5.0]]\n'
    )
    sc = load_scenario(tmp_path / "s.toml")
    assert sc.realism.delay_steps == 4  # the including file wins
    assert sc.realism.actuators.tau_up_s == 0.02  # tables merge key by key
    (tmp_path / "bad.toml").write_text('name = "b"\ninclude = "missing.toml"\n')
    with pytest.raises(ScenarioError, match="include: missing.toml: no such file"):
        load_scenario(tmp_path / "bad.toml")


def test_delay_applies_the_commands_exactly_d_steps_later() -> None:
    """Rotor speeds with a d-step delay are those without it, shifted by d steps (the FDM lag is
    deterministic and the controller is taken out: open loop, the same command sequence)."""
    d = 3
    scs = [scenario({"delay_steps": n}) for n in (0, d)]
    cmds = [(528.0 + 50.0 * math.sin(0.05 * k),) * 4 for k in range(200)]
    speeds = []
    for sc in scs:
        lp = ScenarioLoop(sc, make_controller(sc, "adrc"))
        lp.reset()
        plant, out = lp.simulator_stage.plant, []
        for k, c in enumerate(cmds):
            out.append(plant(k, k * 1e-3, c).motor1_rad_s)
        speeds.append(np.array(out))
        lp.close()
    hover = speeds[1][0]
    assert np.allclose(speeds[1][:d], hover, atol=0.5)  # the initial speed held while nothing has arrived
    assert np.array_equal(speeds[1][d + 5 :], speeds[0][5 : len(cmds) - d])


def test_actuator_model_with_symmetric_lag_is_the_fdm_lag() -> None:
    """The actuator model (ideal ESC, tau up = tau down) flies as JSBSim's own first-order lag."""
    ref = load_scenario(ROOT / "scenarios" / "slow-rotors.toml")
    tau = ref.sim.rotor_time_constant_s
    act = scenario_from_dict(
        {**BASE, "duration_s": ref.duration_s, "command": [{"axis": "pitch", "steps": [[0.0, 10.0], [2.0, 8.0]]}],
         "realism": {"actuators": {"tau_up_s": tau, "tau_down_s": tau}}},
        "t.toml",
    )  # fmt: skip
    ta, tr = fly(act), fly(ref)
    assert np.allclose(ta["pitch_rad"], tr["pitch_rad"], rtol=0, atol=1e-9)
    assert np.allclose(ta["motor1_rad_s"], tr["motor1_rad_s"], rtol=0, atol=1e-6)


def test_rotor_loss_event_scales_the_rotor_speed_from_its_time_on() -> None:
    sc = scenario({"event": [{"t_s": 0.5, "kind": "rotor_loss", "rotor": 2, "fraction": 0.36}]})
    lp = ScenarioLoop(sc, make_controller(sc, "adrc"))
    lp.reset()
    plant = lp.simulator_stage.plant
    before = plant(499, 0.499, (500.0,) * 4)
    for k in range(500, 560):
        after = plant(k, k * 1e-3, (500.0,) * 4)
    lp.close()
    assert before.motor2_rad_s == pytest.approx(before.motor1_rad_s, rel=1e-6)
    assert after.motor2_rad_s == pytest.approx(0.8 * after.motor1_rad_s, rel=1e-3)  # sqrt(1 - 0.36)


def test_payload_picked_up_then_dropped_in_flight_the_altitude_hold_carries_its_weight() -> None:
    """Hover with the altitude hold: picking up m kg at 1 s, the mean rotor thrust (C_T sum w^2)
    settles at (M + m) g; dropping it at 6 s, back to M g (measured: 0.4 % and 0.3 % off; the
    hold's slow vertical mode is what is left, so the windows start 3 s after each event)."""
    from sitl_bridge.core.params import NOMINAL
    from sitl_bridge.sim.fdm import QuadrotorFDM

    m = 0.4
    events = [{"t_s": 1.0, "kind": "payload", "mass_kg": m}, {"t_s": 6.0, "kind": "payload", "mass_kg": 0.0}]
    sc = scenario({"event": events}, duration_s=12.0, command=[{"axis": "pitch", "steps": [[0.0, 0.0]]}])  # level
    assert sc.realism.has_payload_events and [e.mass_kg for e in sc.realism.events] == [m, 0.0]
    res = run_inprocess(sc, make_controller(sc, "adrc"))
    assert not res.diverged, res.reason
    tr = res.trace
    t = np.asarray(tr["t_s"])
    thrust = NOMINAL.ct_n_per_rad2_s2 * sum(np.asarray(tr[f"motor{i}_rad_s"]) ** 2 for i in range(1, 5))
    with QuadrotorFDM() as f:
        big_m, g = f.mass_kg, f.gravity_m_s2

    def mean(a: float, b: float) -> float:
        return float(thrust[(t >= a) & (t < b)].mean())

    assert mean(0.2, 1.0) == pytest.approx(big_m * g, rel=1e-2)
    assert mean(4.0, 6.0) == pytest.approx((big_m + m) * g, rel=1e-2)
    assert mean(9.0, 12.0) == pytest.approx(big_m * g, rel=1e-2)
    assert mean(4.0, 6.0) - mean(9.0, 12.0) == pytest.approx(m * g, rel=0.05)


def test_an_offset_payload_event_pitches_the_vehicle_until_the_controller_holds_it() -> None:
    """0.3 kg 10 cm forward at 0.5 s: nose down at first (the torque m g x r), then held near level."""
    sc = scenario({"event": [{"t_s": 0.5, "kind": "payload", "mass_kg": 0.3, "offset_m": [0.1, 0.0, 0.0]}]},
                  command=[{"axis": "pitch", "steps": [[0.0, 0.0]]}], duration_s=2.0)  # fmt: skip
    tr = run_inprocess(sc, make_controller(sc, "adrc")).trace
    t, pitch = np.asarray(tr["t_s"]), np.asarray(tr["pitch_rad"])
    assert abs(pitch[t < 0.5]).max() < 1e-12
    assert pitch[(t > 0.5) & (t < 0.7)].min() < -math.radians(0.3)
    assert abs(pitch[t > 1.5]).max() < math.radians(0.5)


def test_noise_is_seeded_same_seed_same_trace_other_seed_other_trace() -> None:
    r = {"imu": {"sample_rate_hz": 1000}, "estimator": {}}
    a, b = fly(scenario(r)), fly(scenario(r))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    c = fly(scenario({**r, "seed": 99}))
    assert not np.array_equal(a["pitch_rad"], c["pitch_rad"])


def test_the_controller_flies_on_the_estimate_close_to_the_truth() -> None:
    """realistic-step: the estimator (with acceleration compensation) stays within 0.5 deg of the
    true pitch while the vehicle holds 10 deg, and the gyro the view carries is noisy."""
    sc = load_scenario(ROOT / "scenarios" / "realistic-step.toml")
    assert sc.realism.imu is not None and sc.realism.estimator is not None and sc.realism.delay_steps == 3
    lp = ScenarioLoop(sc, make_controller(sc, "adrc"))
    lp.reset()
    errs, rates = [], []

    rec = Recorder()
    for _ in range(1500):
        lp.fly(1, rec)
        v = lp.view()
        errs.append(v[1] - lp.state.pitch_rad)
        rates.append(v[4] - lp.state.q_rad_s)
    lp.close()
    errs = np.abs(np.array(errs[500:]))
    assert errs.max() < math.radians(0.5)
    assert 1e-4 < np.std(rates) < 0.05  # rad/s: the IMU's noise is there, and not absurd


def test_realistic_scenarios_load_and_fly() -> None:
    for name in ("realistic-step", "realistic-gust"):
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        res = run_inprocess(sc, make_controller(sc, "adrc"))
        assert not res.diverged, res.reason
        assert "realism" not in res.reason


def test_realistic_gust_fixed_adrc_is_flagged_before_the_rotor_loss() -> None:
    """realistic-gust: the paper's fixed ADRC oscillates (3.3 deg at 7.3 Hz, as on realistic-step)
    in the quiet window between the second step's settling (3 s) and the rotor loss (3.5 s); the
    settled-from-the-last-step window alone (3-5 s, half of it the loss and its recovery) missed it."""
    sc = load_scenario(ROOT / "scenarios" / "realistic-gust.toml")
    res = run_inprocess(sc, make_controller(sc, "adrc"))
    assert res.breaks_s == ((1.0, 1.5), (3.5, 3.5))
    o = res.summary()["oscillation"]["pitch"]
    assert o["detected"], o
    assert o["amplitude_deg"] > 2.0 and 6.0 < o["frequency_hz"] < 9.0  # measured: 3.28 deg, 7.3 Hz
    assert o["window_s"][0] == pytest.approx(3.0, abs=2e-3) and o["window_s"][1] == pytest.approx(3.5, abs=2e-3)


def test_summary_flags_the_oscillating_constant_and_not_the_papers_adrc() -> None:
    """slow-rotors: b 18, w_c 45 rings for the whole flight (issue 17's table), b 12, w_c 22.2 settles."""
    import dataclasses

    from sitl_bridge.core.controller import AdrcGains, AttitudeController, ControllerSpec

    sc = load_scenario(ROOT / "scenarios" / "slow-rotors.toml")
    fixed = run_inprocess(sc, make_controller(sc, "adrc")).summary()
    gains = dataclasses.replace(AdrcGains(), b_roll=18.0, b_pitch=18.0, wc_roll_rad_s=45.0, wc_pitch_rad_s=45.0)
    spec = ControllerSpec("adrc", gains)
    ring = run_inprocess(sc, AttitudeController(spec, sc.sim.control_dt_s)).summary()
    assert not fixed["oscillation"]["pitch"]["detected"]
    assert ring["oscillation"]["pitch"]["detected"]
    assert ring["oscillation"]["pitch"]["amplitude_deg"] > 1.0
    assert ring["effort"]["du_dt_rms"]["pitch"] > 5 * fixed["effort"]["du_dt_rms"]["pitch"]
    assert fixed["effort"]["time_at_motor_limit"] == 0.0 < ring["effort"]["time_at_motor_limit"]


def test_the_scenarios_own_controller_flies_unless_the_command_line_says_otherwise(tmp_path: Path) -> None:
    """Issue 18 item 4: slow-rotors names adrc, so adrc flies; a scenario naming none gets the best available."""
    from sitl_bridge.builders import controller_reason, gate_verdict, resolve_controller

    sc = load_scenario(ROOT / "scenarios" / "slow-rotors.toml")
    assert sc.controller.named
    assert resolve_controller(sc, None, None).name == "adrc"
    assert "scenario's [controller]" in controller_reason(sc, None, None)
    assert resolve_controller(sc, "pid", None).name == "pid" and controller_reason(sc, "pid", None) == "--controller"
    unnamed = scenario_from_dict({k: v for k, v in BASE.items() if k != "controller"}, "t.toml")
    assert not unnamed.controller.named
    verdict = gate_verdict()  # the best available: the shipped policy unless its card says it failed the gates
    expect = "adrc" if verdict is not None and verdict["verdict"] == "fail" else "ddpg-adrc"
    assert resolve_controller(unnamed, None, None).name == expect
