"""Metrics known answers, profiles, frames and the purity of the core package."""

import math
import subprocess
import sys

import numpy as np
import pytest

from sitl_bridge.core.frames import (
    euler_to_quat,
    euler_to_quat_array,
    quat_error_angle,
    quat_to_euler,
    quat_to_euler_array,
    wrap_pi,
    wrap_pi_array,
)
from sitl_bridge.core.metrics import paper_metrics, rewards, step_reward, tracking_metrics
from sitl_bridge.core.profiles import StepsCommand, SweepCommand, TorqueWindow


def test_metrics_of_a_constant_error_are_closed_form():
    dt, T, e = 1e-3, 2.0, 0.1
    t = np.arange(int(T / dt)) * dt
    m = tracking_metrics(t, np.full_like(t, e), dt)
    assert m.iae == pytest.approx(e * T, rel=1e-9)
    assert m.itae == pytest.approx(e * T * T / 2, rel=1e-3)
    assert m.itse == pytest.approx(e * e * T * T / 2, rel=1e-3)
    p = paper_metrics(t, np.full_like(t, e), dt)
    assert p.iae == pytest.approx(e * 2000, rel=1e-9)  # a sum over 2000 samples


def test_reward_bonuses_and_penalty():
    small = math.radians(0.4)
    mid = math.radians(0.8)
    assert step_reward(0.0, small, 0.0) == pytest.approx(5.0 - small)
    assert step_reward(0.0, mid, 0.0) == pytest.approx(3.0 - mid)
    assert step_reward(0.0, 0.1, 0.0) == pytest.approx(-0.1)
    assert step_reward(0.0, 0.1, 0.0, terminated=True) == pytest.approx(-1000.1)
    e = np.array([[0.0, small, 0.0], [0.0, mid, 0.0], [0.03, 0.04, 0.0]])
    assert rewards(e) == pytest.approx([5.0 - small, 3.0 - mid, -0.05])


def test_profiles():
    t = np.arange(0, 5, 1e-3)
    c = StepsCommand(1, ((0.0, 0.2), (2.0, 0.1))).evaluate(t)
    assert c[0] == 0.2 and c[1999] == 0.2 and c[2000] == 0.1
    s = SweepCommand(1, 0.0, 5.0, 0.1, 2.0, 0.2).evaluate(t)
    assert np.max(np.abs(s)) == pytest.approx(0.2, abs=1e-4)
    # instantaneous frequency at the end is f1: zero crossings get denser
    w = TorqueWindow(1.0, 1.5, "one-minus-cosine", (0.0, 0.1, 0.0)).evaluate(t)
    assert w[:, 1].max() == pytest.approx(0.1, abs=1e-6) and w[1250, 1] == pytest.approx(0.1)
    assert w[999, 1] == 0.0 and w[1500, 1] == 0.0
    st = TorqueWindow(1.0, 1.5, "step", (0.0, 0.1, 0.0)).evaluate(t)
    assert st[:, 1].sum() * 1e-3 == pytest.approx(0.05)


def test_frames_round_trip_and_wrap():
    rng = np.random.default_rng(0)
    for _ in range(200):
        e = (rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        assert quat_to_euler(*euler_to_quat(*e)) == pytest.approx(e, abs=1e-12)
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(0.5) == 0.5
    # pitch 10 deg nose up: body x axis points up in NED (negative down component)
    qw, qx, qy, qz = euler_to_quat(0.0, math.radians(10), 0.0)
    assert qy > 0 and qx == 0 and qz == 0


def test_array_frames_are_the_scalar_ones_per_row():
    rng = np.random.default_rng(5)
    e = np.column_stack([rng.uniform(-3, 3, 500), rng.uniform(-1.5, 1.5, 500), rng.uniform(-3.1, 3.1, 500)])
    q = euler_to_quat_array(e)
    for row, qr in zip(e, q):
        want = np.array(euler_to_quat(*row))
        assert np.allclose(qr, want if want[0] >= 0 else -want, atol=1e-15)  # the array version keeps w >= 0
    assert np.allclose(quat_to_euler_array(q), [quat_to_euler(*r) for r in q], atol=1e-14)
    a = rng.uniform(-20, 20, 500)
    assert np.allclose(wrap_pi_array(a), [wrap_pi(v) for v in a], atol=1e-13)
    assert wrap_pi_array(np.pi) == pytest.approx(np.pi) and wrap_pi_array(-np.pi) == pytest.approx(np.pi)
    # the angle between two attitudes: a pure yaw of 0.3 rad, sign-invariant
    q0, q1 = euler_to_quat_array([[0.0, 0.0, 0.0]]), euler_to_quat_array([[0.0, 0.0, 0.3]])
    assert quat_error_angle(q0, q1)[0] == pytest.approx(0.3) and quat_error_angle(q0, -q1)[0] == pytest.approx(0.3)


def test_core_imports_no_io_libraries():
    code = (
        "import sys, sitl_bridge.core.controller, sitl_bridge.core.metrics, sitl_bridge.core.profiles;"
        "bad = [m for m in ('jsbsim', 'pymavlink', 'torch', 'matplotlib') if m in sys.modules];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
