"""The in-process fast paths give exactly what the plain calls give.

``ScenarioLoop.fly`` (the loop of ``sitl-bridge run``, with the codec's rounding fused into the
FDM I/O) against ``ScenarioLoop.step`` (``quantize_state`` and ``QuadrotorFDM.advance`` called
one by one), and the packed :class:`Recorder` against the rows it is given.
"""

import dataclasses
import math

import numpy as np
import pytest

from sitl_bridge.builders import make_controller, resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.loop import ScenarioLoop
from sitl_bridge.results import COLUMN_INDEX, TRACE_COLUMNS, Recorder, read_rows


def _bits(a):
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _loop(name, ctrl, duration_s):
    sc = dataclasses.replace(load_scenario(name), duration_s=duration_s)
    return ScenarioLoop(sc, make_controller(sc, ctrl))


@pytest.mark.parametrize(("name", "ctrl"), [("three-axis", "adrc"), ("paper-gust", "pid"), ("heavy-payload", "adrc")])
def test_fly_equals_step_bit_for_bit(name, ctrl):
    a, b = _loop(name, ctrl, 1.5), _loop(name, ctrl, 1.5)
    ra, rb = Recorder(), Recorder()
    a.reset()
    b.reset()
    assert a.fly(700, ra) == ""  # in two pieces: the state carries over between calls
    assert a.fly(10_000, ra) == ""
    att = a.observed_attitude()  # from fly's last stretch (before observed() computes it anew)
    while not b.done:
        assert b.step(rb) == ""
    assert a.k == b.k == a.n_steps
    assert np.array_equal(_bits(ra.array()), _bits(rb.array()))
    assert np.array_equal(_bits(a.state), _bits(b.state))
    assert np.array_equal(_bits(a.observed()), _bits(b.observed()))
    assert att == a.observed_attitude() == b.observed_attitude() == tuple(b.observed()[11:14])
    assert a.controller.saturation_count == b.controller.saturation_count


def test_fly_with_the_shipped_policy_equals_step_bit_for_bit():
    """ddpg-adrc: the kernel calls the policy every step and takes its gains every 10 ms."""
    sc = dataclasses.replace(load_scenario("paper-gust"), duration_s=1.2)
    a = ScenarioLoop(sc, resolve_controller(sc, "ddpg-adrc", None))
    b = ScenarioLoop(sc, resolve_controller(sc, "ddpg-adrc", None))
    ra, rb = Recorder(), Recorder()
    a.reset()
    b.reset()
    assert a.fly(333, ra) == ""
    assert a.fly(10_000, ra) == ""
    while not b.done:
        assert b.step(rb) == ""
    assert a.controller.scheduler.decisions == b.controller.scheduler.decisions > 100
    assert np.array_equal(_bits(ra.array()), _bits(rb.array()))
    assert len(set(ra.arrays()["b_pitch"].tolist())) > 10  # the gains did change
    assert a.controller.saturation_count == b.controller.saturation_count


def test_held_kernel_carries_over_and_step_ends_it():
    """fly(hold=True) in short stretches, a step() between them, equals step() throughout."""
    sc = dataclasses.replace(load_scenario("three-axis"), duration_s=1.0)
    a, b = ScenarioLoop(sc, make_controller(sc, "adrc")), ScenarioLoop(sc, make_controller(sc, "adrc"))
    ra, rb = Recorder(), Recorder()
    a.reset()
    b.reset()
    stretches = 0
    while not a.done:
        assert a.fly(7, ra, hold=True) == ""
        stretches += 1
        if stretches % 5 == 0 and not a.done:
            assert a.step(ra) == ""  # the per-step path in between: the kernel must be built again
    while not b.done:
        assert b.step(rb) == ""
    assert np.array_equal(_bits(ra.array()), _bits(rb.array()))
    assert np.array_equal(_bits(a.state), _bits(b.state))


def test_fly_stops_where_step_stops():
    sc = load_scenario("three-axis")
    sc = dataclasses.replace(sc, duration_s=2.0, sim=dataclasses.replace(sc.sim, divergence_deg=3.0))
    a, b = ScenarioLoop(sc, make_controller(sc, "adrc")), ScenarioLoop(sc, make_controller(sc, "adrc"))
    ra, rb = Recorder(), Recorder()
    a.reset()
    b.reset()
    reason_a = a.fly(a.n_steps, ra)
    reason_b = ""
    while not b.done and not reason_b:
        reason_b = b.step(rb)
    assert reason_a and reason_a == reason_b
    assert a.k == b.k < a.n_steps
    assert np.array_equal(_bits(ra.array()), _bits(rb.array()))


def _objects(i):
    f = float(i)
    s = VehicleState(*(f + j / 32 for j in range(25)))
    sp = AttitudeSetpoint(f + 0.1, f + 0.2, f + 0.3, None)
    out = ControlOutput((1.0, 2.0, 3.0, 4.0), f + 5, f + 6, f + 7, f + 8, (9.0, 10.0, 11.0), (12.0, 13.0, 14.0), (f, -f, 0.5))
    return s, sp, out, (f + 21, f + 22, f + 23, f + 24), (0.1, 0.2, -f)


def _row(s, sp, out, motors, dist):
    """The trace row as the list-of-tuples Recorder built it."""
    b, wc, z3 = out.b, out.wc, out.z3
    return (
        s.t_s, s.roll_rad, s.pitch_rad, s.yaw_rad, sp.roll_rad, sp.pitch_rad, sp.yaw_rad,
        s.p_rad_s, s.q_rad_s, s.r_rad_s, s.north_m, s.east_m, s.alt_m, s.vd_m_s,
        s.motor1_rad_s, s.motor2_rad_s, s.motor3_rad_s, s.motor4_rad_s, *motors, out.thrust_n,
        b[0], wc[0], z3[0], out.u_roll, b[1], wc[1], z3[1], out.u_pitch, b[2], wc[2], z3[2], out.u_yaw,
        dist[0], dist[1], dist[2],
    )  # fmt: skip


def test_recorder_rows_in_trace_layout(tmp_path):
    rec = Recorder()
    expect = []
    for i in range(40):
        s, sp, out, motors, dist = _objects(i)
        rec.record(s, sp, out, motors, dist)
        expect.append(_row(s, sp, out, motors, dist))
        rec.record_sim(s, motors, dist)
        row = list(_row(s, sp, out, motors, dist))
        for c in ("roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad", "thrust_n", "b_roll", "wc_roll", "z3_roll", "u_roll",
                  "b_pitch", "wc_pitch", "z3_pitch", "u_pitch", "b_yaw", "wc_yaw", "z3_yaw", "u_yaw"):  # fmt: skip
            row[COLUMN_INDEX[c]] = math.nan
        expect.append(tuple(row))
        rec.record_control(s.t_s, sp, out)
        row = [math.nan] * len(TRACE_COLUMNS)
        full = _row(s, sp, out, motors, dist)
        for c in ("t_s", "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad", "thrust_n", "b_roll", "wc_roll", "z3_roll",
                  "u_roll", "b_pitch", "wc_pitch", "z3_pitch", "u_pitch", "b_yaw", "wc_yaw", "z3_yaw", "u_yaw"):  # fmt: skip
            row[COLUMN_INDEX[c]] = full[COLUMN_INDEX[c]]
        expect.append(tuple(row))
    want = np.asarray(expect, dtype=float)
    assert len(rec) == len(expect)
    assert np.array_equal(_bits(rec.array()), _bits(want))
    assert set(rec.arrays()) == set(TRACE_COLUMNS)
    # streamed: what is recorded before and after stream_to reaches the file, spilled or not
    for spill in (False, True):
        r2 = Recorder()
        for i in range(10):
            r2.record(*_objects(i))
        path = tmp_path / f"rows-{spill}.bin"
        r2.stream_to(path, spill=spill)
        for i in range(10, 40):
            r2.record(*_objects(i))
        r2.flush()
        r2.record(*_objects(40))
        r2.close_stream()
        want2 = np.asarray([_row(*_objects(i)) for i in range(41)], dtype=float)
        assert np.array_equal(_bits(read_rows(path)), _bits(want2))
        assert np.array_equal(_bits(r2.array()), _bits(want2))
        assert len(r2) == 41
    r2.clear()
    assert len(r2) == 0 and r2.array().shape == (0, len(TRACE_COLUMNS))
