"""The autopilot behind MAVLink: controller core, ground-station protocol, setpoint failsafe.

:class:`Autopilot` is transport-agnostic about *when* it runs: the controller process calls
:meth:`Autopilot.on_state` for every new simulator state and :meth:`Autopilot.handle_gcs` for
every ground-station message, and :meth:`Autopilot.service` regularly for the wall-clock
timers (heartbeat, SYS_STATUS). Every failsafe and telemetry timer runs on *simulation*
time, so a lockstep run behaves the same at any speed.

Setpoint sources
----------------
``"scenario"``
    The scenario's command profile, evaluated at the step index of the state's time stamp
    (the lockstep ``run``: identical to the in-process loop).
``"gcs"``
    SET_ATTITUDE_TARGET from a ground station or the pilot component. Before the first one
    the vehicle holds level attitude and the start height; when they stop for
    ``COM_SP_LOSS_T`` s of sim time the failsafe levels the vehicle and holds altitude.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge import __version__
from sitl_bridge.core.params import QuadrotorParams
from sitl_bridge.core.types import AXES, AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.results import Recorder
from sitl_bridge.stages import ControllerStage, step_index
from sitl_bridge.transport import codec, wire
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.params import CONTROLLER_IDS, ParamTable

log = logging.getLogger(__name__)

#: custom_mode values of our HEARTBEAT (no PX4/ArduPilot emulation: MAV_AUTOPILOT_GENERIC).
MODE_HOLD = 0  # no setpoint yet: level, hold start height
MODE_ATTITUDE = 1  # following SET_ATTITUDE_TARGET
MODE_FAILSAFE = 2  # setpoints lost: level, hold altitude
MODE_MISSION = 3  # flying the scenario's own command profile
MODE_NAMES = {MODE_HOLD: "HOLD", MODE_ATTITUDE: "ATTITUDE", MODE_FAILSAFE: "FAILSAFE", MODE_MISSION: "MISSION"}

#: Magic param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
FORCE_DISARM_MAGIC = 21196
#: AUTOPILOT_VERSION.uid: "QuadARCC" in ASCII.
AUTOPILOT_UID = 0x5175616441524343
#: Above this height the vehicle counts as in the air, m.
IN_AIR_ALT_M = 0.3

MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
MSG_ATTITUDE_QUATERNION = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
MSG_ATTITUDE_TARGET = mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET
MSG_GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_SERVO_OUTPUT_RAW = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MSG_NAMED_VALUE_FLOAT = mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
MSG_HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
MSG_AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE

#: Sim-time streams and the parameter that sets their rate.
STREAM_PARAMS = {
    MSG_ATTITUDE: "SR_ATT_HZ",
    MSG_ATTITUDE_QUATERNION: "SR_ATT_HZ",
    MSG_ATTITUDE_TARGET: "SR_ATT_HZ",
    MSG_GLOBAL_POSITION_INT: "SR_POS_HZ",
    MSG_LOCAL_POSITION_NED: "SR_POS_HZ",
    MSG_EXTENDED_SYS_STATE: "SR_POS_HZ",
    MSG_SERVO_OUTPUT_RAW: "SR_SERVO_HZ",
    MSG_NAMED_VALUE_FLOAT: "SR_GAINS_HZ",
}
_AXIS_PARAMS = {
    "ADRC_R_B": (0, 0),
    "ADRC_R_WC": (0, 1),
    "ADRC_P_B": (1, 0),
    "ADRC_P_WC": (1, 1),
    "ADRC_Y_B": (2, 0),
    "ADRC_Y_WC": (2, 1),
}


#: SET_MESSAGE_INTERVAL accepts intervals in this range (besides 0 = default, -1 = off), us.
MIN_INTERVAL_US = 1000
MAX_INTERVAL_US = 100_000_000
#: Largest message id MAVLink 2 can carry (24 bits).
MAX_MSGID = (1 << 24) - 1


#: Start of the STATUSTEXT that tells a log reader our frame (as ArduPilot's "Frame: QUAD").
FRAME_TEXT_PREFIX = "sitl-bridge frame: quad X"


def frame_text(params: QuadrotorParams) -> str:
    """STATUSTEXT naming our frame: arm, rotor order, and that PWM is linear in rotor speed."""
    return f"{FRAME_TEXT_PREFIX} {params.arm_m:g} m RR RL FL FR w{params.rotor_max_rad_s:g}"


def _hz_to_interval_us(hz: float) -> int:
    return 0 if hz <= 0 else max(1, round(1e6 / hz))


def _whole(x: float, lo: float, hi: float) -> int | None:
    """``x`` as an int if it is a finite whole number in lo..hi, else None."""
    if not (isinstance(x, (int, float)) and math.isfinite(x) and lo <= x <= hi and x == math.floor(x)):
        return None
    return int(x)


class Autopilot:
    """Controller core plus everything a ground station talks to.

    Parameters
    ----------
    stage : ControllerStage
        The controller stage of the shared step (controller, scenario tables).
    gcs_links : sequence of Link
        Ground-station links (telemetry goes to all; answers to the asker).
    setpoint_source : {"scenario", "gcs"}
    armed : bool
        Armed at start (the scenarios start in the air).
    sysid, compid : int
        Our MAVLink ids.
    params : mapping of str to float, optional
        Start values of parameters (``--param NAME=VALUE``), checked like a PARAM_SET.

    Raises
    ------
    ValueError
        A start value names an unknown parameter or is refused (one line naming it).
    """

    def __init__(
        self,
        stage: ControllerStage,
        gcs_links: Sequence[Link] = (),
        setpoint_source: str = "scenario",
        armed: bool = True,
        sysid: int = 1,
        compid: int = 1,
        params: dict[str, float] | None = None,
    ) -> None:
        if setpoint_source not in ("scenario", "gcs"):
            raise ValueError(f"setpoint_source must be 'scenario' or 'gcs', got {setpoint_source!r}")
        self.stage = stage
        self.gcs_links = list(gcs_links)
        self.setpoint_source = setpoint_source
        self.armed = armed
        self.sysid = sysid
        self.compid = compid
        ctrl = stage.controller
        overrides: dict[str, float] = {"CTRL_TYPE": CONTROLLER_IDS.get(ctrl.name, 0), "SYSID_THISMAV": sysid}
        names = (("ADRC_R_B", "ADRC_R_WC"), ("ADRC_P_B", "ADRC_P_WC"), ("ADRC_Y_B", "ADRC_Y_WC"))
        for (nb, nw), (b, wc) in zip(names, ctrl.fixed_gains):
            if math.isfinite(b):
                overrides[nb] = b
            if math.isfinite(wc):
                overrides[nw] = wc
        overrides["TD_WN"] = ctrl.spec.adrc.td_wn_rad_s
        self.params = ParamTable(overrides=overrides)
        for pname, pvalue in (params or {}).items():
            if not self.params.set(pname, float(pvalue)):
                raise ValueError(f"parameter {pname}={pvalue!r}: unknown or refused (names and ranges: PARAM_REQUEST_LIST)")
        self.params.on_change(self._param_changed)
        self.intervals_us: dict[int, int] = {}
        self._next_due_us: dict[int, int] = {}
        for msgid, pname in STREAM_PARAMS.items():
            self.intervals_us[msgid] = _hz_to_interval_us(self.params[pname])
        # State of the flight.
        self.initialised = False
        self.t_us = 0
        self.observed: VehicleState | None = None
        self.last_output: ControlOutput | None = None
        self.setpoint_in_use = AttitudeSetpoint()
        self.gcs_setpoint: AttitudeSetpoint | None = None
        self.last_setpoint_us: int | None = None
        self.mode = MODE_MISSION if setpoint_source == "scenario" else MODE_HOLD
        self.failsafe_count = 0
        self.setpoints_rejected = 0
        self.setpoints_received = 0
        self.recorder = Recorder()
        self.record_enabled = True
        self._hold_yaw_rad = 0.0
        self._wall_next_hb = 0.0
        self._wall_next_status = 0.0
        self.extra_dropped = 0
        self.commands_rejected = 0
        self.handler_errors = 0
        self.statustexts: list[str] = []
        #: The simulator's states stopped arriving (telemetry lost; SYS_STATUS health bits off).
        self.sim_lost = False

    # ------------------------------------------------------------ control

    def on_state(self, time_usec: int, observed: VehicleState) -> ControlOutput:
        """One control step for a new simulator state; returns the controller output.

        The scenario's setpoint is the one :meth:`ControllerStage.control` picks itself (that of
        :meth:`ControllerStage.setpoint`); ``codec.us_to_s`` is written out: this runs every step.
        """
        stage = self.stage
        if not self.initialised:
            stage.reset(observed)
            self.initialised = True
            self._hold_yaw_rad = observed.yaw_rad
            self.setpoint_in_use = AttitudeSetpoint(0.0, 0.0, observed.yaw_rad, None)
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"autopilot: controller {stage.controller.name} started")
            self.statustext(mavlink.MAV_SEVERITY_INFO, frame_text(stage.controller.params))
        self.t_us = time_usec
        self.observed = observed
        k = step_index(time_usec * 1e-6, stage.dt_s)
        if self.setpoint_source == "scenario":
            sp, out = stage.control(k, observed)
        else:
            sp, out = stage.control(k, observed, self._choose_setpoint(k, observed))
        self.setpoint_in_use = sp
        if not self.armed:
            out = out._replace(motor_rad_s=(0.0, 0.0, 0.0, 0.0))
        self.last_output = out
        if self.record_enabled:
            self.recorder.record_control(k * stage.dt_s, sp, out)
        if self.gcs_links:
            self._send_streams(time_usec, observed, out)
        return out

    def _choose_setpoint(self, k: int, observed: VehicleState) -> AttitudeSetpoint:
        """The setpoint of a step with setpoints from the ground stations (hold, follow, failsafe)."""
        if self.gcs_setpoint is None:
            return AttitudeSetpoint(0.0, 0.0, self._hold_yaw_rad, None)
        timeout_us = round(self.params["COM_SP_LOSS_T"] * 1e6)
        assert self.last_setpoint_us is not None
        if self.t_us - self.last_setpoint_us > timeout_us:
            if self.mode != MODE_FAILSAFE:
                self.mode = MODE_FAILSAFE
                self.failsafe_count += 1
                if self.gcs_setpoint.thrust is not None:
                    # Collective was commanded: hold the height we are at now.
                    self.stage.controller.altitude.reset(observed.alt_m)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "failsafe: setpoint lost, level and hold altitude")
            return AttitudeSetpoint(0.0, 0.0, self.gcs_setpoint.yaw_rad, None)
        return self.gcs_setpoint

    # ------------------------------------------------------------ parameters

    def _param_changed(self, name: str, value: float) -> bool:
        ctrl = self.stage.controller
        if name in _AXIS_PARAMS:
            axis, which = _AXIS_PARAMS[name]
            b, wc = ctrl.fixed_gains[axis]
            if not ctrl.is_adrc and which == 1:
                return False  # PID has no w_c
            if which == 0:
                b = value
            else:
                wc = value
            ctrl.set_gains(axis, b, wc)
            return True
        if name == "TD_WN":
            if not ctrl.is_adrc:
                return False
            for ax in ctrl.axes:
                ax.set_td_bandwidth(value)
            return True
        if name in ("CTRL_TYPE", "SYSID_THISMAV"):
            return value == self.params.values.get(name)  # read at start only
        if name.startswith("SR_"):
            for msgid, pname in STREAM_PARAMS.items():
                if pname == name:
                    self.intervals_us[msgid] = _hz_to_interval_us(value)
                    self._next_due_us.pop(msgid, None)
            return True
        return True

    # ------------------------------------------------------------ ground station

    def handle_gcs(self, link: Link, msg: Any) -> None:
        """React to one message from a ground station; never raises (a failure is counted)."""
        try:
            self._handle_gcs(link, msg)
        except Exception as exc:  # noqa: BLE001 - no packet may take the autopilot down
            self.handler_errors += 1
            if self.handler_errors <= 3 or self.handler_errors % 1000 == 0:
                log.warning("%s from %d/%d dropped (%d so far): %s", msg.get_type(), msg.get_srcSystem(),
                            msg.get_srcComponent(), self.handler_errors, exc)  # fmt: skip

    def _handle_gcs(self, link: Link, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            replies, changed = self.params.handle(msg)
            for r in replies:
                link.send(r)
            for name in changed:
                log.info("parameter %s = %g", name, self.params[name])
        elif mtype == "COMMAND_LONG":
            self._handle_command(
                link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            )
        elif mtype == "COMMAND_INT":
            self._handle_command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z])
        elif mtype == "SET_ATTITUDE_TARGET":
            self._handle_setpoint(msg)

    def _handle_setpoint(self, msg: Any) -> None:
        sp = codec.decode_attitude_target_set(msg, self.gcs_setpoint)
        if sp is None:
            self.setpoints_rejected += 1
            if self.setpoints_rejected <= 3 or self.setpoints_rejected % 100 == 0:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"SET_ATTITUDE_TARGET rejected ({self.setpoints_rejected})")
            return
        self.setpoints_received += 1
        if self.setpoint_source != "gcs":
            return
        self.gcs_setpoint = sp
        self.last_setpoint_us = self.t_us
        if self.mode != MODE_ATTITUDE:
            if self.mode == MODE_FAILSAFE:
                self.statustext(mavlink.MAV_SEVERITY_NOTICE, "setpoints resumed")
            self.mode = MODE_ATTITUDE

    def _ack(self, link: Link, command: int, result: int) -> None:
        link.send(wire.command_ack(command, result))

    def _deny(self, link: Link, command: int, why: str) -> None:
        self.commands_rejected += 1
        if self.commands_rejected <= 3 or self.commands_rejected % 100 == 0:
            log.info("command %d denied (%d so far): %s", command, self.commands_rejected, why)
        self._ack(link, command, mavlink.MAV_RESULT_DENIED)

    def _handle_command(self, link: Link, msg: Any, command: int, p: list[float]) -> None:
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _whole(p[0], 0, 1)
            if arm is None or not math.isfinite(p[1]):
                self._deny(link, command, f"param1 must be 0 or 1 and param2 finite, got {p[0]!r}, {p[1]!r}")
                return
            if arm == 1:
                if not self.armed:
                    self.armed = True
                    if self.observed is not None and self.initialised:
                        start_alt_m = self.stage.scenario.sim.initial_altitude_m
                        self.stage.controller.reset(self.observed, alt_ref_m=max(self.observed.alt_m, start_alt_m))
                    self.statustext(mavlink.MAV_SEVERITY_INFO, "armed")
                self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
            else:
                in_air = self.observed is not None and self.observed.alt_m > IN_AIR_ALT_M
                if in_air and round(p[1]) != FORCE_DISARM_MAGIC:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, "disarm refused: in the air (force: param2 21196)")
                    self._ack(link, command, mavlink.MAV_RESULT_DENIED)
                else:
                    if self.armed:
                        self.armed = False
                        self.statustext(mavlink.MAV_SEVERITY_WARNING, "disarmed" + (" (forced in the air)" if in_air else ""))
                    self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid = _whole(p[0], 0, MAX_MSGID)
            interval = _whole(p[1], -1, MAX_INTERVAL_US)
            if msgid is None or interval is None or 0 < interval < MIN_INTERVAL_US:
                self._deny(link, command, f"message id {p[0]!r} or interval {p[1]!r} us out of range "
                                          f"(-1, 0 or {MIN_INTERVAL_US}..{MAX_INTERVAL_US})")  # fmt: skip
                return
            if msgid not in STREAM_PARAMS and msgid not in (MSG_HEARTBEAT, MSG_SYS_STATUS):
                self._ack(link, command, mavlink.MAV_RESULT_UNSUPPORTED)
                return
            if msgid in (MSG_HEARTBEAT, MSG_SYS_STATUS):
                self._ack(link, command, mavlink.MAV_RESULT_DENIED if interval not in (0, -1) else mavlink.MAV_RESULT_ACCEPTED)
                return
            if interval == 0:
                self.intervals_us[msgid] = _hz_to_interval_us(self.params[STREAM_PARAMS[msgid]])
            elif interval < 0:
                self.intervals_us[msgid] = 0
            else:
                self.intervals_us[msgid] = interval
            self._next_due_us.pop(msgid, None)
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                msgid: int | None = MSG_AUTOPILOT_VERSION
            else:
                msgid = _whole(p[0], 0, MAX_MSGID)
            if msgid is None:
                self._deny(link, command, f"message id {p[0]!r} is not a whole number 0..{MAX_MSGID}")
                return
            reply = self._message_by_id(msgid)
            if reply is None:
                self._ack(link, command, mavlink.MAV_RESULT_UNSUPPORTED)
                return
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
            for r in reply:
                link.send(r)
        else:
            self._ack(link, command, mavlink.MAV_RESULT_UNSUPPORTED)

    def _message_by_id(self, msgid: int) -> list[Any] | None:
        if msgid == MSG_AUTOPILOT_VERSION:
            return [self.autopilot_version()]
        if msgid == MSG_HEARTBEAT:
            return [self.heartbeat()]
        if msgid == MSG_SYS_STATUS:
            return [self.sys_status()]
        if msgid in STREAM_PARAMS and self.observed is not None and self.last_output is not None:
            return self._stream_messages(msgid, self.t_us, self.observed, self.last_output)
        return None

    # ------------------------------------------------------------ outgoing

    def statustext(self, severity: int, text: str) -> None:
        """Log ``text`` and send it as STATUSTEXT to every ground station."""
        log.info("STATUSTEXT %s", text)
        self.statustexts.append(text)
        msg = wire.statustext(severity, text)
        for link in self.gcs_links:
            link.send(msg)

    def heartbeat(self) -> Any:
        """Our HEARTBEAT."""
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_HIL_ENABLED
        )
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode == MODE_FAILSAFE:
            status = mavlink.MAV_STATE_CRITICAL
        elif self.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return wire.heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC, base, self.mode, status)

    def dropped_count(self) -> int:
        """Everything received and thrown away: every link's drops, rejected setpoints, commands, parameters."""
        return (
            sum(link.stats.dropped for link in self.gcs_links) + self.setpoints_rejected + self.extra_dropped
            + self.commands_rejected + self.params.rejected + self.handler_errors
        )  # fmt: skip

    def sys_status(self) -> Any:
        """SYS_STATUS with the drop count in errors_comm and drop_rate_comm (c%)."""
        received = sum(link.stats.rx_messages for link in self.gcs_links)
        sensors = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        )
        health = sensors
        if self.sim_lost or self.observed is None:
            health &= ~(
                mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            )
        return wire.sys_status(sensors, self.dropped_count(), received, health=health)

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION (capabilities: MAVLink 2, C-cast param encoding, attitude target)."""
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        return wire.autopilot_version(__version__, caps, AUTOPILOT_UID)

    def service(self, wall_now: float | None = None) -> None:
        """Wall-clock timers: HEARTBEAT at 1 Hz, SYS_STATUS at SR_STATUS_HZ."""
        now = time.monotonic() if wall_now is None else wall_now
        if not self.gcs_links:
            return
        if now >= self._wall_next_hb:
            self._wall_next_hb = now + 1.0
            hb = self.heartbeat()
            for link in self.gcs_links:
                link.send(hb)
        hz = self.params["SR_STATUS_HZ"]
        if hz > 0 and now >= self._wall_next_status:
            self._wall_next_status = now + 1.0 / hz
            st = self.sys_status()
            for link in self.gcs_links:
                link.send(st)

    def _stream_messages(self, msgid: int, t_us: int, s: VehicleState, out: ControlOutput) -> list[Any]:
        ms = wire.boot_ms(t_us)
        if msgid == MSG_ATTITUDE:
            return [wire.encode_attitude(s, ms)]
        if msgid == MSG_ATTITUDE_QUATERNION:
            return [wire.encode_attitude_quaternion(s, ms)]
        if msgid == MSG_ATTITUDE_TARGET:
            return [wire.encode_attitude_target(self.setpoint_in_use, ms)]
        if msgid == MSG_GLOBAL_POSITION_INT:
            return [wire.encode_global_position(s, ms)]
        if msgid == MSG_LOCAL_POSITION_NED:
            return [wire.encode_local_position(s, ms)]
        if msgid == MSG_SERVO_OUTPUT_RAW:
            return [wire.encode_servo_output(out.motor_rad_s, t_us)]
        if msgid == MSG_EXTENDED_SYS_STATE:
            in_air = self.armed and s.alt_m > IN_AIR_ALT_M
            return [wire.extended_sys_state(mavlink.MAV_LANDED_STATE_IN_AIR if in_air else mavlink.MAV_LANDED_STATE_ON_GROUND)]
        if msgid == MSG_NAMED_VALUE_FLOAT:
            msgs = []
            for i, axis in enumerate(AXES):
                for prefix, vals in (("b", out.b), ("wc", out.wc), ("z3", out.z3)):
                    msgs.append(wire.named_value_float(t_us, f"{prefix}_{axis}", vals[i]))
            return msgs
        return []

    def _send_streams(self, t_us: int, s: VehicleState, out: ControlOutput) -> None:
        due = self._next_due_us
        for msgid, interval in self.intervals_us.items():
            if interval <= 0:
                continue
            nxt = due.get(msgid)
            if nxt is not None and t_us < nxt and t_us >= nxt - 2 * interval:
                continue
            due[msgid] = t_us + interval
            for m in self._stream_messages(msgid, t_us, s, out):
                for link in self.gcs_links:
                    link.send(m)
