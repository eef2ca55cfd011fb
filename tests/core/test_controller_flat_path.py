"""The written-out ADRC step equals the composed one, bit for bit.

``AttitudeController._update_adrc`` repeats, for speed, what :meth:`AdrcAxis.update`,
:meth:`AltitudeHold.update`, :meth:`Mixer.mix_flat` and :meth:`AdrcAxis.set_applied` do. The
generic path of ``update`` calls those parts; this test flies both on the same inputs
(saturating steps, altitude hold and commanded collective, yaw across the wrap, gains
changed by a scheduler) so that a change to one of the parts cannot leave the written-out
copy behind unnoticed.
"""

from __future__ import annotations

import math
import random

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
