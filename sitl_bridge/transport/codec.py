"""MAVLink field encodings: the one place that knows units, scalings and float32 rounding.

Simulator -> autopilot (PX4 simulator interface):

* ``HIL_STATE_QUATERNION``: ``time_usec`` = simulation time in us; attitude quaternion
  (w, x, y, z) and body rates as float32; lat/lon in degE7 (flat-earth offsets from the
  home of :mod:`sitl_bridge.sim.sensors`); altitude AMSL in mm; NED velocity in cm/s;
  accelerations in mG.
* ``HIL_SENSOR``: SI float32 -- specific force m/s^2, rates rad/s, magnetic field gauss,
  pressure hPa (ISA), pressure altitude m. Of the ideal vehicle the specific force and rates
  are the true ones; with the scenario's IMU (``[realism.imu]``) they are the IMU's sample
  (gyro ``xgyro..zgyro``, accelerometer ``xacc..zacc``, noise and bias included), and
  ``fields_updated`` says whether it is a new sample (:data:`HIL_SENSOR_FIELDS_ALL`) or the
  last one again (:data:`HIL_SENSOR_FIELDS_IMU_HELD`, an IMU slower than the control rate).

Autopilot -> simulator: ``HIL_ACTUATOR_CONTROLS``, ``controls[0..3]`` = rotor speed command /
the rotor speed limit of the nominal parameters, clamped to 0..1; ``flags`` bit 0 (value 1)
= lockstep; ``mode`` has ``MAV_MODE_FLAG_SAFETY_ARMED`` when armed.

What the controller sees is :func:`decode_state` of those two messages.
:func:`quantize_state` and :func:`quantize_motors` give exactly that (bit for bit) without
going through bytes, so the in-process loop can feed its controller the same numbers a
lockstep MAVLink run does.

This module works on field values only (``struct`` and the standard library): importing it
does not import pymavlink, so the in-process loop and the gymnasium environment stay free
of it. Building and framing MAVLink messages from these fields is
:mod:`sitl_bridge.transport.wire`'s job; decoding reads message attributes, so it works on
pymavlink's messages and on :class:`~sitl_bridge.transport.hil_frames.WireMessage` alike.
"""

from __future__ import annotations

import math
import struct
from operator import attrgetter
from typing import Any, NamedTuple

from sitl_bridge.core.compiled import load_kernels
from sitl_bridge.core.frames import quat_to_euler
from sitl_bridge.core.params import G_M_S2, NOMINAL
from sitl_bridge.core.types import AttitudeSetpoint, VehicleState, check_state_layout
from sitl_bridge.sim.sensors import (
    HOME,
    Home,
    isa_pressure_hpa,
    isa_temperature_c,
    lat_lon_deg_to_ned,
    magnetometer_gauss,
    ned_to_lat_lon_deg,
)

_kernels = load_kernels("sitl_bridge.transport._kernels")

#: Rotor speed that maps to a normalised actuator control of 1.0, rad/s (the rotor limit).
ROTOR_MAX_RAD_S = NOMINAL.rotor_max_rad_s
#: HIL_ACTUATOR_CONTROLS flags bit: lockstep.
FLAG_LOCKSTEP = 1
#: MAV_MODE_FLAG bits used in HEARTBEAT.base_mode and HIL_ACTUATOR_CONTROLS.mode (MAVLink
#: common.xml; equality with pymavlink's enum is tested).
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_HIL_ENABLED = 32
MODE_FLAG_STABILIZE_ENABLED = 16
MODE_FLAG_SAFETY_ARMED = 128
#: HIL_SENSOR fields_updated: accel, gyro, mag, abs/diff pressure, pressure alt, temperature.
HIL_SENSOR_FIELDS_ALL = 0x1FFF
#: HIL_SENSOR fields_updated bits of the IMU: x, y, z acceleration and x, y, z gyro.
HIL_SENSOR_UPDATED_IMU = 0x3F
#: fields_updated of a HIL_SENSOR whose gyro and accelerometer fields hold the last IMU sample
#: again (the scenario's IMU samples slower than the control rate: nothing new to fuse).
HIL_SENSOR_FIELDS_IMU_HELD = HIL_SENSOR_FIELDS_ALL & ~HIL_SENSOR_UPDATED_IMU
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


# ---------------------------------------------------------------- conversions, one each


def ned_to_lat_lon_e7(north_m: float, east_m: float, home: Home = HOME) -> tuple[int, int]:
    """Flat-earth NED offset -> (lat, lon) in degE7, rounded to the nearest integer."""
    lat_deg, lon_deg = ned_to_lat_lon_deg(north_m, east_m, home)
    return round(lat_deg * 1e7), round(lon_deg * 1e7)


def lat_lon_e7_to_ned(lat_e7: int, lon_e7: int, home: Home = HOME) -> tuple[float, float]:
    """Inverse of :func:`ned_to_lat_lon_e7`: degE7 -> (north_m, east_m)."""
    return lat_lon_deg_to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7, home)


def alt_to_mm(alt_m: float, home: Home = HOME) -> int:
    """Height above the ground plane -> altitude AMSL in mm."""
    return round((home.alt_m + alt_m) * 1000.0)


def mm_to_alt(alt_mm: int, home: Home = HOME) -> float:
    """Altitude AMSL in mm -> height above the ground plane, m."""
    return alt_mm * 1e-3 - home.alt_m


def clamp_int(x: float, lo: int, hi: int) -> int:
    if x != x:  # NaN
        return 0
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return round(x)


def m_s_to_cm_s(v_m_s: float) -> int:
    """Velocity m/s -> int16 cm/s (saturated)."""
    return clamp_int(v_m_s * 100.0, -32768, 32767)


def cm_s_to_m_s(v_cm_s: int) -> float:
    """int16 cm/s -> m/s."""
    return v_cm_s * 0.01


def m_s2_to_mg(a_m_s2: float) -> int:
    """Acceleration m/s^2 -> int16 milli-g (saturated)."""
    return clamp_int(a_m_s2 / G_M_S2 * 1000.0, -32768, 32767)


def s_to_us(t_s: float) -> int:
    """Simulation time s -> integer microseconds."""
    return round(t_s * 1e6)


def us_to_s(t_us: int) -> float:
    """Integer microseconds -> s."""
    return t_us * 1e-6


def heading_cdeg(yaw_rad: float) -> int:
    """Yaw rad -> heading 0..35999 centidegrees (GLOBAL_POSITION_INT.hdg)."""
    return round(math.degrees(yaw_rad) * 100.0) % 36000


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
_isfinite, _nan = math.isfinite, math.nan


def state_fields(state: VehicleState, home: Home = HOME) -> StateFields:
    """Everything the simulator sends about ``state``, rounded to the wire types.

    All sixteen float32 fields go through one struct round trip (this runs every step).
    """
    s = state
    lat_e7, lon_e7 = ned_to_lat_lon_e7(s.north_m, s.east_m, home)
    alt_amsl_m = home.alt_m + s.alt_m
    mag = magnetometer_gauss((s.qw, s.qx, s.qy, s.qz))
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
        ground_speed_cm_s=clamp_int(gs * 100.0, 0, 65535),
        acc_m_s2=(ax, ay, az),
        mag_gauss=(mx, my, mz),
        abs_pressure_hpa=pres,
        pressure_alt_m=palt,
        temperature_c=temp,
    )


def state_from_values(
    time_usec: int,
    qw: float,
    qx: float,
    qy: float,
    qz: float,
    p: float,
    q: float,
    r: float,
    lat_e7: int,
    lon_e7: int,
    alt_mm: int,
    vx_cm_s: int,
    vy_cm_s: int,
    vz_cm_s: int,
    ax_m_s2: float,
    ay_m_s2: float,
    az_m_s2: float,
    home: Home = HOME,
) -> VehicleState:
    """What the autopilot reconstructs from the wire values of HIL_STATE_QUATERNION + HIL_SENSOR.

    The one decoding of the simulator's state: :func:`decode_state` (pymavlink's messages),
    :func:`fields_to_state` and the lockstep's
    :func:`~sitl_bridge.transport.hil_frames.decode_state_datagram` all call it. The quaternion
    (float32 values as floats) and rates rad/s, lat/lon degE7, altitude mm AMSL, NED velocity
    cm/s are HIL_STATE_QUATERNION's; the specific force m/s^2 HIL_SENSOR's (float32, finer
    than the mG fields). Rotor speeds are in neither message and come back as NaN. The
    quaternion must have a finite, non-zero norm (:func:`quaternion_rates_valid`).
    """
    north_m, east_m = lat_lon_e7_to_ned(lat_e7, lon_e7, home)
    alt_m = mm_to_alt(alt_mm, home)
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    nan = _nan
    return _new_state(VehicleState, (  # in the order of _DECODED_LAYOUT
        us_to_s(time_usec), north_m, east_m, -alt_m,
        cm_s_to_m_s(vx_cm_s), cm_s_to_m_s(vy_cm_s), cm_s_to_m_s(vz_cm_s),
        qw, qx, qy, qz, roll, pitch, yaw,
        p, q, r, ax_m_s2, ay_m_s2, az_m_s2,
        nan, nan, nan, nan, alt_m,
    ))  # fmt: skip


#: The order in which :func:`state_from_values` writes a VehicleState (checked against core.types at import).
_DECODED_LAYOUT = (
    "t_s", "north_m", "east_m", "down_m",
    "vn_m_s", "ve_m_s", "vd_m_s",
    "qw", "qx", "qy", "qz", "roll_rad", "pitch_rad", "yaw_rad",
    "p_rad_s", "q_rad_s", "r_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2",
    "motor1_rad_s", "motor2_rad_s", "motor3_rad_s", "motor4_rad_s", "alt_m",
)  # fmt: skip
check_state_layout(_DECODED_LAYOUT, __name__)
_new_state = tuple.__new__


def fields_to_state(f: StateFields, home: Home = HOME) -> VehicleState:
    """:func:`state_from_values` of wire-typed fields (rotor speeds NaN)."""
    (vx, vy, vz), (ax, ay, az) = f.vel_cm_s, f.acc_m_s2
    return state_from_values(f.time_usec, *f.q, *f.rates, f.lat_e7, f.lon_e7, f.alt_mm, vx, vy, vz, ax, ay, az, home)


def decode_state(hil_state_quaternion: Any, hil_sensor: Any, home: Home = HOME) -> VehicleState:
    """(HIL_STATE_QUATERNION, HIL_SENSOR) -> the VehicleState the controller sees (:func:`state_from_values`).

    Works on pymavlink's messages and on :class:`~sitl_bridge.transport.hil_frames.WireMessage`.
    """
    m, s = hil_state_quaternion, hil_sensor
    qw, qx, qy, qz = (float(v) for v in m.attitude_quaternion)
    return state_from_values(
        m.time_usec, qw, qx, qy, qz, m.rollspeed, m.pitchspeed, m.yawspeed, m.lat, m.lon, m.alt, m.vx, m.vy, m.vz,
        s.xacc, s.yacc, s.zacc, home,
    )  # fmt: skip


# The integer round trips in doubles, compiled (transport/_kernels.pyx): wire_round(x) is round(x)
# as a float, wire_cm_s(v) a velocity through int16 cm/s and back.
_wire_round, _wire_cm_s = _kernels.wire_round, _kernels.wire_cm_s
#: ``wire_vd_alt(vd_m_s, alt_m, home_alt_m) -> (vd, alt)``: the down velocity and the height as a
#: controller reads them after the wire (int16 cm/s, int32 mm AMSL and back); :func:`controller_view`'s last two.
wire_vd_alt = _kernels.wire_vd_alt


def quantize_state(state: VehicleState, home: Home = HOME) -> VehicleState:
    """Exactly what encode -> bytes -> decode gives, without the bytes (for the in-process loop).

    The fields :func:`fields_to_state` reads, with the float32 round trip and the integer
    conversions of :func:`ned_to_lat_lon_e7`, :func:`alt_to_mm`, :func:`m_s_to_cm_s`,
    :func:`s_to_us` and their inverses; what a controller reads is :func:`controller_view`.
    Bit-for-bit equality with the message path is tested.
    """
    roll, pitch, yaw, p, q, r, vd, alt = controller_view(state, home)
    qw, qx, qy, qz, ax, ay, az = _F32X7.unpack(
        _F32X7.pack(state.qw, state.qx, state.qy, state.qz, state.ax_m_s2, state.ay_m_s2, state.az_m_s2)
    )
    lat0, lon0 = home.lat_deg, home.lon_deg
    n_per_deg, e_per_deg = home.north_m_per_deg, home.east_m_per_deg
    t = _wire_round(state.t_s * 1e6) * 1e-6
    north = (_wire_round((lat0 + state.north_m / n_per_deg) * 1e7) * 1e-7 - lat0) * n_per_deg
    east = (_wire_round((lon0 + state.east_m / e_per_deg) * 1e7) * 1e-7 - lon0) * e_per_deg
    nan = math.nan
    return VehicleState(
        t_s=t, north_m=north, east_m=east, down_m=-alt, vn_m_s=_wire_cm_s(state.vn_m_s), ve_m_s=_wire_cm_s(state.ve_m_s),
        vd_m_s=vd, qw=qw, qx=qx, qy=qy, qz=qz, roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw, p_rad_s=p, q_rad_s=q,
        r_rad_s=r, ax_m_s2=ax, ay_m_s2=ay, az_m_s2=az, motor1_rad_s=nan, motor2_rad_s=nan, motor3_rad_s=nan,
        motor4_rad_s=nan, alt_m=alt,
    )  # fmt: skip


def controller_view(state: VehicleState, home: Home = HOME) -> tuple[float, float, float, float, float, float, float, float]:
    """What a controller reads of ``state`` after the MAVLink round trip, in one call.

    ``(roll, pitch, yaw rad, p, q, r rad/s, vd m/s, alt m)`` of :func:`quantize_state`: the
    quaternion and body rates through float32, the down velocity through int16 cm/s and the
    height through int32 mm AMSL. This runs every control step of the in-process loop.
    """
    qw, qx, qy, qz, p, q, r, vd, alt = _VIEW_FIELDS(state)
    qw, qx, qy, qz, p, q, r = _F32X7.unpack(_F32X7.pack(qw, qx, qy, qz, p, q, r))
    roll, pitch, yaw = quat_to_euler(qw, qx, qy, qz)
    vd, alt = wire_vd_alt(vd, alt, home.alt_m)
    return roll, pitch, yaw, p, q, r, vd, alt


_F32X7 = struct.Struct("<7f")
#: The fields of a VehicleState that :func:`controller_view` reads, by name.
_VIEW_FIELDS = attrgetter("qw", "qx", "qy", "qz", "p_rad_s", "q_rad_s", "r_rad_s", "vd_m_s", "alt_m")


def quaternion_rates_valid(qw: float, qx: float, qy: float, qz: float, p: float, q: float, r: float) -> bool:
    """Whether a received attitude is usable: a finite quaternion of norm^2 above 0.5 and finite body rates.

    The one check of a received state (:func:`state_is_valid` and
    :func:`~sitl_bridge.transport.hil_frames.decode_state_datagram` call it); a state that fails
    it is counted and dropped.
    """
    n = qw * qw + qx * qx + qy * qy + qz * qz
    return _isfinite(n) and n > 0.5 and _isfinite(p) and _isfinite(q) and _isfinite(r)


def state_is_valid(hil_state_quaternion: Any) -> bool:
    """Whether a received HIL_STATE_QUATERNION has a usable (finite, non-zero) quaternion and finite rates."""
    m = hil_state_quaternion
    qw, qx, qy, qz = m.attitude_quaternion
    return quaternion_rates_valid(qw, qx, qy, qz, m.rollspeed, m.pitchspeed, m.yawspeed)


# ---------------------------------------------------------------- autopilot -> simulator


def actuator_fields(motor_rad_s: tuple[float, ...], armed: bool, lockstep: bool) -> tuple[list[float], int, int]:
    """(controls[16], mode, flags) of HIL_ACTUATOR_CONTROLS for rotor commands in rad/s."""
    controls = [0.0] * 16
    for i, w in enumerate(motor_rad_s[:4]):
        controls[i] = rotor_to_control(w)
    mode = MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_HIL_ENABLED
    if armed:
        mode |= MODE_FLAG_SAFETY_ARMED
    return controls, mode, FLAG_LOCKSTEP if lockstep else 0


class ActuatorCommand(NamedTuple):
    """Decoded HIL_ACTUATOR_CONTROLS."""

    time_usec: int
    motor_rad_s: tuple[float, float, float, float]
    armed: bool
    lockstep: bool


def actuator_rotors(mode: int, c1: float, c2: float, c3: float, c4: float) -> tuple[float, float, float, float]:
    """Rotor speed commands rad/s of HIL_ACTUATOR_CONTROLS ``mode`` and ``controls[0..3]`` (disarmed: zeros).

    The one decoding of the autopilot's answer: :func:`decode_actuators` (messages) and
    :func:`~sitl_bridge.transport.hil_frames.decode_actuators_datagram` (the simulator's lean
    path) call it; each control through :func:`control_to_rotor`.
    """
    if not mode & MODE_FLAG_SAFETY_ARMED:
        return (0.0, 0.0, 0.0, 0.0)
    return (control_to_rotor(c1), control_to_rotor(c2), control_to_rotor(c3), control_to_rotor(c4))


def decode_actuators(msg: Any) -> ActuatorCommand:
    """HIL_ACTUATOR_CONTROLS -> rotor speed commands rad/s (disarmed -> zeros), :func:`actuator_rotors`."""
    mode = msg.mode
    c = msg.controls
    motors = actuator_rotors(mode, c[0], c[1], c[2], c[3])
    return ActuatorCommand(msg.time_usec, motors, bool(mode & MODE_FLAG_SAFETY_ARMED), bool(msg.flags & FLAG_LOCKSTEP))


def quantize_motors(motor_rad_s: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Exactly the rotor commands the simulator decodes from an armed HIL_ACTUATOR_CONTROLS.

    :func:`rotor_to_control`, the float32 round trip (one struct for the four) and
    :func:`control_to_rotor` per rotor; equality with the message path is tested.
    """
    w1, w2, w3, w4 = motor_rad_s[:4]
    to_control, to_rotor = rotor_to_control, control_to_rotor
    c1, c2, c3, c4 = _F32X4.unpack(_F32X4.pack(to_control(w1), to_control(w2), to_control(w3), to_control(w4)))
    return (to_rotor(c1), to_rotor(c2), to_rotor(c3), to_rotor(c4))


_F32X4 = struct.Struct("<4f")


# ---------------------------------------------------------------- setpoints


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
