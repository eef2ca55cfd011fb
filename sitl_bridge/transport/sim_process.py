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
from sitl_bridge.core.types import VehicleState
from sitl_bridge.results import Recorder
from sitl_bridge.stages import SimulatorStage
from sitl_bridge.transport import codec, hil_frames, wire
from sitl_bridge.transport.link import Link, LinkStats
from sitl_bridge.transport.reports import SimReport
from sitl_bridge.transport.stop import StopRequest

log = logging.getLogger(__name__)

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
    stop: StopRequest | None = None,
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
    stop : StopRequest, optional
        The run ends (``reason`` "stopped by signal") when it is set; None: only at its end.
    """
    stop = StopRequest() if stop is None else stop
    scenario = with_duration(scenario, opts.duration_s)
    stage = SimulatorStage(scenario)
    link = Link(opts.url, source_system=1, source_component=SIM_COMPID, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed,
                spin_s=opts.spin_s, fast_hil=True, pair=True, allow_remote=opts.allow_remote,
                repair_after_s=opts.controller_timeout_s)  # fmt: skip
    recorder = _open_recorder(rows_path, spill)
    report = SimReport()
    wall0: float | None = None
    try:
        wait_for_autopilot(link, opts, stop)
        state = stage.reset()
        wall0 = time.perf_counter()
        _fly(scenario, stage, link, opts, recorder, report, stop, state, wall0)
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
        if report.wall_s == 0.0 and wall0 is not None:
            report.wall_s = time.perf_counter() - wall0
        stage.close()
        _complete_report(report, recorder, link, scenario.sim.control_dt_s)
        link.close()
        _close_recording(recorder, report, record_path, report_path)
    return report


def wait_for_autopilot(link: Link, opts: SimOptions, stop: StopRequest) -> None:
    """Wait until an autopilot has said hello (the link learns its address from it).

    Raises :class:`LockstepStallError` after ``opts.startup_timeout_s`` of wall time and
    KeyboardInterrupt when ``stop`` is set.
    """
    t0 = time.monotonic()
    while not link.conn.clients:
        if stop.requested:
            raise KeyboardInterrupt
        if time.monotonic() - t0 > opts.startup_timeout_s:
            raise LockstepStallError(f"no autopilot connected to {link.url} within {opts.startup_timeout_s:g} s")
        link.poll(0.05)
    log.info("sim: autopilot connected on %s", link.url)


def _fly(
    scenario: Scenario,
    stage: SimulatorStage,
    link: Link,
    opts: SimOptions,
    recorder: Recorder,
    report: SimReport,
    stop: StopRequest,
    state: VehicleState,
    wall0: float,
) -> None:
    """The control steps: send the state, receive the answer, the rotor commands, record, advance.

    The answer comes from :func:`receive_lockstep` or :func:`receive_free_running`; the rotor
    commands from :class:`AutopilotWatch` (the answer, the last one held, or the failsafe's);
    :class:`Pacer` holds the loop to real time when asked. Ends at the scenario's end (never,
    ``unbounded``), on a divergence (``report.reason``) or when ``stop`` is set.
    """
    dt_s = scenario.sim.control_dt_s
    steps = itertools.count() if opts.unbounded else range(scenario.n_control_steps)
    watch = AutopilotWatch(opts, dt_s, report)
    pacer = Pacer(wall0, dt_s, opts.speed) if opts.realtime else None
    lockstep = opts.lockstep
    sysid, compid = link.source_system, link.source_component
    pack_state = hil_frames.pack_state
    record_sim, torque, diverged = recorder.record_sim, stage.torque, stage.diverged
    # SimulatorStage.advance written out below (this runs every step): the disturbance
    # torque set when it changes, then the FDM's advance (QuadrotorFDM.advance).
    fdm = stage.fdm
    n_sub, advance = stage.n_sub, fdm.advance
    applied_torque = (0.0, 0.0, 0.0)  # what stage.reset() left
    for k in steps:
        if stop.requested:
            report.reason = "stopped by signal"
            break
        t_s = state.t_s
        t_us = round(t_s * 1e6)  # codec.s_to_us
        packed = pack_state(state, link.next_seq(2), sysid, compid)
        link.send_packed(packed, 2)
        if lockstep:
            answer = receive_lockstep(link, packed, t_us, t_s, opts, report, watch, stop)
        else:
            deadline = pacer.deadline(k) if pacer is not None else math.inf
            answer = receive_free_running(link, packed, t_us, t_s, deadline, opts, report, watch, stop)
        if answer is None and stop.requested:
            report.reason = "stopped by signal"
            break
        motors = watch.motors(k, answer, t_s)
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
        if pacer is not None:
            pacer.wait(k)


def receive_lockstep(
    link: Link,
    packed: bytes,
    t_us: int,
    t_s: float,
    opts: SimOptions,
    report: SimReport,
    watch: AutopilotWatch,
    stop: StopRequest,
) -> tuple[float, float, float, float] | None:
    """Wait for the answer to the state ``packed`` of ``t_us``: its rotor commands, rad/s.

    One blocking receive per datagram (the socket's receive timeout); timers only when
    something other than the answer came back. The state is re-sent every
    ``opts.resend_timeout_s``; a silence of ``opts.controller_timeout_s`` tells ``watch``
    (the flight pauses); :class:`LockstepStallError` after ``opts.stall_limit_s``. Returns
    None only when ``stop`` is set. Answers to other steps are counted as stale.
    """
    recv_hil, decode_actuators = link.recv_hil, hil_frames.decode_actuators_datagram
    resend_s = opts.resend_timeout_s
    sent_at = time.perf_counter()
    resend_at = sent_at + resend_s
    stall_at = sent_at + opts.stall_limit_s
    wait_s = resend_s
    while True:
        act = recv_hil(wait_s, decode_actuators, 1)
        if act is not None:
            if act[0] == t_us:
                return act[1]
            report.stale_answers += 1
        elif link.backlog:
            answer = None
            for m in link.take_backlog():
                if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                    continue
                if m.time_usec == t_us:
                    answer = codec.decode_actuators(m).motor_rad_s
                else:
                    report.stale_answers += 1
            if answer is not None:
                return answer
        if stop.requested:
            return None
        now = time.perf_counter()
        if now - sent_at >= opts.controller_timeout_s:
            watch.silent(now, t_s)
        if now >= stall_at:
            raise LockstepStallError.at(t_s, opts.stall_limit_s)
        if now >= resend_at:
            link.send_packed(packed, 2)
            report.resends += 1
            resend_at = now + resend_s
        wait_s = min(resend_at, stall_at) - now


def receive_free_running(
    link: Link,
    packed: bytes,
    t_us: int,
    t_s: float,
    step_deadline: float,
    opts: SimOptions,
    report: SimReport,
    watch: AutopilotWatch,
    stop: StopRequest,
) -> tuple[float, float, float, float] | None:
    """The answer to the state of ``t_us`` if it comes before ``step_deadline`` (perf_counter), else None.

    A late answer of an older step becomes ``watch.last_motors`` (the command held); a step
    whose answer does not come in time counts as late. The state is re-sent every
    ``opts.resend_timeout_s``; :class:`LockstepStallError` after ``opts.stall_limit_s``.
    """
    now = time.perf_counter()
    resend_at = now + opts.resend_timeout_s
    stall_at = now + opts.stall_limit_s
    answer = None
    while answer is None:
        now = time.perf_counter()
        wait_s = min(resend_at, stall_at, step_deadline) - now
        for m in link.poll(wait_s) if wait_s > 0 else link.poll(0.0):
            if m.get_type() != "HIL_ACTUATOR_CONTROLS":
                continue
            if m.time_usec == t_us:
                answer = codec.decode_actuators(m).motor_rad_s
            elif m.time_usec < t_us:
                watch.last_motors = codec.decode_actuators(m).motor_rad_s  # late answer of an older step
                report.stale_answers += 1
            else:
                report.stale_answers += 1
        if answer is not None or stop.requested:
            break
        now = time.perf_counter()
        if now >= step_deadline:
            report.late_answers += 1
            break
        if now >= stall_at:
            raise LockstepStallError.at(t_s, opts.stall_limit_s)
        if now >= resend_at:
            link.send_packed(packed, 2)
            report.resends += 1
            resend_at = now + opts.resend_timeout_s
    return answer


class AutopilotWatch:
    """The rotor commands of each step, and what happens when the autopilot goes silent.

    Lockstep: :meth:`silent` (called by :func:`receive_lockstep`) notes the pause once;
    the first answer after it ends the pause (``report.paused_s``). Without lockstep: after
    ``controller_timeout_s`` of simulation time without an answer the failsafe flies
    (equal rotors at the mean of the last command for ``failsafe_hover_s``, then cut) until
    answers come back. Counts go to ``report``.

    Parameters
    ----------
    opts : SimOptions
    dt_s : float
        Control period, s.
    report : SimReport
    """

    def __init__(self, opts: SimOptions, dt_s: float, report: SimReport) -> None:
        self.opts = opts
        self.dt_s = dt_s
        self.report = report
        #: The last command answered (held when an answer is late), rad/s.
        self.last_motors: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.lost_at_wall: float | None = None
        self.last_answer_k = -1
        self.failsafe_since_k: int | None = None
        self.timeout_steps = max(1, round(opts.controller_timeout_s / dt_s))

    def silent(self, now: float, t_s: float) -> None:
        """Lockstep: no answer for ``controller_timeout_s`` of wall time at ``now`` (the step of sim time ``t_s``)."""
        if self.lost_at_wall is None:
            self.lost_at_wall = now
            self.report.controller_losses += 1
            log.warning("sim: lockstep paused at t = %.3f s: no answer from the autopilot for %.2f s; "
                        "waiting for it (a restarted autopilot resumes the flight)", t_s,
                        self.opts.controller_timeout_s)  # fmt: skip

    def motors(self, k: int, answer: tuple[float, float, float, float] | None, t_s: float) -> tuple[float, ...]:
        """The rotor commands of step ``k`` (sim time ``t_s``) given its answer (None: none came), rad/s."""
        opts = self.opts
        if answer is not None:
            if self.lost_at_wall is not None:
                paused_s = time.perf_counter() - self.lost_at_wall + opts.controller_timeout_s
                self.report.paused_s += paused_s
                log.warning("sim: autopilot answering again at t = %.3f s: flight resumed after %.2f s", t_s, paused_s)
                self.lost_at_wall = None
            self.last_answer_k = k
            if self.failsafe_since_k is not None:
                log.warning("sim: autopilot back at t = %.3f s: failsafe ended", t_s)
                self.failsafe_since_k = None
            self.last_motors = answer
            return answer
        last_answer_k = self.last_answer_k
        if k - last_answer_k >= self.timeout_steps and last_answer_k >= 0:
            report = self.report
            if self.failsafe_since_k is None:
                self.failsafe_since_k = k
                report.controller_losses += 1
                report.detection_latency_s = (k - last_answer_k) * self.dt_s
                log.warning("sim: no answer from the autopilot for %.3f s (sim time) at t = %.3f s: failsafe, equal "
                            "rotors for %.1f s, then cut", (k - last_answer_k) * self.dt_s, t_s,
                            opts.failsafe_hover_s)  # fmt: skip
            report.failsafe_steps += 1
            if (k - self.failsafe_since_k) * self.dt_s < opts.failsafe_hover_s:
                mean = sum(self.last_motors) / 4.0
                return (mean, mean, mean, mean)
            return (0.0, 0.0, 0.0, 0.0)
        return self.last_motors


class Pacer:
    """Sleep-debt pacing: step ``k`` ends no earlier than ``start + (k + 1) dt_s / speed`` (perf_counter, s).

    A loop that fell more than 0.25 s behind (paused, stalled) is forgiven instead of racing
    to catch up.
    """

    def __init__(self, start: float, dt_s: float, speed: float) -> None:
        self.start = start
        self.dt_s = dt_s
        self.speed = speed

    def deadline(self, k: int) -> float:
        """When step ``k`` is due to end, perf_counter s."""
        return self.start + (k + 1) * self.dt_s / self.speed

    def wait(self, k: int) -> None:
        """Sleep until step ``k`` is due to end."""
        debt = self.start + (k + 1) * self.dt_s / self.speed - time.perf_counter()
        if debt > 0.0:
            time.sleep(debt)
        elif debt < -0.25:
            self.start -= debt  # fell far behind (paused, stalled): forgive instead of racing


def _open_recorder(rows_path: str | None, spill: bool) -> Recorder:
    """The simulator's recorder, streaming its rows to ``rows_path`` when given."""
    recorder = Recorder()
    if rows_path is not None:
        recorder.stream_to(rows_path, spill=spill)
    return recorder


def _complete_report(report: SimReport, recorder: Recorder, link: Link, dt_s: float) -> None:
    """The steps and simulated time recorded and the link's counters, into ``report``."""
    report.steps = len(recorder)
    report.sim_s = len(recorder) * dt_s
    report.link = LinkStats(**asdict(link.stats))


def _close_recording(recorder: Recorder, report: SimReport, record_path: str | None, report_path: str | None) -> None:
    """Close the rows' stream; save the rows and the report where asked."""
    recorder.close_stream()
    if record_path is not None:
        recorder.save(record_path, report)
    if report_path is not None:
        save_report(report_path, report)
