"""Mixer: (collective thrust, roll and pitch differential forces, yaw torque) -> rotor speeds.

The paper's mixer (Section 2.1), rotor order of ``core.params``:

    T     = F1 + F2 + F3 + F4
    u_r   = (F2 + F3) - (F1 + F4)      roll moment  = arm * u_r
    u_p   = (F3 + F4) - (F1 + F2)      pitch moment = arm * u_p
    u_y   = (C_M / C_T) (F2 + F4 - F1 - F3)   yaw torque, N m

Saturation is explicit and prioritised as in PX4's multirotor mixer: roll and pitch first
(scaled down together only if their spread alone exceeds the rotor force range), then the
collective is shifted to fit (thrust is given up before attitude), then yaw gets what
headroom is left. :class:`MixerOutput` reports what was actually applied.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from sitl_bridge.core.params import QuadrotorParams

# Sign of (u_r, u_p, yaw) in each rotor's force, rotors 1..4.
_SR = (-1.0, 1.0, 1.0, -1.0)
_SP = (-1.0, -1.0, 1.0, 1.0)
_SY = (-1.0, 1.0, -1.0, 1.0)


class MixerOutput(NamedTuple):
    """Rotor speed commands (rad/s) and the applied thrust (N), u_r, u_p (N), u_y (N m)."""

    motor_rad_s: tuple[float, float, float, float]
    thrust_n: float
    u_roll: float
    u_pitch: float
    u_yaw: float
    saturated: bool


class Mixer:
    """Allocate thrust and moments to four rotors with explicit saturation.

    Parameters
    ----------
    params : QuadrotorParams
        Nominal model (C_T, C_M, rotor speed limits).
    """

    def __init__(self, params: QuadrotorParams) -> None:
        self.ct = params.ct_n_per_rad2_s2
        self.cm = params.cm_nm_per_rad2_s2
        self.f_min_n = self.ct * params.rotor_min_rad_s**2
        self.f_max_n = self.ct * params.rotor_max_rad_s**2

    def mix(self, thrust_n: float, u_roll_n: float, u_pitch_n: float, u_yaw_nm: float) -> MixerOutput:
        """Allocate; all inputs finite. Returns the rotor commands and what they apply."""
        fmin, fmax = self.f_min_n, self.f_max_n
        span = fmax - fmin
        att = [0.25 * (_SR[i] * u_roll_n + _SP[i] * u_pitch_n) for i in range(4)]
        saturated = False
        lo, hi = min(att), max(att)
        if hi - lo > span:
            k = span / (hi - lo)
            att = [a * k for a in att]
            lo, hi = lo * k, hi * k
            saturated = True
        c = 0.25 * thrust_n
        c_lo, c_hi = fmin - lo, fmax - hi
        if c < c_lo:
            c, saturated = c_lo, True
        elif c > c_hi:
            c, saturated = c_hi, True
        dfy = 0.25 * u_yaw_nm * self.ct / self.cm
        k_yaw = 1.0
        for i in range(4):
            y = _SY[i] * dfy
            base = c + att[i]
            if y > 0.0 and base + y > fmax:
                k_yaw = min(k_yaw, (fmax - base) / y)
            elif y < 0.0 and base + y < fmin:
                k_yaw = min(k_yaw, (fmin - base) / y)
        if k_yaw < 1.0:
            saturated = True
            k_yaw = max(k_yaw, 0.0)
        forces = [min(fmax, max(fmin, c + att[i] + k_yaw * _SY[i] * dfy)) for i in range(4)]
        f1, f2, f3, f4 = forces
        ct = self.ct
        motors = (math.sqrt(f1 / ct), math.sqrt(f2 / ct), math.sqrt(f3 / ct), math.sqrt(f4 / ct))
        return MixerOutput(
            motors,
            f1 + f2 + f3 + f4,
            (f2 + f3) - (f1 + f4),
            (f3 + f4) - (f1 + f2),
            (self.cm / ct) * (f2 + f4 - f1 - f3),
            saturated,
        )
