"""MAVLink lockstep throughput against a bare UDP ping-pong, measured in the same run.

Three figures, each between two real processes over UDP on 127.0.0.1:

1. bare ping-pong: one small datagram each way, blocking receive (the floor of any
   two-process lockstep step);
2. transport lockstep: the simulator's and autopilot's MAVLink work only (encode
   HIL_STATE_QUATERNION + HIL_SENSOR, parse, decode, encode HIL_ACTUATOR_CONTROLS, parse,
   decode), fixed state, no physics, no controller;
3. full lockstep: ``run_lockstep`` of a scenario at 1 kHz (JSBSim + ADRC in their processes).

Prints steps/s, the real-time factor at 1 kHz, and each lockstep's ratio to the ping-pong.
Also the cost per step of streaming the record to disk as the run goes (issue 10: rows to a
RowLog every 0.25 s, tlog flushed every 0.25 s) against recording in memory only.
Usage: ``python benchmarks/bench_mavlink.py [--steps N] [--scenario NAME] [--flush-only]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import time

from sitl_bridge.transport.link import Link, free_udp_port

#: Busy-poll before blocking in the transport benchmark, s (helps on idle vCPUs, hurts under load).
SPIN_S = 0.0


def _pong(port: int, n: int) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    for _ in range(n + 1):
        data, addr = s.recvfrom(2048)
        s.sendto(data, addr)
    s.close()


def ping_pong(n: int) -> float:
    """Round trips per second of a 64-byte datagram between two processes."""
    port = free_udp_port()
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=_pong, args=(port, n))
    p.start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(10.0)
    payload = b"x" * 64
    while True:  # wait until the echo side is up
        s.sendto(payload, ("127.0.0.1", port))
        try:
            s.recvfrom(2048)
            break
        except TimeoutError:
            continue
    t0 = time.perf_counter()
    for _ in range(n):
        s.sendto(payload, ("127.0.0.1", port))
        s.recvfrom(2048)
    dt = time.perf_counter() - t0
    p.join(5)
    s.close()
    return n / dt


def _autopilot_echo(port: int, n: int) -> None:
    from sitl_bridge.transport import codec, wire

    link = Link(f"udpout:127.0.0.1:{port}", 1, 1, spin_s=SPIN_S, fast_hil=True)
    link.send(wire.encode_actuators(0, (0.0,) * 4, True))  # hello
    pending: dict[int, list] = {}
    answered = 0
    while answered < n:
        for m in link.poll(1.0):
            t = m.get_type()
            if t in ("HIL_STATE_QUATERNION", "HIL_SENSOR"):
                slot = pending.setdefault(m.time_usec, [None, None])
                slot[0 if t == "HIL_STATE_QUATERNION" else 1] = m
                if slot[0] is not None and slot[1] is not None:
                    del pending[m.time_usec]
                    st = codec.decode_state(slot[0], slot[1])
                    link.send_packed(wire.pack_actuators(m.time_usec, (st.qw * 500.0,) * 4, True, link.next_seq(), 1, 1))
                    answered += 1
    link.close()


def transport_lockstep(n: int) -> float:
    """Steps/s of the MAVLink HIL exchange alone (codec + pymavlink + UDP, no physics)."""
    from sitl_bridge.core.types import VehicleState
    from sitl_bridge.transport import codec, wire

    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", 1, 51, spin_s=SPIN_S, fast_hil=True)
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=_autopilot_echo, args=(port, n))
    p.start()
    while not link.conn.clients:
        link.poll(0.1)
    base = VehicleState(0.0, 1.0, 2.0, -10.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03,
                        0.0, 0.0, -9.8, 528.0, 528.0, 528.0, 528.0, 10.0)  # fmt: skip
    t0 = time.perf_counter()
    for k in range(n):
        st = base._replace(t_s=k * 1e-3)
        t_us = codec.s_to_us(st.t_s)
        link.send_packed(wire.pack_state(st, link.next_seq(2), 1, 51), 2)
        got = False
        while not got:
            for m in link.poll(1.0):
                if m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us:
                    codec.decode_actuators(m)
                    got = True
    dt = time.perf_counter() - t0
    p.join(5)
    link.close()
    return n / dt


def full_lockstep(scenario: str, n: int) -> tuple[float, float]:
    """(steps/s, real-time factor) of ``run_lockstep`` over ``n`` control steps."""
    import dataclasses

    from sitl_bridge.config import load_scenario
    from sitl_bridge.transport.sitl import run_lockstep

    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, duration_s=n / sc.sim.control_rate_hz)
    res = run_lockstep(sc, "adrc")
    steps = len(res.trace["t_s"])
    return steps / res.wall_time_s, res.realtime_factor


def recording_cost(n: int) -> dict[str, float]:
    """us per step of the simulator's and autopilot's recording: in memory, streamed, streamed + spilled, tlog."""
    import tempfile

    from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
    from sitl_bridge.results import Recorder
    from sitl_bridge.transport import wire
    from sitl_bridge.transport.link import TlogWriter

    s = VehicleState(*([0.5] * 25))
    sp = AttitudeSetpoint(0.1, 0.2, 0.3, None)
    out = ControlOutput((500.0,) * 4, 10.0, 0.1, 0.2, 0.3, (1.0, 2.0, 3.0), (4.0, 5.0, 6.0), (0.1, 0.2, 0.3))
    motors, dist = (500.0,) * 4, (0.0, 0.0, 0.0)
    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, stream, spill in (("memory", False, False), ("streamed", True, False), ("streamed+spill", True, True)):
            best = float("inf")
            for rep in range(3):
                sim, ctrl = Recorder(), Recorder()
                if stream:
                    sim.stream_to(f"{tmp}/s{rep}.bin", spill=spill)
                    ctrl.stream_to(f"{tmp}/c{rep}.bin", spill=spill)
                t0 = time.perf_counter()
                for k in range(n):
                    t = k * 1e-3
                    sim.record_sim(s._replace(t_s=t), motors, dist)
                    ctrl.record_control(t, sp, out)
                if stream:
                    sim.close_stream()
                    ctrl.close_stream()
                else:  # what the end of a run costs without streaming: the rows to an array once
                    sim.array()
                    ctrl.array()
                best = min(best, time.perf_counter() - t0)
            figures[label] = best / n * 1e6
        frame = wire.encode_attitude(s, 0).pack(wire.mavlink.MAVLink(None, 1, 1))
        tl = TlogWriter(f"{tmp}/x.tlog")
        t0 = time.perf_counter()
        for _ in range(n):
            tl.write(frame)
        tl.close()
        figures["tlog write (per packet)"] = (time.perf_counter() - t0) / n * 1e6
    return figures


def _on_one_cpu(fn, *args):
    """Run ``fn`` with this process and the children it spawns pinned to one CPU."""
    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {min(saved)})
    try:
        return fn(*args)
    finally:
        os.sched_setaffinity(0, saved)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--scenario", default="paper-step")
    ap.add_argument("--flush-only", action="store_true", help="only the recording/flush cost")
    args = ap.parse_args()
    n = args.steps
    rec = recording_cost(max(n, 100_000))
    for label, us in rec.items():
        print(f"recording, {label:<28} {us:7.3f} us/step")
    print(f"streaming overhead                       {rec['streamed'] - rec['memory']:+7.3f} us/step "
          f"({100 * (rec['streamed'] - rec['memory']) / 1000:+.3f} % of a 1 kHz step)")  # fmt: skip
    if args.flush_only:
        return
    pp = ping_pong(n)
    pp1 = _on_one_cpu(ping_pong, n)
    tl = transport_lockstep(n)
    tl1 = _on_one_cpu(transport_lockstep, n)
    fl, rtf = full_lockstep(args.scenario, n)  # run_lockstep pins its two processes to one CPU
    floor = max(pp, pp1)
    print(f"bare UDP ping-pong, 2 CPUs          {pp:9.0f} round trips/s  ({1e6 / pp:6.1f} us)")
    print(f"bare UDP ping-pong, 1 CPU           {pp1:9.0f} round trips/s  ({1e6 / pp1:6.1f} us)")
    for name, v in (("transport lockstep (HIL), 2 CPUs", tl), ("transport lockstep (HIL), 1 CPU", tl1)):
        print(f"{name:<35} {v:9.0f} steps/s  ({1e6 / v:6.1f} us)  real-time x{v / 1000:5.1f}  vs ping-pong {v / floor:4.2f}")
    print(f"{'full lockstep (' + args.scenario + ')':<35} {fl:9.0f} steps/s        ({1e6 / fl:6.1f} us)  real-time x{rtf:5.1f}"
          f"  vs ping-pong {fl / floor:4.2f}")  # fmt: skip
    print("targets: >= 10x real time, >= 0.6 of the (faster) ping-pong")


if __name__ == "__main__":
    main()
