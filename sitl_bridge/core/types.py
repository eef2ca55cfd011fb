"""Plain value types shared by every layer: vehicle state, attitude setpoint, control output.

All fields are SI and radians. World frame NED, body frame FRD. Quaternions are scalar-first
(w, x, y, z) and give the attitude of the FRD body relative to NED, as in MAVLink's
ATTITUDE_QUATERNION and SET_ATTITUDE_TARGET. Standard library only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

AXES = ("roll", "pitch", "yaw")


class VehicleState(NamedTuple):
    """Rigid-body state of the quadrotor as the simulator hands it out.

    Attributes
    ----------
    t_s : float
        Simulation time, s.
    north_m, east_m, down_m : float
        Position in the local NED frame whose origin is the ground point below the start, m.
    vn_m_s, ve_m_s, vd_m_s : float
        Velocity in NED, m/s.
    qw, qx, qy, qz : float
        Attitude quaternion, body FRD relative to NED, scalar first.
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles, rad; yaw in (-pi, pi].
    p_rad_s, q_rad_s, r_rad_s : float
        Body rates about FRD x, y, z, rad/s.
    ax_m_s2, ay_m_s2, az_m_s2 : float
        Specific force in FRD (what an accelerometer reads), m/s^2; about (0, 0, -g) in hover.
    motor1_rad_s, motor2_rad_s, motor3_rad_s, motor4_rad_s : float
        Actual rotor speeds (after the rotor lag), rad/s.
    alt_m : float
        Height above the ground plane, m (``-down_m``).
    """

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    qw: float
    qx: float
    qy: float
    qz: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    ax_m_s2: float
    ay_m_s2: float
    az_m_s2: float
    motor1_rad_s: float
    motor2_rad_s: float
    motor3_rad_s: float
    motor4_rad_s: float
    alt_m: float


#: VehicleState's field names in their tuple order. A hot path that builds a VehicleState
#: with ``tuple.__new__`` (25 keyword arguments cost about 15,700 CPU instructions a state
#: more, 1.5-2 us, measured with callgrind) writes the names of the order it relies on next
#: to it and checks them with
#: :func:`check_state_layout` at import: a field added, removed or moved here then fails
#: there at once instead of shifting every value after it.
STATE_LAYOUT: tuple[str, ...] = VehicleState._fields


def check_state_layout(names: tuple[str, ...], where: str) -> None:
    """Raise ImportError naming ``where`` unless ``names`` is exactly :data:`STATE_LAYOUT`."""
    if tuple(names) != STATE_LAYOUT:
        raise ImportError(f"{where}: written for the VehicleState fields {names}, not {STATE_LAYOUT}")


class AttitudeSetpoint(NamedTuple):
    """What the attitude controller is asked to hold.

    Attributes
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        Commanded ZYX Euler angles, rad.
    thrust : float or None
        Collective thrust as a fraction 0..1 of the four rotors' maximum thrust; ``None``
        means the controller holds altitude itself (MAVLink type_mask bit 64).
    """

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust: float | None = None


class ControlOutput(NamedTuple):
    """One control step's result: rotor commands and what the controller used to get them.

    Attributes
    ----------
    motor_rad_s : tuple of 4 float
        Rotor speed commands, rad/s, rotor order 1..4 (see ``core.params``).
    thrust_n : float
        Collective thrust actually commanded after saturation, N.
    u_roll, u_pitch : float
        Differential forces actually applied after saturation, N: (F2+F3)-(F1+F4) and
        (F3+F4)-(F1+F2), the paper's mixer.
    u_yaw : float
        Yaw reaction torque actually applied, N m.
    b, wc, z3 : tuple of 3 float
        Per axis (roll, pitch, yaw): ADRC gain estimate b, controller bandwidth w_c in rad/s,
        extended state z3 in rad/s^2. NaN for controllers that have none.
    """

    motor_rad_s: tuple[float, float, float, float]
    thrust_n: float
    u_roll: float
    u_pitch: float
    u_yaw: float
    b: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    wc: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    z3: tuple[float, float, float] = (math.nan, math.nan, math.nan)
