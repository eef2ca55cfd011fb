"""Parameter table of the autopilot and the MAVLink parameter protocol.

PARAM_REQUEST_LIST streams every PARAM_VALUE (with count and index); PARAM_REQUEST_READ works
by name or by index; PARAM_SET is always answered with PARAM_VALUE carrying the value now in
force (the old one when the new one is rejected). INT32 parameters travel in the float field
by C cast (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``, as ArduPilot and MAVProxy do).

A PARAM_SET is refused (and counted in :attr:`ParamTable.rejected`) when its ``param_type``
is not the parameter's (``SR_ATT_HZ`` sent as REAL32, ``ADRC_P_WC`` sent as INT32), its value
is not finite, out of range, or not a whole number for an INT32 parameter (2.5 is not
silently stored as 2).

What PARAM_VALUE says is what flies: a parameter with a *live* getter (:meth:`ParamTable.live`,
e.g. the ADRC gains, read back from the controller) reports the getter's value, so a gain
the DDPG policy changes every 10 ms, or a change that failed half-way, cannot leave the table
and the controller disagreeing. A change callback may refuse with a reason (a string), which
goes to :attr:`ParamTable.on_refused` (the autopilot sends it as STATUSTEXT). A callback that
raises is rolled back; if the rollback fails too, the fault is counted in
:attr:`ParamTable.faults` and logged as an error, and the live getter still says what flies.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

log = logging.getLogger(__name__)

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

#: CTRL_TYPE values.
CONTROLLER_IDS = {"adrc": 0, "pid": 1, "ddpg-adrc": 2, "mpc": 3}
CONTROLLER_NAMES = {v: k for k, v in CONTROLLER_IDS.items()}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes
    ----------
    name : str
        At most 16 characters.
    default : float
    param_type : int
        ``MAV_PARAM_TYPE_REAL32`` or ``MAV_PARAM_TYPE_INT32``.
    min_value, max_value : float
        Accepted range (inclusive).
    description : str
    """

    name: str
    default: float
    param_type: int
    min_value: float
    max_value: float
    description: str


def default_specs() -> tuple[ParamSpec, ...]:
    """The autopilot's parameters (ADRC gains default to the paper's fixed-gain baseline)."""
    from sitl_bridge.core.controller import AdrcGains

    g = AdrcGains()
    return (
        ParamSpec("ADRC_R_B", g.b_roll, REAL32, 0.01, 1000.0, "roll ADRC gain estimate b, (rad/s^2)/N"),
        ParamSpec("ADRC_R_WC", g.wc_roll_rad_s, REAL32, 0.1, 200.0, "roll controller bandwidth w_c, rad/s"),
        ParamSpec("ADRC_P_B", g.b_pitch, REAL32, 0.01, 1000.0, "pitch ADRC gain estimate b, (rad/s^2)/N"),
        ParamSpec("ADRC_P_WC", g.wc_pitch_rad_s, REAL32, 0.1, 200.0, "pitch controller bandwidth w_c, rad/s"),
        ParamSpec("ADRC_Y_B", g.b_yaw, REAL32, 0.01, 1000.0, "yaw ADRC gain estimate b, (rad/s^2)/(N m)"),
        ParamSpec("ADRC_Y_WC", g.wc_yaw_rad_s, REAL32, 0.1, 200.0, "yaw controller bandwidth w_c, rad/s"),
        ParamSpec("TD_WN", g.td_wn_rad_s, REAL32, 0.5, 500.0, "tracking differentiator w_n, rad/s"),
        ParamSpec("CTRL_TYPE", 0, INT32, 0, 3, "controller: 0 adrc, 1 pid, 2 ddpg-adrc, 3 mpc (read at start)"),
        ParamSpec("COM_SP_LOSS_T", 0.5, REAL32, 0.05, 60.0, "setpoint loss timeout (sim time), s"),
        ParamSpec("SR_ATT_HZ", 50, INT32, 0, 1000, "ATTITUDE, ATTITUDE_QUATERNION, ATTITUDE_TARGET rate, Hz"),
        ParamSpec("SR_POS_HZ", 10, INT32, 0, 1000, "GLOBAL_POSITION_INT, LOCAL_POSITION_NED rate, Hz"),
        ParamSpec("SR_SERVO_HZ", 10, INT32, 0, 1000, "SERVO_OUTPUT_RAW rate, Hz"),
        ParamSpec("SR_GAINS_HZ", 10, INT32, 0, 1000, "NAMED_VALUE_FLOAT b/wc/z3 rate, Hz"),
        ParamSpec("SR_STATUS_HZ", 1, INT32, 0, 100, "SYS_STATUS rate, Hz"),
        ParamSpec("SYSID_THISMAV", 1, INT32, 1, 254, "MAVLink system id (read at start)"),
        ParamSpec("SR_EXT_HZ", 1, INT32, 0, 100, "HOME_POSITION, MISSION_CURRENT, BATTERY_STATUS rate, Hz"),
        ParamSpec("COM_RC_LOSS_T", 0.5, REAL32, 0.05, 60.0, "MANUAL_CONTROL loss timeout (sim time), s"),
        *position_specs(),
    )


def position_specs() -> tuple[ParamSpec, ...]:
    """Outer-loop parameters (PX4's names and meanings; defaults of :class:`~sitl_bridge.core.position.PositionLimits`)."""
    from sitl_bridge.core.position import PositionLimits

    lim = PositionLimits()
    return (
        ParamSpec("MPC_XY_P", lim.k_pos_xy, REAL32, 0.0001, 10.0, "horizontal position P gain, (m/s)/m"),
        ParamSpec("MPC_Z_P", lim.k_pos_z, REAL32, 0.0001, 10.0, "vertical position P gain, (m/s)/m"),
        ParamSpec("MPC_XY_VEL_P_ACC", lim.k_vel_xy, REAL32, 0.0001, 20.0, "horizontal velocity P gain, (m/s^2)/(m/s)"),
        ParamSpec("MPC_XY_VEL_I_ACC", lim.ki_vel_xy, REAL32, 0.0, 20.0, "horizontal velocity I gain, (m/s^2)/m"),
        ParamSpec("MPC_Z_VEL_P_ACC", lim.k_vel_z, REAL32, 0.0001, 30.0, "vertical velocity P gain, (m/s^2)/(m/s)"),
        ParamSpec("MPC_Z_VEL_I_ACC", lim.ki_vel_z, REAL32, 0.0, 30.0, "vertical velocity I gain, (m/s^2)/m"),
        ParamSpec("MPC_XY_VEL_MAX", lim.vel_max_xy_m_s, REAL32, 0.1, 20.0, "horizontal speed limit, m/s"),
        ParamSpec("MPC_Z_VEL_MAX_UP", lim.vel_max_up_m_s, REAL32, 0.1, 8.0, "climb rate limit, m/s"),
        ParamSpec("MPC_Z_VEL_MAX_DN", lim.vel_max_down_m_s, REAL32, 0.1, 4.0, "descent rate limit, m/s"),
        ParamSpec("MPC_TILTMAX_AIR", 35.0, REAL32, 5.0, 70.0, "largest tilt of the thrust vector, deg"),
        ParamSpec("MPC_THR_MIN", lim.thrust_min, REAL32, 0.05, 0.5, "least collective thrust in the air, 0..1"),
        ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, 0.1, 3.0, "descent rate when landing, m/s"),
        ParamSpec("MPC_MAN_TILT_MAX", 35.0, REAL32, 5.0, 70.0, "tilt at full stick (STABILIZED, ALTCTL), deg"),
        ParamSpec("MPC_MAN_Y_MAX", 150.0, REAL32, 5.0, 400.0, "yaw rate at full stick, deg/s"),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, REAL32, 0.5, 1000.0, "takeoff height above home (NaN param7), m"),
        ParamSpec("NAV_ACC_RAD", 2.0, REAL32, 0.05, 200.0, "waypoint acceptance radius (item param2 0), m"),
        ParamSpec("NAV_MC_ALT_RAD", 0.8, REAL32, 0.05, 200.0, "waypoint altitude acceptance, m"),
        ParamSpec("RTL_RETURN_ALT", 10.0, REAL32, 0.0, 1000.0, "return altitude above home (RTL climbs to it), m"),
    )


class ParamTable:
    """Values by name, in a fixed order, with change callbacks.

    Parameters
    ----------
    specs : iterable of ParamSpec
    overrides : dict, optional
        Initial values that differ from the defaults (e.g. a scenario's gains).
    """

    def __init__(self, specs: Iterable[ParamSpec] | None = None, overrides: dict[str, float] | None = None) -> None:
        self.specs = tuple(specs if specs is not None else default_specs())
        for s in self.specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter name {s.name!r} longer than 16 characters")
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        self.values: dict[str, float] = {s.name: self._coerce(s, s.default) for s in self.specs}
        self._callbacks: list[Callable[[str, float], bool | str]] = []
        self._live: dict[str, Callable[[], float]] = {}
        self.rejected = 0
        #: Callbacks that raised and whose rollback raised too (logged as errors).
        self.faults = 0
        #: Called with (name, reason) when a change is refused with a reason.
        self.on_refused: Callable[[str, str], None] | None = None
        for name, value in (overrides or {}).items():
            self.values[name] = self._coerce(self.spec(name), value)

    @staticmethod
    def _coerce(spec: ParamSpec, value: float) -> float:
        return float(round(value)) if spec.param_type == INT32 else float(value)

    def spec(self, name: str) -> ParamSpec:
        """The spec of ``name`` (KeyError if unknown)."""
        return self.specs[self._index[name]]

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def live(self, name: str, getter: Callable[[], float]) -> None:
        """Report ``getter()`` (the value in force, e.g. read from the controller) for ``name``."""
        self.spec(name)
        self._live[name] = getter

    def current(self, name: str) -> float:
        """The value in force: the live getter's when it gives a finite value, else the stored one."""
        getter = self._live.get(name)
        if getter is not None:
            try:
                v = float(getter())
            except Exception as exc:  # noqa: BLE001 - a read-back must not take the protocol down
                log.error("parameter %s: read-back failed: %s", name, exc)
                return self.values[name]
            if math.isfinite(v):
                self.values[name] = self._coerce(self.spec(name), v)
        return self.values[name]

    def __len__(self) -> int:
        return len(self.specs)

    def on_change(self, callback: Callable[[str, float], bool | str]) -> None:
        """Register ``callback(name, value)``: True accepts; False or a reason (str) refuses.

        A callback that refuses must leave everything as it was; one that raises is called
        again with the old value (a rollback).
        """
        self._callbacks.append(callback)

    def set(self, name: str, value: float) -> bool:
        """Set a value if known, finite, in range and accepted by every callback."""
        if name not in self._index:
            return False
        spec = self.spec(name)
        if not math.isfinite(value) or value < spec.min_value or value > spec.max_value:
            log.info("PARAM_SET %s=%r rejected (range %g..%g)", name, value, spec.min_value, spec.max_value)
            return False
        if spec.param_type == INT32 and value != math.floor(value):
            log.info("PARAM_SET %s=%r rejected (an integer parameter)", name, value)
            return False
        value = self._coerce(spec, value)
        old = self.current(name)
        self.values[name] = value
        for i, cb in enumerate(self._callbacks):
            raised = False
            try:
                ok = cb(name, value)
            except Exception as exc:  # noqa: BLE001 - a bad value must not crash the autopilot
                log.warning("PARAM_SET %s=%r failed: %s", name, value, exc)
                ok, raised = False, True
            if ok is True:
                continue
            self.values[name] = old
            # Undo what the callbacks before this one applied, and this one if it raised.
            for cb2 in self._callbacks[: i + 1 if raised else i]:
                try:
                    cb2(name, old)
                except Exception as exc:  # noqa: BLE001
                    self.faults += 1
                    log.error("PARAM_SET %s: rollback to %r failed (%s); the table reports the value in force", name, old, exc)
            self.current(name)  # the value in force wins over the stored one
            if isinstance(ok, str) and self.on_refused is not None:
                self.on_refused(name, ok)
            return False
        self.current(name)
        return True

    # ------------------------------------------------------------ protocol

    def value_message(self, name: str) -> Any:
        """PARAM_VALUE of one parameter."""
        i = self._index[name]
        s = self.specs[i]
        return mavlink.MAVLink_param_value_message(
            s.name.encode("ascii"), float(self.current(name)), s.param_type, len(self.specs), i
        )

    def handle(self, msg: Any) -> tuple[list[Any], list[str]]:
        """Answer a PARAM_* message: (PARAM_VALUE replies, names changed)."""
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            return [self.value_message(s.name) for s in self.specs], []
        if mtype == "PARAM_REQUEST_READ":
            name = _name(msg.param_id)
            if msg.param_index >= 0:
                if msg.param_index < len(self.specs):
                    return [self.value_message(self.specs[msg.param_index].name)], []
                return [], []
            if name in self._index:
                return [self.value_message(name)], []
            return [], []
        if mtype == "PARAM_SET":
            name = _name(msg.param_id)
            if name not in self._index:
                log.info("PARAM_SET of unknown parameter %r ignored", name)
                self.rejected += 1
                return [], []
            spec = self.spec(name)
            if msg.param_type != spec.param_type:
                log.info("PARAM_SET %s rejected: param_type %r, the parameter is %s", name, msg.param_type,
                         "INT32" if spec.param_type == INT32 else "REAL32")  # fmt: skip
                self.rejected += 1
                return [self.value_message(name)], []
            try:
                value = float(msg.param_value)
            except (TypeError, ValueError):
                value = math.nan
            changed = self.set(name, value)
            if not changed:
                self.rejected += 1
            return [self.value_message(name)], [name] if changed else []
        return [], []


def _name(param_id: Any) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return str(param_id).split("\x00", 1)[0].strip()
