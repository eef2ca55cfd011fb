"""The autopilot process: :class:`~sitl_bridge.transport.autopilot.Autopilot` behind MAVLink.

It talks to the simulator (``udpout:127.0.0.1:4560``) and to ground stations
(``udpout:127.0.0.1:14550``). :class:`AutopilotProcess` owns the loop and the lockstep state
of the simulator link: it pairs HIL_STATE_QUATERNION with HIL_SENSOR of the same
``time_usec``, answers a re-sent state from its cached answer without running the
controller again (a duplicate), notices a simulator restart (time going back), says hello
until states arrive, and counts all of it in a
:class:`~sitl_bridge.transport.reports.ControllerReport`.

Time going back is a simulator restart only when the states had stopped for
:data:`RESTART_GAP_S` (a new simulator takes longer than that to start); otherwise it is a
late, reordered datagram of a lossy link, dropped as stale. When no state has come for
``sim_timeout_s`` the autopilot keeps serving the ground stations and says so: STATUSTEXT
"telemetry lost", the sensor health bits of SYS_STATUS cleared, hello again every 50 ms so a
new simulator starts; the first state of a simulator that comes back ends it.

The ground-station links accept MAVLink 2 only, signed with ``signing_key`` when it is set.
The simulator link is signed with ``sim_key`` when it is set (the processes ``up`` and
``run --transport mavlink`` start always share one made for the flight): a state not signed
with it is counted and dropped, never flown, never taken for a simulator restart.
"""

from __future__ import annotations

import logging
import select
import time
from dataclasses import asdict, dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import Scenario
from sitl_bridge.core.types import VehicleState
from sitl_bridge.stages import ControllerStage
from sitl_bridge.transport import codec, hil_frames, wire
from sitl_bridge.transport.autopilot import Autopilot
from sitl_bridge.transport.link import GCS_SOCKET_BUFFER_BYTES, Link, LinkStats
from sitl_bridge.transport.reports import ControllerReport
from sitl_bridge.transport.signing import SigningKey
from sitl_bridge.transport.sim_process import DEFAULT_SIM_PORT, END_TEXT, save_report
from sitl_bridge.transport.stop import StopRequest
from sitl_bridge.transport.tlog_writer import TlogWriter

log = logging.getLogger(__name__)

DEFAULT_SIM_CONNECT = f"udpout:127.0.0.1:{DEFAULT_SIM_PORT}"
DEFAULT_GCS = "udpout:127.0.0.1:14550"
#: A state older than the last one counts as a simulator restart only after this silence, s (wall).
RESTART_GAP_S = 0.2
#: While flying, the ground-station links and the wall-clock timers are looked at after this many states.
GCS_EVERY_STEPS = 8
#: While flying with ground stations, wait at most this long on the simulator link before serving them, s.
FLYING_WAIT_S = 0.02
#: Longest wait on the links when nothing is due, s.
IDLE_WAIT_S = 0.05


@dataclass(frozen=True)
class ControllerOptions:
    """Autopilot-process options.

    Attributes
    ----------
    sim_url : str
    gcs_urls : tuple of str
    setpoints : {"gcs", "scenario"}
    controller_name, policy : str or None
        As :func:`sitl_bridge.builders.resolve_controller`.
    tlog_path : str or None
        Telemetry log of the GCS links.
    tlog_append : bool
        Continue an existing telemetry log (a restarted autopilot).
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
    params : tuple of (str, float)
        Start values of parameters (``--param NAME=VALUE``), e.g. stream rates.
    signing_key : SigningKey or None
        Sign the ground-station links (MAVLink 2 signing).
    allow_remote : bool
        Accept non-loopback addresses.
    sim_timeout_s : float
        Telemetry counts as lost after this long without a simulator state (wall), s.
    sim_key : SigningKey or None
        Sign and check every frame of the simulator link (MAVLink 2 signing); None:
        unauthenticated.
    """

    sim_url: str = DEFAULT_SIM_CONNECT
    gcs_urls: tuple[str, ...] = (DEFAULT_GCS,)
    setpoints: str = "gcs"
    controller_name: str | None = None
    policy: str | None = None
    tlog_path: str | None = None
    tlog_append: bool = False
    armed: bool = True
    exit_with_sim: bool = False
    tx_loss: float = 0.0
    loss_seed: int = 2
    sysid: int = 1
    spin_s: float = 0.0
    wait_for_gcs: bool = False
    signing_key: SigningKey | None = None
    allow_remote: bool = False
    sim_timeout_s: float = 0.5
    params: tuple[tuple[str, float], ...] = ()
    sim_key: SigningKey | None = None


class AutopilotProcess:
    """The autopilot's links, its :class:`Autopilot` and the lockstep state of the sim link.

    Parameters
    ----------
    scenario : Scenario
        Supplies the controller, its gains and rates, and (``setpoints="scenario"``) the
        command profile.
    opts : ControllerOptions
    """

    def __init__(self, scenario: Scenario, opts: ControllerOptions) -> None:
        self.opts = opts
        controller = resolve_controller(scenario, opts.controller_name, opts.policy)
        self.stage = ControllerStage(scenario, controller)
        self.tlog = TlogWriter(opts.tlog_path, append=opts.tlog_append) if opts.tlog_path else None
        self.gcs_links: list[Link] = []
        self.sim_link: Link
        try:
            for url in opts.gcs_urls:
                self.gcs_links.append(Link(url, opts.sysid, 1, tlog=self.tlog, require_v2=True,
                                           signing_key=opts.signing_key, allow_remote=opts.allow_remote,
                                           socket_buffer_bytes=GCS_SOCKET_BUFFER_BYTES))  # fmt: skip
            if opts.sim_key is None:
                log.warning("autopilot: the simulator link %s is not authenticated (no simulator key): any local process "
                            "that holds its port can feed it states", opts.sim_url)  # fmt: skip
            self.sim_link = Link(opts.sim_url, opts.sysid, 1, tx_loss=opts.tx_loss, loss_seed=opts.loss_seed, fast_hil=True,
                                 allow_remote=opts.allow_remote, signing_key=opts.sim_key)  # fmt: skip
        except Exception:
            for link in self.gcs_links:
                link.close()
            if self.tlog is not None:
                self.tlog.close()
            raise
        self.autopilot = Autopilot(self.stage, self.gcs_links, setpoint_source=opts.setpoints, armed=opts.armed,
                                   sysid=opts.sysid, params=dict(opts.params))  # fmt: skip
        self.report = ControllerReport(controller=controller.name)
        # Lockstep state of the simulator link.
        self.pending: dict[int, list] = {}
        self.last_t_us: int | None = None
        self.cached_answer: bytes | None = None
        self.got_state = False
        self.ended = False
        self.gcs_heard = False
        self.last_state_wall = 0.0
        #: The scenario has an IMU: the autopilot reads HIL_SENSOR's gyro and accelerometer sample.
        self.imu_on = scenario.realism.imu is not None
        self._hello = wire.heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, mavlink.MAV_STATE_ACTIVE)

    def on_sim_message(self, msg: Any) -> None:
        """Handle one message from the simulator: a half of a state pair, or its end notice (never raises)."""
        try:
            self._on_sim_message(msg)
        except Exception as exc:  # noqa: BLE001 - no datagram may take the autopilot down
            self.autopilot.handler_errors += 1
            if self.autopilot.handler_errors <= 3:
                log.warning("autopilot: %s from the simulator dropped: %s", msg.get_type(), exc)

    def _on_sim_message(self, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "HIL_STATE_QUATERNION" or mtype == "HIL_SENSOR":
            slot = self.pending.setdefault(msg.time_usec, [None, None])
            slot[0 if mtype == "HIL_STATE_QUATERNION" else 1] = msg
            if slot[0] is not None and slot[1] is not None:
                self._on_state_pair(msg.time_usec, slot[0], slot[1])
        elif mtype == "BATTERY_STATUS":
            self.autopilot.on_battery(msg)
        elif mtype == "STATUSTEXT" and END_TEXT in str(msg.text):
            if self.opts.exit_with_sim:
                self.ended = True
            elif self.got_state:
                self.autopilot.statustext(mavlink.MAV_SEVERITY_INFO, "simulator finished the run")
                self.got_state = False

    def _on_state_pair(self, t_us: int, state_msg: Any, sensor_msg: Any) -> None:
        observed = codec.decode_state(state_msg, sensor_msg) if codec.state_is_valid(state_msg) else None
        self._on_state(t_us, observed, hil_frames.imu_of_sensor_message(sensor_msg) if self.imu_on else None)

    def _on_state(self, t_us: int, observed: VehicleState | None, imu: tuple | None = None) -> None:
        """A complete state at ``t_us``, decoded (None: not valid, counted and dropped); ``imu`` the
        HIL_SENSOR sample (:meth:`Autopilot.on_state`) with the scenario's IMU, else None."""
        if self.pending:
            for old in [t for t in self.pending if t <= t_us]:
                del self.pending[old]
        last_t_us = self.last_t_us
        if t_us == last_t_us:
            self.report.duplicates += 1
            if self.cached_answer is not None:
                self.sim_link.resend_packed(self.cached_answer)
            return
        now = time.monotonic()
        ap = self.autopilot
        if last_t_us is not None and t_us < last_t_us:
            if now - self.last_state_wall < RESTART_GAP_S and not ap.sim_lost:
                self.report.stale_states += 1  # a late datagram of a lossy link
                return
            log.warning("autopilot: sim time went back (%d -> %d us): simulator restarted", last_t_us, t_us)
            self.report.restarts += 1
            ap.initialised = False
            ap.recorder.clear()
        self.last_state_wall = now
        if ap.sim_lost:
            ap.sim_lost = False
            ap.statustext(mavlink.MAV_SEVERITY_NOTICE, f"telemetry back at t = {t_us * 1e-6:.3f} s")
        if observed is None:
            self.report.invalid_states += 1
            ap.extra_dropped += 1
            return
        out = ap.on_state(t_us, observed, imu)
        link = self.sim_link
        answer = hil_frames.pack_actuators(t_us, out.motor_rad_s, ap.armed, link.next_seq(), self.opts.sysid, 1,
                                           signer=link.frame_signer)
        self.cached_answer = answer
        link.send_packed(answer)
        self.report.answers += 1
        self.last_t_us = t_us
        self.got_state = True

    def on_state_values(self, values: tuple) -> None:
        """``(time_usec, observed)`` of a state datagram on the lean path (never raises).

        What :func:`~sitl_bridge.transport.hil_frames.decode_state_datagram` returns (``observed``
        None: the state is not valid); with the scenario's IMU :meth:`decode_state` adds the
        HIL_SENSOR sample as a third item.
        """
        try:
            self._on_state(values[0], values[1], values[2] if len(values) > 2 else None)
        except Exception as exc:  # noqa: BLE001 - no datagram may take the autopilot down
            self.autopilot.handler_errors += 1
            if self.autopilot.handler_errors <= 3:
                log.warning("autopilot: a state from the simulator dropped: %s", exc)

    def decode_state(self, data: bytes, signed: bool = False) -> tuple | None:
        """The lean decoding of a state datagram: ``(time_usec, observed)``, plus HIL_SENSOR's
        ``(fields_updated, sample)`` with the scenario's IMU; None for anything else."""
        values = hil_frames.decode_state_datagram(data, signed)
        if values is None or not self.imu_on:
            return values
        return values[0], values[1], hil_frames.imu_of_state_datagram(data, signed)

    def _housekeeping(self, now: float, next_hello: float) -> float:
        """Telemetry-lost check, tlog flush, hello, wall-clock timers; returns the next hello time."""
        opts = self.opts
        if self.got_state and now - self.last_state_wall > opts.sim_timeout_s:
            self.got_state = False
            self.autopilot.sim_lost = True
            self.report.sim_losses += 1
            self.autopilot.statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                      f"telemetry lost: no simulator state for {opts.sim_timeout_s:g} s")  # fmt: skip
            next_hello = now
        if self.tlog is not None:
            self.tlog.tick()
        if now >= next_hello and not (opts.wait_for_gcs and not self.gcs_heard):
            self.sim_link.send(self._hello)
            next_hello = now + (1.0 if self.got_state else 0.05)
        self.autopilot.service(now)
        return next_hello

    def _serve_gcs(self, link: Link) -> None:
        # the replies to one read's requests go out together, several to a datagram (Link.hold_sends)
        link.hold_sends()
        try:
            for m in link.poll(0.0):
                self.gcs_heard = True
                if m.get_type() != "HEARTBEAT":
                    self.autopilot.handle_gcs(link, m)
        finally:
            link.flush_sends()

    def run(self, stop: StopRequest | None = None) -> ControllerReport:
        """Serve both links until ``stop`` is set (or the simulator's end, with ``exit_with_sim``).

        While the simulator flies (states arriving) the loop blocks on the simulator link
        alone (:meth:`Link.recv_hil`, the lean path) and looks at the ground-station links
        with a zero-timeout ``select`` every :data:`GCS_EVERY_STEPS` states and whenever the
        simulator link is quiet for :data:`FLYING_WAIT_S`; the timers (hello, telemetry lost,
        heartbeats) run at the same moments. Otherwise it blocks on every link with ``select``.
        """
        opts = self.opts
        stop = StopRequest() if stop is None else stop
        sim_link = self.sim_link
        gcs_socks = {link.conn.port: link for link in self.gcs_links}
        gcs_list = list(gcs_socks)
        all_socks = [sim_link.conn.port, *gcs_socks]
        next_hello = 0.0
        recv_hil = sim_link.recv_hil
        decode_state = self.decode_state if self.imu_on else hil_frames.decode_state_datagram
        on_state_values = self.on_state_values
        flying_wait_s = FLYING_WAIT_S if gcs_socks else IDLE_WAIT_S
        while not stop.requested and not self.ended:
            next_hello = self._housekeeping(time.monotonic(), next_hello)
            if self.got_state and opts.spin_s <= 0.0:
                # Flying: the lean path, GCS and timers every few states.
                for _ in range(GCS_EVERY_STEPS):
                    values = recv_hil(flying_wait_s, decode_state, 2)
                    if values is not None:
                        on_state_values(values)
                        continue
                    if sim_link.backlog:
                        for m in sim_link.take_backlog():
                            self.on_sim_message(m)
                        if self.ended:
                            break
                        continue
                    break  # quiet: timers and ground stations now
                if gcs_list:
                    try:
                        ready = select.select(gcs_list, [], [], 0.0)[0]
                    except InterruptedError:
                        continue
                    for sock in ready:
                        self._serve_gcs(gcs_socks[sock])
                continue
            # Lockstep partner waiting: spin briefly on the sim link, then block on everything.
            msgs = sim_link.poll(opts.spin_s) if self.got_state and opts.spin_s > 0 else []
            try:
                if msgs:
                    ready = select.select(gcs_list, [], [], 0.0)[0] if gcs_socks else []
                else:
                    ready = select.select(all_socks, [], [], IDLE_WAIT_S)[0]
            except InterruptedError:
                continue
            for sock in ready:
                link = gcs_socks.get(sock)
                if link is None:
                    msgs.extend(sim_link.poll(0.0))
                    continue
                self._serve_gcs(link)
            for m in msgs:
                self.on_sim_message(m)
        return self.report

    def close(self) -> ControllerReport:
        """Close the links and the tlog; complete and return the report."""
        ap = self.autopilot
        rep = self.report
        rep.sim_link = LinkStats(**asdict(self.sim_link.stats))
        for link in self.gcs_links:
            link.count_kernel_drops()
        rep.gcs_links = [LinkStats(**asdict(link.stats)) for link in self.gcs_links]
        rep.failsafes = ap.failsafe_count
        rep.setpoints_received = ap.setpoints_received
        rep.setpoints_rejected = ap.setpoints_rejected
        rep.commands_rejected = ap.commands_rejected
        rep.params_rejected = ap.params.rejected
        rep.handler_errors = ap.handler_errors
        rep.gcs_dropped = ap.dropped_count()
        rep.statustexts = ap.statustexts[-50:]
        final = ap.sys_status()  # the ground stations see the final counts
        for link in self.gcs_links:
            link.send(final)
        for link in [self.sim_link, *self.gcs_links]:
            link.close()
        ap.recorder.close_stream()
        if self.tlog is not None:
            self.tlog.close()
        return rep


def serve_controller(
    scenario: Scenario,
    opts: ControllerOptions,
    record_path: str | None = None,
    rows_path: str | None = None,
    report_path: str | None = None,
    spill: bool = False,
    stop: StopRequest | None = None,
) -> ControllerReport:
    """Run the autopilot process's loop until ``stop`` is set (or the simulator's end, if asked).

    ``record_path`` (``.npz`` at the end), ``rows_path`` (rows streamed as the run goes),
    ``report_path`` (JSON at the end), ``spill`` and ``stop`` as for
    :func:`~sitl_bridge.transport.sim_process.serve_sim`.
    """
    process = AutopilotProcess(scenario, opts)
    if rows_path is not None:
        process.autopilot.recorder.stream_to(rows_path, spill=spill)
    try:
        process.run(stop)
    finally:
        report = process.close()
        if record_path is not None:
            process.autopilot.recorder.save(record_path, report)
        if report_path is not None:
            save_report(report_path, report)
    return report
