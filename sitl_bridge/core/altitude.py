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
        kp, kd, ki_dt = gains.kp, gains.kd, gains.ki * dt_s
        i_lim, max_comp = gains.i_limit_m_s2, gains.max_tilt_comp
        g, cos = G_M_S2, math.cos
        alt_ref = integral = 0.0

        def update(alt_m: float, climb_m_s: float, roll_rad: float, pitch_rad: float) -> float:
            nonlocal integral
            err = alt_ref - alt_m
            i = integral + ki_dt * err
            if i > i_lim:
                i = i_lim
            elif i < -i_lim:
                i = -i_lim
            integral = i
            acc = kp * err - kd * climb_m_s + i
            tilt = cos(roll_rad) * cos(pitch_rad)
            comp = 1.0 / tilt if tilt * max_comp > 1.0 else max_comp
            thrust = mass_kg * (g + acc) * comp
            return thrust if thrust > 0.0 else 0.0

        def reset(alt_ref_m: float, thrust_now_n: float | None = None) -> None:
            nonlocal alt_ref, integral
            alt_ref = alt_ref_m
            integral = 0.0
            if thrust_now_n is not None:
                integral = max(-i_lim, min(i_lim, thrust_now_n / mass_kg - g))

        def state() -> tuple[float, float]:
            return alt_ref, integral

        self.update = update
        """``update(alt_m, climb_m_s, roll_rad, pitch_rad)`` -> thrust command, N, from height (m),
        climb rate (m/s, up positive) and tilt (rad)."""
        self.reset = reset
        """``reset(alt_ref_m, thrust_now_n=None)``: hold ``alt_ref_m`` from now on.

        ``thrust_now_n`` (the thrust the rotors give at reset, from their measured speeds)
        seeds the integral with the hover thrust, as PX4 seeds it with MPC_THR_HOVER: a
        payload the nominal mass does not know about then causes no initial sag."""
        self._state = state

    @property
    def alt_ref_m(self) -> float:
        """The height held, m."""
        return self._state()[0]

    @property
    def integral_m_s2(self) -> float:
        """The integral term, m/s^2."""
        return self._state()[1]
