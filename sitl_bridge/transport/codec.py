"""MAVLink field encodings: the one place that knows units, scalings and float32 rounding.

Simulator -> autopilot (PX4 simulator interface):

* ``HIL_STATE_QUATERNION``: ``time_usec`` = simulation time in us; attitude quaternion
  (w, x, y, z) and body rates as float32; lat/lon in degE7 (flat-earth offsets from
  :data:`HOME`); altitude AMSL in mm; NED velocity in cm/s; accelerations in mG.
* ``HIL_SENSOR``: SI float32 -- specific force m/s^2, rates rad/s, magnetic field gauss,
  pressure hPa (ISA), pressure altitude m.

Autopilot -> simulator: ``HIL_ACTUATOR_CONTROLS``, ``controls[0..3]`` = rotor speed command /
:data:`ROTOR_MAX_RAD_S`, clamped to 0..1; ``flags`` bit 0 (value 1) = lockstep; ``mode`` has
``MAV_MODE_FLAG_SAFETY_ARMED`` when armed.

What the controller sees is :func:`decode_state` of those two messages.
:func:`quantize_state` and :func:`quantize_motors` give exactly that (bit for bit) without
going through bytes, so the in-process loop can feed its controller the same numbers a
lockstep MAVLink run does.

Messages are built with pymavlink's ``common`` dialect (MAVLink 2).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink

from sitl_bridge.core.frames import euler_to_quat, quat_to_euler
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState
from sitl_bridge.transport import wire

#: Rotor speed that maps to a normalised actuator control of 1.0, rad/s (``QuadrotorParams``).
ROTOR_MAX_RAD_S = 800.0
#: Earth radius of the flat-earth approximation (WGS-84 equatorial), m.
EARTH_RADIUS_M = 6378137.0
#: Standard gravity used for the mG fields, m/s^2.
G_M_S2 = 9.80665
#: Earth magnetic field at home in NED, gauss (approximately Zurich, WMM).
MAG_NED_GAUSS = (0.2145, 0.0094, 0.4290)
#: HIL_ACTUATOR_CONTROLS flags bit: lockstep.
FLAG_LOCKSTEP = 1
#: HIL_SENSOR fields_updated: accel, gyro, mag, abs/diff pressure, pressure alt, temperature.
HIL_SENSOR_FIELDS_ALL = 0x1FFF
#: SET_ATTITUDE_TARGET type_mask bits.
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128
#: Largest |roll| or |pitch| setpoint accepted from SET_ATTITUDE_TARGET, rad.
MAX_TILT_SETPOINT_RAD = math.radians(60.0)
#: PWM range of SERVO_OUTPUT_RAW, us.
PWM_MIN_US = 1000
PWM_MAX_US = 2000

_F32 = struct.Struct("<f")


def f32(x: float) -> float:
    """Round a Python float to float32 and back, as MAVLink's float fields do."""
    return _F32.unpack(_F32.pack(x))[0]


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local NED frame.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Latitude and longitude, degrees.
    alt_m : float
        Altitude AMSL of the NED origin (ground), m.
    """

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    @cached_property
    def north_m_per_deg(self) -> float:
        """Metres north per degree of latitude (flat earth)."""
        return EARTH_RADIUS_M * math.pi / 180.0

    @cached_property
    def east_m_per_deg(self) -> float:
        """Metres east per degree of longitude at the home latitude (flat earth)."""
        return EARTH_RADIUS_M * math.pi / 180.0 * math.cos(math.radians(self.lat_deg))


#: Default home: PX4 SITL's Zurich default.
HOME = Home()


# ---------------------------------------------------------------- conversions, one each


def ned_to_lat_lon_e7(north_m: float, east_m: float, home: Home = HOME) -> tuple[int, int]:
    """Flat-earth NED offset -> (lat, lon) in degE7, rounded to the nearest integer."""
    lat_deg = home.lat_deg + north_m / home.north_m_per_deg
    lon_deg = home.lon_deg + east_m / home.east_m_per_deg
    return round(lat_deg * 1e7), round(lon_deg * 1e7)


def lat_lon_e7_to_ned(lat_e7: int, lon_e7: int, home: Home = HOME) -> tuple[float, float]:
    """Inverse of :func:`ned_to_lat_lon_e7`: degE7 -> (north_m, east_m)."""
    return (lat_e7 * 1e-7 - home.lat_deg) * home.north_m_per_deg, (lon_e7 * 1e-7 - home.lon_deg) * home.east_m_per_deg


def alt_to_mm(alt_m: float, home: Home = HOME) -> int:
    """Height above the ground plane -> altitude AMSL in mm."""
    return round((home.alt_m + alt_m) * 1000.0)


def mm_to_alt(alt_mm: int, home: Home = HOME) -> float:
    """Altitude AMSL in mm -> height above the ground plane, m."""
    return alt_mm * 1e-3 - home.alt_m


def _clamp_int(x: float, lo: int, hi: int) -> int:
    if x != x:  # NaN
        return 0
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return round(x)


def m_s_to_cm_s(v_m_s: float) -> int:
    """Velocity m/s -> int16 cm/s (saturated)."""
    return _clamp_int(v_m_s * 100.0, -32768, 32767)


def cm_s_to_m_s(v_cm_s: int) -> float:
    """int16 cm/s -> m/s."""
    return v_cm_s * 0.01


def m_s2_to_mg(a_m_s2: float) -> int:
    """Acceleration m/s^2 -> int16 milli-g (saturated)."""
    return _clamp_int(a_m_s2 / G_M_S2 * 1000.0, -32768, 32767)


def s_to_us(t_s: float) -> int:
    """Simulation time s -> integer microseconds."""
    return round(t_s * 1e6)


def us_to_s(t_us: int) -> float:
    """Integer microseconds -> s."""
    return t_us * 1e-6


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """ISA static pressure at an altitude AMSL (troposphere), hPa."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature at an altitude AMSL (troposphere), deg C."""
    return 15.0 - 0.0065 * alt_amsl_m


def rotor_to_control(w_rad_s: float) -> float:
    """Rotor speed command rad/s -> normalised control 0..1 (NaN -> 0)."""
    c = w_rad_s / ROTOR_MAX_RAD_S
    if c > 0.0:  # False for NaN
        return c if c < 1.0 else 1.0
    return 0.0


def control_to_rotor(control: float) -> float:
    """Normalised control -> rotor speed command rad/s (clamped 0..1, NaN -> 0)."""
    if control > 0.0:  # False for NaN
        return (control if control < 1.0 else 1.0) * ROTOR_MAX_RAD_S
    return 0.0


def rotor_to_pwm_us(w_rad_s: float) -> int:
    """Rotor speed command -> PWM 1000..2000 us (linear in normalised control)."""
    return round(PWM_MIN_US + (PWM_MAX_US - PWM_MIN_US) * rotor_to_control(w_rad_s))


def _rotate_ned_to_frd(q: tuple[float, float, float, float], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """Express the NED vector ``v`` in the body frame of attitude ``q`` (w, x, y, z)."""
    w, x, y, z = q
    vx, vy, vz = v
    # R^T v, R = body->NED rotation matrix of q.
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (
        r00 * vx + r10 * vy + r20 * vz,
        r01 * vx + r11 * vy + r21 * vz,
        r02 * vx + r12 * vy + r22 * vz,
    )


# ---------------------------------------------------------------- simulator -> autopilot


class StateFields(NamedTuple):
    """Field values of HIL_STATE_QUATERNION + HIL_SENSOR, already in their wire types."""

    time_usec: int
    q: tuple[float, float, float, float]
    rates: tuple[float, float, float]
    lat_e7: int
    lon_e7: int
    alt_mm: int
    vel_cm_s: tuple[int, int, int]
    acc_mg: tuple[int, int, int]
    ground_speed_cm_s: int
    acc_m_s2: tuple[float, float, float]
    mag_gauss: tuple[float, float, float]
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


_F32X16 = struct.Struct("<16f")


def state_fields(state: VehicleState, home: Home = HOME) -> StateFields:
    """Everything the simulator sends about ``state``, rounded to the wire types.

    All sixteen float32 fields go through one struct round trip (this runs every step).
    """
    s = state
    lat_e7, lon_e7 = ned_to_lat_lon_e7(s.north_m, s.east_m, home)
    alt_amsl_m = home.alt_m + s.alt_m
    mag = _rotate_ned_to_frd((s.qw, s.qx, s.qy, s.qz), MAG_NED_GAUSS)
    gs = math.hypot(s.vn_m_s, s.ve_m_s)
    qw, qx, qy, qz, p, q, r, ax, ay, az, mx, my, mz, pres, palt, temp = _F32X16.unpack(
        _F32X16.pack(
            s.qw, s.qx, s.qy, s.qz, s.p_rad_s, s.q_rad_s, s.r_rad_s, s.ax_m_s2, s.ay_m_s2, s.az_m_s2,
            mag[0], mag[1], mag[2], isa_pressure_hpa(alt_amsl_m), alt_amsl_m, isa_temperature_c(alt_amsl_m),
        )
    )  # fmt: skip
    return StateFields(
        time_usec=s_to_us(s.t_s),
        q=(qw, qx, qy, qz),
        rates=(p, q, r),
        lat_e7=lat_e7,
        lon_e7=lon_e7,
        alt_mm=alt_to_mm(s.alt_m, home),
        vel_cm_s=(m_s_to_cm_s(s.vn_m_s), m_s_to_cm_s(s.ve_m_s), m_s_to_cm_s(s.vd_m_s)),
        acc_mg=(m_s2_to_mg(s.ax_m_s2), m_s2_to_mg(s.ay_m_s2), m_s2_to_mg(s.az_m_s2)),
        ground_speed_cm_s=_clamp_int(gs * 100.0, 0, 65535),
        acc_m_s2=(ax, ay, az),
        mag_gauss=(mx, my, mz),
        abs_pressure_hpa=pres,
        pressure_alt_m=palt,
        temperature_c=temp,
    )


def fields_to_state(f: StateFields, home: Home = HOME) -> VehicleState:
    """What the autopilot reconstructs from the two messages' fields.

    Rotor speeds are not in either message and come back as NaN.
    """
    north_m, east_m = lat_lon_e7_to_ned(f.lat_e7, f.lon_e7, home)
    alt_m = mm_to_alt(f.alt_mm, home)
    roll, pitch, yaw = quat_to_euler(*f.q)
    nan = math.nan
    return VehicleState(
        us_to_s(f.time_usec),
        north_m,
        east_m,
        -alt_m,
        cm_s_to_m_s(f.vel_cm_s[0]),
        cm_s_to_m_s(f.vel_cm_s[1]),
        cm_s_to_m_s(f.vel_cm_s[2]),
        f.q[0],
        f.q[1],
        f.q[2],
        f.q[3],
        roll,
        pitch,
        yaw,
        f.rates[0],
        f.rates[1],
        f.rates[2],
        f.acc_m_s2[0],
        f.acc_m_s2[1],
        f.acc_m_s2[2],
        nan,
        nan,
        nan,
        nan,
        alt_m,
    )


def encode_state(state: VehicleState, home: Home = HOME) -> tuple[Any, Any]:
    """VehicleState -> (HIL_STATE_QUATERNION, HIL_SENSOR) messages."""
    f = state_fields(state, home)
    return fields_to_messages(f)


def pack_state(state: VehicleState, seq: int, src_system: int, src_component: int, home: Home = HOME) -> bytes:
    """VehicleState -> the bytes of HIL_STATE_QUATERNION + HIL_SENSOR (two frames, seq, seq+1).

    Byte for byte what pymavlink packs from :func:`encode_state` (tested), without building
    message objects (the lockstep hot path).
    """
    f = state_fields(state, home)
    hsq = (
        f.time_usec, *f.q, f.rates[0], f.rates[1], f.rates[2], f.lat_e7, f.lon_e7, f.alt_mm,
        f.vel_cm_s[0], f.vel_cm_s[1], f.vel_cm_s[2], f.ground_speed_cm_s, f.ground_speed_cm_s,
        f.acc_mg[0], f.acc_mg[1], f.acc_mg[2],
    )  # fmt: skip
    sensor = (
        f.time_usec, f.acc_m_s2[0], f.acc_m_s2[1], f.acc_m_s2[2], f.rates[0], f.rates[1], f.rates[2],
        f.mag_gauss[0], f.mag_gauss[1], f.mag_gauss[2], f.abs_pressure_hpa, 0.0, f.pressure_alt_m,
        f.temperature_c, HIL_SENSOR_FIELDS_ALL, 0,
    )  # fmt: skip
    return wire.frame(wire.HIL_STATE_QUATERNION, hsq, seq, src_system, src_component) + wire.frame(
        wire.HIL_SENSOR, sensor, seq + 1, src_system, src_component
    )


def fields_to_messages(f: StateFields) -> tuple[Any, Any]:
    """Build the two pymavlink messages from wire-typed fields."""
    hsq = mavlink.MAVLink_hil_state_quaternion_message(
        f.time_usec,
        list(f.q),
        f.rates[0],
        f.rates[1],
        f.rates[2],
        f.lat_e7,
        f.lon_e7,
        f.alt_mm,
        f.vel_cm_s[0],
        f.vel_cm_s[1],
        f.vel_cm_s[2],
        f.ground_speed_cm_s,
        f.ground_speed_cm_s,
        f.acc_mg[0],
        f.acc_mg[1],
        f.acc_mg[2],
    )
    sensor = mavlink.MAVLink_hil_sensor_message(
        f.time_usec,
        f.acc_m_s2[0],
        f.acc_m_s2[1],
        f.acc_m_s2[2],
        f.rates[0],
        f.rates[1],
        f.rates[2],
        f.mag_gauss[0],
        f.mag_gauss[1],
        f.mag_gauss[2],
        f.abs_pressure_hpa,
        0.0,
        f.pressure_alt_m,
        f.temperature_c,
        HIL_SENSOR_FIELDS_ALL,
        0,
    )
    return hsq, sensor


def decode_state(hil_state_quaternion: Any, hil_sensor: Any, home: Home = HOME) -> VehicleState:
    """(HIL_STATE_QUATERNION, HIL_SENSOR) -> the VehicleState the controller sees.

    Attitude, rates, position and velocity come from HIL_STATE_QUATERNION, the specific force
    from HIL_SENSOR (float32, finer than the mG fields).
    """
    m, s = hil_state_quaternion, hil_sensor
    f = StateFields(
        time_usec=m.time_usec,
        q=tuple(float(v) for v in m.attitude_quaternion),  # type: ignore[arg-type]
        rates=(m.rollspeed, m.pitchspeed, m.yawspeed),
        lat_e7=m.lat,
        lon_e7=m.lon,
        alt_mm=m.alt,
        vel_cm_s=(m.vx, m.vy, m.vz),
        acc_mg=(m.xacc, m.yacc, m.zacc),
        ground_speed_cm_s=m.true_airspeed,
        acc_m_s2=(s.xacc, s.yacc, s.zacc),
        mag_gauss=(s.xmag, s.ymag, s.zmag),
        abs_pressure_hpa=s.abs_pressure,
        pressure_alt_m=s.pressure_alt,
        temperature_c=s.temperature,
    )
    return fields_to_state(f, home)


_F32X10 = struct.Struct("<10f")


def quantize_state(state: VehicleState, home: Home = HOME) -> VehicleState:
    """Exactly what encode -> bytes -> decode gives, without the bytes (for the in-process loop).

    Computes only the fields :func:`fields_to_state` reads, with one float32 round trip for all
    ten float fields: this runs every control step (about 3 us instead of 20). Bit-for-bit
    equality with the message path is tested.
    """
    s = state
    lat_e7, lon_e7 = ned_to_lat_lon_e7(s.north_m, s.east_m, home)
    qw, qx, qy, qz, p, q, r, ax, ay, az = _F32X10.unpack(
        _F32X10.pack(s.qw, s.qx, s.qy, s.qz, s.p_rad_s, s.q_rad_s, s.r_rad_s, s.ax_m_s2, s.ay_m_s2, s.az_m_s2)
    )
    north_m, east_m = lat_lon_e7_to_ned(lat_e7, lon_e7, home)
    alt_m = mm_to_alt(alt_to_mm(s.alt_m, home), home)
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    nan = math.nan
    return VehicleState(
        us_to_s(s_to_us(s.t_s)), north_m, east_m, -alt_m,
        cm_s_to_m_s(m_s_to_cm_s(s.vn_m_s)), cm_s_to_m_s(m_s_to_cm_s(s.ve_m_s)), cm_s_to_m_s(m_s_to_cm_s(s.vd_m_s)),
        qw, qx, qy, qz, roll, pitch, yaw, p, q, r, ax, ay, az, nan, nan, nan, nan, alt_m,
    )  # fmt: skip


def state_is_valid(hil_state_quaternion: Any) -> bool:
    """Whether a received HIL_STATE_QUATERNION has a usable (finite, non-zero) quaternion."""
    q = hil_state_quaternion.attitude_quaternion
    n = sum(v * v for v in q)
    return (
        math.isfinite(n)
        and n > 0.5
        and all(
            math.isfinite(v)
            for v in (hil_state_quaternion.rollspeed, hil_state_quaternion.pitchspeed, hil_state_quaternion.yawspeed)
        )
    )


# ---------------------------------------------------------------- autopilot -> simulator


def _actuator_fields(motor_rad_s: tuple[float, ...], armed: bool, lockstep: bool) -> tuple[list[float], int, int]:
    """(controls[16], mode, flags) of HIL_ACTUATOR_CONTROLS for rotor commands in rad/s."""
    controls = [0.0] * 16
    for i, w in enumerate(motor_rad_s[:4]):
        controls[i] = rotor_to_control(w)
    mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_HIL_ENABLED
    if armed:
        mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return controls, mode, FLAG_LOCKSTEP if lockstep else 0


def encode_actuators(time_usec: int, motor_rad_s: tuple[float, ...], armed: bool, lockstep: bool = True) -> Any:
    """Rotor commands -> HIL_ACTUATOR_CONTROLS answering the state of ``time_usec``."""
    controls, mode, flags = _actuator_fields(motor_rad_s, armed, lockstep)
    return mavlink.MAVLink_hil_actuator_controls_message(time_usec, controls, mode, flags)


def pack_actuators(
    time_usec: int,
    motor_rad_s: tuple[float, ...],
    armed: bool,
    seq: int,
    src_system: int,
    src_component: int,
    lockstep: bool = True,
) -> bytes:
    """The bytes of :func:`encode_actuators`'s message, packed directly (tested equal)."""
    controls, mode, flags = _actuator_fields(motor_rad_s, armed, lockstep)
    return wire.frame(wire.HIL_ACTUATOR_CONTROLS, (time_usec, flags, *controls, mode), seq, src_system, src_component)


class ActuatorCommand(NamedTuple):
    """Decoded HIL_ACTUATOR_CONTROLS."""

    time_usec: int
    motor_rad_s: tuple[float, float, float, float]
    armed: bool
    lockstep: bool


def decode_actuators(msg: Any) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS -> rotor speed commands rad/s (disarmed -> zeros)."""
    armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
    c = msg.controls
    if armed:
        motors = (control_to_rotor(c[0]), control_to_rotor(c[1]), control_to_rotor(c[2]), control_to_rotor(c[3]))
    else:
        motors = (0.0, 0.0, 0.0, 0.0)
    return ActuatorCommand(msg.time_usec, motors, armed, bool(msg.flags & FLAG_LOCKSTEP))


def quantize_motors(motor_rad_s: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Exactly the rotor commands the simulator decodes from an armed HIL_ACTUATOR_CONTROLS."""
    c1, c2, c3, c4 = _F32X4.unpack(_F32X4.pack(*[rotor_to_control(w) for w in motor_rad_s[:4]]))
    return (control_to_rotor(c1), control_to_rotor(c2), control_to_rotor(c3), control_to_rotor(c4))


_F32X4 = struct.Struct("<4f")


# ---------------------------------------------------------------- setpoints


def encode_attitude_target_set(sp: AttitudeSetpoint, time_boot_ms: int, target_system: int = 1, target_component: int = 1) -> Any:
    """AttitudeSetpoint -> SET_ATTITUDE_TARGET (thrust None -> type_mask bit 64)."""
    q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
    mask = ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE | ATT_IGNORE_YAW_RATE
    thrust = 0.0
    if sp.thrust is None:
        mask |= ATT_IGNORE_THRUST
    else:
        thrust = sp.thrust
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, target_system, target_component, mask, list(q), 0.0, 0.0, 0.0, thrust
    )


def decode_attitude_target_set(msg: Any, previous: AttitudeSetpoint | None = None) -> AttitudeSetpoint | None:
    """SET_ATTITUDE_TARGET -> AttitudeSetpoint, or None when the message is unusable.

    Body rates are ignored (attitude-only controller). With bit 128 (ignore attitude) the
    previous attitude is kept. Non-finite values, a non-unit quaternion (norm off by more than
    10 %), tilt beyond :data:`MAX_TILT_SETPOINT_RAD` or thrust outside 0..1 make it unusable.
    """
    mask = msg.type_mask
    prev = previous or AttitudeSetpoint()
    if mask & ATT_IGNORE_ATTITUDE:
        roll, pitch, yaw = prev.roll_rad, prev.pitch_rad, prev.yaw_rad
    else:
        q = [float(v) for v in msg.q]
        if not all(math.isfinite(v) for v in q):
            return None
        n = math.sqrt(sum(v * v for v in q))
        if abs(n - 1.0) > 0.1:
            return None
        roll, pitch, yaw = quat_to_euler(*q)
        if abs(roll) > MAX_TILT_SETPOINT_RAD or abs(pitch) > MAX_TILT_SETPOINT_RAD:
            return None
    if mask & ATT_IGNORE_THRUST:
        thrust = None
    else:
        thrust = float(msg.thrust)
        if not math.isfinite(thrust) or thrust < 0.0 or thrust > 1.0:
            return None
    return AttitudeSetpoint(roll, pitch, yaw, thrust)


def encode_attitude_target(sp: AttitudeSetpoint, time_boot_ms: int) -> Any:
    """Setpoint in use -> ATTITUDE_TARGET."""
    q = euler_to_quat(sp.roll_rad, sp.pitch_rad, sp.yaw_rad)
    mask = ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE | ATT_IGNORE_YAW_RATE
    if sp.thrust is None:
        mask |= ATT_IGNORE_THRUST
    return mavlink.MAVLink_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF, mask, list(q), 0.0, 0.0, 0.0, 0.0 if sp.thrust is None else sp.thrust
    )


# ---------------------------------------------------------------- telemetry to the GCS


def encode_attitude(state: VehicleState, time_boot_ms: int) -> Any:
    """ATTITUDE (Euler angles rad, rates rad/s)."""
    return mavlink.MAVLink_attitude_message(
        time_boot_ms & 0xFFFFFFFF, state.roll_rad, state.pitch_rad, state.yaw_rad, state.p_rad_s, state.q_rad_s, state.r_rad_s
    )


def encode_attitude_quaternion(state: VehicleState, time_boot_ms: int) -> Any:
    """ATTITUDE_QUATERNION (w, x, y, z; rates rad/s)."""
    return mavlink.MAVLink_attitude_quaternion_message(
        time_boot_ms & 0xFFFFFFFF, state.qw, state.qx, state.qy, state.qz, state.p_rad_s, state.q_rad_s, state.r_rad_s, [0.0] * 4
    )


def encode_global_position(state: VehicleState, time_boot_ms: int, home: Home = HOME) -> Any:
    """GLOBAL_POSITION_INT (degE7, mm AMSL and relative, cm/s, heading cdeg)."""
    lat_e7, lon_e7 = ned_to_lat_lon_e7(state.north_m, state.east_m, home)
    hdg = round(math.degrees(state.yaw_rad) * 100.0) % 36000
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms & 0xFFFFFFFF,
        lat_e7,
        lon_e7,
        alt_to_mm(state.alt_m, home),
        _clamp_int(state.alt_m * 1000.0, -(2**31), 2**31 - 1),
        m_s_to_cm_s(state.vn_m_s),
        m_s_to_cm_s(state.ve_m_s),
        m_s_to_cm_s(state.vd_m_s),
        hdg,
    )


def encode_local_position(state: VehicleState, time_boot_ms: int) -> Any:
    """LOCAL_POSITION_NED (m, m/s)."""
    return mavlink.MAVLink_local_position_ned_message(
        time_boot_ms & 0xFFFFFFFF, state.north_m, state.east_m, state.down_m, state.vn_m_s, state.ve_m_s, state.vd_m_s
    )


def encode_servo_output(motor_rad_s: tuple[float, ...], time_usec: int) -> Any:
    """SERVO_OUTPUT_RAW: rotor commands as PWM 1000..2000 us on servos 1..4."""
    pwm = [rotor_to_pwm_us(w) for w in motor_rad_s[:4]] + [0] * 12
    return mavlink.MAVLink_servo_output_raw_message(time_usec & 0xFFFFFFFF, 0, *pwm)
