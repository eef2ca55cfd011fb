"""Cascaded attitude/rate PID for one axis, shaped like PX4's multicopter controller.

Outer loop: rate setpoint = k_angle * (command - angle), limited (PX4 MC_PITCH_P = 6.5 and
MC_PITCHRATE_MAX). Inner loop: angular-acceleration command from a PID on the body rate with
a low-passed derivative on the measurement and a clamped integrator, converted to the
axis's control u through the nominal gain b (u = alpha / b), the same u as the ADRC's. The
gains are in physical units (rad/s^2 per rad/s) rather than PX4's normalised torque; the
defaults were tuned on this model in the in-process loop (see README, "Baselines").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_bridge.core.frames import wrap_pi


@dataclass(frozen=True)
class PidGains:
    """Gains of the cascaded PID.

    Attributes
    ----------
    k_angle : float
        Angle loop P, (rad/s) per rad.
    kp_rate, ki_rate, kd_rate : float
        Rate loop PID: rad/s^2 per rad/s, per rad, per rad/s^2.
    rate_max_rad_s : float
        Rate setpoint limit, rad/s.
    i_limit_rad_s2 : float
        Integrator clamp, rad/s^2.
    d_cutoff_hz : float
        Derivative low-pass cut-off, Hz.
    """

    k_angle: float = 6.5
    kp_rate: float = 25.0
    ki_rate: float = 20.0
    kd_rate: float = 0.25
    rate_max_rad_s: float = 3.8
    i_limit_rad_s2: float = 30.0
    d_cutoff_hz: float = 40.0


class PidAxis:
    """Cascaded PID of one axis.

    Parameters
    ----------
    b : float
        Nominal control gain, (rad/s^2) per unit u.
    dt_s : float
        Control sample time, s.
    gains : PidGains
    wrap : bool
        Wrap the angle error to +-pi (yaw).
    """

    def __init__(self, b: float, dt_s: float, gains: PidGains = PidGains(), wrap: bool = False) -> None:
        self.b = b
        self.dt_s = dt_s
        self.gains = gains
        self.wrap = wrap
        self.wc_rad_s = math.nan
        self.z3 = math.nan
        self._alpha_d = 1.0 - math.exp(-2.0 * math.pi * gains.d_cutoff_hz * dt_s)
        self.reset(0.0)

    def reset(self, y0: float) -> None:
        """Clear integrator and derivative state."""
        self._i = 0.0
        self._rate_prev = math.nan
        self._d = 0.0
        self.u = 0.0

    def set_gains(self, b: float, wc_rad_s: float) -> None:
        """Only b is meaningful for the PID (it scales alpha to u); w_c is ignored."""
        if not (b > 0.0 and math.isfinite(b)):
            raise ValueError(f"b must be finite and > 0, got {b}")
        self.b = b

    def update(self, command: float, y: float, rate_rad_s: float) -> float:
        """Command and angle (rad), body rate (rad/s) in; desired u out."""
        g = self.gains
        err = command - y
        if self.wrap:
            err = wrap_pi(err)
        rate_sp = max(-g.rate_max_rad_s, min(g.rate_max_rad_s, g.k_angle * err))
        rate_err = rate_sp - rate_rad_s
        if self._rate_prev == self._rate_prev:  # not NaN: derivative on measurement
            raw_d = (rate_rad_s - self._rate_prev) / self.dt_s
            self._d += self._alpha_d * (raw_d - self._d)
        self._rate_prev = rate_rad_s
        self._i = max(-g.i_limit_rad_s2, min(g.i_limit_rad_s2, self._i + g.ki_rate * rate_err * self.dt_s))
        alpha = g.kp_rate * rate_err + self._i - g.kd_rate * self._d
        self.u = alpha / self.b
        return self.u

    def set_applied(self, u_applied: float) -> float:
        """Record the applied u (anti-windup is by the clamp; nothing else to do); returns z3 (NaN: none)."""
        self.u = u_applied
        return self.z3
