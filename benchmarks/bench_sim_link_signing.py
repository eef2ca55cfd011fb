"""What the simulator link's authentication costs a lockstep step, beside the HIL framing it protects.

Each figure is the best of 3000 short runs of 200 calls (on a loaded machine the best of many
short runs is the least disturbed), in one process: the simulator packs its state signed and
checks and decodes the answer, the autopilot checks and decodes the state and packs its
answer signed (:mod:`~sitl_bridge.transport.hil_frames` with
:class:`~sitl_bridge.transport.signing.FrameSigner`, streams already known: the steady state
of a flight), against the same four operations unsigned, measured in the same run.

Usage: ``python benchmarks/bench_sim_link_signing.py``. The lockstep figure with and without
authentication is ``bench_mavlink.py``'s (authentication rows).
"""

from __future__ import annotations

import timeit

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.types import VehicleState
from sitl_bridge.transport import hil_frames, signing, wire

KEY = b"k" * 32
MOTORS = (500.0,) * 4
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
    s_state = hil_frames.pack_state(ST, 7, 1, 51, signer=sim)
    s_act = hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1, signer=ap)
    state = hil_frames.pack_state(ST, 7, 1, 51)
    act = hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1)
    apm.signing.stream_timestamps[(0, 1, 51)] = 1  # steady state: the streams known
    simm.signing.stream_timestamps[(0, 1, 1)] = 1
    assert ap.verify(s_state) and sim.verify(s_act)
    assert hil_frames.decode_state_datagram(s_state, True) == hil_frames.decode_state_datagram(state)
    t = _best_us
    # one after the other in each round (a loaded machine moves every figure; the differences are the cost)
    signed = {
        "pack state, signed (sim)": t(lambda: hil_frames.pack_state(ST, 7, 1, 51, signer=sim)),
        "check + decode state (autopilot)": t(lambda: ap.verify(s_state) and hil_frames.decode_state_datagram(s_state, True)),
        "pack actuators, signed (autopilot)": t(lambda: hil_frames.pack_actuators(1000, MOTORS, True, 3, 1, 1, signer=ap)),
        "check + decode actuators (sim)": t(lambda: sim.verify(s_act) and hil_frames.decode_actuators_datagram(s_act, True)),
    }
    plain = {
        "pack state": t(lambda: hil_frames.pack_state(ST, 7, 1, 51)),
        "decode state": t(lambda: hil_frames.decode_state_datagram(state)),
        "pack actuators": t(lambda: hil_frames.pack_actuators(1000, (500.0,) * 4, True, 3, 1, 1)),
        "decode actuators": t(lambda: hil_frames.decode_actuators_datagram(act)),
    }
    for k, v in {**signed, **plain}.items():
        print(f"{k:36s} {v:6.2f} us")
    s, p = sum(signed.values()), sum(plain.values())
    print(f"HIL framing per step: signed {s:6.2f} us, unsigned {p:6.2f} us: authentication {s - p:+6.2f} us a step")


if __name__ == "__main__":
    main()
