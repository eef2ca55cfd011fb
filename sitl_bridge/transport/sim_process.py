"""The simulator process: JSBSim behind MAVLink HIL, in lockstep with one autopilot.

Listens on ``udpin:127.0.0.1:4560`` (by default). Every control step it sends
HIL_STATE_QUATERNION + HIL_SENSOR (one datagram, ``time_usec`` = sim time) and applies the
HIL_ACTUATOR_CONTROLS answer for that ``time_usec`` with the
:class:`~sitl_bridge.loop.SimulatorStage` of the in-process loop.

A scenario's ``[realism]`` is the simulator's: its plant step
(:func:`~sitl_bridge.sim.vehicle.plant_step`) applies the delay, events and actuators; with
the IMU, HIL_SENSOR carries the IMU's sample (noise and bias drawn here, in the in-process
loop's order) and says in ``fields_updated`` whether it is new
(:func:`~sitl_bridge.transport.hil_frames.pack_state`); with the battery, a BATTERY_STATUS
datagram goes out before the state every 1 / :data:`~sitl_bridge.transport.telemetry.SIM_BATTERY_RATE_HZ`
s of sim time (:func:`~sitl_bridge.transport.telemetry.battery_status`).

Lockstep: the simulator does not step until the answer for the current ``time_usec`` has
arrived; it re-sends the state after ``resend_timeout_s`` (the autopilot recognises the
duplicate by its time stamp and answers from its cache); it waits for an autopilot to say
hello before it starts; a stall longer than ``stall_limit_s`` ends the run with a clear
message. With ``realtime`` a sleep-debt pacer holds it to ``speed`` x wall clock; without
lockstep a late answer means the last command is held.

The simulator talks only to the autopilot it paired with (the first address that sent it a
good HEARTBEAT); datagrams from any other address are dropped and counted
(``LinkStats.foreign``), except that once the autopilot has been silent for
``controller_timeout_s`` a new one (a restarted autopilot) may take its place. With
``sim_key`` (always when ``up`` or ``run --transport mavlink`` start the processes: a secret
made for the flight) every HIL frame both ways is MAVLink 2 signed with it, and only a
signed HEARTBEAT pairs: a process without the key can neither pair nor fly the vehicle, its
datagrams are counted (``LinkStats.unsigned``, ``bad_signature``, ``replayed``, ``foreign``)
and dropped. Without a key the link is open to any local process (a warning says so).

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
from sitl_bridge.fileio import write_text
from sitl_bridge.results import Recorder
from sitl_bridge.sim.actuators import Battery
from sitl_bridge.stages import SimulatorStage
from sitl_bridge.transport import hil_frames, telemetry, wire
from sitl_bridge.transport.link import Link, LinkStats
from sitl_bridge.transport.reports import SimReport
from sitl_bridge.transport.signing import SigningKey
from sitl_bridge.transport.sim_exchange import (
    AutopilotWatch,
    LockstepStallError,
    Pacer,
    receive_free_running,
    receive_lockstep,
)
from sitl_bridge.transport.stop import StopRequest

log = logging.getLogger(__name__)

DEFAULT_SIM_PORT = 4560
DEFAULT_SIM_LISTEN = f"udpin:127.0.0.1:{DEFAULT_SIM_PORT}"
#: STATUSTEXT the simulator sends when its run is over.
END_TEXT = "sim: end of run"
SIM_COMPID = 51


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
    sim_key : SigningKey or None
        Sign and check every frame of the simulator link (MAVLink 2 signing) with this
        key; None: unauthenticated (any local process may pair).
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
    sim_key: SigningKey | None = None


def save_report(path: str | Path, report: object) -> None:
    """Write a report (a dataclass with ``to_dict``) as JSON, atomically (never raises)."""
    p = Path(path)
    try:
        doc = report.to_dict() if hasattr(report, "to_dict") else report
        write_text(p, json.dumps(doc, default=str))  # a new file beside it, then renamed: no planted link followed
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
    if opts.sim_key is None:
        log.warning("sim: the simulator link %s is not authenticated (no simulator key): any local process can pair "
                    "with it and fly the vehicle", opts.url)  # fmt: skip
    link = Link(opts.url, source_system=1, source_component=SIM_COMPID, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed,
                spin_s=opts.spin_s, fast_hil=True, pair=True, allow_remote=opts.allow_remote,
                repair_after_s=opts.controller_timeout_s, signing_key=opts.sim_key)  # fmt: skip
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
    plant = stage.plant  # the plant's one step (sim.vehicle.plant_step): the torque, then the FDM
    vehicle = stage.vehicle
    imu_on = vehicle is not None and vehicle.imu is not None
    samples_sent = 0  # IMU samples sent so far (a new one: fields_updated says so)
    battery = vehicle.actuators.battery if vehicle is not None and vehicle.actuators is not None else None
    battery_every = max(1, scenario.sim.control_rate_hz // telemetry.SIM_BATTERY_RATE_HZ)
    signer = link.frame_signer
    for k in steps:
        if stop.requested:
            report.reason = "stopped by signal"
            break
        t_s = state.t_s
        t_us = round(t_s * 1e6)  # codec.s_to_us
        if battery is not None and k % battery_every == 0:
            link.send(telemetry.battery_status(battery_reading(battery)))
        if imu_on:
            n = vehicle.samples
            packed = pack_state(state, link.next_seq(2), sysid, compid, imu=vehicle.sensor, imu_new=n != samples_sent,
                                signer=signer)
            samples_sent = n
        else:
            packed = pack_state(state, link.next_seq(2), sysid, compid, signer=signer)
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
        state = plant(k, k * dt_s, motors)
        if pacer is not None:
            pacer.wait(k)


def battery_reading(battery: Battery) -> telemetry.BatteryReading:
    """What a power module measures of the simulated pack: its last step's voltage and current,
    the charge used since the start and the state of charge left."""
    cfg = battery.config
    return telemetry.BatteryReading(battery.voltage_v, battery.current_a,
                                    max(0.0, cfg.initial_soc - battery.soc) * cfg.capacity_ah, battery.soc)  # fmt: skip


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
