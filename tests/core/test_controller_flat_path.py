"""The written-out ADRC steps equal the composed one, bit for bit.

``AttitudeController._update_adrc`` repeats, for speed, what :meth:`AdrcAxis.update`,
:meth:`AltitudeHold.update`, :meth:`Mixer.mix_flat` and :meth:`AdrcAxis.set_applied` do. The
generic path of ``update`` calls those parts; these tests fly both on the same inputs
(saturating steps, altitude hold and commanded collective, yaw across the wrap, gains
changed by a scheduler) so that a change to one of the parts cannot leave the written-out
copy behind unnoticed.

:func:`~sitl_bridge.core.adrc_kernel.adrc_kernel` (the same step as a closure over the
controller's state) is flown beside ``update`` too, in stretches separated by its ``store``
(so a stale write-back or a constant not read again shows), with a scheduler that reads the
controller (as the extended observation does) and changes the gains of all three axes.
"""

from __future__ import annotations

import math
import random

import pytest

from sitl_bridge.core.adrc_kernel import adrc_kernel
from sitl_bridge.core.controller import AdrcGains, AttitudeController, ControllerSpec
from sitl_bridge.core.frames import euler_to_quat
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState


class _StepScheduler:
    """New (b, w_c) on roll and pitch every 7th step, yaw untouched (deterministic)."""

    def __init__(self) -> None:
        self.k = 0

    def gains(self, commands_rad, errors_rad):
        self.k += 1
        if self.k % 7:
            return None, None, None
        b = 12.0 + (self.k % 9)
        wc = 20.0 + (self.k % 26)
        return (b, wc), (b + 0.5, wc), None


def _state(rng: random.Random, t_s: float, yaw_rad: float) -> VehicleState:
    roll, pitch = rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)
    q = euler_to_quat(roll, pitch, yaw_rad)
    alt = rng.uniform(5.0, 15.0)
    return VehicleState(t_s, 0.0, 0.0, -alt, 0.0, 0.0, rng.uniform(-3, 3), *q, roll, pitch, yaw_rad,
                        rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-2, 2), 0.0, 0.0, -9.8,
                        math.nan, math.nan, math.nan, math.nan, alt)  # fmt: skip


def _pair(scheduled: bool) -> tuple[AttitudeController, AttitudeController]:
    spec = ControllerSpec(name="ddpg-adrc" if scheduled else "adrc", adrc=AdrcGains())
    out = []
    for _ in range(2):
        c = AttitudeController(spec, 0.001, scheduler=_StepScheduler() if scheduled else None)
        out.append(c)
    flat, composed = out
    assert flat._flat_adrc
    composed._flat_adrc = False  # the generic path: the parts themselves
    return flat, composed


def _fly(scheduled: bool, seed: int) -> None:
    rng = random.Random(seed)
    flat, composed = _pair(scheduled)
    s0 = _state(rng, 0.0, 3.0)
    for c in (flat, composed):
        c.reset(s0, alt_ref_m=10.0)
    yaw = 3.0
    for k in range(3000):
        yaw = (yaw + 0.003 + math.pi) % (2 * math.pi) - math.pi  # crosses +-pi repeatedly
        s = _state(rng, k * 0.001, yaw)
        thrust = None if (k // 500) % 2 == 0 else rng.uniform(0.0, 1.0)
        sp = AttitudeSetpoint(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-math.pi, math.pi), thrust)
        a, b = flat.update(s, sp), composed.update(s, sp)
        assert a == b, (k, a, b)
    assert flat.saturation_count == composed.saturation_count > 100  # the mixer's limits were exercised


def test_flat_adrc_equals_the_composed_step() -> None:
    _fly(scheduled=False, seed=1)


def test_flat_adrc_equals_the_composed_step_with_a_scheduler() -> None:
    _fly(scheduled=True, seed=2)


class _ReadingScheduler:
    """New gains on every axis every 7th step, from what it reads of the controller."""

    def __init__(self) -> None:
        self.k = 0
        self.controller: AttitudeController | None = None
        self.seen: list[tuple] = []
        self.held: tuple = (None, None, None)

    def gains(self, commands_rad, errors_rad):
        self.k += 1
        c = self.controller
        self.seen.append((tuple(errors_rad), c.saturation_count, *(a.eso.z3 for a in c.axes), *(a.u for a in c.axes)))
        if self.k % 7:
            # held: the same tuple object (as PolicyScheduler), or now and then an equal new one
            return self.held if self.k % 3 else tuple(self.held)
        b = 12.0 + (self.k % 9) + 1e-3 * abs(c.axes[1].eso.z3) % 1.0
        wc = 20.0 + (self.k % 26)
        yaw = (1.0 / 0.0118 + (self.k % 5), 8.0 + (self.k % 4)) if self.k % 2 else None
        self.held = ((b, wc), (b + 0.5, wc), yaw)
        return self.held


def _controller(scheduled: bool) -> AttitudeController:
    spec = ControllerSpec(name="ddpg-adrc" if scheduled else "adrc", adrc=AdrcGains())
    sched = _ReadingScheduler() if scheduled else None
    c = AttitudeController(spec, 0.001, scheduler=sched)
    if sched is not None:
        sched.controller = c
    return c


def _snapshot(c: AttitudeController) -> tuple:
    parts = []
    for a in c.axes:
        parts += [a.b, a.wc_rad_s, a.u, a._bu_prev, a._y_meas_prev, a._y_cont, a.eso.z1, a.eso.z2, a.eso.z3,
                  a.eso._wo, a.td.r, a.td.rdot]  # fmt: skip
    return (*parts, c.altitude.integral_m_s2, c.saturation_count)


@pytest.mark.parametrize(("scheduled", "seed"), [(False, 1), (True, 2)])
def test_kernel_equals_update(scheduled: bool, seed: int) -> None:
    rng = random.Random(seed)
    ref, fast = _controller(scheduled), _controller(scheduled)
    s0 = _state(rng, 0.0, 3.0)
    for c in (ref, fast):
        c.reset(s0, alt_ref_m=10.0)
    yaw = 3.0
    kernel = adrc_kernel(fast)
    for k in range(3000):
        if k and k % 577 == 0:  # a new stretch: write back, build again from the controller
            kernel.store()
            assert _snapshot(fast) == _snapshot(ref), k
            kernel = adrc_kernel(fast)
        yaw = (yaw + 0.003 + math.pi) % (2 * math.pi) - math.pi  # crosses +-pi repeatedly
        s = _state(rng, k * 0.001, yaw)
        thrust = None if (k // 500) % 2 == 0 else rng.uniform(0.0, 1.0)
        sp = AttitudeSetpoint(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(-math.pi, math.pi), thrust)
        out = ref.update(s, sp)
        flat = kernel.step(s.roll_rad, s.pitch_rad, s.yaw_rad, s.vd_m_s, s.alt_m, *sp)
        want = (*out.motor_rad_s, out.thrust_n, out.u_roll, out.u_pitch, out.u_yaw, *out.b, *out.wc, *out.z3)
        assert flat == want, (k, flat, want)
    kernel.store()
    assert _snapshot(fast) == _snapshot(ref)
    assert ref.saturation_count > 100  # the mixer's limits were exercised
    if scheduled:
        assert fast.scheduler.seen == ref.scheduler.seen  # it read the same controller every step
        assert ref.axes[2].b != AdrcGains().b_yaw  # yaw gains were changed too


def test_kernel_refuses_a_controller_without_the_flat_step() -> None:
    c = AttitudeController(ControllerSpec(name="pid"), 0.001)
    with pytest.raises(ValueError, match="no flat ADRC step"):
        adrc_kernel(c)
