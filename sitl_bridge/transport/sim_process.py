"""The simulator process: JSBSim behind MAVLink HIL, in lockstep with one autopilot.

Listens on ``udpin:127.0.0.1:4560`` (by default). Every control step it sends
HIL_STATE_QUATERNION + HIL_SENSOR (one datagram, ``time_usec`` = sim time) and applies the
HIL_ACTUATOR_CONTROLS answer for that ``time_usec`` with the
:class:`~sitl_bridge.loop.SimulatorStage` of the in-process loop.

Lockstep: the simulator does not step until the answer for the current ``time_usec`` has
arrived; it re-sends the state after ``resend_timeout_s`` (the autopilot recognises the
duplicate by its time stamp and answers from its cache); it waits for an autopilot to say
hello before it starts; a stall longer than ``stall_limit_s`` ends the run with a clear
message. With ``realtime`` a sleep-debt pacer holds it to ``speed`` x wall clock; without
lockstep a late answer means the last command is held.

The simulator talks only to the autopilot it paired with (the first address that sent it a
good message); datagrams from any other address are dropped and counted
(``LinkStats.foreign``), except that once the autopilot has been silent for
``controller_timeout_s`` a new one (a restarted autopilot) may take its place.

A dead autopilot
----------------
* Lockstep (any pace): no answer for ``controller_timeout_s`` of wall time pauses the flight
  with a warning (sim time stands still, so it is noticed after 0 s of simulation time); the
  state keeps being re-sent, and the flight resumes when an autopilot (the same or a
  restarted one) answers. ``stall_limit_s`` (default infinite for ``up``) ends it.
* Real time without lockstep: after ``controller_timeout_s`` of *simulation* time without an
  answer the failsafe takes over: first all four rotors turn at the mean of the last command
  (no torque: the vehicle stops being steered, holding roughly its thrust), then after
  ``failsafe_hover_s`` the rotors are cut. Answers coming back end the failsafe.

Recording: with ``rows_path`` the simulator's columns are streamed to a
:class:`~sitl_bridge.results.RowLog` every 0.25 s of wall time (``spill`` keeps nothing in
memory: an unbounded flight); the :class:`~sitl_bridge.transport.reports.SimReport` goes to
``report_path`` (JSON) at the end, also on SIGINT/SIGTERM.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from sitl_bridge.builders import with_duration
from sitl_bridge.config import Scenario
from sitl_bridge.results import Recorder
from sitl_bridge.stages import SimulatorStage
from sitl_bridge.transport import codec, wire
from sitl_bridge.transport.launch import StopFlag
from sitl_bridge.transport.link import Link, LinkStats
from sitl_bridge.transport.reports import SimReport

log = logging.getLogger(__name__)
_new_tuple = tuple.__new__

DEFAULT_SIM_PORT = 4560
DEFAULT_SIM_LISTEN = f"udpin:127.0.0.1:{DEFAULT_SIM_PORT}"
#: STATUSTEXT the simulator sends when its run is over.
END_TEXT = "sim: end of run"
SIM_COMPID = 51


class LockstepStallError(RuntimeError):
    """No answer from the autopilot for longer than the stall limit."""

    @classmethod
    def at(cls, t_s: float, limit_s: float) -> LockstepStallError:
        """The stall of the step at sim time ``t_s`` after ``limit_s`` of wall time."""
        return cls(f"lockstep stall: no HIL_ACTUATOR_CONTROLS for t = {t_s:.3f} s within {limit_s:g} s")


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
    controller_timeout_s : float
        The autopilot counts as lost after this long without an answer: wall time in lockstep
        (the flight pauses), simulation time otherwise (the failsafe takes over), s.
    failsafe_hover_s : float
        Real time without lockstep: equal rotors this long (sim time) before the cut, s.
    unbounded : bool
        Fly until stopped (past the scenario's end: no disturbance torque; the autopilot holds
        the last setpoint).
    allow_remote : bool
        Listen on a non-loopback address.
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
    controller_timeout_s: float = 0.25
    failsafe_hover_s: float = 2.0
    unbounded: bool = False
    allow_remote: bool = False


def save_report(path: str | Path, report: object) -> None:
    """Write a report (a dataclass with ``to_dict``) as JSON, atomically (never raises)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    try:
        doc = report.to_dict() if hasattr(report, "to_dict") else report
        tmp.write_text(json.dumps(doc, default=str))
        tmp.replace(p)
    except (OSError, TypeError, ValueError) as exc:
        log.error("cannot write %s: %s", p, exc)


def serve_sim(
    scenario: Scenario,
    opts: SimOptions,
    record_path: str | None = None,
    rows_path: str | None = None,
    report_path: str | None = None,
    spill: bool = False,
) -> SimReport:
    """Run the simulator process's loop; returns its report.

    Parameters
    ----------
    scenario : Scenario
    opts : SimOptions
    record_path : str, optional
        Save the rows and the report there at the end (``.npz``,
        :meth:`~sitl_bridge.results.Recorder.save`).
    rows_path : str, optional
        Stream the rows there as the run goes (:class:`~sitl_bridge.results.RowLog`).
    report_path : str, optional
        Write the report there (JSON) at the end.
    spill : bool
        With ``rows_path``: keep no rows in memory.
    """
    scenario = with_duration(scenario, opts.duration_s)
    stage = SimulatorStage(scenario)
    link = Link(opts.url, source_system=1, source_component=SIM_COMPID, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed,
                spin_s=opts.spin_s, fast_hil=True, pair=True, allow_remote=opts.allow_remote,
                repair_after_s=opts.controller_timeout_s)  # fmt: skip
    recorder = Recorder()
    if rows_path is not None:
        recorder.stream_to(rows_path, spill=spill)
    report = SimReport()
    dt_s = scenario.sim.control_dt_s
    try:
        # Wait for an autopilot to say hello (we learn its address from it).
        t0 = time.monotonic()
        while not link.conn.clients:
            if StopFlag.requested:
                raise KeyboardInterrupt
            if time.monotonic() - t0 > opts.startup_timeout_s:
                raise LockstepStallError(f"no autopilot connected to {link.url} within {opts.startup_timeout_s:g} s")
            link.poll(0.05)
        log.info("sim: autopilot connected on %s", link.url)
        state = stage.reset()
        last_motors: tuple = (0.0, 0.0, 0.0, 0.0)
        wall0 = time.perf_counter()
        pace0 = wall0
        steps = itertools.count() if opts.unbounded else range(scenario.n_control_steps)
        lost_at_wall: float | None = None
        last_answer_k = -1
        failsafe_since_k: int | None = None
        timeout_steps = max(1, round(opts.controller_timeout_s / dt_s))
        lockstep = opts.lockstep
        resend_s = opts.resend_timeout_s
        sysid, compid = link.source_system, link.source_component
        pack_state, recv_hil = wire.pack_state, link.recv_hil
        decode_actuators = wire.decode_actuators_datagram
        record_sim, torque, diverged = recorder.record_sim, stage.torque, stage.diverged
        # SimulatorStage.advance written out below (this runs every step): the disturbance
        # torque set when it changes, then the FDM's advance (QuadrotorFDM.advance).
        fdm = stage.fdm
        n_sub, advance = stage.n_sub, fdm.advance
        applied_torque = (0.0, 0.0, 0.0)  # what stage.reset() left
        for k in steps:
            if StopFlag.requested:
                report.reason = "stopped by signal"
                break
            t_us = round(state.t_s * 1e6)  # codec.s_to_us
            packed = pack_state(state, link.next_seq(2), sysid, compid)
            link.send_packed(packed, 2)
            answer = None  # the rotor commands answering t_us
            if lockstep:
                # One blocking receive per datagram (socket receive timeout); timers only when
                # something other than the answer came back.
                sent_at = time.perf_counter()
                resend_at = sent_at + resend_s
                stall_at = sent_at + opts.stall_limit_s
                wait_s = resend_s
                while True:
                    act = recv_hil(wait_s, decode_actuators, 1)
                    if act is not None:
                        if act[0] == t_us:
                            answer = act[1]
                            break
                        report.stale_answers += 1
                    elif link.backlog:
                        for m in link.take_backlog():
                            if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                                continue
                            if m.time_usec == t_us:
                                answer = codec.decode_actuators(m).motor_rad_s
                            else:
                                report.stale_answers += 1
                        if answer is not None:
                            break
                    if StopFlag.requested:
                        break
                    now = time.perf_counter()
                    if lost_at_wall is None and now - sent_at >= opts.controller_timeout_s:
                        lost_at_wall = now
                        report.controller_losses += 1
                        log.warning("sim: lockstep paused at t = %.3f s: no answer from the autopilot for %.2f s; "
                                    "waiting for it (a restarted autopilot resumes the flight)", state.t_s,
                                    opts.controller_timeout_s)  # fmt: skip
                    if now >= stall_at:
                        raise LockstepStallError.at(state.t_s, opts.stall_limit_s)
                    if now >= resend_at:
                        link.send_packed(packed, 2)
                        report.resends += 1
                        resend_at = now + resend_s
                    wait_s = min(resend_at, stall_at) - now
            else:
                now = time.perf_counter()
                sent_at = now
                resend_at = now + opts.resend_timeout_s
                stall_at = now + opts.stall_limit_s
                step_deadline = pace0 + (k + 1) * dt_s / opts.speed if opts.realtime else math.inf
                while answer is None:
                    now = time.perf_counter()
                    wait_s = min(resend_at, stall_at, step_deadline) - now
                    for m in link.poll(wait_s) if wait_s > 0 else link.poll(0.0):
                        if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                            continue
                        if m.time_usec == t_us:
                            answer = codec.decode_actuators(m).motor_rad_s
                        elif m.time_usec < t_us:
                            last_motors = codec.decode_actuators(m).motor_rad_s  # late answer of an older step
                            report.stale_answers += 1
                        else:
                            report.stale_answers += 1
                    if answer is not None or StopFlag.requested:
                        break
                    now = time.perf_counter()
                    if now >= step_deadline:
                        report.late_answers += 1
                        break
                    if now >= stall_at:
                        raise LockstepStallError.at(state.t_s, opts.stall_limit_s)
                    if now >= resend_at:
                        link.send_packed(packed, 2)
                        report.resends += 1
                        resend_at = now + opts.resend_timeout_s
            if answer is None and StopFlag.requested:
                report.reason = "stopped by signal"
                break
            if lost_at_wall is not None and answer is not None:
                paused_s = time.perf_counter() - lost_at_wall + opts.controller_timeout_s
                report.paused_s += paused_s
                log.warning("sim: autopilot answering again at t = %.3f s: flight resumed after %.2f s", state.t_s, paused_s)
                lost_at_wall = None
            if answer is not None:
                motors = answer
                last_answer_k = k
                if failsafe_since_k is not None:
                    log.warning("sim: autopilot back at t = %.3f s: failsafe ended", state.t_s)
                    failsafe_since_k = None
                last_motors = motors
            elif k - last_answer_k >= timeout_steps and last_answer_k >= 0:
                if failsafe_since_k is None:
                    failsafe_since_k = k
                    report.controller_losses += 1
                    report.detection_latency_s = (k - last_answer_k) * dt_s
                    log.warning("sim: no answer from the autopilot for %.3f s (sim time) at t = %.3f s: failsafe, equal "
                                "rotors for %.1f s, then cut", (k - last_answer_k) * dt_s, state.t_s,
                                opts.failsafe_hover_s)  # fmt: skip
                if (k - failsafe_since_k) * dt_s < opts.failsafe_hover_s:
                    mean = sum(last_motors) / 4.0
                    motors = (mean, mean, mean, mean)
                else:
                    motors = (0.0, 0.0, 0.0, 0.0)
                report.failsafe_steps += 1
            else:
                motors = last_motors
            tq = torque(k)
            record_sim(state, motors, tq)
            reason = diverged(state)
            if reason:
                report.reason = reason
                report.diverged = True
                break
            if tq != applied_torque:
                fdm.set_disturbance_torque(*tq)
                applied_torque = tq
            w1, w2, w3, w4 = motors
            state = advance(w1, w2, w3, w4, n_sub)
            if opts.realtime:
                debt = pace0 + (k + 1) * dt_s / opts.speed - time.perf_counter()
                if debt > 0.0:
                    time.sleep(debt)
                elif debt < -0.25:
                    pace0 -= debt  # fell far behind (paused, stalled): forgive instead of racing
        report.wall_s = time.perf_counter() - wall0
        end = wire.statustext(wire.mavlink.MAV_SEVERITY_INFO, END_TEXT)
        for _ in range(3):
            link.send_bytes(end.pack(link.mav))
    except LockstepStallError as exc:
        report.error = str(exc)
        report.reason = str(exc)
        report.diverged = True  # a failed run: reported like a divergence (exit status 1)
        log.error("%s", exc)
    except KeyboardInterrupt:
        report.reason = "stopped by signal"
    finally:
        if report.wall_s == 0.0 and "wall0" in locals():
            report.wall_s = time.perf_counter() - wall0
        stage.close()
        report.steps = len(recorder)
        report.sim_s = len(recorder) * dt_s
        report.link = LinkStats(**asdict(link.stats))
        link.close()
        recorder.close_stream()
        if record_path is not None:
            recorder.save(record_path, report)
        if report_path is not None:
            save_report(report_path, report)
    return report
