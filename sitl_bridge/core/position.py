"""Velocity and position control over the attitude loop, in the style of PX4's multicopter
position controller (``mc_pos_control``, ``PositionControl.cpp``).

The cascade, per outer-loop step (NED, SI):

1. position error -> velocity setpoint, ``v_sp = v_ff + k_pos (p_sp - p)``; an axis whose
   position setpoint is NaN is velocity-controlled (PX4's convention: NaN = not
   controlled), its velocity setpoint is ``v_ff`` alone (0 when that is NaN too);
2. velocity limits: horizontal norm at most ``vel_max_xy_m_s``, climb at most
   ``vel_max_up_m_s``, descent at most ``vel_max_down_m_s``;
3. velocity error -> acceleration setpoint, PI per axis (the integrators carry the wind and
   any hover-thrust error), integrators clamped (anti-windup);
4. the thrust vector ``T = m (a_sp - g e_down)``, its tilt from vertical limited to
   ``tilt_max_rad`` (horizontal part shortened, PX4's ``limitTilt``), its size to
   ``thrust_min..thrust_max`` of the four rotors' maximum;
5. attitude from the thrust direction and the yaw setpoint (ZYX Euler; the ADRC inner loop
   tracks roll, pitch, yaw) and the collective thrust as a fraction 0..1.

Pure Python floats, no I/O, no clock: the caller decides when a step runs (the autopilot
runs it at ``rate_hz``, below the attitude loop, and holds the attitude setpoint in between,
as PX4 runs its position controller slower than its attitude controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_bridge.core.params import G_M_S2

_nan = math.nan
_isnan = math.isnan


@dataclass(frozen=True)
class PositionLimits:
    """Gains and limits of the outer loops (PX4 parameter names in brackets).

    Attributes
    ----------
    k_pos_xy, k_pos_z : float
        Position P gains, (m/s)/m [MPC_XY_P 0.95, MPC_Z_P 1.0].
    k_vel_xy, k_vel_z : float
        Velocity P gains, (m/s^2)/(m/s) [MPC_XY_VEL_P_ACC 1.8, MPC_Z_VEL_P_ACC 4.0].
    ki_vel_xy, ki_vel_z : float
        Velocity I gains, (m/s^2)/m [MPC_XY_VEL_I_ACC 0.4, MPC_Z_VEL_I_ACC 2.0].
    vel_max_xy_m_s : float
        Horizontal speed limit, m/s [MPC_XY_VEL_MAX; PX4's default is 12, ours 5].
    vel_max_up_m_s, vel_max_down_m_s : float
        Climb and descent limits, m/s [MPC_Z_VEL_MAX_UP 3, MPC_Z_VEL_MAX_DN 1.5].
    tilt_max_rad : float
        Largest tilt of the thrust vector, rad [MPC_TILTMAX_AIR 45 deg; ours 35 deg].
    thrust_min, thrust_max : float
        Collective thrust range, fractions of the four rotors' maximum [MPC_THR_MIN 0.12, MPC_THR_MAX 1].
    i_max_m_s2 : float
        Clamp of each velocity integrator, m/s^2.
    """

    k_pos_xy: float = 0.95
    k_pos_z: float = 1.0
    k_vel_xy: float = 1.8
    k_vel_z: float = 4.0
    ki_vel_xy: float = 0.4
    ki_vel_z: float = 2.0
    vel_max_xy_m_s: float = 5.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5
    tilt_max_rad: float = math.radians(35.0)
    thrust_min: float = 0.12
    thrust_max: float = 1.0
    i_max_m_s2: float = 4.0

    def __post_init__(self) -> None:
        for name in ("k_pos_xy", "k_pos_z", "k_vel_xy", "k_vel_z", "vel_max_xy_m_s", "vel_max_up_m_s", "vel_max_down_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PositionLimits.{name} must be finite and > 0, got {v!r}")
        for name in ("ki_vel_xy", "ki_vel_z", "i_max_m_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PositionLimits.{name} must be finite and >= 0, got {v!r}")
        if not 0.0 < self.tilt_max_rad < 0.5 * math.pi:
            raise ValueError(f"PositionLimits.tilt_max_rad must be in (0, pi/2), got {self.tilt_max_rad!r}")
        if not 0.0 <= self.thrust_min < self.thrust_max <= 1.0:
            raise ValueError(f"PositionLimits thrust range must satisfy 0 <= min < max <= 1, got "
                             f"{self.thrust_min!r}..{self.thrust_max!r}")  # fmt: skip


class PositionController:
    """PX4-style position/velocity controller producing an attitude and collective thrust.

    Parameters
    ----------
    mass_kg : float
        Nominal vehicle mass, kg.
    max_thrust_n : float
        Thrust of the four rotors at their speed limit, N (thrust fraction 1).
    dt_s : float
        Time between two :meth:`update` calls, s.
    limits : PositionLimits, optional
    """

    def __init__(self, mass_kg: float, max_thrust_n: float, dt_s: float, limits: PositionLimits | None = None) -> None:
        if not (mass_kg > 0.0 and max_thrust_n > 0.0 and dt_s > 0.0):
            raise ValueError("PositionController needs mass_kg, max_thrust_n and dt_s > 0")
        self.mass_kg = mass_kg
        self.max_thrust_n = max_thrust_n
        self.dt_s = dt_s
        self.limits = limits if limits is not None else PositionLimits()
        self.int_n = self.int_e = self.int_d = 0.0
        #: Last velocity setpoint (NED, m/s), for telemetry and tests.
        self.vel_sp = (0.0, 0.0, 0.0)

    def set_limits(self, limits: PositionLimits) -> None:
        """Replace gains and limits (integrators are kept)."""
        self.limits = limits

    def reset(self, hover_thrust_error_m_s2: float = 0.0) -> None:
        """Clear the integrators (``int_d`` may be seeded, m/s^2, positive = more thrust needed)."""
        self.int_n = self.int_e = 0.0
        self.int_d = -hover_thrust_error_m_s2

    def update(
        self,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        pos_sp: tuple[float, float, float],
        vel_ff: tuple[float, float, float],
        yaw_sp_rad: float,
    ) -> tuple[float, float, float, float]:
        """One outer-loop step.

        Parameters
        ----------
        pos, vel : tuple of 3 float
            Measured position (m) and velocity (m/s), NED.
        pos_sp : tuple of 3 float
            Position setpoint, m, NED; NaN on an axis = velocity control there.
        vel_ff : tuple of 3 float
            Velocity setpoint or feed-forward, m/s, NED; NaN = 0.
        yaw_sp_rad : float
            Heading to hold, rad.

        Returns
        -------
        tuple of 4 float
            (roll_rad, pitch_rad, yaw_rad, thrust fraction 0..1).
        """
        lim = self.limits
        vs = []
        for i, kp in ((0, lim.k_pos_xy), (1, lim.k_pos_xy), (2, lim.k_pos_z)):
            ff = vel_ff[i]
            v = 0.0 if _isnan(ff) else ff
            if not _isnan(pos_sp[i]):
                v += kp * (pos_sp[i] - pos[i])
            vs.append(v)
        vn, ve, vd = vs
        h = math.hypot(vn, ve)
        if h > lim.vel_max_xy_m_s:
            k = lim.vel_max_xy_m_s / h
            vn *= k
            ve *= k
        if vd < -lim.vel_max_up_m_s:
            vd = -lim.vel_max_up_m_s
        elif vd > lim.vel_max_down_m_s:
            vd = lim.vel_max_down_m_s
        self.vel_sp = (vn, ve, vd)
        dt, imax = self.dt_s, lim.i_max_m_s2
        en, ee, ed = vn - vel[0], ve - vel[1], vd - vel[2]
        self.int_n = min(imax, max(-imax, self.int_n + lim.ki_vel_xy * en * dt))
        self.int_e = min(imax, max(-imax, self.int_e + lim.ki_vel_xy * ee * dt))
        self.int_d = min(imax, max(-imax, self.int_d + lim.ki_vel_z * ed * dt))
        an = lim.k_vel_xy * en + self.int_n
        ae = lim.k_vel_xy * ee + self.int_e
        ad = lim.k_vel_z * ed + self.int_d
        # Thrust vector (NED, N): m (a - g e_down); its vertical part must point up.
        m = self.mass_kg
        tn, te, td = m * an, m * ae, m * (ad - G_M_S2)
        t_min, t_max = lim.thrust_min * self.max_thrust_n, lim.thrust_max * self.max_thrust_n
        up = -td
        if up < t_min:
            up = t_min  # never ask for a downward or near-zero vertical thrust
        th = math.hypot(tn, te)
        th_max = up * math.tan(lim.tilt_max_rad)
        if th > th_max:
            k = th_max / th
            tn *= k
            te *= k
            th = th_max
        mag = math.hypot(th, up)
        if mag > t_max:
            # Keep the vertical part first (altitude), then as much horizontal as fits.
            if up >= t_max:
                up, tn, te = t_max, 0.0, 0.0
            else:
                room = math.sqrt(t_max * t_max - up * up)
                k = room / th if th > 0.0 else 0.0
                tn *= k
                te *= k
            mag = t_max
        # Attitude from the thrust direction in the heading frame (see the module docstring).
        c, s = math.cos(yaw_sp_rad), math.sin(yaw_sp_rad)
        tx = (c * tn + s * te) / mag
        ty = (-s * tn + c * te) / mag
        tz = -up / mag
        roll = math.asin(max(-1.0, min(1.0, ty)))
        pitch = math.atan2(-tx, -tz)
        return roll, pitch, yaw_sp_rad, mag / self.max_thrust_n

    def update_vertical(
        self, down_m: float, vd_m_s: float, down_sp_m: float, vd_ff_m_s: float, roll_rad: float, pitch_rad: float
    ) -> float:
        """Vertical loop alone (altitude hold under stick attitude): thrust fraction 0..1.

        The same position P, velocity limits and velocity PI as :meth:`update` on the down
        axis; the collective is divided by the tilt (``cos(roll) cos(pitch)``, at most 1/cos of
        ``tilt_max_rad``) so the vertical part of the thrust is what the loop asked for.
        """
        lim = self.limits
        vd = 0.0 if _isnan(vd_ff_m_s) else vd_ff_m_s
        if not _isnan(down_sp_m):
            vd += lim.k_pos_z * (down_sp_m - down_m)
        if vd < -lim.vel_max_up_m_s:
            vd = -lim.vel_max_up_m_s
        elif vd > lim.vel_max_down_m_s:
            vd = lim.vel_max_down_m_s
        self.vel_sp = (0.0, 0.0, vd)
        ed = vd - vd_m_s
        imax = lim.i_max_m_s2
        self.int_d = min(imax, max(-imax, self.int_d + lim.ki_vel_z * ed * self.dt_s))
        ad = lim.k_vel_z * ed + self.int_d
        up = self.mass_kg * (G_M_S2 - ad)
        tilt = max(math.cos(roll_rad) * math.cos(pitch_rad), math.cos(lim.tilt_max_rad))
        frac = up / tilt / self.max_thrust_n
        return min(lim.thrust_max, max(lim.thrust_min, frac))
