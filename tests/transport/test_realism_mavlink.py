"""Realism through the MAVLink processes: the IMU in HIL_SENSOR, the estimator in the autopilot, the battery.

Lockstep runs (real processes, real UDP) must equal the in-process loop bit for bit with the
models on; the battery reaches a real pymavlink ground station.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario, scenario_from_dict
from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.types import VehicleState
from sitl_bridge.loop import run_inprocess
from sitl_bridge.stages import ControllerStage
from sitl_bridge.transport import codec, hil_frames, telemetry, wire
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.autopilot import Autopilot

ROOT = Path(__file__).resolve().parents[2]
_F32X6 = struct.Struct("<6f")


def _f32(values) -> tuple[float, ...]:
    return _F32X6.unpack(_F32X6.pack(*values))


def _state(r: random.Random) -> VehicleState:
    return VehicleState(
        r.uniform(0, 100), r.uniform(-500, 500), r.uniform(-500, 500), r.uniform(-100, 0),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-5, 5),
        *euler_to_quat(r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-3, 3)),
        0.0, 0.0, 0.0, r.uniform(-3, 3), r.uniform(-3, 3), r.uniform(-3, 3),
        r.uniform(-20, 20), r.uniform(-20, 20), r.uniform(-30, 5), 0.0, 0.0, 0.0, 0.0, r.uniform(0, 100),
    )  # fmt: skip


# ---------------------------------------------------------------- HIL_SENSOR with the IMU


@pytest.mark.parametrize("new", [True, False])
def test_pack_state_with_an_imu_sample_is_pymavlinks_hil_sensor_of_that_sample(new: bool) -> None:
    r = random.Random(5)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    for k in range(100):
        s = _state(r)
        imu = tuple(r.uniform(-3, 3) for _ in range(3)) + tuple(r.uniform(-15, 15) for _ in range(3))
        hsq, sensor = wire.encode_state(s)
        sensor.xgyro, sensor.ygyro, sensor.zgyro, sensor.xacc, sensor.yacc, sensor.zacc = imu
        sensor.fields_updated = codec.HIL_SENSOR_FIELDS_ALL if new else codec.HIL_SENSOR_FIELDS_IMU_HELD
        mav.seq = k
        ref = hsq.pack(mav)
        mav.seq = k + 1
        ref += sensor.pack(mav)
        data = hil_frames.pack_state(s, k, 1, 51, imu=imu, imu_new=new)
        assert data == ref
        # the lean decoding reads the sample back as float32, and pymavlink's message says the same
        t_us, observed = hil_frames.decode_state_datagram(data)
        fields, sample = hil_frames.imu_of_state_datagram(data)
        assert sample == _f32(imu)
        assert bool(fields & codec.HIL_SENSOR_UPDATED_IMU) is new
        assert fields & ~codec.HIL_SENSOR_UPDATED_IMU == codec.HIL_SENSOR_FIELDS_ALL & ~codec.HIL_SENSOR_UPDATED_IMU
        parsed = mavlink.MAVLink(None)
        msgs = parsed.parse_buffer(data)
        assert hil_frames.imu_of_sensor_message(msgs[1]) == (fields, sample)
        # HIL_STATE_QUATERNION keeps the truth: the decoded rates are the state's, not the IMU's
        assert observed.p_rad_s == _f32((s.p_rad_s, 0, 0, 0, 0, 0))[0]


def test_imu_of_state_datagram_zero_fills_a_cut_payload() -> None:
    q = euler_to_quat(0.1, -0.2, 0.3)
    hsq = [123456, *q, 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, 6, 7, 8, 9, 1000, 11]
    sensor = [123456, 1.0, 2.0, 3.0, 0.5, -0.25, 0.125, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0, 0, 0]
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    data = mavlink.MAVLink_hil_state_quaternion_message(*hsq[:1], hsq[1:5], *hsq[5:]).pack(mav)
    data += mavlink.MAVLink_hil_sensor_message(*sensor).pack(mav)
    assert data[data[1] + 13] < hil_frames.HIL_SENSOR.size - 5  # the cut reaches into fields_updated
    assert hil_frames.decode_state_datagram(data) is not None
    assert hil_frames.imu_of_state_datagram(data) == (0, (0.5, -0.25, 0.125, 1.0, 2.0, 3.0))


# ---------------------------------------------------------------- the battery on the wire


def test_battery_status_round_trips_through_pymavlink_and_names_the_charge_state() -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=51)
    expect = {0.5: mavlink.MAV_BATTERY_CHARGE_STATE_OK, 0.1: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
              0.06: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL, 0.02: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}  # fmt: skip
    for remaining, state in expect.items():
        b = telemetry.BatteryReading(15.437, 12.34, 0.0871, remaining)
        msg = mavlink.MAVLink(None).parse_buffer(telemetry.battery_status(b).pack(mav))[0]
        assert msg.voltages[0] == 15437 and msg.voltages[1:] == [65535] * 9  # the pack in cell 0
        assert msg.current_battery == 1234 and msg.current_consumed == 87 and msg.charge_state == state
        back = telemetry.battery_from_message(msg)
        assert back.voltage_v == pytest.approx(15.437) and back.current_a == pytest.approx(12.34)
        assert back.consumed_ah == pytest.approx(0.087) and back.remaining == pytest.approx(round(remaining * 100) / 100)
    # above 65.534 V cell 1 holds the rest (MAVLink's rule), and it reads back
    high = mavlink.MAVLink(None).parse_buffer(telemetry.battery_status(telemetry.BatteryReading(70.0, 1, 0, 1)).pack(mav))[0]
    assert high.voltages[:2] == [65534, 4466] and telemetry.battery_from_message(high).voltage_v == pytest.approx(70.0)
    # no usable voltage or remaining charge: refused
    bad = telemetry.battery_status(b)
    bad.voltages = [65535] * 10
    assert telemetry.battery_from_message(bad) is None
    bad = telemetry.battery_status(b)
    bad.battery_remaining = -1
    assert telemetry.battery_from_message(bad) is None


def test_the_autopilot_reports_the_simulators_battery_and_counts_a_bad_one() -> None:
    sc = load_scenario("realistic-step")
    ap = Autopilot(ControllerStage(sc, make_controller(sc, "adrc")))
    st = ap.sys_status()
    assert st.current_battery == -1 and st.battery_remaining == -1  # nothing known yet
    assert ap._message_by_id(mavlink.MAVLINK_MSG_ID_BATTERY_STATUS) is None  # REQUEST_MESSAGE: unsupported
    ap.on_battery(telemetry.battery_status(telemetry.BatteryReading(15.9, 11.5, 0.2, 0.96)))
    st = ap.sys_status()
    assert (st.voltage_battery, st.current_battery, st.battery_remaining) == (15900, 1150, 96)
    before = ap.dropped_count()
    bad = telemetry.battery_status(telemetry.BatteryReading(15.9, 11.5, 0.2, 0.96))
    bad.voltages = [0] * 10
    ap.on_battery(bad)
    assert ap.dropped_count() == before + 1 and ap.sys_status().voltage_battery == 15900  # the last good one stays


# ---------------------------------------------------------------- both sides without sockets


@pytest.mark.parametrize("name", ["realistic-gust", "estimator-on-a-250-hz-imu"])
def test_the_two_sides_over_the_wire_bytes_fly_the_in_process_flight(name: str) -> None:
    """The simulator's packing and the autopilot's decoding and view, chained in one process
    (the bytes a lockstep step carries, no sockets): the same states and rotor commands as the loop."""
    from sitl_bridge.stages import SimulatorStage
    from sitl_bridge.transport.sim_process import battery_reading

    sc = dataclasses.replace(_scenario(name), duration_s=0.4)
    ref = run_inprocess(sc, make_controller(sc, "adrc")).trace
    stage = SimulatorStage(sc)
    state = stage.reset()
    ap = Autopilot(ControllerStage(sc, make_controller(sc, "adrc")))
    v = stage.vehicle
    battery = v.actuators.battery if v.actuators is not None else None
    mav, parser = mavlink.MAVLink(None, 1, 51), mavlink.MAVLink(None)
    sent = 0
    for k in range(sc.n_control_steps):
        assert state.pitch_rad == ref["pitch_rad"][k] and state.t_s == ref["t_s"][k]
        if battery is not None and k % 100 == 0:
            ap.on_battery(parser.parse_buffer(telemetry.battery_status(battery_reading(battery)).pack(mav))[0])
        data = hil_frames.pack_state(state, k, 1, 51, imu=v.sensor, imu_new=v.samples != sent)
        sent = v.samples
        t_us, observed = hil_frames.decode_state_datagram(data)
        out = ap.on_state(t_us, observed, hil_frames.imu_of_state_datagram(data))
        _, motors = hil_frames.decode_actuators_datagram(hil_frames.pack_actuators(t_us, out.motor_rad_s, True, k, 1, 1))
        assert motors == tuple(ref[f"motor{i}_cmd_rad_s"][k] for i in range(1, 5)), k
        state = stage.plant(k, k * sc.sim.control_dt_s, motors)
    if battery is not None:  # and the autopilot knows the pack: hover draw from a full 4S
        assert 15.0 < ap.battery.voltage_v < 16.8 and ap.battery.current_a > 5.0
    stage.close()


# ---------------------------------------------------------------- lockstep equals in-process


BASE = {
    "name": "t",
    "duration_s": 1.5,
    "seed": 4,
    "sim": {"initial_altitude_m": 10.0},
    "command": [{"axis": "pitch", "steps": [[0.0, 10.0], [0.8, 8.0]]}],
    "disturbance": [{"start_s": 0.5, "end_s": 0.7, "shape": "step", "torque_nm": [0.05, 0.2, 0.0]}],
    "controller": {"name": "adrc", "wc": 22.2, "b": 12.0},
}
GYRO_STEP = [{"t_s": 0.6, "kind": "gyro_bias", "vector": [0.0, 0.02, 0.0]}]
VARIANTS = {
    "imu-only": {"imu": {}, "event": GYRO_STEP},
    "imu-and-estimator-only": {"imu": {}, "estimator": {}},
    "estimator-on-a-250-hz-imu": {"imu": {"sample_rate_hz": 250}, "estimator": {}, "event": GYRO_STEP},
}


def _scenario(name: str):
    if name in VARIANTS:
        return scenario_from_dict({**BASE, "realism": VARIANTS[name]}, f"{name}.toml")
    sc = load_scenario(name)
    return sc if name == "realistic-gust" else dataclasses.replace(sc, duration_s=2.5)


def _identical(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for col in a:
        x, y = np.asarray(a[col]), np.asarray(b[col])
        assert x.shape == y.shape, col
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), (col, np.flatnonzero(~((x == y) | (np.isnan(x) & np.isnan(y))))[:5])
        else:
            assert np.array_equal(x, y), col


@pytest.mark.slow
@pytest.mark.parametrize("name", ["realistic-step", "realistic-gust", *VARIANTS])
def test_lockstep_with_realism_equals_inprocess_bit_for_bit(name: str) -> None:
    from sitl_bridge.transport.sitl import run_lockstep

    sc = _scenario(name)
    assert sc.realism.imu is not None
    ctrl = "pid" if name == "imu-only" else "adrc"  # the ADRC reads no rates: the PID flies on the noisy gyro
    ref = run_inprocess(sc, make_controller(sc, ctrl))
    res = run_lockstep(sc, ctrl)
    assert res.transport == "mavlink-lockstep" and res.extra["missing_controller_rows"] == 0
    assert len(res.trace["t_s"]) == sc.n_control_steps
    _identical(ref.trace, res.trace)
    # the models really act: the noisy, estimated flight is not the ideal one
    ideal = run_inprocess(dataclasses.replace(sc, realism=type(sc.realism)()), make_controller(sc, ctrl))
    assert not np.array_equal(ideal.trace["u_pitch"], res.trace["u_pitch"])


@pytest.mark.slow
def test_lockstep_with_realism_and_datagram_loss_still_equals() -> None:
    """Re-sent states (duplicates) must not count as new IMU samples for the estimator."""
    from sitl_bridge.transport.sim_process import SimOptions
    from sitl_bridge.transport.sitl import run_lockstep

    sc = _scenario("estimator-on-a-250-hz-imu")
    ref = run_inprocess(sc, make_controller(sc, "adrc"))
    res = run_lockstep(sc, "adrc", tx_loss=0.03, sim_options=SimOptions(resend_timeout_s=0.002))
    assert res.extra["controller_report"]["duplicates"] > 0
    _identical(ref.trace, res.trace)


@pytest.mark.slow
def test_run_transport_mavlink_flies_realistic_step(tmp_path: Path) -> None:
    from sitl_bridge.cli import main

    assert main(["run", "realistic-step", "--transport", "mavlink", "--out", str(tmp_path / "mavlink")]) == 0
    assert main(["run", "realistic-step", "--out", str(tmp_path / "inprocess")]) == 0
    over, ref = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("mavlink", "inprocess"))
    assert over["transport"] == "mavlink-lockstep" and ref["transport"] != over["transport"]
    assert over["metrics"] == ref["metrics"]  # the same flight, the same figures
    assert (tmp_path / "mavlink" / "trace.csv").read_text() == (tmp_path / "inprocess" / "trace.csv").read_text()


# ---------------------------------------------------------------- up: the battery at a ground station


@pytest.mark.slow
def test_up_with_the_realistic_battery_reports_it_to_a_pymavlink_ground_station(tmp_path: Path) -> None:
    # The preset's delay, IMU, actuators and battery, hovering in LOITER. Not its estimator: with the
    # estimator and these actuators the paper's fixed ADRC oscillates (README, Realism: realistic-step
    # 3.4 deg at 7.3 Hz), and in LOITER the saturating rotors climb the vehicle: no hover to weigh.
    preset = (ROOT / "scenarios" / "presets" / "realistic.toml").read_text()
    sc_file = tmp_path / "battery-hover.toml"
    sc_file.write_text('name = "battery-hover"\nduration_s = 60.0\nseed = 0\n[sim]\ninitial_altitude_m = 10.0\n'
                       '[controller]\nname = "adrc"\nwc = 22.2\nb = 12.0\n'
                       + preset.replace("[realism.estimator]\n", ""))  # fmt: skip
    gcs_port, sim_port = free_udp_port(), free_udp_port()
    out = tmp_path / "up"
    cmd = [sys.executable, "-m", "sitl_bridge", "up", str(sc_file), "--no-pilot",
           "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--sim-port", str(sim_port), "--speed", "2",
           "--duration", "60", "--out", str(out), "--controller", "adrc"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        os.environ["MAVLINK20"] = "1"
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190,
                                         dialect="common")  # fmt: skip
        batteries, statuses = [], []
        t_end = time.monotonic() + 60.0
        while (len(batteries) < 4 or len(statuses) < 2) and time.monotonic() < t_end:
            m = gcs.recv_match(type=["BATTERY_STATUS", "SYS_STATUS"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "BATTERY_STATUS":
                batteries.append(m)
            elif m.battery_remaining != -1 and m.current_battery != 0:  # SYS_STATUS once the autopilot has had a
                statuses.append(m)  # reading of the flying pack (before: unknown; at rest before the first step: no load)
        assert len(batteries) >= 4 and len(statuses) >= 2, (len(batteries), len(statuses))
        bat = NOMINAL
        for n, m in enumerate(batteries):
            v, i = m.voltages[0] * 1e-3, m.current_battery * 1e-2
            if n == 0 and i == 0.0:  # the reading before the first step: the full pack at rest
                assert v == pytest.approx(16.8, abs=1e-3) and m.current_consumed == 0
                continue
            # hover of the 1.4 kg quad: 4 C_M w^3 at w = sqrt(m g / 4 C_T), over the 0.7 efficiency
            w = math.sqrt(bat.mass_kg * 9.81 / (4 * bat.ct_n_per_rad2_s2))
            p_el = 4 * bat.cm_nm_per_rad2_s2 * w**3 / 0.7
            assert v * i == pytest.approx(p_el, rel=0.25), (v, i, p_el)
            # a full 4S pack (16.8 V open circuit) sagging by R I = 0.04 ohm x I
            assert v + 0.04 * i == pytest.approx(16.8, abs=0.1), (v, i)
            assert m.battery_remaining in (99, 100) and m.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK
            assert m.type == mavlink.MAV_BATTERY_TYPE_LIPO
        consumed = [m.current_consumed for m in batteries]
        assert consumed == sorted(consumed) and consumed[-1] > consumed[0]  # the charge used grows
        for st in statuses:  # SYS_STATUS carries the same pack
            assert 15000 < st.voltage_battery < 16800 and 500 < st.current_battery < 2000
            assert st.battery_remaining in (99, 100)
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        assert proc.returncode == 0, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


@pytest.mark.slow
def test_lockstep_with_a_payload_picked_up_and_dropped_equals_inprocess_bit_for_bit() -> None:
    """The payload events act in the simulator process (its plant step), as in process."""
    from sitl_bridge.transport.sitl import run_lockstep

    events = [{"t_s": 0.3, "kind": "payload", "mass_kg": 0.3, "offset_m": [0.05, -0.02, 0.0]},
              {"t_s": 1.0, "kind": "payload", "mass_kg": 0.0}]  # fmt: skip
    sc = scenario_from_dict({**BASE, "realism": {"event": events}}, "payload.toml")
    ref = run_inprocess(sc, make_controller(sc, "adrc"))
    res = run_lockstep(sc, "adrc")
    assert res.transport == "mavlink-lockstep" and res.extra["missing_controller_rows"] == 0
    _identical(ref.trace, res.trace)
    ideal = run_inprocess(dataclasses.replace(sc, realism=type(sc.realism)()), make_controller(sc, "adrc"))
    assert not np.array_equal(ideal.trace["pitch_rad"], res.trace["pitch_rad"])
