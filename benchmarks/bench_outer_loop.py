"""What the outer loops add to the autopilot's control step, in-process.

Run: ``.venv/bin/python benchmarks/bench_outer_loop.py [--steps N] [--repeats R]``. Times
:meth:`Autopilot.on_state` (no links, so no telemetry encoding) over a recorded hover state
sequence in two modes, interleaved in the same run: the baseline is OFFBOARD with an
attitude setpoint (the attitude ADRC alone, what ``up --pilot`` flies), against LOITER
(position hold: the PX4-style position/velocity controller at 100 Hz over the same ADRC).
Prints the fastest and the median per-step cost of each over the repeats and their
difference (target: at most 2 us); on a loaded machine the fastest repeat is the fair
figure (the other processes only ever add time).
"""

from __future__ import annotations

import argparse
import statistics
import time


def make(mode: str):
    from pymavlink.dialects.v20 import common as mavlink

    from sitl_bridge.builders import resolve_controller, with_duration
    from sitl_bridge.config import load_scenario
    from sitl_bridge.core.frames import euler_to_quat
    from sitl_bridge.stages import ControllerStage
    from sitl_bridge.transport.autopilot import Autopilot

    sc = with_duration(load_scenario("hover"), 3600.0)
    ap = Autopilot(ControllerStage(sc, resolve_controller(sc, "adrc", None)), [], setpoint_source="gcs",
                   params={"COM_SP_LOSS_T": 60.0})  # fmt: skip
    if mode == "attitude":
        q = euler_to_quat(0.0, 0.0, 0.0)
        ap._handle_setpoint(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b0100_0111, list(q), 0, 0, 0, 0))
    return ap


def states(n: int):
    """A hover flight's states (real JSBSim, the position hold flying), quantised as the link does."""
    from sitl_bridge.builders import with_duration
    from sitl_bridge.config import load_scenario
    from sitl_bridge.stages import SimulatorStage
    from sitl_bridge.transport import codec

    sc = with_duration(load_scenario("hover"), 3600.0)
    sim = SimulatorStage(sc)
    ap = make("loiter")
    s = sim.reset()
    out = []
    for k in range(n):
        obs = codec.quantize_state(s)
        out.append(obs)
        s = sim.advance(k, ap.on_state(k * 1000, obs).motor_rad_s)
    sim.close()
    return out


def time_mode(mode: str, seq) -> float:
    ap = make(mode)
    on_state = ap.on_state
    t0 = time.perf_counter()
    for k, s in enumerate(seq):
        on_state(k * 1000, s)
    return (time.perf_counter() - t0) / len(seq) * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--repeats", type=int, default=25)
    args = p.parse_args()
    seq = states(args.steps)
    res: dict[str, list[float]] = {"attitude": [], "loiter": []}
    for _ in range(args.repeats):
        for mode in res:
            res[mode].append(time_mode(mode, seq))
    print(f"Autopilot.on_state, {args.steps} steps x {args.repeats} repeats, us/step (fastest, median):")
    base, outer = res["attitude"], res["loiter"]
    print(f"  OFFBOARD attitude setpoint (baseline): {min(base):6.2f} {statistics.median(base):6.2f}")
    print(f"  LOITER, outer loops at 100 Hz:          {min(outer):6.2f} {statistics.median(outer):6.2f}")
    print(f"  added by the outer loops:              {min(outer) - min(base):+6.2f} "
          f"{statistics.median(outer) - statistics.median(base):+6.2f}  (target <= 2 us)")


if __name__ == "__main__":
    main()
