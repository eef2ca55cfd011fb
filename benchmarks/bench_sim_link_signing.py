"""What the simulator link's authentication costs a lockstep step, beside the HIL framing it protects.

Each figure is the best of 3000 short runs of 200 calls (on a loaded machine the best of many
short runs is the least disturbed), in one process: the simulator signs its state and checks
the answer, the autopilot checks the state and signs its answer
(:class:`~sitl_bridge.transport.signing.FrameSigner`, streams already known: the steady
state of a flight). Printed beside: packing and decoding the same messages
(:mod:`~sitl_bridge.transport.hil_frames`), measured in the same run.

Usage: ``python benchmarks/bench_sim_link_signing.py``. The lockstep figure with and without
authentication is ``bench_mavlink.py``'s (authentication rows).
"""

from __future__ import annotations

import timeit

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.types import VehicleState
from sitl_bridge.transport import hil_frames, signing, wire

KEY = b"k" * 32
ST = VehicleState(0.0, 1.0, 2.0, -10.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03,
                  0.0, 0.0, -9.8, 528.0, 528.0, 528.0, 528.0, 10.0)  # fmt: skip


def _signer(sysid: int, compid: int) -> tuple[signing.FrameSigner, mavlink.MAVLink]:
    mav = mavlink.MAVLink(None, sysid, compid)
    wire.install_signing(mav, KEY)
    return signing.FrameSigner(mav), mav


def _best_us(f, n: int = 200) -> float:
    return min(timeit.repeat(f, number=n, repeat=3000)) / n * 1e6


def main() -> None:
    sim, simm = _signer(1, 51)
    ap, apm = _signer(1, 1)
    state = hil_frames.pack_state(ST, 7, 1, 51)
    act = hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1)
    s_state, s_act = sim.sign(state), ap.sign(act)
    apm.signing.stream_timestamps[(0, 1, 51)] = 1  # steady state: the streams known
    simm.signing.stream_timestamps[(0, 1, 1)] = 1
    assert ap.check(s_state)[0] == state and sim.check(s_act)[0] == act
    t = _best_us
    r = {
        "sign state (sim)": t(lambda: sim.sign(state)),
        "check state (autopilot)": t(lambda: ap.check(s_state)),
        "sign actuators (autopilot)": t(lambda: ap.sign(act)),
        "check actuators (sim)": t(lambda: sim.check(s_act)),
    }
    ref = {
        "pack state": t(lambda: hil_frames.pack_state(ST, 7, 1, 51)),
        "decode state": t(lambda: hil_frames.decode_state_datagram(state)),
        "pack actuators": t(lambda: hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1)),
        "decode actuators": t(lambda: hil_frames.decode_actuators_datagram(act)),
    }
    for k, v in {**r, **ref}.items():
        print(f"{k:28s} {v:6.2f} us")
    print(f"signing, per step            {sum(r.values()):6.2f} us; the HIL framing it protects {sum(ref.values()):6.2f} us")


if __name__ == "__main__":
    main()
