"""Baselines the benchmarks measure in their own run: bare JSBSim stepping of the quadrotor."""

from __future__ import annotations

import time


def bare_jsbsim(n: int) -> float:
    """Seconds for ``n`` raw ``FGFDMExec.run()`` calls of the quadrotor model at hover."""
    from sitl_bridge.sim.fdm import QuadrotorFDM

    fdm = QuadrotorFDM()
    fdm.reset()
    w = fdm.hover_rotor_rad_s
    fdm.set_rotor_commands(w, w, w, w)
    run = fdm.jsbsim_exec.run
    t0 = time.perf_counter()
    for _ in range(n):
        run()
    dt = time.perf_counter() - t0
    fdm.close()
    return dt
