"""The simulator process's written-out FDM step against QuadrotorFDM.advance."""

from __future__ import annotations

import math
import random

import pytest

from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.transport.sim_process import fdm_advance


@pytest.mark.parametrize("n_sub", [1, 3])
def test_fdm_advance_is_fdm_advance_bit_for_bit(n_sub: int) -> None:
    ref, fdm = QuadrotorFDM(), QuadrotorFDM()
    try:
        a = ref.reset()
        b = fdm.reset()
        assert a == b
        advance = fdm_advance(fdm, n_sub)
        r = random.Random(21)
        hover = ref.hover_rotor_rad_s
        wrapped = 0
        for k in range(600):
            if k % 100 == 0:  # a disturbance, so the attitude (and yaw past pi) moves
                tq = (r.uniform(-0.05, 0.05), r.uniform(-0.05, 0.05), r.uniform(-0.2, 0.2))
                ref.set_disturbance_torque(*tq)
                fdm.set_disturbance_torque(*tq)
            motors = tuple(hover * r.uniform(0.95, 1.05) for _ in range(4))
            a = ref.advance(*motors, n_sub)
            b = advance(*motors)
            assert type(b) is type(a)
            assert all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b)), k
            wrapped += b.yaw_rad < 0.0  # JSBSim's yaw past pi, wrapped
        assert wrapped > 0
    finally:
        ref.close()
        fdm.close()
