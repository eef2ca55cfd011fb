"""The autopilot behind MAVLink: controller core, ground-station protocol, modes and outer loops.

:class:`Autopilot` is transport-agnostic about *when* it runs: the controller process calls
:meth:`Autopilot.on_state` for every new simulator state and :meth:`Autopilot.handle_gcs` for
every ground-station message, and :meth:`Autopilot.service` regularly for the wall-clock
timers (heartbeat, SYS_STATUS, mission re-requests). Every failsafe and telemetry timer runs
on *simulation* time, so a lockstep run behaves the same at any speed.

Setpoint sources
----------------
``"scenario"``
    The scenario's command profile, evaluated at the step index of the state's time stamp
    (the lockstep ``run``: identical to the in-process loop). Mode OFFBOARD.
``"gcs"``
    Ground stations. The flight modes are PX4's (:mod:`~sitl_bridge.transport.modes` says
    why and lists them). The vehicle starts in LOITER (hold position) at the start point;
    SET_ATTITUDE_TARGET (the attitude ADRC under study) or SET_POSITION_TARGET_LOCAL_NED
    in LOITER or OFFBOARD fly OFFBOARD. When offboard setpoints stop for ``COM_SP_LOSS_T``
    s of sim time, or MANUAL_CONTROL for ``COM_RC_LOSS_T`` in a stick mode, the failsafe
    holds position (LOITER) and says so (STATUSTEXT, MAV_STATE_CRITICAL until a mode change
    or new setpoints).

The view
--------
What the controller flies on is :func:`~sitl_bridge.transport.observation.make_observe`'s view, as in
the in-process loop: of the ideal vehicle the decoded HIL_STATE_QUATERNION; with the
scenario's IMU the gyro rates of the decoded HIL_SENSOR (float32 as sent), with its
estimator the attitude and rates the estimator makes from HIL_SENSOR's samples (a sample
counts as new when ``fields_updated`` has the IMU bits). The estimate is also what the
outer loops and the ground stations (ATTITUDE, ATTITUDE_QUATERNION) see; the simulator's
trace keeps the truth. The controller starts (``reset``) at the decoded true state, as the
in-process loop's does, and the estimator at the first state (boot alignment), anew after a
simulator restart.

The battery
-----------
With the scenario's battery the simulator sends BATTERY_STATUS on its link
(:mod:`~sitl_bridge.transport.telemetry`); :meth:`Autopilot.on_battery` keeps the reading,
which goes to the ground stations as BATTERY_STATUS (at ``SR_EXT_HZ``) and in SYS_STATUS.

Outer loops
-----------
Every mode but OFFBOARD-attitude and STABILIZED runs :class:`~sitl_bridge.core.position.PositionController`
(PX4-style position -> velocity -> acceleration -> attitude and collective) at
:data:`OUTER_RATE_HZ` and holds its attitude setpoint between its steps; the attitude
controller (ADRC, the policy, PID or MPC) stays the inner loop at the control rate.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge import __version__
from sitl_bridge.core.frames import euler_to_quat, wrap_pi
from sitl_bridge.core.params import QuadrotorParams
from sitl_bridge.core.position import PositionController, PositionLimits
from sitl_bridge.core.types import AXES, AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.results import Recorder
from sitl_bridge.sim.sensors import HOME
from sitl_bridge.stages import ControllerStage, step_index
from sitl_bridge.transport import codec, modes, telemetry, wire
from sitl_bridge.transport.link import Link
from sitl_bridge.transport.mission import (
    DO_CHANGE_SPEED,
    NAV_LAND,
    NAV_RTL,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    MissionItem,
    MissionProtocol,
)
from sitl_bridge.transport.modes import Mode
from sitl_bridge.transport.observation import View, make_observe
from sitl_bridge.transport.params import CONTROLLER_IDS, ParamTable

log = logging.getLogger(__name__)

_OFFBOARD = modes.OFFBOARD

#: Magic param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
FORCE_DISARM_MAGIC = 21196
#: AUTOPILOT_VERSION.uid: "QuadARCC" in ASCII.
AUTOPILOT_UID = 0x5175616441524343
#: Above this height the vehicle counts as in the air, m.
IN_AIR_ALT_M = 0.3
#: Rate of the outer (position, velocity, altitude) loops, Hz (at most the control rate).
OUTER_RATE_HZ = 100.0
#: On the ground, below this speed, for this long (sim time): landed (LAND disarms), m/s and s.
LANDED_SPEED_M_S = 0.3
LANDED_TIME_S = 0.5
#: Collective on the ground, armed, before a takeoff (spinning at idle), fraction 0..1.
IDLE_THRUST = 0.05
#: Stick deadband (fraction of full deflection).
STICK_DEADBAND = 0.05
#: A takeoff or the climb of a return is done within this height error, m.
ALT_REACHED_M = 0.5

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
MSG_GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
MSG_HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
MSG_BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS

#: Where the view's fields (quaternion, Euler angles, body rates) sit in a VehicleState.
_VIEW_AT = VehicleState._fields.index("qw")
_VIEW_END = _VIEW_AT + 10
assert VehicleState._fields[_VIEW_AT:_VIEW_END] == (
    "qw", "qx", "qy", "qz", "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s",
)  # fmt: skip
_new_tuple = tuple.__new__

#: Sim-time streams and the parameter that sets their rate.
STREAM_PARAMS = {
    MSG_ATTITUDE: "SR_ATT_HZ",
    MSG_ATTITUDE_QUATERNION: "SR_ATT_HZ",
    MSG_ATTITUDE_TARGET: "SR_ATT_HZ",
    MSG_GLOBAL_POSITION_INT: "SR_POS_HZ",
    MSG_LOCAL_POSITION_NED: "SR_POS_HZ",
    MSG_EXTENDED_SYS_STATE: "SR_POS_HZ",
    MSG_GPS_RAW_INT: "SR_POS_HZ",
    MSG_SERVO_OUTPUT_RAW: "SR_SERVO_HZ",
    MSG_NAMED_VALUE_FLOAT: "SR_GAINS_HZ",
    MSG_HOME_POSITION: "SR_EXT_HZ",
    MSG_MISSION_CURRENT: "SR_EXT_HZ",
    MSG_BATTERY_STATUS: "SR_EXT_HZ",
}
_AXIS_PARAMS = {
    "ADRC_R_B": (0, 0),
    "ADRC_R_WC": (0, 1),
    "ADRC_P_B": (1, 0),
    "ADRC_P_WC": (1, 1),
    "ADRC_Y_B": (2, 0),
    "ADRC_Y_WC": (2, 1),
}
_READ_AT_START = {
    "CTRL_TYPE": "read at start: restart with --controller",
    "SYSID_THISMAV": "read at start: restart with --param SYSID_THISMAV=N or --instance N",
}
_POSITION_PARAMS = {
    "MPC_XY_P": "k_pos_xy",
    "MPC_Z_P": "k_pos_z",
    "MPC_XY_VEL_P_ACC": "k_vel_xy",
    "MPC_XY_VEL_I_ACC": "ki_vel_xy",
    "MPC_Z_VEL_P_ACC": "k_vel_z",
    "MPC_Z_VEL_I_ACC": "ki_vel_z",
    "MPC_XY_VEL_MAX": "vel_max_xy_m_s",
    "MPC_Z_VEL_MAX_UP": "vel_max_up_m_s",
    "MPC_Z_VEL_MAX_DN": "vel_max_down_m_s",
    "MPC_TILTMAX_AIR": "tilt_max_rad",
    "MPC_THR_MIN": "thrust_min",
}


#: SET_MESSAGE_INTERVAL accepts intervals in this range (besides 0 = default, -1 = off), us.
MIN_INTERVAL_US = 1000
MAX_INTERVAL_US = 100_000_000
#: Largest message id MAVLink 2 can carry (24 bits).
MAX_MSGID = (1 << 24) - 1
#: INT32_MAX in an integer command field (COMMAND_INT x, y) means "use the default" too.
INT32_MAX = 2**31 - 1
INT16_MAX = 2**15 - 1

#: MAVFTP opcodes and error codes (the FTP protocol's header: seq, session, opcode, size,
#: req_opcode, burst_complete, padding, offset).
FTP_NAK = 129
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10
_FTP_HEADER = struct.Struct("<HBBBBBBI")

#: Messages packed into one datagram: 20 PARAM_VALUE (37 bytes each) or 12 stream messages
#: (at most 60 bytes each) stay well below a 1472-byte UDP payload (no IP fragmentation).
PARAMS_PER_DATAGRAM = 20
STREAM_MSGS_PER_DATAGRAM = 12


def _send_many(link: Any, msgs: list[Any]) -> None:
    """Several messages in one datagram where the link can (a :class:`Link`), else one by one."""
    many = getattr(link, "send_many", None)
    if many is not None:
        many(msgs)
    else:
        for m in msgs:
            link.send(m)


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


def _stick(v: int, lo: int = -1000) -> float:
    """A MANUAL_CONTROL axis (-1000..1000, or 0..1000 for throttle) as -1..1 (throttle 0..1), deadband applied."""
    x = max(-1.0, min(1.0, v / 1000.0))
    if lo < 0 and abs(x) < STICK_DEADBAND:
        return 0.0
    return x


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
        self.statustexts: list[str] = []
        overrides: dict[str, float] = {"CTRL_TYPE": CONTROLLER_IDS.get(ctrl.name, 0), "SYSID_THISMAV": sysid}
        names = (("ADRC_R_B", "ADRC_R_WC"), ("ADRC_P_B", "ADRC_P_WC"), ("ADRC_Y_B", "ADRC_Y_WC"))
        for (nb, nw), (b, wc) in zip(names, ctrl.fixed_gains):
            if math.isfinite(b):
                overrides[nb] = b
            if math.isfinite(wc):
                overrides[nw] = wc
        overrides["TD_WN"] = ctrl.spec.adrc.td_wn_rad_s
        self.params = ParamTable(overrides=overrides)
        self._start_values = {name: overrides[name] for name in _READ_AT_START}
        self._scheduled_axes = tuple(getattr(ctrl.scheduler, "axes", ())) if ctrl.scheduler is not None else ()
        for name, (axis, which) in _AXIS_PARAMS.items():
            if which == 0 or ctrl.is_adrc:
                self.params.live(name, self._gain_getter(axis, which))
        if ctrl.is_adrc:
            self.params.live("TD_WN", lambda: self.stage.controller.axes[0].td.wn_rad_s)
        p = ctrl.params
        self.position = PositionController(p.mass_kg, 4.0 * p.rotor_max_thrust_n, 1.0 / self._outer_rate_hz())
        self._speed_limit: float | None = None
        self.intervals_us: dict[int, int] = {}
        self._next_due_us: dict[int, int] = {}
        self.params.on_change(self._param_changed)
        for pname, pvalue in (params or {}).items():
            if not self.params.set(pname, float(pvalue)):
                raise ValueError(f"parameter {pname}={pvalue!r}: unknown or refused (names and ranges: PARAM_REQUEST_LIST)")
        self.params.on_refused = self._param_refused
        self._apply_position_limits()
        self._sp_loss_us = round(self.params["COM_SP_LOSS_T"] * 1e6)
        for msgid, pname in STREAM_PARAMS.items():
            self.intervals_us[msgid] = _hz_to_interval_us(self.params[pname])
        self.mission = MissionProtocol(lambda link, m: link.send(m), self._on_new_mission, self._on_mission_current)
        # State of the flight.
        self.initialised = False
        self.t_us = 0
        self.observed: VehicleState | None = None
        self.last_output: ControlOutput | None = None
        self.setpoint_in_use = AttitudeSetpoint()
        self.gcs_setpoint: AttitudeSetpoint | None = None
        self.last_setpoint_us: int | None = None
        #: Offboard position/velocity target (NED; NaN = not controlled) and yaw, or None (attitude).
        self.offboard_target: tuple[tuple[float, float, float], tuple[float, float, float], float] | None = None
        self.mode: Mode = modes.OFFBOARD if setpoint_source == "scenario" else modes.LOITER
        self.failsafe = False
        self.failsafe_count = 0
        self.setpoints_rejected = 0
        self.setpoints_received = 0
        self.manual_rejected = 0
        self.recorder = Recorder()
        self.record_enabled = True
        self._hold_yaw_rad = 0.0
        self._wall_next_hb = 0.0
        self._wall_next_status = 0.0
        self.extra_dropped = 0
        self.commands_rejected = 0
        self.handler_errors = 0
        #: The simulator's states stopped arriving (telemetry lost; SYS_STATUS health bits off).
        self.sim_lost = False
        # The view (the scenario's IMU and estimator) and the battery.
        realism = stage.scenario.realism
        self._realism = realism if realism.imu is not None else None
        self._observe: Callable[[VehicleState], View] | None = None
        self._imu_samples = 0  # new IMU samples received since the controller started
        self._imu_sample: tuple[float, ...] | None = None  # the latest (gyro rad/s, specific force m/s^2)
        #: The simulator's last battery reading (BATTERY_STATUS on the simulator link), or None.
        self.battery: telemetry.BatteryReading | None = None
        self.battery_rejected = 0
        # Navigation state (outer loops).
        self.home_ne = (0.0, 0.0)
        self._target_pos = (math.nan, math.nan, math.nan)
        self._target_vel = (math.nan, math.nan, math.nan)
        self._target_yaw = 0.0
        self._outer_sp = AttitudeSetpoint()
        self._next_outer_k = 0
        self._outer_every = max(1, round(1.0 / (self._outer_rate_hz() * stage.dt_s)))
        self._phase = ""
        self._landed_since_us: int | None = None
        self._hold_until_us: int | None = None
        self.sticks: tuple[float, float, float, float] | None = None
        self.last_sticks_us: int | None = None
        self._pos_locked = True
        self.reached: list[int] = []

    def _outer_rate_hz(self) -> float:
        return min(OUTER_RATE_HZ, 1.0 / self.stage.dt_s)

    def _gain_getter(self, axis: int, which: int):
        def get() -> float:
            ax = self.stage.controller.axes[axis]
            return ax.b if which == 0 else ax.wc_rad_s

        return get

    # ------------------------------------------------------------ control

    def on_state(self, time_usec: int, observed: VehicleState, imu: tuple[int, tuple[float, ...]] | None = None) -> ControlOutput:
        """One control step for a new simulator state; returns the controller output.

        ``observed`` is the decoded state; ``imu`` HIL_SENSOR's ``(fields_updated, (gyro p, q, r
        rad/s, specific force x, y, z m/s^2))`` (:func:`~sitl_bridge.transport.hil_frames.imu_of_state_datagram`),
        read only with the scenario's IMU: the controller then flies on the view (module
        docstring). The scenario's setpoint is the one :meth:`ControllerStage.control` picks
        itself (that of :meth:`ControllerStage.setpoint`); ``codec.us_to_s`` is written out:
        this runs every step.
        """
        stage = self.stage
        if not self.initialised:
            stage.reset(observed)  # the decoded truth, as the in-process loop's reset
            self.initialised = True
            if self._realism is not None:  # the estimator anew (boot alignment at this state)
                self._imu_samples, self._imu_sample = 0, None
                self._observe = make_observe(self._realism, self._sensor, stage.scenario.sim.control_rate_hz)
            self._hold_yaw_rad = observed.yaw_rad
            self.home_ne = (observed.north_m, observed.east_m)
            self.setpoint_in_use = AttitudeSetpoint(0.0, 0.0, observed.yaw_rad, None)
            self._enter_hold(observed)
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"autopilot: controller {stage.controller.name} started")
            self.statustext(mavlink.MAV_SEVERITY_INFO, frame_text(stage.controller.params))
        if self._observe is not None:
            observed = self._view_state(observed, imu)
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

    def _sensor(self) -> tuple[int, tuple[float, ...] | None]:
        """``sensor()`` of :func:`~sitl_bridge.transport.observation.make_observe`: the decoded HIL_SENSOR's sample."""
        return self._imu_samples, self._imu_sample

    def _view_state(self, observed: VehicleState, imu: tuple[int, tuple[float, ...]] | None) -> VehicleState:
        """``observed`` with the view's attitude (quaternion too) and rates, after taking in HIL_SENSOR's sample."""
        if imu is not None:
            if imu[0] & codec.HIL_SENSOR_UPDATED_IMU:
                self._imu_samples += 1
            self._imu_sample = imu[1]
        if self._imu_sample is None:  # no sample yet (a sender without the IMU): the decoded state
            return observed
        roll, pitch, yaw, p, q, r, _vd, _alt = self._observe(observed)  # vd, alt: the decoded ones
        # observed._replace of the ten fields, written as one tuple (a third of the cost; this runs every step)
        return _new_tuple(VehicleState, observed[:_VIEW_AT] + euler_to_quat(roll, pitch, yaw)
                          + (roll, pitch, yaw, p, q, r) + observed[_VIEW_END:])  # fmt: skip

    def on_battery(self, msg: Any) -> None:
        """A BATTERY_STATUS from the simulator: the pack's reading (unusable ones counted and dropped)."""
        reading = telemetry.battery_from_message(msg)
        if reading is None:
            self.battery_rejected += 1
            self.extra_dropped += 1
            return
        self.battery = reading

    def _choose_setpoint(self, k: int, s: VehicleState) -> AttitudeSetpoint:
        """The setpoint of a step with setpoints from the ground stations (mode, failsafe, outer loops).

        Between two outer-loop steps this is a few comparisons (the outer loops' attitude
        setpoint is held): it runs every control step.
        """
        mode = self.mode
        if mode is _OFFBOARD:
            if self.last_setpoint_us is None or self.t_us - self.last_setpoint_us > self._sp_loss_us:
                self._enter_failsafe(s, "failsafe: setpoint lost, holding position")
            elif self.offboard_target is None:
                return self.gcs_setpoint
        elif self.sticks is not None and mode in modes.MANUAL_MODES:
            if self.t_us - self.last_sticks_us > round(self.params["COM_RC_LOSS_T"] * 1e6):
                self.sticks = None
                self._enter_failsafe(s, "failsafe: manual control lost, holding position")
        nxt = self._next_outer_k
        if nxt - self._outer_every <= k < nxt:
            return self._outer_sp
        self._next_outer_k = k + self._outer_every
        self._outer_sp = sp = self._outer_step(s)
        return sp

    # ------------------------------------------------------------ outer loops and modes

    def _enter_hold(self, s: VehicleState) -> None:
        """Hold the position and heading of ``s``."""
        self._target_pos = (s.north_m, s.east_m, s.down_m)
        self._target_vel = (math.nan, math.nan, math.nan)
        self._target_yaw = s.yaw_rad

    def _enter_failsafe(self, s: VehicleState, text: str) -> None:
        self.failsafe_count += 1
        self._set_mode(modes.LOITER, s, failsafe=True)
        self.statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _set_mode(self, mode: Mode, s: VehicleState | None = None, failsafe: bool = False) -> None:
        """Enter ``mode`` now (from the current state); ``failsafe``: entered by a failsafe."""
        s = s if s is not None else self.observed
        prev = self.mode
        self.mode = mode
        self.failsafe = failsafe
        self._phase = ""
        self._hold_until_us = None
        self._landed_since_us = None
        self._next_outer_k = 0
        if s is None:
            return
        if mode is not modes.OFFBOARD:
            self._enter_hold(s)
        if mode is modes.OFFBOARD and prev is not modes.OFFBOARD:
            self.stage.controller.altitude.reset(s.alt_m)  # attitude setpoints that leave thrust to us
        if mode is modes.TAKEOFF:
            self._target_pos = (s.north_m, s.east_m, -self._takeoff_alt_m)
        elif mode is modes.RTL:
            self._phase = "climb"
        elif mode is modes.MISSION:
            self._mission_start_ne = (s.north_m, s.east_m)
            self._start_item(s)
        elif mode is modes.ALTCTL or mode is modes.STABILIZED:
            self._target_yaw = s.yaw_rad
        if prev is not mode:
            log.info("mode %s -> %s", prev.name, mode.name)
            self._announce()

    def _announce(self) -> None:
        """A HEARTBEAT now (a mode or arming change), besides the 1 Hz ones: ground stations and logs see it when it happens."""
        hb = self.heartbeat()
        for link in self.gcs_links:
            link.send(hb)

    _takeoff_alt_m = 2.5
    _mission_start_ne = (0.0, 0.0)

    def _outer_step(self, s: VehicleState) -> AttitudeSetpoint:
        """One step of the outer loops for the current mode (at the outer rate)."""
        mode = self.mode
        dt = self.position.dt_s
        pos = (s.north_m, s.east_m, s.down_m)
        vel = (s.vn_m_s, s.ve_m_s, s.vd_m_s)
        on_ground = s.alt_m < IN_AIR_ALT_M
        if not self.armed:
            self.position.reset()
            return AttitudeSetpoint(0.0, 0.0, s.yaw_rad, 0.0)
        if mode is modes.STABILIZED or mode is modes.ALTCTL:
            x, y, z, r = self.sticks if self.sticks is not None else (0.0, 0.0, 0.5, 0.0)
            tilt = math.radians(self.params["MPC_MAN_TILT_MAX"])
            self._target_yaw = wrap_pi(self._target_yaw + r * math.radians(self.params["MPC_MAN_Y_MAX"]) * dt)
            roll, pitch = y * tilt, -x * tilt
            if mode is modes.STABILIZED:
                return AttitudeSetpoint(roll, pitch, self._target_yaw, self._manual_thrust(z))
            climb = 2.0 * (z - 0.5)
            if abs(climb) < 2 * STICK_DEADBAND:
                if not self._pos_locked:
                    self._target_pos = (math.nan, math.nan, s.down_m)
                    self._pos_locked = True
                vd_ff = math.nan
            else:
                self._pos_locked = False
                self._target_pos = (math.nan, math.nan, math.nan)
                lim = self.position.limits
                vd_ff = -climb * (lim.vel_max_up_m_s if climb > 0 else lim.vel_max_down_m_s)
            thrust = self.position.update_vertical(s.down_m, s.vd_m_s, self._target_pos[2], vd_ff, roll, pitch)
            return AttitudeSetpoint(roll, pitch, self._target_yaw, thrust)
        if mode is modes.POSCTL and self.sticks is not None:
            self._posctl_targets(s, dt)
        elif mode is modes.TAKEOFF:
            if abs(s.alt_m + self._target_pos[2]) < ALT_REACHED_M:
                target = self._target_pos
                self.statustext(mavlink.MAV_SEVERITY_INFO, f"takeoff done at {s.alt_m:.1f} m")
                self._set_mode(modes.LOITER, s)
                self._target_pos = target  # hold the takeoff point, as PX4
        elif mode is modes.LAND:
            self._land_targets(s)
        elif mode is modes.RTL:
            self._rtl_targets(s)
        elif mode is modes.MISSION:
            self._mission_targets(s)
        if not self.armed:
            return AttitudeSetpoint(0.0, 0.0, s.yaw_rad, 0.0)
        tp = self._target_pos
        grounded = on_ground and (math.isnan(tp[2]) or -tp[2] < IN_AIR_ALT_M) and math.isnan(self._target_vel[2])
        if grounded and self.mode is not modes.LAND:
            # Armed on the ground with nowhere up to go: idle, as PX4 before a takeoff.
            self.position.reset()
            return AttitudeSetpoint(0.0, 0.0, self._target_yaw, IDLE_THRUST)
        roll, pitch, yaw, thrust = self.position.update(pos, vel, tp, self._target_vel, self._target_yaw)
        return AttitudeSetpoint(roll, pitch, yaw, thrust)

    def _manual_thrust(self, z: float) -> float:
        """Throttle stick 0..1 to collective: 0.5 gives the nominal hover thrust (PX4's MPC_THR_CURVE default)."""
        p = self.stage.controller.params
        hover = p.mass_kg * 9.80665 / (4.0 * p.rotor_max_thrust_n)
        if z <= 0.5:
            return 2.0 * z * hover
        return hover + (z - 0.5) * 2.0 * (1.0 - hover)

    def _posctl_targets(self, s: VehicleState, dt: float) -> None:
        x, y, z, r = self.sticks
        lim = self.position.limits
        self._target_yaw = wrap_pi(self._target_yaw + r * math.radians(self.params["MPC_MAN_Y_MAX"]) * dt)
        climb = 2.0 * (z - 0.5)
        if abs(climb) < 2 * STICK_DEADBAND:
            climb = 0.0
        c, sn = math.cos(self._target_yaw), math.sin(self._target_yaw)
        vx, vy = x * lim.vel_max_xy_m_s, y * lim.vel_max_xy_m_s
        vn, ve = c * vx - sn * vy, sn * vx + c * vy
        vd = -climb * (lim.vel_max_up_m_s if climb > 0 else lim.vel_max_down_m_s)
        tn, te, td = self._target_pos
        if x == 0.0 and y == 0.0:
            if math.isnan(tn) and math.hypot(s.vn_m_s, s.ve_m_s) < 0.5:
                tn, te = s.north_m, s.east_m  # braked: lock the position
            vn = ve = math.nan
        else:
            tn = te = math.nan
        if climb == 0.0:
            if math.isnan(td):
                td = s.down_m
            vd = math.nan
        else:
            td = math.nan
        self._target_pos = (tn, te, td)
        self._target_vel = (vn, ve, vd)

    def _land_targets(self, s: VehicleState) -> None:
        """Descend at MPC_LAND_SPEED over the held horizontal position; disarm once landed."""
        self._target_pos = (self._target_pos[0], self._target_pos[1], math.nan)
        self._target_vel = (math.nan, math.nan, self.params["MPC_LAND_SPEED"])
        if s.alt_m < IN_AIR_ALT_M and abs(s.vd_m_s) < LANDED_SPEED_M_S:
            if self._landed_since_us is None:
                self._landed_since_us = self.t_us
            elif self.t_us - self._landed_since_us >= LANDED_TIME_S * 1e6:
                self.armed = False
                self.statustext(mavlink.MAV_SEVERITY_INFO, "landed, disarmed")
                self._announce()
                self._landed_since_us = None
        else:
            self._landed_since_us = None

    def _rtl_targets(self, s: VehicleState) -> None:
        alt = max(s.alt_m, self.params["RTL_RETURN_ALT"]) if self._phase == "climb" else -self._target_pos[2]
        if self._phase == "climb":
            self._target_pos = (self._target_pos[0], self._target_pos[1], -alt)
            self._phase = "climbing"
        elif self._phase == "climbing":
            if abs(s.alt_m - alt) < ALT_REACHED_M:
                self._target_pos = (self.home_ne[0], self.home_ne[1], -alt)
                self._phase = "return"
        elif self._phase == "return":
            if math.hypot(s.north_m - self.home_ne[0], s.east_m - self.home_ne[1]) < self.params["NAV_ACC_RAD"]:
                self._phase = "land"
        elif self._phase == "land":
            self._land_targets(s)

    # ------------------------------------------------------------ mission

    def _on_new_mission(self, items: list[MissionItem]) -> None:
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"mission: {len(items)} items")
        if self.mode is modes.MISSION and self.observed is not None:
            self._set_mode(modes.LOITER)

    def _on_mission_current(self, seq: int) -> None:
        if self.mode is modes.MISSION and self.observed is not None:
            self._start_item(self.observed)
        for link in self.gcs_links:
            link.send(self.mission.current_message())

    def _start_item(self, s: VehicleState) -> None:
        """Targets for the current mission item (or LOITER when the mission is over)."""
        items = self.mission.items
        seq = self.mission.current
        self._hold_until_us = None
        self._phase = ""
        while seq < len(items) and items[seq].command == DO_CHANGE_SPEED:
            speed = items[seq].params[1]
            self._speed_limit = speed if math.isfinite(speed) and speed > 0 else None
            self._apply_position_limits()
            seq += 1
        if seq >= len(items):
            self.mission.current = max(0, len(items) - 1)
            self.statustext(mavlink.MAV_SEVERITY_INFO, "mission complete")
            self._set_mode(modes.LOITER, s)
            return
        if seq != self.mission.current:
            self.mission.current = seq
        for link in self.gcs_links:
            link.send(self.mission.current_message())
        it = items[seq]
        if it.command == NAV_RTL:
            self._set_mode(modes.RTL, s)
            return
        n = it.north_m if not math.isnan(it.north_m) else (s.north_m if it.command != NAV_TAKEOFF else self._mission_start_ne[0])
        e = it.east_m if not math.isnan(it.east_m) else (s.east_m if it.command != NAV_TAKEOFF else self._mission_start_ne[1])
        d = -it.alt_m if not math.isnan(it.alt_m) else s.down_m
        if it.command == NAV_LAND:
            d = s.down_m  # fly over the landing point first, then descend
        self._target_pos = (n, e, d)
        self._target_vel = (math.nan, math.nan, math.nan)

    def _mission_targets(self, s: VehicleState) -> None:
        items = self.mission.items
        seq = self.mission.current
        if seq >= len(items):
            return
        it = items[seq]
        if self._phase == "land":
            self._land_targets(s)
            if not self.armed:
                self._item_reached(seq)
                self.statustext(mavlink.MAV_SEVERITY_INFO, "mission complete")
                self._set_mode(modes.LOITER, s)
            return
        tn, te, td = self._target_pos
        dh = math.hypot(s.north_m - tn, s.east_m - te)
        dv = abs(s.down_m - td)
        radius = it.params[1] if it.command == NAV_WAYPOINT and it.params[1] > 0 else self.params["NAV_ACC_RAD"]
        if it.command == NAV_TAKEOFF:
            reached = dv < ALT_REACHED_M
        else:
            reached = dh < radius and dv < self.params["NAV_MC_ALT_RAD"]
        if not reached:
            return
        if it.command == NAV_LAND:
            self._phase = "land"
            return
        if self._hold_until_us is None:
            self._item_reached(seq)
            hold_s = it.params[0] if it.command == NAV_WAYPOINT and math.isfinite(it.params[0]) and it.params[0] > 0 else 0.0
            self._hold_until_us = self.t_us + round(hold_s * 1e6)
        if self.t_us >= self._hold_until_us:
            self.mission.current = seq + 1
            self._start_item(s)

    def _item_reached(self, seq: int) -> None:
        self.reached.append(seq)
        msg = mavlink.MAVLink_mission_item_reached_message(seq)
        for link in self.gcs_links:
            link.send(msg)

    # ------------------------------------------------------------ parameters

    def _apply_position_limits(self) -> None:
        kw = {field: self.params[name] for name, field in _POSITION_PARAMS.items()}
        kw["tilt_max_rad"] = math.radians(kw["tilt_max_rad"])
        if self._speed_limit_value() is not None:
            kw["vel_max_xy_m_s"] = min(kw["vel_max_xy_m_s"], self._speed_limit_value())
        self.position.set_limits(PositionLimits(**kw))
        self._takeoff_alt_m = self.params["MIS_TAKEOFF_ALT"]

    def _speed_limit_value(self) -> float | None:
        return self._speed_limit

    def _param_changed(self, name: str, value: float) -> bool | str:
        ctrl = self.stage.controller
        if name in _AXIS_PARAMS:
            axis, which = _AXIS_PARAMS[name]
            if axis in self._scheduled_axes:
                return f"{name} is set by the DDPG policy ({ctrl.name}); fixed gains: --controller adrc"
            b, wc = ctrl.fixed_gains[axis]
            if not ctrl.is_adrc and which == 1:
                return f"{name}: {ctrl.name} has no w_c"
            if which == 0:
                b = value
            else:
                wc = value
            ctrl.set_gains(axis, b, wc)
            return True
        if name == "TD_WN":
            if not ctrl.is_adrc:
                return f"TD_WN: {ctrl.name} has no tracking differentiator"
            for ax in ctrl.axes:
                ax.set_td_bandwidth(value)
            return True
        if name in _READ_AT_START:
            # (The table holds the new value while the callbacks run: compare with the start value.)
            return True if value == self._start_values[name] else f"{name} {_READ_AT_START[name]}"
        if name.startswith("SR_"):
            for msgid, pname in STREAM_PARAMS.items():
                if pname == name:
                    self.intervals_us[msgid] = _hz_to_interval_us(value)
                    self._next_due_us.pop(msgid, None)
            return True
        if name == "COM_SP_LOSS_T":
            self._sp_loss_us = round(value * 1e6)
            return True
        if name in _POSITION_PARAMS or name == "MIS_TAKEOFF_ALT":
            old = self.params.values[name]
            self.params.values[name] = value
            try:
                self._apply_position_limits()
            except ValueError as exc:
                self.params.values[name] = old
                self._apply_position_limits()
                return str(exc)
            return True
        return True

    def _param_refused(self, name: str, reason: str) -> None:
        self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)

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
            for i in range(0, len(replies), PARAMS_PER_DATAGRAM):
                _send_many(link, replies[i : i + PARAMS_PER_DATAGRAM])
            for name in changed:
                log.info("parameter %s = %g", name, self.params[name])
        elif mtype == "COMMAND_LONG":
            self._handle_command(
                link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
            )
        elif mtype == "COMMAND_INT":
            x = math.nan if msg.x == INT32_MAX else msg.x * 1e-7
            y = math.nan if msg.y == INT32_MAX else msg.y * 1e-7
            self._handle_command(link, msg, msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z])
        elif mtype == "SET_ATTITUDE_TARGET":
            self._handle_setpoint(msg)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            self._handle_position_target(msg)
        elif mtype == "MANUAL_CONTROL":
            self._handle_manual(msg)
        elif mtype == "SET_MODE":
            mode = modes.from_custom_mode(msg.custom_mode) if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            why = self._mode_refusal(mode)
            if why:
                self.commands_rejected += 1
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"SET_MODE refused: {why}")
            elif mode is not None:
                self._set_mode(mode)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                link.send(mavlink.MAVLink_timesync_message(max(1, self.t_us * 1000), msg.ts1))
        elif mtype == "FILE_TRANSFER_PROTOCOL":
            self._handle_ftp(link, msg)
        elif mtype.startswith("MISSION_"):
            if not self.mission.handle(link, msg):
                self.extra_dropped += 1

    def _handle_ftp(self, link: Link, msg: Any) -> None:
        """MAVFTP: no file system here; every request is answered with a NAK at once.

        OpenFileRO and ListDirectory get ERR_FileNotFound (MAVProxy's parameter download over
        FTP then fails at once and falls back to PARAM_REQUEST_LIST), anything else ERR_Fail.
        """
        payload = bytes(msg.payload)
        if len(payload) < _FTP_HEADER.size:
            self.extra_dropped += 1
            return
        seq, session, opcode, _size, _req, _burst, _pad, _offset = _FTP_HEADER.unpack_from(payload)
        if opcode >= 128:
            return  # an ACK/NAK sent to us: not a request
        err = FTP_ERR_FILE_NOT_FOUND if opcode in (3, 4, 16) else FTP_ERR_FAIL
        reply = _FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0) + bytes([err])
        reply += bytes(251 - len(reply))
        link.send(mavlink.MAVLink_file_transfer_protocol_message(0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))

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
        self._offboard_setpoint(None)

    def _offboard_setpoint(self, target: Any) -> None:
        """A valid offboard setpoint: take it in OFFBOARD (and from LOITER, which it switches to OFFBOARD)."""
        self.last_setpoint_us = self.t_us
        if self.mode is modes.LOITER or self.mode is modes.OFFBOARD:
            was_failsafe = self.failsafe
            self.offboard_target = target
            if self.mode is not modes.OFFBOARD:
                self._set_mode(modes.OFFBOARD)
                if was_failsafe:
                    self.statustext(mavlink.MAV_SEVERITY_NOTICE, "setpoints resumed")
            if target is not None:
                self._target_pos, self._target_vel, self._target_yaw = target

    def _handle_position_target(self, msg: Any) -> None:
        target = self._decode_position_target(msg)
        if target is None:
            self.setpoints_rejected += 1
            if self.setpoints_rejected <= 3 or self.setpoints_rejected % 100 == 0:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"SET_POSITION_TARGET rejected ({self.setpoints_rejected})")
            return
        self.setpoints_received += 1
        if self.setpoint_source == "gcs":
            self._offboard_setpoint(target)

    def _decode_position_target(self, msg: Any) -> tuple | None:
        """Position and velocity (NED; NaN where the type_mask ignores them) and yaw, or None if refused.

        LOCAL_NED only; acceleration/force setpoints are not flown (refused unless ignored);
        yaw rate (when yaw is ignored) turns the held heading.
        """
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return None
        m = msg.type_mask
        if (m & 0b1_1100_0000) != 0b1_1100_0000:
            return None
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        out = []
        for i, v in enumerate(vals):
            if m & (1 << i):
                out.append(math.nan)
            elif not (math.isfinite(v) and abs(v) < (1e5 if i < 3 else 50.0)):
                return None
            else:
                out.append(float(v))
        if all(math.isnan(v) for v in out):
            return None
        yaw = self._target_yaw if self.mode is modes.OFFBOARD or self.observed is None else self.observed.yaw_rad
        if not m & 1024:
            if not (math.isfinite(msg.yaw) and abs(msg.yaw) <= 4 * math.pi):
                return None
            yaw = wrap_pi(msg.yaw)
        elif not m & 2048 and msg.yaw_rate != 0.0:
            return None  # a yaw rate is not flown (the heading is held): refused, not ignored
        pos = (out[0], out[1], out[2])
        vel = (out[3], out[4], out[5])
        if self.observed is not None:
            # A velocity-only horizontal setpoint leaves the height held unless vz is given.
            if math.isnan(pos[2]) and math.isnan(vel[2]):
                pos = (pos[0], pos[1], self.observed.down_m)
        return pos, vel, yaw

    def _handle_manual(self, msg: Any) -> None:
        if msg.target not in (0, self.sysid):
            self.extra_dropped += 1
            return
        # INT16_MAX marks an axis the sender does not use: centred (throttle at hover).
        x, y, z, r = (0 if v == INT16_MAX else v for v in (msg.x, msg.y, msg.z, msg.r))
        z = 500 if msg.z == INT16_MAX else z
        if any(not (-1000 <= v <= 1000) for v in (x, y, r)) or not 0 <= z <= 1000:
            self.manual_rejected += 1
            self.extra_dropped += 1
            return
        self.sticks = (_stick(x), _stick(y), _stick(z, 0), _stick(r))
        self.last_sticks_us = self.t_us

    def _ack(self, link: Link, command: int, result: int) -> None:
        link.send(wire.command_ack(command, result))

    def _deny(self, link: Link, command: int, why: str, result: int = mavlink.MAV_RESULT_DENIED) -> None:
        self.commands_rejected += 1
        if self.commands_rejected <= 3 or self.commands_rejected % 100 == 0:
            log.info("command %d denied (%d so far): %s", command, self.commands_rejected, why)
        self._ack(link, command, result)

    def _mode_refusal(self, mode: Mode | None) -> str:
        """Why ``mode`` cannot be entered now ('' if it can)."""
        if mode is None:
            return "not a mode we fly (PX4 modes: " + ", ".join(m.name for m in modes.MODES) + ")"
        if self.setpoint_source != "gcs":
            return "the scenario's profile flies this run"
        if self.observed is None:
            return "no state from the simulator yet"
        if mode is modes.OFFBOARD and (self.last_setpoint_us is None or
                                       self.t_us - self.last_setpoint_us > round(self.params["COM_SP_LOSS_T"] * 1e6)):
            return "OFFBOARD needs setpoints first"  # fmt: skip
        if mode is modes.STABILIZED and self.sticks is None:
            return "STABILIZED needs MANUAL_CONTROL first"
        if mode is modes.MISSION and not self.mission.items:
            return "no mission"
        if mode in (modes.TAKEOFF, modes.MISSION) and not self.armed:
            return "not armed"
        return ""

    def _handle_command(self, link: Link, msg: Any, command: int, p: list[float]) -> None:
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _whole(p[0], 0, 1)
            force = 0.0 if math.isnan(p[1]) else p[1]  # NaN: the default (not forced)
            if arm is None or not math.isfinite(force):
                self._deny(link, command, f"param1 must be 0 or 1 and param2 finite or NaN, got {p[0]!r}, {p[1]!r}")
                return
            if arm == 1:
                if not self.armed:
                    self.armed = True
                    if self.observed is not None and self.initialised:
                        start_alt_m = self.stage.scenario.sim.initial_altitude_m
                        self.stage.controller.reset(self.observed, alt_ref_m=max(self.observed.alt_m, start_alt_m))
                        self.position.reset()
                        if self.setpoint_source == "gcs":
                            self._set_mode(modes.LOITER)
                    self.statustext(mavlink.MAV_SEVERITY_INFO, "armed")
                    self._announce()
                self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
            else:
                in_air = self.observed is not None and self.observed.alt_m > IN_AIR_ALT_M
                if in_air and round(force) != FORCE_DISARM_MAGIC:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, "disarm refused: in the air (force: param2 21196)")
                    self._ack(link, command, mavlink.MAV_RESULT_DENIED)
                else:
                    if self.armed:
                        self.armed = False
                        self.statustext(mavlink.MAV_SEVERITY_WARNING, "disarmed" + (" (forced in the air)" if in_air else ""))
                        self._announce()
                    self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            base = _whole(p[0], 0, 255)
            main = _whole(p[1], 0, 255)
            sub = 0 if math.isnan(p[2]) else _whole(p[2], 0, 255)
            if base is None or main is None or sub is None:
                self._deny(link, command, f"DO_SET_MODE params {p[:3]!r}: base mode and main mode must be whole 0..255")
                return
            if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._deny(link, command, "DO_SET_MODE without custom mode: set a PX4 custom mode",
                           mavlink.MAV_RESULT_UNSUPPORTED)  # fmt: skip
                return
            mode = modes.from_ids(main, sub)
            why = self._mode_refusal(mode)
            if why:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"mode refused: {why}")
                self._deny(link, command, why, mavlink.MAV_RESULT_UNSUPPORTED if mode is None else mavlink.MAV_RESULT_DENIED)
                return
            self._set_mode(mode)
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt_amsl = p[6]
            if not (math.isnan(alt_amsl) or (math.isfinite(alt_amsl) and abs(alt_amsl) < 1e5)):
                self._deny(link, command, f"takeoff altitude {alt_amsl!r}")
                return
            why = self._mode_refusal(modes.TAKEOFF)
            if why:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, f"takeoff refused: {why}")
                self._deny(link, command, why)
                return
            alt = self.params["MIS_TAKEOFF_ALT"] if math.isnan(alt_amsl) else alt_amsl - HOME.alt_m
            if not 0.5 <= alt <= 1000.0:
                self._deny(link, command, f"takeoff height {alt:.1f} m above home outside 0.5..1000 m")
                return
            self._set_mode(modes.TAKEOFF)
            self._target_pos = (self._target_pos[0], self._target_pos[1], -alt)
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"takeoff to {alt:.1f} m")
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH):
            mode = modes.LAND if command == mavlink.MAV_CMD_NAV_LAND else modes.RTL
            why = self._mode_refusal(mode) or ("not armed" if not self.armed else "")
            if why:
                self._deny(link, command, why)
                return
            self._set_mode(mode)
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_DO_REPOSITION:
            lat, lon, alt_amsl = p[4], p[5], p[6]
            if self._mode_refusal(modes.LOITER) or not self.armed or self.observed is None:
                self._deny(link, command, "reposition: not armed or no state")
                return
            if not ((math.isnan(lat) and math.isnan(lon)) or (math.isfinite(lat) and math.isfinite(lon)
                                                                and abs(lat) <= 90 and abs(lon) <= 180)):
                self._deny(link, command, f"reposition to {lat!r}, {lon!r}")  # fmt: skip
                return
            if not (math.isnan(alt_amsl) or (math.isfinite(alt_amsl) and abs(alt_amsl) < 1e5)):
                self._deny(link, command, f"reposition altitude {alt_amsl!r}")
                return
            s = self.observed
            self._set_mode(modes.LOITER)
            n, e = (s.north_m, s.east_m) if math.isnan(lat) else codec.lat_lon_e7_to_ned(round(lat * 1e7), round(lon * 1e7))
            d = s.down_m if math.isnan(alt_amsl) else -(alt_amsl - HOME.alt_m)
            self._target_pos = (n, e, d)
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_MISSION_START:
            first = 0 if math.isnan(p[0]) else _whole(p[0], 0, max(0, len(self.mission.items) - 1))
            why = "" if first is not None else f"first item {p[0]!r}"
            why = why or self._mode_refusal(modes.MISSION)
            if why:
                self._deny(link, command, why)
                return
            self.mission.current = first
            self._set_mode(modes.MISSION)
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = _whole(p[0], 0, 65535)
            if seq is None or not self.mission.set_current(seq):
                self._deny(link, command, f"mission item {p[0]!r} out of range")
                return
            self._ack(link, command, mavlink.MAV_RESULT_ACCEPTED)
        elif command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            speed = p[1]
            if not (math.isfinite(speed) and 0 < speed <= 20.0) and speed != -1:
                self._deny(link, command, f"speed {speed!r} m/s")
                return
            self._speed_limit = None if speed == -1 else speed
            self._apply_position_limits()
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
        if msgid == MSG_BATTERY_STATUS and self.battery is None:
            return None  # no battery in this simulation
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
        """Our HEARTBEAT: MAV_AUTOPILOT_PX4 with PX4's base-mode flags and custom mode."""
        base = modes.base_mode(self.mode, self.armed)
        if self.failsafe:
            status = mavlink.MAV_STATE_CRITICAL
        elif self.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return wire.heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, self.mode.custom_mode, status)

    def dropped_count(self) -> int:
        """Everything received and thrown away: every link's drops (the kernel's at our sockets too),
        rejected setpoints, commands, parameters."""
        for link in self.gcs_links:
            link.count_kernel_drops()
        return (
            sum(link.stats.dropped for link in self.gcs_links) + self.setpoints_rejected + self.extra_dropped
            + self.commands_rejected + self.params.rejected + self.handler_errors + self.mission.rejected
        )  # fmt: skip

    def sys_status(self) -> Any:
        """SYS_STATUS with the drop count in errors_comm and drop_rate_comm (c%), and the simulator's battery
        reading (voltage, current, remaining) when there is one."""
        received = sum(link.stats.rx_messages for link in self.gcs_links)
        sensors = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        )
        health = sensors
        if self.sim_lost or self.observed is None:
            health &= ~(
                mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
                | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                | mavlink.MAV_SYS_STATUS_SENSOR_GPS
                | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            )
        # No geofence here: not present, and no error either (health 1), else MAVProxy says "fence breach".
        st = wire.sys_status(sensors, self.dropped_count(), received, health=health | mavlink.MAV_SYS_STATUS_GEOFENCE)
        return telemetry.sys_status_battery(st, self.battery)

    def autopilot_version(self) -> Any:
        """AUTOPILOT_VERSION (capabilities: MAVLink 2, C-cast param encoding, attitude and position targets, missions)."""
        caps = (
            mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        return wire.autopilot_version(__version__, caps, AUTOPILOT_UID)

    def service(self, wall_now: float | None = None) -> None:
        """Wall-clock timers: HEARTBEAT at 1 Hz, SYS_STATUS at SR_STATUS_HZ, mission item re-requests."""
        now = time.monotonic() if wall_now is None else wall_now
        if not self.gcs_links:
            return
        self.mission.service(now)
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

    def landed_state(self, s: VehicleState) -> int:
        """MAV_LANDED_STATE of the vehicle now."""
        in_air = self.armed and s.alt_m > IN_AIR_ALT_M
        if not in_air:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is modes.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode is modes.LAND or self._phase == "land":
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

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
        if msgid == MSG_GPS_RAW_INT:
            return [telemetry.gps_raw_int(s, t_us)]
        if msgid == MSG_HOME_POSITION:
            return [telemetry.home_position(self.home_ne[0], self.home_ne[1], t_us)]
        if msgid == MSG_MISSION_CURRENT:
            return [self.mission.current_message()]
        if msgid == MSG_BATTERY_STATUS:
            return [telemetry.battery_status(self.battery)] if self.battery is not None else []
        if msgid == MSG_SERVO_OUTPUT_RAW:
            return [wire.encode_servo_output(out.motor_rad_s, t_us)]
        if msgid == MSG_EXTENDED_SYS_STATE:
            return [wire.extended_sys_state(self.landed_state(s))]
        if msgid == MSG_NAMED_VALUE_FLOAT:
            msgs = []
            for i, axis in enumerate(AXES):
                for prefix, vals in (("b", out.b), ("wc", out.wc), ("z3", out.z3)):
                    if math.isfinite(vals[i]):  # a controller without w_c or z3 sends none (no NaN telemetry)
                        msgs.append(wire.named_value_float(t_us, f"{prefix}_{axis}", vals[i]))
            return msgs
        return []

    def _send_streams(self, t_us: int, s: VehicleState, out: ControlOutput) -> None:
        """The streams due at ``t_us``, packed into one datagram per link (MAVLink allows several
        packets per datagram): a slow ground station's receive buffer holds more of them, and a
        burst of telemetry does not crowd out a PARAM_VALUE or COMMAND_ACK."""
        due = self._next_due_us
        msgs: list[Any] = []
        for msgid, interval in self.intervals_us.items():
            if interval <= 0:
                continue
            nxt = due.get(msgid)
            if nxt is not None and t_us < nxt and t_us >= nxt - 2 * interval:
                continue
            due[msgid] = t_us + interval
            msgs.extend(self._stream_messages(msgid, t_us, s, out))
        if msgs:
            for link in self.gcs_links:
                for i in range(0, len(msgs), STREAM_MSGS_PER_DATAGRAM):
                    _send_many(link, msgs[i : i + STREAM_MSGS_PER_DATAGRAM])
