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

# Sign of (u_r, u_p, yaw) in each rotor's force, rotors 1..4 (documentation; unrolled in mix).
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
        self.mix_flat = _mix_flat(self.ct, self.cm, self.f_min_n, self.f_max_n)
        """``mix_flat(thrust_n, u_roll_n, u_pitch_n, u_yaw_nm)`` -> (w1, w2, w3, w4 in rad/s, thrust N,
        u_r, u_p N, u_y N m, saturated): :meth:`mix` as one flat tuple, the one implementation."""

    def mix(self, thrust_n: float, u_roll_n: float, u_pitch_n: float, u_yaw_nm: float) -> MixerOutput:
        """Allocate; all inputs finite. Returns the rotor commands and what they apply."""
        w1, w2, w3, w4, thrust, u_r, u_p, u_y, saturated = self.mix_flat(thrust_n, u_roll_n, u_pitch_n, u_yaw_nm)
        return MixerOutput((w1, w2, w3, w4), thrust, u_r, u_p, u_y, saturated)


def _mix_flat(ct: float, cm: float, fmin: float, fmax: float):  # noqa: ANN202 - returns the closure below
    """The allocation with its constants bound: written out per rotor (signs as in ``_SR``, ``_SP``, ``_SY``)."""
    half = 0.5 * (fmax - fmin)
    ict, ct_over_cm, cm_over_ct = 1.0 / ct, ct / cm, cm / ct
    sqrt = math.sqrt

    def mix_flat(
        thrust_n: float, u_roll_n: float, u_pitch_n: float, u_yaw_nm: float
    ) -> tuple[float, float, float, float, float, float, float, float, bool]:
        qr, qp = 0.25 * u_roll_n, 0.25 * u_pitch_n
        # roll/pitch part per rotor: a1 = -a3, a2 = -a4
        a3 = qr + qp
        a4 = qp - qr
        m = abs(a3)
        m4 = abs(a4)
        if not m > m4:  # m = max(|a3|, |a4|): the spread is 2 m
            m = m4
        saturated = False
        if m > half:
            k = half / m
            a3 *= k
            a4 *= k
            m = half
            saturated = True
        c = 0.25 * thrust_n
        if c < fmin + m:
            c, saturated = fmin + m, True
        elif c > fmax - m:
            c, saturated = fmax - m, True
        b1, b2, b3, b4 = c - a3, c - a4, c + a3, c + a4
        y = 0.25 * u_yaw_nm * ct_over_cm
        if y != 0.0:
            # rotors 2, 4 get +y, rotors 1, 3 get -y; keep every rotor inside [fmin, fmax]
            # room = min(...) of the four headrooms, written out (first of equals, as min)
            if y > 0.0:
                room, r2, r3, r4 = fmax - b2, fmax - b4, b1 - fmin, b3 - fmin
            else:
                room, r2, r3, r4 = b2 - fmin, b4 - fmin, fmax - b1, fmax - b3
            if r2 < room:
                room = r2
            if r3 < room:
                room = r3
            if r4 < room:
                room = r4
            if abs(y) > room:
                y = (room if room > 0.0 else 0.0) * (1.0 if y > 0.0 else -1.0)
                saturated = True
        f1, f2, f3, f4 = b1 - y, b2 + y, b3 - y, b4 + y
        # clip rounding residue (a few ulp) so the square roots stay real and in range
        f1 = fmin if f1 < fmin else (fmax if f1 > fmax else f1)
        f2 = fmin if f2 < fmin else (fmax if f2 > fmax else f2)
        f3 = fmin if f3 < fmin else (fmax if f3 > fmax else f3)
        f4 = fmin if f4 < fmin else (fmax if f4 > fmax else f4)
        return (
            sqrt(f1 * ict), sqrt(f2 * ict), sqrt(f3 * ict), sqrt(f4 * ict),
            f1 + f2 + f3 + f4,
            (f2 + f3) - (f1 + f4),
            (f3 + f4) - (f1 + f2),
            cm_over_ct * (f2 + f4 - f1 - f3),
            saturated,
        )  # fmt: skip

    return mix_flat
