"""The attitude controller: three axis controllers, altitude hold and the mixer.

``AttitudeController.update(state, setpoint)`` is the whole flight-control step used by the
in-process loop, the MAVLink controller process and the gymnasium environment alike.
An optional :class:`GainScheduler` (the DDPG policy) sets each ADRC axis's b and w_c
before every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from sitl_bridge.core.adrc import AdrcAxis
from sitl_bridge.core.altitude import AltitudeGains, AltitudeHold
from sitl_bridge.core.frames import wrap_pi
from sitl_bridge.core.mixer import Mixer
from sitl_bridge.core.mpc import DEFAULT_HORIZON, DEFAULT_Q_ANGLE, DEFAULT_Q_RATE, DEFAULT_R, MpcAxis, input_limits
from sitl_bridge.core.params import G_M_S2, NOMINAL, QuadrotorParams
from sitl_bridge.core.pid import PidAxis, PidGains
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState

_new_tuple = tuple.__new__
_PI = math.pi
_TWO_PI = 2.0 * math.pi
fmod, cos, sqrt = math.fmod, math.cos, math.sqrt

#: Fixed-gain ADRC of the paper (w_c = 22.2 rad/s; b 12..15 for roll/pitch).
PAPER_WC_RAD_S = 22.2
PAPER_B = 12.0


class GainScheduler(Protocol):
    """Chooses (b, w_c) per axis every control step (the DDPG policy implements this).

    ``gains`` is called once per step, before the axes update. It may read, of the controller
    it serves, each axis's ``b``, ``wc_rad_s``, ``u`` and ``eso.z3`` and the controller's
    ``saturation_count`` (what the extended observation reads): these are current when it is
    called, also from :func:`~sitl_bridge.core.adrc_kernel.adrc_kernel`, which keeps the rest
    of the state to itself until its ``store``. Returning the very tuple of the previous call
    means "unchanged" (it is not checked again).
    """

    def gains(
        self, commands_rad: tuple[float, float, float], errors_rad: tuple[float, float, float]
    ) -> tuple[tuple[float, float] | None, tuple[float, float] | None, tuple[float, float] | None]:
        """Return (b, w_c) for roll, pitch, yaw, or None to keep an axis's gains."""
        ...


@dataclass(frozen=True)
class AdrcGains:
    """Fixed ADRC gains per axis. Yaw's u is a torque (N m), so its b is 1/Jzz-sized."""

    b_roll: float = PAPER_B
    b_pitch: float = PAPER_B
    b_yaw: float = NOMINAL.b_yaw
    wc_roll_rad_s: float = PAPER_WC_RAD_S
    wc_pitch_rad_s: float = PAPER_WC_RAD_S
    wc_yaw_rad_s: float = 10.0
    wo_ratio: float = 5.0
    td_wn_rad_s: float = 20.0
    td_zeta: float = 1.0


@dataclass(frozen=True)
class MpcGains:
    """Linear MPC on y'' = b u per axis (:class:`~sitl_bridge.core.mpc.MpcAxis`).

    Attributes
    ----------
    b_roll, b_pitch : float
        Model gains, (rad/s^2)/N (default 12, the paper's fixed baseline; true 13.92).
    b_yaw : float
        Yaw model gain, (rad/s^2)/(N m).
    horizon : int
        Moves N over the horizon.
    pred_dt_s : float or None
        Prediction step, s (None: the control step).
    q_angle : float
        Angle-error weight, 1/(rad^2 s).
    q_rate : float
        Rate-error weight, 1/((rad/s)^2 s).
    r : float
        Weight of (u / u_max)^2, 1/s.
    u_max_roll_n, u_max_pitch_n, u_max_yaw_nm : float or None
        Input bounds; None takes :func:`~sitl_bridge.core.mpc.input_limits` of the params.
    use_td : bool
        Track the tracking differentiator's output instead of the raw command.
    td_wn_rad_s, td_zeta : float
        TD parameters when ``use_td``.
    """

    b_roll: float = PAPER_B
    b_pitch: float = PAPER_B
    b_yaw: float = NOMINAL.b_yaw
    horizon: int = DEFAULT_HORIZON
    pred_dt_s: float | None = None
    q_angle: float = DEFAULT_Q_ANGLE
    q_rate: float = DEFAULT_Q_RATE
    r: float = DEFAULT_R
    u_max_roll_n: float | None = None
    u_max_pitch_n: float | None = None
    u_max_yaw_nm: float | None = None
    use_td: bool = False
    td_wn_rad_s: float = 20.0
    td_zeta: float = 1.0


@dataclass(frozen=True)
class ControllerSpec:
    """Which controller and its gains.

    Attributes
    ----------
    name : str
        ``"adrc"`` (fixed gains), ``"pid"``, ``"mpc"`` or ``"ddpg-adrc"`` (ADRC + a gain
        scheduler).
    adrc : AdrcGains
    mpc : MpcGains
    pid : PidGains
    pid_yaw : PidGains
    altitude : AltitudeGains
    """

    name: str = "adrc"
    adrc: AdrcGains = field(default_factory=AdrcGains)
    mpc: MpcGains = field(default_factory=MpcGains)
    pid: PidGains = field(default_factory=PidGains)
    pid_yaw: PidGains = field(default_factory=lambda: PidGains(k_angle=2.8, kp_rate=12.0, ki_rate=5.0, kd_rate=0.0))
    altitude: AltitudeGains = field(default_factory=AltitudeGains)


class AttitudeController:
    """Full control step: axis controllers -> mixer, with altitude hold or commanded thrust.

    Parameters
    ----------
    spec : ControllerSpec
    dt_s : float
        Control sample time, s.
    params : QuadrotorParams
        Nominal model the controller assumes.
    scheduler : GainScheduler, optional
        Sets ADRC gains every step (``ddpg-adrc``).
    """

    def __init__(
        self,
        spec: ControllerSpec,
        dt_s: float,
        params: QuadrotorParams = NOMINAL,
        scheduler: GainScheduler | None = None,
    ) -> None:
        self.spec = spec
        self.params = params
        self.dt_s = dt_s
        self.scheduler = scheduler
        if spec.name in ("adrc", "ddpg-adrc"):
            a = spec.adrc
            self.axes = [
                AdrcAxis(a.b_roll, a.wc_roll_rad_s, dt_s, a.wo_ratio, a.td_wn_rad_s, a.td_zeta),
                AdrcAxis(a.b_pitch, a.wc_pitch_rad_s, dt_s, a.wo_ratio, a.td_wn_rad_s, a.td_zeta),
                AdrcAxis(a.b_yaw, a.wc_yaw_rad_s, dt_s, a.wo_ratio, a.td_wn_rad_s, a.td_zeta, wrap=True),
            ]
            self.fixed_gains = [(a.b_roll, a.wc_roll_rad_s), (a.b_pitch, a.wc_pitch_rad_s), (a.b_yaw, a.wc_yaw_rad_s)]
            self.is_adrc = True
        elif spec.name == "pid":
            self.axes = [
                PidAxis(params.b_roll, dt_s, spec.pid),
                PidAxis(params.b_pitch, dt_s, spec.pid),
                PidAxis(params.b_yaw, dt_s, spec.pid_yaw, wrap=True),
            ]
            self.fixed_gains = [(ax.b, math.nan) for ax in self.axes]
            self.is_adrc = False
        elif spec.name == "mpc":
            g = spec.mpc
            lim = input_limits(params)
            u_max = (
                lim[0] if g.u_max_roll_n is None else g.u_max_roll_n,
                lim[1] if g.u_max_pitch_n is None else g.u_max_pitch_n,
                lim[2] if g.u_max_yaw_nm is None else g.u_max_yaw_nm,
            )
            common = dict(
                horizon=g.horizon, q_angle=g.q_angle, q_rate=g.q_rate, r=g.r, pred_dt_s=g.pred_dt_s,
                use_td=g.use_td, td_wn_rad_s=g.td_wn_rad_s, td_zeta=g.td_zeta,
            )  # fmt: skip
            self.axes = [
                MpcAxis(g.b_roll, dt_s, u_max[0], **common),
                MpcAxis(g.b_pitch, dt_s, u_max[1], **common),
                MpcAxis(g.b_yaw, dt_s, u_max[2], wrap=True, **common),
            ]
            self.fixed_gains = [(ax.b, math.nan) for ax in self.axes]
            self.is_adrc = False
        else:
            raise ValueError(f"unknown controller {spec.name!r} (adrc, pid, mpc, ddpg-adrc)")
        if spec.name == "ddpg-adrc" and scheduler is None:
            raise ValueError("controller 'ddpg-adrc' needs a gain scheduler (a policy)")
        self.mixer = Mixer(params)
        self.altitude = AltitudeHold(params.mass_kg, dt_s, spec.altitude)
        self.saturation_count = 0
        # The ADRC step written out (update_adrc): the three axes with the TD on and only
        # yaw wrapping, as built above.
        self._flat_adrc = (
            self.is_adrc
            and all(ax.use_td for ax in self.axes)
            and [ax.wrap for ax in self.axes]
            == [
                False,
                False,
                True,
            ]
        )
        self._hh = 0.5 * dt_s * dt_s

    @property
    def name(self) -> str:
        """Controller name as in scenarios and on the command line."""
        return self.spec.name

    def reset(self, state: VehicleState, alt_ref_m: float | None = None) -> None:
        """Initialise at ``state``; hold ``alt_ref_m`` (default: the current height)."""
        ys = (state.roll_rad, state.pitch_rad, state.yaw_rad)
        for ax, y in zip(self.axes, ys):
            ax.reset(y)
        for ax, (b, wc) in zip(self.axes, self.fixed_gains):
            if self.is_adrc:
                ax.set_gains(b, wc)
        ct = self.params.ct_n_per_rad2_s2
        thrust_now = ct * (state.motor1_rad_s**2 + state.motor2_rad_s**2 + state.motor3_rad_s**2 + state.motor4_rad_s**2)
        # Rotor speeds are unknown (NaN) when the state came over MAVLink: no seeding then.
        self.altitude.reset(state.alt_m if alt_ref_m is None else alt_ref_m, thrust_now if math.isfinite(thrust_now) else None)
        self.saturation_count = 0

    def set_gains(self, axis: int, b: float, wc_rad_s: float) -> None:
        """Set one axis's gains now (0 roll, 1 pitch, 2 yaw), e.g. from a PARAM_SET."""
        self.axes[axis].set_gains(b, wc_rad_s)
        self.fixed_gains[axis] = (b, wc_rad_s)

    def update(self, state: VehicleState, sp: AttitudeSetpoint) -> ControlOutput:
        """One control step from the measured state and the setpoint.

        Plain floats throughout (the fields used are read once, the mixer returns a flat tuple,
        the ADRC's applied control is stored directly, no NamedTuple is built but the result):
        this runs every step. The ADRC controllers take :meth:`_update_adrc`.
        """
        if self._flat_adrc:
            return self._update_adrc(state, sp)
        roll, pitch, yaw, alt, vd = state.roll_rad, state.pitch_rad, state.yaw_rad, state.alt_m, state.vd_m_s
        cmd_r, cmd_p, cmd_y, thrust_frac = sp
        ax_r, ax_p, ax_y = self.axes
        if self.scheduler is not None:
            g_r, g_p, g_y = self.scheduler.gains((cmd_r, cmd_p, cmd_y), (cmd_r - roll, cmd_p - pitch, wrap_pi(cmd_y - yaw)))
            # Unchanged gains (a held action) need no new validation.
            if g_r is not None and (g_r[0] != ax_r.b or g_r[1] != ax_r.wc_rad_s):
                ax_r.set_gains(g_r[0], g_r[1])
            if g_p is not None and (g_p[0] != ax_p.b or g_p[1] != ax_p.wc_rad_s):
                ax_p.set_gains(g_p[0], g_p[1])
            if g_y is not None and (g_y[0] != ax_y.b or g_y[1] != ax_y.wc_rad_s):
                ax_y.set_gains(g_y[0], g_y[1])
        if self.is_adrc:
            ur = ax_r.update(cmd_r, roll)
            up = ax_p.update(cmd_p, pitch)
            uy = ax_y.update(cmd_y, yaw)
        else:
            ur = ax_r.update(cmd_r, roll, state.p_rad_s)
            up = ax_p.update(cmd_p, pitch, state.q_rad_s)
            uy = ax_y.update(cmd_y, yaw, state.r_rad_s)
        if thrust_frac is None:
            thrust = self.altitude.update(alt, -vd, roll, pitch)
        else:
            thrust = 4.0 * self.mixer.f_max_n * min(1.0, max(0.0, thrust_frac))
        w1, w2, w3, w4, thrust_n, u_r, u_p, u_y, saturated = self.mixer.mix_flat(thrust, ur, up, uy)
        if saturated:
            self.saturation_count += 1
        if self.is_adrc:  # AdrcAxis.set_applied, written out
            b_r, b_p, b_y = ax_r.b, ax_p.b, ax_y.b
            ax_r.u = u_r
            ax_r._bu_prev = b_r * u_r
            ax_p.u = u_p
            ax_p._bu_prev = b_p * u_p
            ax_y.u = u_y
            ax_y._bu_prev = b_y * u_y
            z3 = (ax_r.eso.z3, ax_p.eso.z3, ax_y.eso.z3)
        else:
            ax_r.set_applied(u_r)
            ax_p.set_applied(u_p)
            ax_y.set_applied(u_y)
            b_r, b_p, b_y = ax_r.b, ax_p.b, ax_y.b
            z3 = (ax_r.z3, ax_p.z3, ax_y.z3)
        return _new_tuple(ControlOutput, (
            (w1, w2, w3, w4), thrust_n, u_r, u_p, u_y,
            (b_r, b_p, b_y), (ax_r.wc_rad_s, ax_p.wc_rad_s, ax_y.wc_rad_s), z3,
        ))  # fmt: skip

    def _update_adrc(self, state: VehicleState, sp: AttitudeSetpoint) -> ControlOutput:
        """:meth:`update` of the ADRC controllers with every call written out.

        :meth:`AdrcAxis.update` three times (yaw wrapping), :meth:`AltitudeHold.update`,
        :meth:`Mixer.mix_flat` and :meth:`AdrcAxis.set_applied`, the same operations in the
        same order on the same objects' state (so the numbers are the same bit for bit, as
        the reference traces and the tests of each part check): this runs every step.
        """
        (_, _, _, _, _, _, vd, _, _, _, _, roll, pitch, yaw, _, _, _, _, _, _, _, _, _, _, alt) = state
        cmd_r, cmd_p, cmd_y, thrust_frac = sp
        ax_r, ax_p, ax_y = self.axes
        if self.scheduler is not None:
            a = fmod(cmd_y - yaw + _PI, _TWO_PI)  # core.frames.wrap_pi, written out
            if a <= 0.0:
                a += _TWO_PI
            g_r, g_p, g_y = self.scheduler.gains((cmd_r, cmd_p, cmd_y), (cmd_r - roll, cmd_p - pitch, a - _PI))
            # Unchanged gains (a held action) need no new validation.
            if g_r is not None and (g_r[0] != ax_r.b or g_r[1] != ax_r.wc_rad_s):
                ax_r.set_gains(g_r[0], g_r[1])
            if g_p is not None and (g_p[0] != ax_p.b or g_p[1] != ax_p.wc_rad_s):
                ax_p.set_gains(g_p[0], g_p[1])
            if g_y is not None and (g_y[0] != ax_y.b or g_y[1] != ax_y.wc_rad_s):
                ax_y.set_gains(g_y[0], g_y[1])
        h, hh = self.dt_s, self._hh
        # roll: AdrcAxis.update(cmd_r, roll)
        wc_r, b_r, eso = ax_r.wc_rad_s, ax_r.b, ax_r.eso
        wo = ax_r.wo_ratio * wc_r
        if wo != eso._wo:
            eso.set_bandwidth(wo)
        z3 = eso.z3
        z2 = eso.z2
        acc = z3 + ax_r._bu_prev
        z1 = eso.z1 + h * z2 + hh * acc
        z2 = z2 + h * acc
        err = roll - z1
        eso.z1 = z1 = z1 + eso._l1 * err
        eso.z2 = z2 = z2 + eso._l2 * err
        eso.z3 = z3_r = z3 + eso._l3 * err
        td = ax_r.td
        r, rdot = td.r, td.rdot
        td.r = r_new = td._p11 * r + td._p12 * rdot + td._g1 * cmd_r
        td.rdot = rdot = td._p21 * r + td._p22 * rdot + td._g2 * cmd_r
        ur = (ax_r._wc2 * (r_new - z1) + ax_r._2wc * (rdot - z2) - z3_r) / b_r
        # pitch: AdrcAxis.update(cmd_p, pitch)
        wc_p, b_p, eso = ax_p.wc_rad_s, ax_p.b, ax_p.eso
        wo = ax_p.wo_ratio * wc_p
        if wo != eso._wo:
            eso.set_bandwidth(wo)
        z3 = eso.z3
        z2 = eso.z2
        acc = z3 + ax_p._bu_prev
        z1 = eso.z1 + h * z2 + hh * acc
        z2 = z2 + h * acc
        err = pitch - z1
        eso.z1 = z1 = z1 + eso._l1 * err
        eso.z2 = z2 = z2 + eso._l2 * err
        eso.z3 = z3_p = z3 + eso._l3 * err
        td = ax_p.td
        r, rdot = td.r, td.rdot
        td.r = r_new = td._p11 * r + td._p12 * rdot + td._g1 * cmd_p
        td.rdot = rdot = td._p21 * r + td._p22 * rdot + td._g2 * cmd_p
        up = (ax_p._wc2 * (r_new - z1) + ax_p._2wc * (rdot - z2) - z3_p) / b_p
        # yaw: AdrcAxis.update(cmd_y, yaw), wrapped
        a = fmod(yaw - ax_y._y_meas_prev + _PI, _TWO_PI)
        if a <= 0.0:
            a += _TWO_PI
        y_cont = ax_y._y_cont + (a - _PI)
        ax_y._y_meas_prev = yaw
        ax_y._y_cont = y_cont
        a = fmod(cmd_y - yaw + _PI, _TWO_PI)
        if a <= 0.0:
            a += _TWO_PI
        command = y_cont + (a - _PI)
        wc_y, b_y, eso = ax_y.wc_rad_s, ax_y.b, ax_y.eso
        wo = ax_y.wo_ratio * wc_y
        if wo != eso._wo:
            eso.set_bandwidth(wo)
        z3 = eso.z3
        z2 = eso.z2
        acc = z3 + ax_y._bu_prev
        z1 = eso.z1 + h * z2 + hh * acc
        z2 = z2 + h * acc
        err = y_cont - z1
        eso.z1 = z1 = z1 + eso._l1 * err
        eso.z2 = z2 = z2 + eso._l2 * err
        eso.z3 = z3_y = z3 + eso._l3 * err
        td = ax_y.td
        r, rdot = td.r, td.rdot
        td.r = r_new = td._p11 * r + td._p12 * rdot + td._g1 * command
        td.rdot = rdot = td._p21 * r + td._p22 * rdot + td._g2 * command
        uy = (ax_y._wc2 * (r_new - z1) + ax_y._2wc * (rdot - z2) - z3_y) / b_y
        mixer = self.mixer
        fmin, fmax = mixer.f_min_n, mixer.f_max_n
        if thrust_frac is None:
            # AltitudeHold.update(alt, -vd, roll, pitch)
            al = self.altitude
            climb = -vd
            err = al.alt_ref_m - alt
            i = al.integral_m_s2 + al._ki_dt * err
            lim = al._i_lim
            if i > lim:
                i = lim
            elif i < -lim:
                i = -lim
            al.integral_m_s2 = i
            acc = al._kp * err - al._kd * climb + i
            tilt = cos(roll) * cos(pitch)
            comp = 1.0 / tilt if tilt * al._max_comp > 1.0 else al._max_comp
            thrust = al.mass_kg * (G_M_S2 + acc) * comp
            if not thrust > 0.0:
                thrust = 0.0
        else:
            thrust = 4.0 * fmax * min(1.0, max(0.0, thrust_frac))
        # Mixer.mix_flat(thrust, ur, up, uy)
        qr, qp = 0.25 * ur, 0.25 * up
        a3 = qr + qp
        a4 = qp - qr
        half = mixer._half
        m = abs(a3)
        m4 = abs(a4)
        if not m > m4:
            m = m4
        saturated = False
        if m > half:
            k = half / m
            a3 *= k
            a4 *= k
            m = half
            saturated = True
        c = 0.25 * thrust
        if c < fmin + m:
            c, saturated = fmin + m, True
        elif c > fmax - m:
            c, saturated = fmax - m, True
        b1, b2, b3, b4 = c - a3, c - a4, c + a3, c + a4
        y = 0.25 * uy * mixer._ct_over_cm
        if y != 0.0:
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
        f1 = fmin if f1 < fmin else (fmax if f1 > fmax else f1)
        f2 = fmin if f2 < fmin else (fmax if f2 > fmax else f2)
        f3 = fmin if f3 < fmin else (fmax if f3 > fmax else f3)
        f4 = fmin if f4 < fmin else (fmax if f4 > fmax else f4)
        ict = mixer._inv_ct
        u_r = (f2 + f3) - (f1 + f4)
        u_p = (f3 + f4) - (f1 + f2)
        u_y = mixer._cm_over_ct * (f2 + f4 - f1 - f3)
        if saturated:
            self.saturation_count += 1
        # AdrcAxis.set_applied per axis
        ax_r.u = u_r
        ax_r._bu_prev = b_r * u_r
        ax_p.u = u_p
        ax_p._bu_prev = b_p * u_p
        ax_y.u = u_y
        ax_y._bu_prev = b_y * u_y
        return _new_tuple(ControlOutput, (
            (sqrt(f1 * ict), sqrt(f2 * ict), sqrt(f3 * ict), sqrt(f4 * ict)), f1 + f2 + f3 + f4, u_r, u_p, u_y,
            (b_r, b_p, b_y), (wc_r, wc_p, wc_y), (z3_r, z3_p, z3_y),
        ))  # fmt: skip
