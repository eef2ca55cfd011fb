"""The work of a lockstep step on both sides, without the sockets: realistic preset against ideal.

One control step as the two processes do it, chained in one process: the simulator packs
HIL_STATE_QUATERNION + HIL_SENSOR (with the realistic preset: the IMU sample in HIL_SENSOR,
and every 100 steps a BATTERY_STATUS packed, parsed by pymavlink and taken in by the
autopilot), the autopilot decodes it (and the IMU sample), builds its view (the estimator) and
runs the controller, packs HIL_ACTUATOR_CONTROLS; the simulator decodes it, records its row and
steps the plant (delay, actuators, battery, JSBSim, IMU). What is left out -- the two UDP
round-trip halves and the process switches -- is the same with and without realism.

Wall time: ``--scenarios`` interleaved, best of ``--repeats`` (a loaded machine moves every
figure; compare within one run). Instruction counts (exact on a shared machine): run one
scenario under callgrind, only the measured steps collected::

    valgrind --tool=callgrind --dump-instr=no --toggle-collect=builtin_sum \\
        python benchmarks/bench_lockstep_work.py --scenarios realistic-step --repeats 1

and divide the total by ``--steps``.
"""

from __future__ import annotations

import argparse
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.builders import make_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.results import Recorder
from sitl_bridge.stages import ControllerStage, SimulatorStage
from sitl_bridge.transport import hil_frames, telemetry
from sitl_bridge.transport.autopilot import Autopilot
from sitl_bridge.transport.sim_process import battery_reading


def steps(name: str, controller: str, warm: int, n: int) -> float:
    """Seconds for ``n`` chained lockstep steps of scenario ``name`` after ``warm`` unmeasured ones."""
    sc = load_scenario(name)
    stage = SimulatorStage(sc)
    ap = Autopilot(ControllerStage(sc, make_controller(sc, controller)))
    rec = Recorder()
    v = stage.vehicle
    imu_on = v is not None and v.imu is not None
    battery = v.actuators.battery if v is not None and v.actuators is not None else None
    mav, parser = mavlink.MAVLink(None, 1, 51), mavlink.MAVLink(None)
    dt = sc.sim.control_dt_s
    st = {"state": stage.reset(), "sent": 0}
    pack, decode, imu_of = hil_frames.pack_state, hil_frames.decode_state_datagram, hil_frames.imu_of_state_datagram
    pack_act, decode_act = hil_frames.pack_actuators, hil_frames.decode_actuators_datagram

    def step(k: int) -> int:
        state = st["state"]
        if battery is not None and k % 100 == 0:
            for m in parser.parse_buffer(telemetry.battery_status(battery_reading(battery)).pack(mav)):
                ap.on_battery(m)
        if imu_on:
            samples = v.samples
            data = pack(state, k, 1, 51, imu=v.sensor, imu_new=samples != st["sent"])
            st["sent"] = samples
            t_us, observed = decode(data)
            out = ap.on_state(t_us, observed, imu_of(data))
        else:
            data = pack(state, k, 1, 51)
            t_us, observed = decode(data)
            out = ap.on_state(t_us, observed)
        _, motors = decode_act(pack_act(t_us, out.motor_rad_s, True, k, 1, 1))
        rec.record_sim(state, motors, stage.torque(k))
        st["state"] = stage.plant(k, k * dt, motors)
        return 0

    for k in range(warm):
        step(k)
    t0 = time.perf_counter()
    sum(step(k) for k in range(warm, warm + n))  # callgrind --toggle-collect=builtin_sum: only these
    dt_wall = time.perf_counter() - t0
    stage.close()
    return dt_wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["paper-step", "realistic-step"], help="the first is the baseline")
    ap.add_argument("--controller", default="adrc")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warm", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    best = {name: float("inf") for name in args.scenarios}
    for _ in range(args.repeats):
        for name in args.scenarios:
            best[name] = min(best[name], steps(name, args.controller, args.warm, args.steps))
    base = best[args.scenarios[0]]
    for name, t in best.items():
        print(f"{name:<24} {t / args.steps * 1e6:7.1f} us a step  ({100 * (t / base - 1):+.0f} % of {args.scenarios[0]})")
    print("target (issue 17, for run): the realistic preset at most +25 % a step")


if __name__ == "__main__":
    main()
