"""The simulator's side of each step's exchange: the answer, and what to fly without one.

:func:`receive_lockstep` waits for the HIL_ACTUATOR_CONTROLS answering the state just sent
(re-sending it, pausing, ending with :class:`LockstepStallError` after the stall limit);
:func:`receive_free_running` takes it only if it comes before the step's real-time deadline.
:class:`AutopilotWatch` turns the answer (or its absence) into the rotor commands flown:
the answer, the last one held, or the failsafe's; :class:`Pacer` holds a real-time run to
its speed. :func:`~sitl_bridge.transport.sim_process.serve_sim` composes them; its module
docstring describes the behaviour.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol

from sitl_bridge.transport import codec, hil_frames
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.reports import SimReport
from sitl_bridge.transport.stop import StopRequest

log = logging.getLogger("sitl_bridge.transport.sim_process")  # the simulator process speaks under one name


class LockstepStallError(RuntimeError):
    """No answer from the autopilot for longer than the stall limit."""

    @classmethod
    def at(cls, t_s: float, limit_s: float) -> LockstepStallError:
        """The stall of the step at sim time ``t_s`` after ``limit_s`` of wall time."""
        return cls(f"lockstep stall: no HIL_ACTUATOR_CONTROLS for t = {t_s:.3f} s within {limit_s:g} s")


class ExchangeOptions(Protocol):
    """The options these functions read (:class:`~sitl_bridge.transport.sim_process.SimOptions` has them), s."""

    resend_timeout_s: float
    stall_limit_s: float
    controller_timeout_s: float
    failsafe_hover_s: float


def receive_lockstep(
    link: Link,
    packed: bytes,
    t_us: int,
    t_s: float,
    opts: ExchangeOptions,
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
            link.resend_packed(packed, 2)
            report.resends += 1
            resend_at = now + resend_s
        wait_s = min(resend_at, stall_at) - now


def receive_free_running(
    link: Link,
    packed: bytes,
    t_us: int,
    t_s: float,
    step_deadline: float,
    opts: ExchangeOptions,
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
            link.resend_packed(packed, 2)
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

    def __init__(self, opts: ExchangeOptions, dt_s: float, report: SimReport) -> None:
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
