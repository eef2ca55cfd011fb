"""MAVLink lockstep throughput against its floors, measured in the same run (interleaved repeats).

Floors, each between two real processes over UDP on 127.0.0.1, a 100-byte ``struct``
(12 doubles and an int) packed on one side and unpacked on the other, blocking receives:

1. ping-pong, both processes pinned to one CPU (how ``run_lockstep`` runs its processes);
2. the same with a bare JSBSim ``run()`` of the quadrotor on the "simulator" side: the floor
   of a two-process lockstep step with physics;
3. ping-pong across two CPUs (each process pinned to its own CPU): every round trip wakes a
   sleeping CPU, which costs 100+ us on this VM -- why the lockstep processes are pinned.

Then:

4. transport lockstep: the simulator's and autopilot's MAVLink work only (pack
   HIL_STATE_QUATERNION + HIL_SENSOR, receive, decode, pack HIL_ACTUATOR_CONTROLS, receive,
   decode, with the processes' one-call decoders ``hil_frames.decode_state_datagram`` and
   ``hil_frames.decode_actuators_datagram``) through :class:`~sitl_bridge.transport.link.Link` on
   one CPU, no physics, no controller;
5. full lockstep: ``run_lockstep`` of a scenario at 1 kHz with the default controller
   (``ddpg-adrc`` with the shipped policy), what ``sitl-bridge run --transport mavlink`` flies;
6. realism over the processes (issue 17): ``run_lockstep`` of ``--realistic`` (default
   ``realistic-step``: the ``realistic`` preset, IMU sample in HIL_SENSOR, estimator in the
   autopilot, delay, actuators, battery and its BATTERY_STATUS) against ``paper-step`` without
   it, both with ``--realistic-controller`` (default ``adrc``, the scenario's own), in the same
   rounds: the per-step cost of the models through the processes.

4 and 5 run twice in each round: with the simulator link authenticated (MAVLink 2 signing
of every HIL frame, as ``run`` and ``up`` fly) and without (``authenticate=False``): the
difference is what the authentication costs a step. The two run in alternating order (the
unauthenticated first in odd rounds, second in even ones): a flight's processes are still
exiting while the next one starts, which slows the second of a pair, and a fixed order put
that on the authenticated one (+4.1..5.4 us against +2.4 us alternated, measured). With five
rounds or more the rounds are also taken as pairs: the change of the median step with a paired
bootstrap 95 % CI (``median_change``, the campaigns' statistic), which says whether a target
such as issue 21's 5 % is met beyond the run-to-run spread.

Other programs (training, evaluation) may load the CPUs: every figure is the best of
``--repeats`` interleaved rounds, and the lockstep's ratio to the floor is taken within each
round too (its median is printed beside the ratio of the bests). Also the cost per step of streaming the
record to disk as the run goes (rows to a RowLog every 0.25 s, tlog flushed every 0.25 s)
against recording in memory only.

``--auth-only``: only 5, authenticated and not, ``--repeats`` pairs: the many rounds a paired
CI of a few percent needs on a shared machine (each flight's mean step moves by +-10 %).

Usage: ``python benchmarks/bench_mavlink.py [--steps N] [--repeats R] [--scenario NAME]
[--controller NAME] [--flush-only] [--no-recording] [--realistic NAME | --no-realism] [--auth-only]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import socket
import statistics
import struct
import time

from sitl_bridge.evaluation.campaign_search import median_change
from sitl_bridge.transport.addresses import free_udp_port
from sitl_bridge.transport.link import Link

#: The ping-pong message: 12 doubles and an int, 100 bytes.
_MSG = struct.Struct("<12dI")
assert _MSG.size == 100


def _cpus() -> list[int]:
    return sorted(os.sched_getaffinity(0))


def _pong(port: int, n: int, cpu: int | None, jsbsim: bool, ready: mp.synchronize.Event) -> None:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    step = None
    if jsbsim:
        from sitl_bridge.sim.fdm import QuadrotorFDM

        fdm = QuadrotorFDM()
        fdm.reset()
        step = fdm.jsbsim_exec.run
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    buf = bytearray(2048)
    pack, unpack = _MSG.pack, _MSG.unpack_from
    ready.set()
    for k in range(n + 1):
        nbytes, addr = s.recvfrom_into(buf)
        vals = unpack(buf)
        if step is not None:
            step()
        s.sendto(pack(*vals[:12], k), addr)
    s.close()


def ping_pong(n: int, mode: str) -> float:
    """us per round trip of the 100-byte struct; ``mode``: ``one-cpu``, ``one-cpu+jsbsim``, ``cross-cpu``."""
    cpus = _cpus()
    saved = os.sched_getaffinity(0)
    here = cpus[0]
    there: int | None = cpus[0]
    if mode == "cross-cpu":
        if len(cpus) < 2:
            return float("nan")
        there = cpus[1]
    port = free_udp_port()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    os.sched_setaffinity(0, {here})
    try:
        p = ctx.Process(target=_pong, args=(port, n, there, mode.endswith("jsbsim"), ready))
        p.start()
        ready.wait(30)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        buf = bytearray(2048)
        pack, unpack = _MSG.pack, _MSG.unpack_from
        vals = (0.5,) * 12
        s.send(pack(*vals, 0))
        s.recv_into(buf)
        t0 = time.perf_counter()
        for k in range(n):
            s.send(pack(*vals, k))
            s.recv_into(buf)
            vals = unpack(buf)[:12]
        dt = time.perf_counter() - t0
        p.join(10)
        s.close()
    finally:
        os.sched_setaffinity(0, saved)
    return dt / n * 1e6


def _autopilot_echo(port: int, n: int, key: bytes | None) -> None:
    from sitl_bridge.transport import hil_frames, wire
    from sitl_bridge.transport.signing import SigningKey

    link = Link(f"udpout:127.0.0.1:{port}", 1, 1, fast_hil=True, signing_key=SigningKey(key) if key else None)
    link.send(wire.heartbeat(2, 8, 0, 0, 4))  # hello
    answered = 0
    while answered < n:
        got = link.recv_hil(1.0, hil_frames.decode_state_datagram, 2)
        if got is None:
            link.take_backlog()
            continue
        t_us, st = got
        packed = hil_frames.pack_actuators(t_us, (st.qw * 500.0,) * 4, True, link.next_seq(), 1, 1, signer=link.frame_signer)
        link.send_packed(packed)
        answered += 1
    link.close()


def transport_lockstep(n: int, signed: bool = False) -> float:
    """us per step of the MAVLink HIL exchange alone (codec + framing + UDP, no physics), one CPU; ``signed``: authenticated."""
    from sitl_bridge.core.types import VehicleState
    from sitl_bridge.transport import codec, hil_frames
    from sitl_bridge.transport.signing import SigningKey

    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {_cpus()[0]})
    try:
        port = free_udp_port()
        key = os.urandom(32) if signed else None
        link = Link(f"udpin:127.0.0.1:{port}", 1, 51, pair=True, fast_hil=True, signing_key=SigningKey(key) if key else None)
        ctx = mp.get_context("spawn")
        p = ctx.Process(target=_autopilot_echo, args=(port, n, key))
        p.start()
        while link.peer is None:
            link.poll(0.1)
        base = VehicleState(0.0, 1.0, 2.0, -10.0, 0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03,
                            0.0, 0.0, -9.8, 528.0, 528.0, 528.0, 528.0, 10.0)  # fmt: skip
        t0 = time.perf_counter()
        for k in range(n):
            st = base._replace(t_s=k * 1e-3)
            t_us = codec.s_to_us(st.t_s)
            link.send_packed(hil_frames.pack_state(st, link.next_seq(2), 1, 51, signer=link.frame_signer), 2)
            while True:
                act = link.recv_hil(1.0, hil_frames.decode_actuators_datagram, 1)
                if act is not None and act[0] == t_us:
                    break
                link.take_backlog()
        dt = time.perf_counter() - t0
        p.join(5)
        link.close()
    finally:
        os.sched_setaffinity(0, saved)
    return dt / n * 1e6


def full_lockstep(scenario: str, controller: str | None, n: int, authenticate: bool = True) -> float:
    """us per step of ``run_lockstep`` over ``n`` control steps (its two processes pinned to one CPU)."""
    import dataclasses

    from sitl_bridge.config import load_scenario
    from sitl_bridge.transport.sitl import run_lockstep

    sc = load_scenario(scenario)
    sc = dataclasses.replace(sc, duration_s=n / sc.sim.control_rate_hz)
    res = run_lockstep(sc, controller, authenticate=authenticate)
    steps = len(res.trace["t_s"])
    return res.wall_time_s / steps * 1e6


def recording_cost(n: int) -> dict[str, float]:
    """us per step of the simulator's and autopilot's recording: in memory, streamed, streamed + spilled, tlog."""
    import tempfile

    from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
    from sitl_bridge.results import Recorder
    from sitl_bridge.transport import wire
    from sitl_bridge.transport.tlog_writer import TlogWriter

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


def _row(name: str, us: list[float], extra: str = "") -> str:
    best = min(us)
    return f"{name:<40} {best:7.1f} us  (median {statistics.median(us):7.1f})  x{1000.0 / best:6.1f} real time{extra}"


def auth_only(scenario: str, controller: str | None, n: int, rounds: int) -> None:
    """The full lockstep with the simulator link authenticated and not, ``rounds`` pairs in alternating order."""
    fl: list[float] = []
    fl0: list[float] = []
    for r in range(rounds):
        for auth in (False, True) if r % 2 == 0 else (True, False):
            (fl if auth else fl0).append(full_lockstep(scenario, controller, n, authenticate=auth))
    print(f"{rounds} rounds of a pair (alternating order), {n} steps each; CPUs {_cpus()}")
    print(_row("full lockstep, unauthenticated", fl0))
    print(_row(f"full lockstep ({scenario}, {controller or 'default'})", fl))
    cost, pct = min(fl) - min(fl0), 100 * (min(fl) / min(fl0) - 1)
    print(f"authentication {cost:+7.1f} us a step best/best ({pct:+.1f} %); medians "
          f"{100 * (statistics.median(fl) / statistics.median(fl0) - 1):+.1f} %")  # fmt: skip
    if rounds >= 5:
        ch = median_change(fl, fl0, 0.95, 2000, 0)
        print(f"paired over {rounds} rounds: median {100 * ch['change']:+.1f} % "
              f"[{100 * ch['ci_low']:+.1f}, {100 * ch['ci_high']:+.1f}] (95 % bootstrap)")  # fmt: skip
    print("target (issue 21): authenticated within 5 % of unauthenticated")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--scenario", default="paper-step")
    ap.add_argument("--controller", default=None, help="default: the best available (ddpg-adrc with the shipped policy)")
    ap.add_argument("--flush-only", action="store_true", help="only the recording/flush cost")
    ap.add_argument("--no-recording", action="store_true", help="skip the recording/flush cost")
    ap.add_argument("--realistic", default="realistic-step", help="the realistic scenario measured against paper-step")
    ap.add_argument("--realistic-controller", default="adrc", help="controller of both runs of that comparison")
    ap.add_argument("--no-realism", action="store_true", help="skip the realism comparison")
    ap.add_argument("--auth-only", action="store_true",
                    help="only the full lockstep authenticated and not (R rounds of a pair): issue 21's 5 %%, with a tight CI")
    args = ap.parse_args()
    if args.auth_only:
        auth_only(args.scenario, args.controller, args.steps, args.repeats)
        return
    n = args.steps
    if not args.no_recording:
        rec = recording_cost(max(n, 100_000))
        for label, us in rec.items():
            print(f"recording, {label:<28} {us:7.3f} us/step")
        print(f"streaming overhead                       {rec['streamed'] - rec['memory']:+7.3f} us/step "
              f"({100 * (rec['streamed'] - rec['memory']) / 1000:+.3f} % of a 1 kHz step)")  # fmt: skip
    if args.flush_only:
        return
    figs: dict[str, list[float]] = {k: [] for k in ("pp1", "ppj", "ppx", "tl", "tl0", "fl", "fl0", "fi", "fr")}
    rc = args.realistic_controller
    ratios: list[float] = []
    for _ in range(args.repeats):
        figs["pp1"].append(ping_pong(n, "one-cpu"))
        figs["ppj"].append(ping_pong(n, "one-cpu+jsbsim"))
        figs["ppx"].append(ping_pong(min(n, 2000), "cross-cpu"))
        for signed in (False, True) if len(figs["tl"]) % 2 == 0 else (True, False):  # alternating order
            figs["tl" if signed else "tl0"].append(transport_lockstep(n, signed=signed))
        for auth in (False, True) if len(figs["fl"]) % 2 == 0 else (True, False):
            figs["fl" if auth else "fl0"].append(full_lockstep(args.scenario, args.controller, n, authenticate=auth))
        ratios.append(figs["ppj"][-1] / figs["fl"][-1])
        if not args.no_realism:
            figs["fi"].append(full_lockstep("paper-step", rc, n))
            figs["fr"].append(full_lockstep(args.realistic, rc, n))
    print(f"best of {args.repeats} interleaved rounds, {n} steps each; CPUs {_cpus()}")
    print(_row("floor: ping-pong, 1 CPU", figs["pp1"]))
    print(_row("floor: ping-pong + JSBSim run(), 1 CPU", figs["ppj"]))
    print(_row("ping-pong across 2 CPUs", figs["ppx"]))
    print(_row("transport lockstep, unauthenticated", figs["tl0"]))
    print(_row("transport lockstep (HIL, no physics)", figs["tl"]))
    print(_row("full lockstep, unauthenticated", figs["fl0"]))
    ratio = min(figs["ppj"]) / min(figs["fl"])
    print(_row(f"full lockstep ({args.scenario}, {args.controller or 'default'})", figs["fl"],
               f"  = {ratio:.2f} of the floor (best/best; per round, median {statistics.median(ratios):.2f})"))  # fmt: skip
    for label, a, b in (("transport", "tl", "tl0"), ("full lockstep", "fl", "fl0")):
        per_round = [x - y for x, y in zip(figs[a], figs[b])]
        cost, pct = min(figs[a]) - min(figs[b]), 100 * (min(figs[a]) / min(figs[b]) - 1)
        print(f"authentication, {label:<24} {cost:+7.1f} us a step best/best ({pct:+.1f} %); "
              f"per round, median {statistics.median(per_round):+.1f} us")  # fmt: skip
        if len(figs[a]) >= 5:  # the rounds as pairs: the change of the median with a paired bootstrap CI
            ch = median_change(figs[a], figs[b], 0.95, 2000, 0)
            print(f"{'':16}{'':24} paired over {len(figs[a])} rounds: median {100 * ch['change']:+.1f} % "
                  f"[{100 * ch['ci_low']:+.1f}, {100 * ch['ci_high']:+.1f}] (95 % bootstrap)")  # fmt: skip
    print("target (issue 12): full lockstep >= 15x real time (<= 66.7 us a step)")
    if not args.no_realism:
        per_round = [r / i - 1.0 for i, r in zip(figs["fi"], figs["fr"])]
        print(_row(f"full lockstep (paper-step, {rc})", figs["fi"]))
        print(_row(f"full lockstep ({args.realistic}, {rc})", figs["fr"],
                   f"  = {100 * (min(figs['fr']) / min(figs['fi']) - 1):+.0f} % a step (best/best; per round, median "
                   f"{100 * statistics.median(per_round):+.0f} %)"))  # fmt: skip
        print("target (issue 17, for run): the realistic preset at most +25 % a step")


if __name__ == "__main__":
    main()
