"""The SITL processes: simulator, autopilot (controller), pilot, and their orchestration.

* simulator (:func:`serve_sim`): listens on ``udpin:127.0.0.1:4560``; every control step sends
  HIL_STATE_QUATERNION + HIL_SENSOR (one datagram, ``time_usec`` = sim time) and applies the
  HIL_ACTUATOR_CONTROLS answer for that ``time_usec``.
* autopilot (:func:`serve_controller`): :class:`~sitl_bridge.transport.autopilot.Autopilot`
  behind MAVLink, talking to the simulator (``udpout:127.0.0.1:4560``) and to ground stations
  (``udpout:127.0.0.1:14550``).
* pilot (:func:`serve_pilot`): a GCS-like component flying the scenario's command profile
  with SET_ATTITUDE_TARGET.

Lockstep: the simulator does not step until the answer for the current ``time_usec`` has
arrived; it re-sends the state after ``resend_timeout_s`` (the autopilot recognises the
duplicate by its time stamp and re-sends its cached answer without running the controller
again); the start-up order does not matter (the autopilot says hello until states arrive, the
simulator waits for a peer); a stall longer than ``stall_limit_s`` ends the run with a clear
message. With ``realtime`` a sleep-debt pacer holds the simulator to ``speed`` x wall clock;
without lockstep a late answer means the last command is held.

Entry points for the CLI: :func:`add_subcommands`, :func:`sim_main`, :func:`controller_main`,
:func:`up_main`, :func:`run_lockstep`. ``python -m sitl_bridge.transport.processes`` runs them
stand-alone.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import multiprocessing as mp
import os
import select
import signal
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.config import Scenario, load_scenario
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.runner import Recorder, RunResult
from sitl_bridge.transport import codec
from sitl_bridge.transport.link import Link, TlogWriter, free_udp_port

log = logging.getLogger(__name__)

DEFAULT_SIM_PORT = 4560
DEFAULT_SIM_LISTEN = f"udpin:127.0.0.1:{DEFAULT_SIM_PORT}"
DEFAULT_SIM_CONNECT = f"udpout:127.0.0.1:{DEFAULT_SIM_PORT}"
DEFAULT_GCS = "udpout:127.0.0.1:14550"
END_TEXT = "sim: end of run"
SIM_COMPID = 51
PILOT_SYSID = 255
PILOT_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER


class LockstepStallError(RuntimeError):
    """No answer from the autopilot for longer than the stall limit."""


@dataclass(frozen=True)
class SimOptions:
    """Simulator-process options.

    Attributes
    ----------
    url : str
        Where the simulator listens.
    lockstep : bool
        Wait for every answer (else hold the last command when an answer is late).
    realtime : bool
        Pace to ``speed`` x wall clock with a sleep-debt pacer.
    speed : float
        Real-time factor wanted with ``realtime``.
    resend_timeout_s : float
        Re-send the state when no answer came within this wall time, s.
    stall_limit_s : float
        End the run when no answer came within this wall time, s.
    startup_timeout_s : float
        End when no autopilot has said hello within this wall time, s.
    tx_loss : float
        Injected loss probability of outgoing datagrams (tests).
    loss_seed : int
    duration_s : float or None
        Override of the scenario duration, s.
    spin_s : float
        Busy-poll this long for an answer before blocking, s.
    """

    url: str = DEFAULT_SIM_LISTEN
    lockstep: bool = True
    realtime: bool = False
    speed: float = 1.0
    resend_timeout_s: float = 0.01
    stall_limit_s: float = 10.0
    startup_timeout_s: float = 30.0
    tx_loss: float = 0.0
    loss_seed: int = 1
    duration_s: float | None = None
    spin_s: float = 0.0


@dataclass(frozen=True)
class ControllerOptions:
    """Autopilot-process options.

    Attributes
    ----------
    sim_url : str
    gcs_urls : tuple of str
    setpoints : {"gcs", "scenario"}
    controller_name, policy : str or None
        As ``cli.resolve_controller``.
    tlog_path : str or None
        Telemetry log of the GCS links.
    armed : bool
    exit_with_sim : bool
        Quit when the simulator announces the end of the run.
    tx_loss : float
    loss_seed : int
    sysid : int
    spin_s : float
        Busy-poll the simulator link this long before blocking, s.
    wait_for_gcs : bool
        Do not say hello to the simulator (so it does not start) before a GCS has spoken.
    """

    sim_url: str = DEFAULT_SIM_CONNECT
    gcs_urls: tuple[str, ...] = (DEFAULT_GCS,)
    setpoints: str = "gcs"
    controller_name: str | None = None
    policy: str | None = None
    tlog_path: str | None = None
    armed: bool = True
    exit_with_sim: bool = False
    tx_loss: float = 0.0
    loss_seed: int = 2
    sysid: int = 1
    spin_s: float = 0.0
    wait_for_gcs: bool = False


# ---------------------------------------------------------------- stop flag


class _Stop:
    flag = False


def _install_stop_handlers() -> None:
    def handler(signum: int, frame: Any) -> None:
        _Stop.flag = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


# ---------------------------------------------------------------- simulator


def _scenario_with_duration(sc: Scenario, duration_s: float | None) -> Scenario:
    if duration_s is None:
        return sc
    import dataclasses

    return dataclasses.replace(sc, duration_s=duration_s)


def serve_sim(sc: Scenario, opts: SimOptions, record_path: str | None = None) -> dict:
    """Run the simulator process's loop; returns its report (also saved with the record).

    The record (``.npz``) holds the true state, the decoded rotor commands and the torque of
    every control step, for :func:`merge_records`.
    """
    from sitl_bridge.transport.stepping import SimHalf

    sc = _scenario_with_duration(sc, opts.duration_s)
    half = SimHalf(sc)
    link = Link(opts.url, source_system=1, source_component=SIM_COMPID, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed,
                spin_s=opts.spin_s, fast_hil=True)  # fmt: skip
    states: list[VehicleState] = []
    motors_rec: list[tuple] = []
    torques: list[tuple[float, float, float]] = []
    report: dict[str, Any] = {"reason": "", "error": "", "resends": 0, "stale_answers": 0, "late_answers": 0, "steps": 0}
    dt = sc.sim.control_dt_s
    try:
        # Wait for an autopilot to say hello (we learn its address from it).
        t0 = time.monotonic()
        while not link.conn.clients:
            if _Stop.flag:
                raise KeyboardInterrupt
            if time.monotonic() - t0 > opts.startup_timeout_s:
                raise LockstepStallError(f"no autopilot connected to {link.url} within {opts.startup_timeout_s:g} s")
            link.poll(0.05)
        log.info("sim: autopilot connected on %s", link.url)
        state = half.reset()
        last_motors: tuple = (0.0, 0.0, 0.0, 0.0)
        wall0 = time.perf_counter()
        pace0 = wall0
        for k in range(sc.n_control_steps):
            if _Stop.flag:
                report["reason"] = "stopped by signal"
                break
            t_us = codec.s_to_us(state.t_s)
            packed = codec.pack_state(state, link.next_seq(2), link.source_system, link.source_component)
            link.send_packed(packed, 2)
            now = time.perf_counter()
            resend_at = now + opts.resend_timeout_s
            stall_at = now + opts.stall_limit_s
            step_deadline = pace0 + (k + 1) * dt / opts.speed if (opts.realtime and not opts.lockstep) else math.inf
            answer = None
            while answer is None:
                now = time.perf_counter()
                wait_s = min(resend_at, stall_at, step_deadline) - now
                for m in link.poll(wait_s) if wait_s > 0 else link.poll(0.0):
                    if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                        continue
                    if m.time_usec == t_us:
                        answer = m
                    elif not opts.lockstep and m.time_usec < t_us:
                        last_motors = codec.decode_actuators(m).motor_rad_s  # late answer of an older step
                        report["stale_answers"] += 1
                    else:
                        report["stale_answers"] += 1
                if answer is not None or _Stop.flag:
                    break
                now = time.perf_counter()
                if now >= step_deadline:
                    report["late_answers"] += 1
                    break
                if now >= stall_at:
                    raise LockstepStallError(
                        f"lockstep stall: no HIL_ACTUATOR_CONTROLS for t = {state.t_s:.3f} s within {opts.stall_limit_s:g} s"
                    )
                if now >= resend_at:
                    link.send_packed(packed, 2)
                    report["resends"] += 1
                    resend_at = now + opts.resend_timeout_s
            if answer is None and _Stop.flag:
                report["reason"] = "stopped by signal"
                break
            motors = codec.decode_actuators(answer).motor_rad_s if answer is not None else last_motors
            last_motors = motors
            states.append(state)
            motors_rec.append(motors)
            torques.append(half.torque(k))
            reason = half.diverged(state)
            if reason:
                report["reason"] = reason
                report["diverged"] = True
                break
            state = half.advance(k, motors)
            if opts.realtime:
                debt = pace0 + (k + 1) * dt / opts.speed - time.perf_counter()
                if debt > 0.0:
                    time.sleep(debt)
                elif debt < -0.25:
                    pace0 -= debt  # fell far behind (paused, stalled): forgive instead of racing
        wall = time.perf_counter() - wall0
        report["steps"] = len(states)
        report["wall_s"] = wall
        report["sim_s"] = len(states) * dt
        report["realtime_factor"] = report["sim_s"] / wall if wall > 0 else math.inf
        end = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, END_TEXT.encode(), 0, 0)
        for _ in range(3):
            link.send_bytes(end.pack(link.mav))
    except LockstepStallError as exc:
        report["error"] = str(exc)
        report["reason"] = str(exc)
        report["diverged"] = True  # a failed run: reported like a divergence (exit status 1)
        log.error("%s", exc)
    except KeyboardInterrupt:
        report["reason"] = "stopped by signal"
    finally:
        half.close()
        report["link"] = asdict(link.stats)
        report.setdefault("steps", len(states))
        link.close()
        if record_path is not None:
            _save_sim_record(record_path, states, motors_rec, torques, report)
    return report


def _save_sim_record(path: str, states: list, motors: list, torques: list, report: dict) -> None:
    n = len(states)
    np.savez(
        path,
        states=np.asarray(states, dtype=float).reshape(n, len(VehicleState._fields)),
        motors=np.asarray(motors, dtype=float).reshape(n, 4),
        torques=np.asarray(torques, dtype=float).reshape(n, 3),
        report=np.array(json.dumps(report, default=str)),
    )


# ---------------------------------------------------------------- autopilot


def _resolve_controller(sc: Scenario, name: str | None, policy: str | None) -> Any:
    try:
        from sitl_bridge.cli import resolve_controller
    except ImportError:  # pragma: no cover - the CLI is optional here
        from sitl_bridge.runner import make_controller

        return make_controller(sc, name)
    return resolve_controller(sc, name, policy)


def serve_controller(sc: Scenario, opts: ControllerOptions, record_path: str | None = None) -> dict:
    """Run the autopilot process's loop until stopped (or the simulator's end, if asked)."""
    from sitl_bridge.transport.autopilot import Autopilot
    from sitl_bridge.transport.stepping import ControlHalf

    half = ControlHalf(sc, _resolve_controller(sc, opts.controller_name, opts.policy))
    tlog = TlogWriter(opts.tlog_path) if opts.tlog_path else None
    gcs_links = [Link(u, opts.sysid, 1, tlog=tlog) for u in opts.gcs_urls]
    sim_link = Link(opts.sim_url, opts.sysid, 1, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed, fast_hil=True)
    ap = Autopilot(half, gcs_links, setpoint_source=opts.setpoints, armed=opts.armed, sysid=opts.sysid)
    report: dict[str, Any] = {"duplicates": 0, "restarts": 0, "invalid_states": 0, "answers": 0}
    pending: dict[int, list] = {}
    last_t_us: int | None = None
    cached: Any = None
    got_state = False
    next_hello = 0.0
    hello = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )
    gcs_socks = {lk.conn.port: lk for lk in gcs_links}
    all_socks = [sim_link.conn.port, *gcs_socks]
    ended = False
    gcs_heard = False
    try:
        while not _Stop.flag and not ended:
            now = time.monotonic()
            if now >= next_hello and not (opts.wait_for_gcs and not gcs_heard):
                sim_link.send(hello)
                next_hello = now + (1.0 if got_state else 0.05)
            ap.service(now)
            # Lockstep partner waiting: spin briefly on the sim link, then block on everything.
            msgs = sim_link.poll(opts.spin_s) if got_state and opts.spin_s > 0 else []
            try:
                if msgs:
                    ready = select.select(list(gcs_socks), [], [], 0.0)[0] if gcs_socks else []
                else:
                    ready = select.select(all_socks, [], [], 0.05)[0]
            except InterruptedError:
                continue
            for sock in ready:
                link = gcs_socks.get(sock)
                if link is None:
                    msgs.extend(sim_link.poll(0.0))
                    continue
                for m in link.poll(0.0):
                    gcs_heard = True
                    if m.get_type() != "HEARTBEAT":
                        ap.handle_gcs(link, m)
            if msgs:
                for m in msgs:
                    mtype = m.get_type()
                    if mtype == "HIL_STATE_QUATERNION" or mtype == "HIL_SENSOR":
                        slot = pending.setdefault(m.time_usec, [None, None])
                        slot[0 if mtype == "HIL_STATE_QUATERNION" else 1] = m
                        if slot[0] is None or slot[1] is None:
                            continue
                        t_us = m.time_usec
                        for old in [t for t in pending if t <= t_us]:
                            del pending[old]
                        if last_t_us is not None and t_us == last_t_us:
                            report["duplicates"] += 1
                            sim_link.send_packed(cached)
                            continue
                        if last_t_us is not None and t_us < last_t_us:
                            log.warning("autopilot: sim time went back (%d -> %d us): simulator restarted", last_t_us, t_us)
                            report["restarts"] += 1
                            ap.initialised = False
                            ap.records.clear()
                        if not codec.state_is_valid(slot[0]):
                            report["invalid_states"] += 1
                            ap.extra_dropped += 1
                            continue
                        observed = codec.decode_state(slot[0], slot[1])
                        out = ap.on_state(t_us, observed)
                        seq = sim_link.next_seq()
                        cached = codec.pack_actuators(t_us, out.motor_rad_s, ap.armed, seq, opts.sysid, 1)
                        sim_link.send_packed(cached)
                        report["answers"] += 1
                        last_t_us = t_us
                        got_state = True
                    elif mtype == "STATUSTEXT" and END_TEXT in str(m.text):
                        if opts.exit_with_sim:
                            ended = True
                        elif got_state:
                            ap.statustext(mavlink.MAV_SEVERITY_INFO, "simulator finished the run")
                            got_state = False
    finally:
        report["sim_link"] = asdict(sim_link.stats)
        report["gcs_links"] = [asdict(lk.stats) for lk in gcs_links]
        report["failsafes"] = ap.failsafe_count
        report["setpoints_received"] = ap.setpoints_received
        report["setpoints_rejected"] = ap.setpoints_rejected
        report["statustexts"] = ap.statustexts[-50:]
        report["controller"] = half.ctrl.name
        for lk in [sim_link, *gcs_links]:
            lk.close()
        if tlog is not None:
            tlog.close()
        if record_path is not None:
            _save_ctrl_record(record_path, ap.records, report)
    return report


def _save_ctrl_record(path: str, records: list, report: dict) -> None:
    n = len(records)
    ks = np.array([r[0] for r in records], dtype=np.int64)
    sps = np.array(
        [(sp.roll_rad, sp.pitch_rad, sp.yaw_rad, math.nan if sp.thrust is None else sp.thrust) for _, sp, _ in records],
        dtype=float,
    ).reshape(n, 4)
    outs = np.array(
        [(*o.motor_rad_s, o.thrust_n, o.u_roll, o.u_pitch, o.u_yaw, *o.b, *o.wc, *o.z3) for _, _, o in records], dtype=float
    ).reshape(n, 17)
    np.savez(path, k=ks, setpoints=sps, outputs=outs, report=np.array(json.dumps(report, default=str)))


# ---------------------------------------------------------------- pilot


def serve_pilot(sc: Scenario, url: str, arm: bool = True) -> dict:
    """Fly the scenario's command profile by SET_ATTITUDE_TARGET, timed by the autopilot's ATTITUDE."""
    from sitl_bridge.runner import ScenarioTables

    tables = ScenarioTables.from_scenario(sc)
    dt = sc.sim.control_dt_s
    link = Link(url, PILOT_SYSID, PILOT_COMPID, accept_targets=False)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3)
    next_hb = 0.0
    target: int | None = None
    armed_ack = not arm
    next_arm = 0.0
    sent = 0
    try:
        while not _Stop.flag:
            now = time.monotonic()
            if now >= next_hb:
                link.send(hb)
                next_hb = now + (1.0 if target is not None else 0.05)
            if target is not None and not armed_ack and now >= next_arm:
                link.send(
                    mavlink.MAVLink_command_long_message(target, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                )
                next_arm = now + 0.5
            for m in link.poll(0.05):
                mtype = m.get_type()
                if target is None and m.get_srcComponent() == 1:
                    target = m.get_srcSystem()  # the autopilot (any of its messages)
                elif mtype == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    armed_ack = m.result == mavlink.MAV_RESULT_ACCEPTED
                elif mtype == "ATTITUDE" and target is not None:
                    k = min(max(round(m.time_boot_ms * 1e-3 / dt), 0), tables.t_s.size - 1)
                    sp = tables.setpoint(k)
                    link.send(codec.encode_attitude_target_set(sp, m.time_boot_ms, target, 1))
                    sent += 1
    finally:
        link.close()
    return {"setpoints_sent": sent}


# ---------------------------------------------------------------- process entries


def _child_logging(level: int) -> None:
    logging.basicConfig(level=level, format="%(levelname)s %(name)s[%(process)d]: %(message)s")


def _profiled(name: str, fn: Any, *args: Any) -> Any:
    """Run ``fn`` under cProfile when SITL_BRIDGE_PROFILE_DIR is set (a developer's aid)."""
    out_dir = os.environ.get("SITL_BRIDGE_PROFILE_DIR")
    if not out_dir:
        return fn(*args)
    import cProfile

    prof = cProfile.Profile()
    try:
        return prof.runcall(fn, *args)
    finally:
        prof.dump_stats(str(Path(out_dir) / f"{name}-{os.getpid()}.prof"))


def _sim_entry(sc: Scenario, opts: SimOptions, record_path: str | None, level: int) -> None:
    _child_logging(level)
    _install_stop_handlers()
    rep = _profiled("sim", serve_sim, sc, opts, record_path)
    sys.exit(1 if rep.get("error") else 0)


def _controller_entry(sc: Scenario, opts: ControllerOptions, record_path: str | None, level: int) -> None:
    _child_logging(level)
    _install_stop_handlers()
    _profiled("controller", serve_controller, sc, opts, record_path)


def _pilot_entry(sc: Scenario, url: str, level: int) -> None:
    _child_logging(level)
    _install_stop_handlers()
    serve_pilot(sc, url)


# ---------------------------------------------------------------- merging a run's records


def merge_records(sc: Scenario, sim_npz: Path, ctrl_npz: Path | None, wall_s: float | None, transport: str) -> RunResult:
    """Join the simulator's and the autopilot's records step by step into a RunResult."""
    from sitl_bridge.runner import result_from_trace

    sim = np.load(sim_npz)
    sim_rep = json.loads(str(sim["report"]))
    ctrl_rows: dict[int, tuple[AttitudeSetpoint, ControlOutput]] = {}
    ctrl_rep: dict[str, Any] = {}
    if ctrl_npz is not None and ctrl_npz.exists():
        c = np.load(ctrl_npz)
        ctrl_rep = json.loads(str(c["report"]))
        for k, sp, o in zip(c["k"], c["setpoints"], c["outputs"]):
            thrust = None if math.isnan(sp[3]) else float(sp[3])
            o = [float(x) for x in o]
            out = ControlOutput(
                (o[0], o[1], o[2], o[3]), o[4], o[5], o[6], o[7], tuple(o[8:11]), tuple(o[11:14]), tuple(o[14:17])
            )
            ctrl_rows[int(k)] = (AttitudeSetpoint(float(sp[0]), float(sp[1]), float(sp[2]), thrust), out)
    rec = Recorder()
    missing = 0
    nan_out = ControlOutput((math.nan,) * 4, math.nan, math.nan, math.nan, math.nan)
    dt = sc.sim.control_dt_s
    for row, motors, tq in zip(sim["states"], sim["motors"], sim["torques"]):
        s = VehicleState(*(float(x) for x in row))
        k = round(s.t_s / dt)
        sp, out = ctrl_rows.get(k, (AttitudeSetpoint(math.nan, math.nan, math.nan), nan_out))
        if k not in ctrl_rows:
            missing += 1
        rec.record(s, sp, out, tuple(float(x) for x in motors), tq)
    reason = sim_rep.get("reason", "")
    extra = {
        "lockstep": {k: sim_rep.get(k) for k in ("resends", "stale_answers", "late_answers", "realtime_factor")},
        "sim_link": sim_rep.get("link"),
        "controller_report": {k: v for k, v in ctrl_rep.items() if k != "statustexts"},
        "missing_controller_rows": missing,
    }
    diverged = bool(sim_rep.get("diverged", False))
    wall = float(sim_rep.get("wall_s", wall_s or 0.0))
    result = result_from_trace(sc, None, rec.arrays(), wall, reason, transport, extra, diverged)
    if ctrl_rep.get("controller"):
        result.controller = ctrl_rep["controller"]
    return result


def _spawn(target: Any, args: tuple) -> mp.process.BaseProcess:
    ctx = mp.get_context("spawn")
    p = ctx.Process(target=target, args=args, daemon=False)
    p.start()
    return p


def _stop_process(p: mp.process.BaseProcess, timeout_s: float = 5.0) -> None:
    if p.is_alive():
        p.join(timeout_s)
    if p.is_alive():
        os.kill(p.pid, signal.SIGTERM)
        p.join(timeout_s)
    if p.is_alive():
        p.kill()
        p.join(1.0)


def _pin_children_to_one_cpu() -> set[int] | None:
    """Pin this process (and so the children it spawns next) to one CPU; return the old set."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        saved = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(saved)})
    except OSError:
        return None
    return saved


def run_lockstep(
    sc: Scenario,
    controller_name: str | None = None,
    policy: str | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    sim_options: SimOptions | None = None,
    tx_loss: float = 0.0,
    sim_first: bool = False,
    gcs_urls: tuple[str, ...] = (),
    pin_cpu: bool = True,
) -> RunResult:
    """Fly ``sc`` through a simulator process and an autopilot process in lockstep over UDP.

    Parameters
    ----------
    sc : Scenario
    controller_name, policy : str, optional
        As for the in-process run (``cli.resolve_controller``).
    out_dir : path, optional
        Where ``flight.tlog`` goes when ``gcs_urls`` are given (the caller writes the
        summary/trace/plot with ``output.write_run``).
    sim_options : SimOptions, optional
        Default: lockstep as fast as possible on a free port.
    tx_loss : float
        Injected loss of every outgoing datagram on both sides (tests).
    sim_first : bool
        Start the simulator before the autopilot (start-up order test).
    gcs_urls : tuple of str
        Ground-station links of the autopilot (none by default).
    pin_cpu : bool
        Run both processes on one CPU. Lockstep is serial (one process waits while the other
        works), and a wake-up across vCPUs costs far more than a context switch on one:
        measured here 5.4x real time pinned against 3.3x unpinned (paper-step, 20 s).

    Returns
    -------
    RunResult
        ``transport = "mavlink-lockstep"``; ``extra["lockstep"]`` has resends and the
        achieved real-time factor.
    """
    port = free_udp_port()
    so = sim_options or SimOptions()
    import dataclasses

    so = dataclasses.replace(so, url=f"udpin:127.0.0.1:{port}", tx_loss=tx_loss or so.tx_loss)
    tlog = str(Path(out_dir) / "flight.tlog") if (out_dir is not None and gcs_urls) else None
    co = ControllerOptions(
        sim_url=f"udpout:127.0.0.1:{port}",
        gcs_urls=tuple(gcs_urls),
        setpoints="scenario",
        controller_name=controller_name,
        policy=policy,
        tlog_path=tlog,
        exit_with_sim=True,
        tx_loss=tx_loss,
    )
    level = logging.getLogger().getEffectiveLevel()
    with tempfile.TemporaryDirectory(prefix="sitl-lockstep-") as tmp:
        sim_rec = str(Path(tmp) / "sim.npz")
        ctrl_rec = str(Path(tmp) / "ctrl.npz")
        procs = []
        sim_p = None
        saved_affinity = _pin_children_to_one_cpu() if pin_cpu else None
        try:
            if sim_first:
                sim_p = _spawn(_sim_entry, (sc, so, sim_rec, level))
                procs.append(sim_p)
            ctrl_p = _spawn(_controller_entry, (sc, co, ctrl_rec, level))
            procs.append(ctrl_p)
            if sim_p is None:
                sim_p = _spawn(_sim_entry, (sc, so, sim_rec, level))
                procs.append(sim_p)
            if saved_affinity is not None:  # children have inherited the pinning
                os.sched_setaffinity(0, saved_affinity)
                saved_affinity = None
            sim_p.join()
            _stop_process(ctrl_p, 3.0)
        except KeyboardInterrupt:
            for p in procs:
                if p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
            for p in procs:
                _stop_process(p)
        finally:
            if saved_affinity is not None:
                os.sched_setaffinity(0, saved_affinity)
        if not Path(sim_rec).exists():
            raise RuntimeError(f"simulator process failed (exit code {sim_p.exitcode if sim_p else None}); see its log above")
        result = merge_records(sc, Path(sim_rec), Path(ctrl_rec), None, "mavlink-lockstep")
    err = result.extra.get("lockstep", {})
    log.info(
        "lockstep run: %d steps, %s resends, real-time factor %.1f",
        len(result.trace["t_s"]),
        err.get("resends"),
        result.realtime_factor,
    )
    return result


# ---------------------------------------------------------------- up


def up(
    sc: Scenario,
    out_dir: Path,
    gcs_url: str = DEFAULT_GCS,
    realtime: bool = False,
    speed: float = 1.0,
    pilot: bool = True,
    sim_url: str = DEFAULT_SIM_LISTEN,
    controller_name: str | None = None,
    policy: str | None = None,
    duration_s: float | None = None,
    lockstep: bool = True,
    write_files: bool = True,
) -> RunResult | None:
    """Start simulator, autopilot and (optionally) the pilot as separate processes; fly; write files.

    Ends after the scenario duration (or ``duration_s``); Ctrl-C or SIGTERM stop every
    process cleanly and the run's files (``flight.tlog``, ``summary.json``, ``trace.csv``,
    ``response.png``) are still written from what was flown.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sim_url = sim_url.replace("udpout:", "udpin:")
    host_port = sim_url.split(":", 1)[1]
    gcs_urls = [gcs_url] if gcs_url else []
    pilot_url = None
    if pilot:
        pp = free_udp_port()
        gcs_urls.append(f"udpin:127.0.0.1:{pp}")
        pilot_url = f"udpout:127.0.0.1:{pp}"
    so = SimOptions(url=sim_url, lockstep=lockstep, realtime=realtime or speed != 1.0, speed=speed, duration_s=duration_s,
                    startup_timeout_s=60.0)  # fmt: skip
    co = ControllerOptions(
        sim_url=f"udpout:{host_port}",
        gcs_urls=tuple(gcs_urls),
        setpoints="gcs",
        controller_name=controller_name,
        policy=policy,
        tlog_path=str(out_dir / "flight.tlog"),
        exit_with_sim=False,
        wait_for_gcs=pilot,
    )
    level = logging.getLogger().getEffectiveLevel()
    sim_rec = out_dir / ".sim-record.npz"
    ctrl_rec = out_dir / ".controller-record.npz"
    for f in (sim_rec, ctrl_rec):
        f.unlink(missing_ok=True)
    procs: list[mp.process.BaseProcess] = []
    old_term = signal.getsignal(signal.SIGTERM)

    interrupted = []

    def on_term(signum: int, frame: Any) -> None:
        if not interrupted:  # only the first signal interrupts; shutdown itself is not interrupted
            interrupted.append(signum)
            raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    old_int = signal.signal(signal.SIGINT, on_term)
    try:
        ctrl_p = _spawn(_controller_entry, (sc, co, str(ctrl_rec), level))
        procs.append(ctrl_p)
        if pilot_url:
            procs.append(_spawn(_pilot_entry, (sc, pilot_url, level)))
        sim_p = _spawn(_sim_entry, (sc, so, str(sim_rec), level))
        procs.append(sim_p)
        log.info("up: sim on %s, autopilot -> GCS %s%s; output %s", sim_url, gcs_url, " + pilot" if pilot else "", out_dir)
        sim_p.join()
    except KeyboardInterrupt:
        log.info("up: interrupted, shutting down")
    finally:
        for p in procs:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        for p in procs:
            _stop_process(p)
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    if not sim_rec.exists():
        log.error("up: the simulator left no record")
        return None
    sc_run = _scenario_with_duration(sc, duration_s)
    result = merge_records(sc_run, sim_rec, ctrl_rec, None, "mavlink-up")
    if write_files:
        from sitl_bridge.output import write_run

        write_run(result, out_dir)
    for f in (sim_rec, ctrl_rec):
        f.unlink(missing_ok=True)
    return result


# ---------------------------------------------------------------- CLI


def add_arguments_sim(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sitl-bridge sim``."""
    p.add_argument("scenario", nargs="?", default="paper-step", help="scenario file or shipped name")
    p.add_argument("--url", default=DEFAULT_SIM_LISTEN, help=f"where to listen (default {DEFAULT_SIM_LISTEN})")
    _pace_args(p)
    p.add_argument("--resend-timeout", type=float, default=0.01, help="re-send the state after this many s without answer")
    p.add_argument("--stall-limit", type=float, default=10.0, help="end the run after this many s without answer")
    p.add_argument("--duration", type=float, default=None, help="override the scenario duration, s")
    p.add_argument("--loss", type=float, default=0.0, help=argparse.SUPPRESS)


def _pace_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--realtime", action="store_true", help="pace the simulation to wall clock (x --speed)")
    p.add_argument("--speed", type=float, default=None, help="real-time factor wanted (float; implies --realtime)")
    p.add_argument(
        "--no-lockstep",
        dest="lockstep",
        action="store_false",
        help="with --realtime: hold the last command when an answer is late",
    )


def add_arguments_controller(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sitl-bridge controller``."""
    p.add_argument("--scenario", default="paper-step", help="scenario whose controller, gains and rates to use")
    p.add_argument("--controller", default=None, help="adrc, pid or ddpg-adrc (default: best available)")
    p.add_argument("--policy", default=None, help="policy folder for ddpg-adrc")
    p.add_argument("--sim", default=DEFAULT_SIM_CONNECT, help=f"simulator link (default {DEFAULT_SIM_CONNECT})")
    p.add_argument("--gcs", action="append", default=None, help=f"ground-station link, repeatable (default {DEFAULT_GCS})")
    p.add_argument("--setpoints", choices=("gcs", "scenario"), default="gcs", help="setpoint source (default gcs)")
    p.add_argument("--tlog", default=None, help="telemetry log of the GCS links (default none)")
    p.add_argument("--disarmed", action="store_true", help="start disarmed")
    p.add_argument("--loss", type=float, default=0.0, help=argparse.SUPPRESS)


def add_arguments_up(p: argparse.ArgumentParser) -> None:
    """Arguments of ``sitl-bridge up``."""
    p.add_argument("scenario", nargs="?", default="paper-step", help="scenario file or shipped name")
    p.add_argument("--gcs", default=DEFAULT_GCS, help=f"ground-station link (default {DEFAULT_GCS})")
    _pace_args(p)
    p.add_argument(
        "--pilot",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fly the scenario's commands (default); --no-pilot waits for your ground station and runs in real time",
    )
    p.add_argument("--out", default=None, help="output folder (default runs/<scenario>-up)")
    p.add_argument("--sim-port", type=int, default=DEFAULT_SIM_PORT, help=f"simulator UDP port (default {DEFAULT_SIM_PORT})")
    p.add_argument("--controller", default=None, help="adrc, pid or ddpg-adrc (default: best available)")
    p.add_argument("--policy", default=None, help="policy folder for ddpg-adrc")
    p.add_argument("--duration", type=float, default=None, help="override the scenario duration, s")


def _speed(args: argparse.Namespace) -> tuple[bool, float]:
    speed = 1.0 if args.speed is None else float(args.speed)
    if not (speed > 0.0 and math.isfinite(speed)):
        from sitl_bridge.cli import UsageError

        raise UsageError(f"--speed must be a positive finite number, got {args.speed!r}")
    return bool(args.realtime or args.speed is not None), speed


def sim_main(args: argparse.Namespace) -> int:
    """``sitl-bridge sim SCENARIO``: the simulator process."""
    _install_stop_handlers()
    realtime, speed = _speed(args)
    sc = load_scenario(args.scenario)
    opts = SimOptions(
        url=args.url,
        lockstep=args.lockstep,
        realtime=realtime,
        speed=speed,
        resend_timeout_s=args.resend_timeout,
        stall_limit_s=args.stall_limit,
        duration_s=args.duration,
        tx_loss=args.loss,
        startup_timeout_s=3600.0,
    )
    rep = serve_sim(sc, opts)
    print(f"sim: {rep.get('steps', 0)} steps, real-time factor {rep.get('realtime_factor', float('nan')):.1f}, "
          f"resends {rep['resends']}" + (f", {rep['reason']}" if rep.get("reason") else ""))  # fmt: skip
    return 1 if rep.get("error") else 0


def controller_main(args: argparse.Namespace) -> int:
    """``sitl-bridge controller``: the autopilot process (runs until Ctrl-C / SIGTERM)."""
    _install_stop_handlers()
    sc = load_scenario(args.scenario)
    opts = ControllerOptions(
        sim_url=args.sim,
        gcs_urls=tuple(args.gcs or [DEFAULT_GCS]),
        setpoints=args.setpoints,
        controller_name=args.controller,
        policy=args.policy,
        tlog_path=args.tlog,
        armed=not args.disarmed,
        tx_loss=args.loss,
    )
    rep = serve_controller(sc, opts)
    print(f"controller: {rep['answers']} steps answered, {rep['duplicates']} duplicates, {rep['failsafes']} failsafes")
    return 0


def up_main(args: argparse.Namespace) -> int:
    """``sitl-bridge up SCENARIO``: simulator + autopilot (+ pilot) as separate processes."""
    realtime, speed = _speed(args)
    if not args.pilot:
        realtime = True  # a person flies: wall-clock pacing (x --speed), as PX4 SITL does
    sc = load_scenario(args.scenario)
    _resolve_controller(sc, args.controller, args.policy)  # a bad controller or policy fails here, not in a child
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-up"
    result = up(
        sc,
        out,
        gcs_url=args.gcs,
        realtime=realtime,
        speed=speed,
        pilot=args.pilot,
        sim_url=f"udpin:127.0.0.1:{args.sim_port}",
        controller_name=args.controller,
        policy=args.policy,
        duration_s=args.duration,
        lockstep=args.lockstep,
    )
    if result is None:
        return 1
    rtf = result.extra.get("lockstep", {}).get("realtime_factor")
    print(
        f"up: {len(result.trace['t_s'])} steps, achieved real-time factor {rtf:.2f}; "
        f"wrote {out}/flight.tlog, summary.json, trace.csv"
    )
    return 1 if result.diverged else 0


def add_subcommands(subparsers: Any) -> None:
    """Register ``sim``, ``controller`` and ``up`` on the CLI's subparsers."""
    p = subparsers.add_parser("sim", help="simulator process: JSBSim behind MAVLink HIL (UDP 4560)")
    add_arguments_sim(p)
    p.set_defaults(func=sim_main)
    p = subparsers.add_parser("controller", help="autopilot process: controller core behind MAVLink")
    add_arguments_controller(p)
    p.set_defaults(func=controller_main)
    p = subparsers.add_parser("up", help="start simulator, autopilot and pilot; fly a scenario")
    add_arguments_up(p)
    p.set_defaults(func=up_main)


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry: ``python -m sitl_bridge.transport.processes {sim,controller,up} ...``."""
    parser = argparse.ArgumentParser(prog="python -m sitl_bridge.transport.processes")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    add_subcommands(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
