"""Altitude hold: collective thrust from a PID on height, with tilt compensation.

Used whenever the setpoint does not command thrust, so attitude scenarios fly level at
their altitude. Gains are accelerations per metre (omega = 3 rad/s, zeta = 1, plus an integral
that absorbs a payload the nominal mass does not know about: the heavy-payload scenario,
1.5 x mass, sags 0.43 m at the start and recovers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_bridge.core.params import G_M_S2


@dataclass(frozen=True)
class AltitudeGains:
    """PID gains of the altitude hold: kp (1/s^2), kd (1/s), ki (1/s^3), integral limit (m/s^2)."""

    kp: float = 9.0
    kd: float = 6.0
    ki: float = 6.0
    i_limit_m_s2: float = 6.0
    max_tilt_comp: float = 2.0


class AltitudeHold:
    """Collective thrust (N) that holds height ``alt_ref_m``.

    Parameters
    ----------
    mass_kg : float
        Nominal mass the controller assumes, kg.
    dt_s : float
        Control sample time, s.
    gains : AltitudeGains
    """

    def __init__(self, mass_kg: float, dt_s: float, gains: AltitudeGains = AltitudeGains()) -> None:
        self.mass_kg = mass_kg
        self.dt_s = dt_s
        self.gains = gains
        self.alt_ref_m = 0.0
        self.integral_m_s2 = 0.0
        self._kp, self._kd, self._ki_dt = gains.kp, gains.kd, gains.ki * dt_s
        self._i_lim, self._max_comp = gains.i_limit_m_s2, gains.max_tilt_comp

    def reset(self, alt_ref_m: float, thrust_now_n: float | None = None) -> None:
        """Hold ``alt_ref_m`` from now on.

        ``thrust_now_n`` (the thrust the rotors give at reset, from their measured speeds)
        seeds the integral with the hover thrust, as PX4 seeds it with MPC_THR_HOVER: a
        payload the nominal mass does not know about then causes no initial sag.
        """
        self.alt_ref_m = alt_ref_m
        self.integral_m_s2 = 0.0
        if thrust_now_n is not None:
            lim = self.gains.i_limit_m_s2
            self.integral_m_s2 = max(-lim, min(lim, thrust_now_n / self.mass_kg - G_M_S2))

    def update(self, alt_m: float, climb_m_s: float, roll_rad: float, pitch_rad: float) -> float:
        """Thrust command, N, from height (m), climb rate (m/s, up positive) and tilt."""
        err = self.alt_ref_m - alt_m
        i = self.integral_m_s2 + self._ki_dt * err
        lim = self._i_lim
        if i > lim:
            i = lim
        elif i < -lim:
            i = -lim
        self.integral_m_s2 = i
        acc = self._kp * err - self._kd * climb_m_s + i
        tilt = math.cos(roll_rad) * math.cos(pitch_rad)
        comp = 1.0 / tilt if tilt * self._max_comp > 1.0 else self._max_comp
        thrust = self.mass_kg * (G_M_S2 + acc) * comp
        return thrust if thrust > 0.0 else 0.0
