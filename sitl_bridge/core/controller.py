"""The attitude controller: three axis controllers, altitude hold and the mixer.

:attr:`AttitudeController.step` is the whole flight-control step, written once and used by
the in-process loop, the MAVLink autopilot process and the gymnasium environment alike; it
composes the parts' own steps (:class:`~sitl_bridge.core.adrc.AdrcAxis` or the PID/MPC axes,
:class:`~sitl_bridge.core.altitude.AltitudeHold`, :class:`~sitl_bridge.core.mixer.Mixer`).
:meth:`AttitudeController.update` is the same step on named types. An optional
:class:`GainScheduler` (the DDPG policy) sets each ADRC axis's b and w_c before every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from sitl_bridge.core.adrc import AdrcAxis
from sitl_bridge.core.altitude import AltitudeGains, AltitudeHold
from sitl_bridge.core.mixer import Mixer
from sitl_bridge.core.mpc import DEFAULT_HORIZON, DEFAULT_Q_ANGLE, DEFAULT_Q_RATE, DEFAULT_R, MpcAxis, input_limits
from sitl_bridge.core.params import NOMINAL, QuadrotorParams
from sitl_bridge.core.pid import PidAxis, PidGains
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState

_new_tuple = tuple.__new__
_PI = math.pi
_TWO_PI = 2.0 * math.pi

#: Fixed-gain ADRC of the paper (w_c = 22.2 rad/s; b 12..15 for roll/pitch).
PAPER_WC_RAD_S = 22.2
PAPER_B = 12.0


class GainScheduler(Protocol):
    """Chooses (b, w_c) per axis every control step (the DDPG policy implements this).

    ``gains`` is called once per step, before the axes update. It may read, of the controller
    it serves, each axis's ``b``, ``wc_rad_s``, ``u`` and ``eso.z3`` and the controller's
    ``saturation_count`` (what the extended observation reads): these are current when it is
    called. Returning the very tuple of the previous call means "unchanged" (it is not checked
    again).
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


#: Fields of the flat tuple :attr:`AttitudeController.step` returns, in order.
STEP_OUTPUT_FIELDS = (
    "w1_rad_s", "w2_rad_s", "w3_rad_s", "w4_rad_s", "thrust_n", "u_roll", "u_pitch", "u_yaw",
    "b_roll", "b_pitch", "b_yaw", "wc_roll_rad_s", "wc_pitch_rad_s", "wc_yaw_rad_s",
    "z3_roll", "z3_pitch", "z3_yaw",
)  # fmt: skip


def control_output(o: tuple) -> ControlOutput:
    """The :class:`ControlOutput` of a flat step tuple (:data:`STEP_OUTPUT_FIELDS`)."""
    return _new_tuple(ControlOutput, ((o[0], o[1], o[2], o[3]), o[4], o[5], o[6], o[7], o[8:11], o[11:14], o[14:17]))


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

    Attributes
    ----------
    step : callable
        ``step(roll_rad, pitch_rad, yaw_rad, p_rad_s, q_rad_s, r_rad_s, vd_m_s, alt_m,
        cmd_roll_rad, cmd_pitch_rad, cmd_yaw_rad, thrust_frac)`` -> flat tuple of
        :data:`STEP_OUTPUT_FIELDS`: the measured attitude (rad), body rates (rad/s), down
        velocity (m/s) and height (m) and the setpoint (``thrust_frac`` None for altitude hold)
        in; rotor speed commands (rad/s), collective (N), applied u per axis and each axis's b,
        w_c (rad/s) and z3 (rad/s^2) out (NaN where a controller has none).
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
        self._build_step()

    def _build_step(self) -> None:
        """Compose :attr:`step` from the parts' own steps (their state stays theirs)."""
        ax_r, ax_p, ax_y = self.axes
        upd_r, upd_p, upd_y = ax_r.update, ax_p.update, ax_y.update
        app_r, app_p, app_y = ax_r.set_applied, ax_p.set_applied, ax_y.set_applied
        adrc = self.is_adrc
        alt_update = self.altitude.update
        mix = self.mixer.mix_flat
        four_fmax = 4.0 * self.mixer.f_max_n
        gains = self.scheduler.gains if self.scheduler is not None else None
        fmod = math.fmod
        n_sat = 0
        held: object = None  # the scheduler's last answer
        # each axis's gains as the step reports them (ADRC: kept equal to the axis's by _gains)
        (b_r, wc_r), (b_p, wc_p), (b_y, wc_y) = [(ax.b, ax.wc_rad_s) for ax in self.axes]

        def set_axis(axis: int, b: float, wc: float) -> None:
            nonlocal b_r, wc_r, b_p, wc_p, b_y, wc_y
            ax = self.axes[axis]
            ax.set_gains(b, wc)
            if axis == 0:
                b_r, wc_r = ax.b, ax.wc_rad_s
            elif axis == 1:
                b_p, wc_p = ax.b, ax.wc_rad_s
            else:
                b_y, wc_y = ax.b, ax.wc_rad_s

        def step(roll, pitch, yaw, p, q, r, vd, alt, cmd_r, cmd_p, cmd_y, thrust_frac):  # noqa: ANN001, ANN202 - the hot path
            nonlocal n_sat, held
            if gains is not None:
                a = fmod(cmd_y - yaw + _PI, _TWO_PI)  # core.frames.wrap_pi
                if a <= 0.0:
                    a += _TWO_PI
                gs = gains((cmd_r, cmd_p, cmd_y), (cmd_r - roll, cmd_p - pitch, a - _PI))
                if gs is not held:  # the very tuple of the last call: unchanged
                    held = gs
                    g_r, g_p, g_y = gs
                    # Unchanged gains (a held action) need no new validation.
                    if g_r is not None and (g_r[0] != b_r or g_r[1] != wc_r):
                        set_axis(0, g_r[0], g_r[1])
                    if g_p is not None and (g_p[0] != b_p or g_p[1] != wc_p):
                        set_axis(1, g_p[0], g_p[1])
                    if g_y is not None and (g_y[0] != b_y or g_y[1] != wc_y):
                        set_axis(2, g_y[0], g_y[1])
            if adrc:
                ur = upd_r(cmd_r, roll)
                up = upd_p(cmd_p, pitch)
                uy = upd_y(cmd_y, yaw)
            else:
                ur = upd_r(cmd_r, roll, p)
                up = upd_p(cmd_p, pitch, q)
                uy = upd_y(cmd_y, yaw, r)
            if thrust_frac is None:
                thrust = alt_update(alt, -vd, roll, pitch)
            else:
                thrust = four_fmax * min(1.0, max(0.0, thrust_frac))
            w1, w2, w3, w4, thrust_n, u_r, u_p, u_y, saturated = mix(thrust, ur, up, uy)
            if saturated:
                n_sat += 1
            return (
                w1, w2, w3, w4, thrust_n, u_r, u_p, u_y, b_r, b_p, b_y, wc_r, wc_p, wc_y,
                app_r(u_r), app_p(u_p), app_y(u_y),
            )  # fmt: skip

        def saturation_count() -> int:
            return n_sat

        def restart() -> None:
            nonlocal n_sat, held
            n_sat = 0
            held = None

        self.step = step
        self._set_axis = set_axis
        self._saturation_count = saturation_count
        self._restart = restart

    @property
    def name(self) -> str:
        """Controller name as in scenarios and on the command line."""
        return self.spec.name

    @property
    def saturation_count(self) -> int:
        """Control steps whose mix saturated since :meth:`reset`."""
        return self._saturation_count()

    def reset(self, state: VehicleState, alt_ref_m: float | None = None) -> None:
        """Initialise at ``state``; hold ``alt_ref_m`` (default: the current height)."""
        ys = (state.roll_rad, state.pitch_rad, state.yaw_rad)
        for ax, y in zip(self.axes, ys):
            ax.reset(y)
        if self.is_adrc:
            for i, (b, wc) in enumerate(self.fixed_gains):
                self._set_axis(i, b, wc)
        ct = self.params.ct_n_per_rad2_s2
        thrust_now = ct * (state.motor1_rad_s**2 + state.motor2_rad_s**2 + state.motor3_rad_s**2 + state.motor4_rad_s**2)
        # Rotor speeds are unknown (NaN) when the state came over MAVLink: no seeding then.
        self.altitude.reset(state.alt_m if alt_ref_m is None else alt_ref_m, thrust_now if math.isfinite(thrust_now) else None)
        self._restart()

    def set_gains(self, axis: int, b: float, wc_rad_s: float) -> None:
        """Set one axis's gains now (0 roll, 1 pitch, 2 yaw) and keep them as its fixed gains
        (what :meth:`reset` restores), e.g. from a PARAM_SET."""
        self._set_axis(axis, b, wc_rad_s)
        self.fixed_gains[axis] = (b, wc_rad_s)

    def set_axis_gains(self, axis: int, b: float, wc_rad_s: float) -> None:
        """Give one ADRC axis new (b, w_c) from the next step on, as a gain scheduler's answer
        would (the fixed gains, which :meth:`reset` restores, stay)."""
        self._set_axis(axis, b, wc_rad_s)

    def update(self, state: VehicleState, sp: AttitudeSetpoint) -> ControlOutput:
        """:attr:`step` on named types: the measured state and the setpoint in, a :class:`ControlOutput` out."""
        return control_output(self.step(
            state.roll_rad, state.pitch_rad, state.yaw_rad, state.p_rad_s, state.q_rad_s, state.r_rad_s,
            state.vd_m_s, state.alt_m, sp.roll_rad, sp.pitch_rad, sp.yaw_rad, sp.thrust,
        ))  # fmt: skip
