"""The ADRC controller's step as a closure, for a loop that owns the controller for a while.

:meth:`AttitudeController.update` keeps its state on its parts (each :class:`AdrcAxis`, its
observer and tracking differentiator, the altitude hold), so that anything may read or change
them between two steps: the MAVLink autopilot sets gains from PARAM_SET, the gymnasium
environment reads them. A loop that flies many steps in a row with nothing else touching the
controller (``ScenarioLoop.fly``, the loop of ``sitl-bridge run``) can do better:
:func:`adrc_kernel` reads the state and every constant into local variables of a closure once,
steps on plain floats, and :meth:`AdrcKernel.store` writes the state back at the end. The
operations are those of :meth:`AttitudeController._update_adrc` in the same order, so every
number is the same bit for bit (``tests/core/test_controller_flat_path.py`` flies the two side by side).

With a gain scheduler (the DDPG policy), the state is written back before every call of its
``gains`` (the extended observation reads the observer's z3, the applied u, b and the
saturation count), and new gains go through :meth:`AdrcAxis.set_gains` and
:meth:`ExtendedStateObserver.set_bandwidth`, whose results the closure then reads again.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

from sitl_bridge.core.params import G_M_S2

if TYPE_CHECKING:
    from sitl_bridge.core.controller import AttitudeController

_PI = math.pi
_TWO_PI = 2.0 * math.pi


class AdrcKernel(NamedTuple):
    """The three functions of :func:`adrc_kernel`.

    Attributes
    ----------
    step : callable
        ``step(roll_rad, pitch_rad, yaw_rad, vd_m_s, alt_m, cmd_roll_rad, cmd_pitch_rad,
        cmd_yaw_rad, thrust_frac)`` -> ``(w1, w2, w3, w4, thrust_n, u_roll, u_pitch, u_yaw,
        b_roll, b_pitch, b_yaw, wc_roll, wc_pitch, wc_yaw, z3_roll, z3_pitch, z3_yaw)``: the
        measured attitude (rad), down velocity (m/s) and height (m), the setpoint
        (``thrust_frac`` None for altitude hold) in; the rotor speed commands (rad/s), the
        collective (N), the applied u per axis and each axis's b, w_c (rad/s) and z3
        (rad/s^2) out: the fields of a :class:`~sitl_bridge.core.types.ControlOutput`, flat.
    store : callable
        ``store()`` writes the state back into the controller's parts (idempotent). Call it
        before anything else reads or changes the controller.
    set_gains : callable
        ``set_gains(axis, b, wc_rad_s)``: new gains for one axis (0 roll, 1 pitch, 2 yaw) from
        the next step on, as a gain scheduler's answer would set them
        (:meth:`AdrcAxis.set_gains`; the controller's ``fixed_gains`` stay).
    """

    step: Callable[..., tuple]
    store: Callable[[], None]
    set_gains: Callable[[int, float, float], None]


def adrc_kernel(ctrl: AttitudeController) -> AdrcKernel:
    """The step of ``ctrl`` (an ADRC :class:`AttitudeController`, TD on, yaw wrapping) as a closure.

    The controller's current state is the kernel's start; until :meth:`AdrcKernel.store` the
    controller's own attributes are stale, and a change made to them directly is not seen.
    """
    if not ctrl._flat_adrc:
        raise ValueError(f"controller {ctrl.name!r} has no flat ADRC step")
    ax_r, ax_p, ax_y = ctrl.axes
    for ax in ctrl.axes:  # what the first _update_adrc would do
        wo = ax.wo_ratio * ax.wc_rad_s
        if wo != ax.eso._wo:
            ax.eso.set_bandwidth(wo)
    e_r, e_p, e_y = ax_r.eso, ax_p.eso, ax_y.eso
    t_r, t_p, t_y = ax_r.td, ax_p.td, ax_y.td
    sched = ctrl.scheduler
    gains = sched.gains if sched is not None else None
    fmod, cos, sqrt = math.fmod, math.cos, math.sqrt
    h, hh = ctrl.dt_s, ctrl._hh
    g = G_M_S2
    # state
    z1r, z2r, z3r, z1p, z2p, z3p, z1y, z2y, z3y = e_r.z1, e_r.z2, e_r.z3, e_p.z1, e_p.z2, e_p.z3, e_y.z1, e_y.z2, e_y.z3
    rr, rdr, rp, rdp, ry, rdy = t_r.r, t_r.rdot, t_p.r, t_p.rdot, t_y.r, t_y.rdot
    bur, bup, buy = ax_r._bu_prev, ax_p._bu_prev, ax_y._bu_prev
    ur_, up_, uy_ = ax_r.u, ax_p.u, ax_y.u
    y_prev, y_cont = ax_y._y_meas_prev, ax_y._y_cont
    al = ctrl.altitude
    integral = al.integral_m_s2
    n_sat = 0
    # constants (the gains of an axis are read again when a scheduler changes them)
    l1r, l2r, l3r, l1p, l2p, l3p, l1y, l2y, l3y = e_r._l1, e_r._l2, e_r._l3, e_p._l1, e_p._l2, e_p._l3, e_y._l1, e_y._l2, e_y._l3
    p11r, p12r, g1r, p21r, p22r, g2r = t_r._p11, t_r._p12, t_r._g1, t_r._p21, t_r._p22, t_r._g2
    p11p, p12p, g1p, p21p, p22p, g2p = t_p._p11, t_p._p12, t_p._g1, t_p._p21, t_p._p22, t_p._g2
    p11y, p12y, g1y, p21y, p22y, g2y = t_y._p11, t_y._p12, t_y._g1, t_y._p21, t_y._p22, t_y._g2
    br, wcr, wc2r, twr = ax_r.b, ax_r.wc_rad_s, ax_r._wc2, ax_r._2wc
    bp, wcp, wc2p, twp = ax_p.b, ax_p.wc_rad_s, ax_p._wc2, ax_p._2wc
    by, wcy, wc2y, twy = ax_y.b, ax_y.wc_rad_s, ax_y._wc2, ax_y._2wc
    mixer = ctrl.mixer
    fmin, fmax, half = mixer.f_min_n, mixer.f_max_n, mixer._half
    ct_cm, cm_ct, ict = mixer._ct_over_cm, mixer._cm_over_ct, mixer._inv_ct
    alt_ref, ki_dt, i_lim, kp, kd, max_comp, mass = (
        al.alt_ref_m, al._ki_dt, al._i_lim, al._kp, al._kd, al._max_comp, al.mass_kg,
    )  # fmt: skip
    sat0 = ctrl.saturation_count
    held: object = None  # the scheduler's last answer

    def store() -> None:
        e_r.z1, e_r.z2, e_r.z3, e_p.z1, e_p.z2, e_p.z3, e_y.z1, e_y.z2, e_y.z3 = z1r, z2r, z3r, z1p, z2p, z3p, z1y, z2y, z3y
        t_r.r, t_r.rdot, t_p.r, t_p.rdot, t_y.r, t_y.rdot = rr, rdr, rp, rdp, ry, rdy
        ax_r._bu_prev, ax_p._bu_prev, ax_y._bu_prev = bur, bup, buy
        ax_r.u, ax_p.u, ax_y.u = ur_, up_, uy_
        ax_y._y_meas_prev, ax_y._y_cont = y_prev, y_cont
        al.integral_m_s2 = integral
        ctrl.saturation_count = sat0 + n_sat

    def step(roll, pitch, yaw, vd, alt, cmd_r, cmd_p, cmd_y, thrust_frac):  # noqa: ANN001, ANN202 - the hot path
        nonlocal z1r, z2r, z3r, z1p, z2p, z3p, z1y, z2y, z3y, rr, rdr, rp, rdp, ry, rdy
        nonlocal bur, bup, buy, ur_, up_, uy_, y_prev, y_cont, integral, n_sat
        nonlocal held
        if gains is not None:  # AttitudeController._update_adrc's scheduler call
            a = fmod(cmd_y - yaw + _PI, _TWO_PI)
            if a <= 0.0:
                a += _TWO_PI
            # What a scheduler may read (GainScheduler): each axis's z3 and u, the saturation count.
            e_r.z3, e_p.z3, e_y.z3, ax_r.u, ax_p.u, ax_y.u = z3r, z3p, z3y, ur_, up_, uy_
            ctrl.saturation_count = sat0 + n_sat
            gs = gains((cmd_r, cmd_p, cmd_y), (cmd_r - roll, cmd_p - pitch, a - _PI))
            if gs is held:  # the same tuple again: gains unchanged
                pass
            else:
                held = gs
                _new_gains(gs)
        # roll
        acc = z3r + bur
        z1 = z1r + h * z2r + hh * acc
        z2 = z2r + h * acc
        err = roll - z1
        z1r = z1 = z1 + l1r * err
        z2r = z2 = z2 + l2r * err
        z3r = z3 = z3r + l3r * err
        r = rr
        rr = r_new = p11r * r + p12r * rdr + g1r * cmd_r
        rdr = rdot = p21r * r + p22r * rdr + g2r * cmd_r
        ur = (wc2r * (r_new - z1) + twr * (rdot - z2) - z3) / br
        # pitch
        acc = z3p + bup
        z1 = z1p + h * z2p + hh * acc
        z2 = z2p + h * acc
        err = pitch - z1
        z1p = z1 = z1 + l1p * err
        z2p = z2 = z2 + l2p * err
        z3p = z3 = z3p + l3p * err
        r = rp
        rp = r_new = p11p * r + p12p * rdp + g1p * cmd_p
        rdp = rdot = p21p * r + p22p * rdp + g2p * cmd_p
        up = (wc2p * (r_new - z1) + twp * (rdot - z2) - z3) / bp
        # yaw, unwrapped
        a = fmod(yaw - y_prev + _PI, _TWO_PI)
        if a <= 0.0:
            a += _TWO_PI
        y_cont = yc = y_cont + (a - _PI)
        y_prev = yaw
        a = fmod(cmd_y - yaw + _PI, _TWO_PI)
        if a <= 0.0:
            a += _TWO_PI
        command = yc + (a - _PI)
        acc = z3y + buy
        z1 = z1y + h * z2y + hh * acc
        z2 = z2y + h * acc
        err = yc - z1
        z1y = z1 = z1 + l1y * err
        z2y = z2 = z2 + l2y * err
        z3y = z3 = z3y + l3y * err
        r = ry
        ry = r_new = p11y * r + p12y * rdy + g1y * command
        rdy = rdot = p21y * r + p22y * rdy + g2y * command
        uy = (wc2y * (r_new - z1) + twy * (rdot - z2) - z3) / by
        if thrust_frac is None:  # AltitudeHold.update(alt, -vd, roll, pitch)
            climb = -vd
            err = alt_ref - alt
            i = integral + ki_dt * err
            if i > i_lim:
                i = i_lim
            elif i < -i_lim:
                i = -i_lim
            integral = i
            acc = kp * err - kd * climb + i
            tilt = cos(roll) * cos(pitch)
            comp = 1.0 / tilt if tilt * max_comp > 1.0 else max_comp
            thrust = mass * (g + acc) * comp
            if not thrust > 0.0:
                thrust = 0.0
        else:
            thrust = 4.0 * fmax * min(1.0, max(0.0, thrust_frac))
        # Mixer.mix_flat(thrust, ur, up, uy)
        qr, qp = 0.25 * ur, 0.25 * up
        a3 = qr + qp
        a4 = qp - qr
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
        y = 0.25 * uy * ct_cm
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
        ur_ = u_r = (f2 + f3) - (f1 + f4)
        up_ = u_p = (f3 + f4) - (f1 + f2)
        uy_ = u_y = cm_ct * (f2 + f4 - f1 - f3)
        if saturated:
            n_sat += 1
        # AdrcAxis.set_applied per axis
        bur = br * u_r
        bup = bp * u_p
        buy = by * u_y
        return (
            sqrt(f1 * ict), sqrt(f2 * ict), sqrt(f3 * ict), sqrt(f4 * ict), f1 + f2 + f3 + f4, u_r, u_p, u_y,
            br, bp, by, wcr, wcp, wcy, z3r, z3p, z3y,
        )  # fmt: skip

    def _new_gains(gs: tuple | list) -> None:
        # New (b, w_c) from the scheduler (or set_gains): AttitudeController._update_adrc's checks, then the
        # constants the step reads are read again.
        nonlocal br, wcr, wc2r, twr, l1r, l2r, l3r, bp, wcp, wc2p, twp, l1p, l2p, l3p
        nonlocal by, wcy, wc2y, twy, l1y, l2y, l3y
        g_r, g_p, g_y = gs
        if g_r is not None and (g_r[0] != br or g_r[1] != wcr):
            ax_r.set_gains(g_r[0], g_r[1])
            br, wcr, wc2r, twr = ax_r.b, ax_r.wc_rad_s, ax_r._wc2, ax_r._2wc
            wo = ax_r.wo_ratio * wcr
            if wo != e_r._wo:
                e_r.set_bandwidth(wo)
            l1r, l2r, l3r = e_r._l1, e_r._l2, e_r._l3
        if g_p is not None and (g_p[0] != bp or g_p[1] != wcp):
            ax_p.set_gains(g_p[0], g_p[1])
            bp, wcp, wc2p, twp = ax_p.b, ax_p.wc_rad_s, ax_p._wc2, ax_p._2wc
            wo = ax_p.wo_ratio * wcp
            if wo != e_p._wo:
                e_p.set_bandwidth(wo)
            l1p, l2p, l3p = e_p._l1, e_p._l2, e_p._l3
        if g_y is not None and (g_y[0] != by or g_y[1] != wcy):
            ax_y.set_gains(g_y[0], g_y[1])
            by, wcy, wc2y, twy = ax_y.b, ax_y.wc_rad_s, ax_y._wc2, ax_y._2wc
            wo = ax_y.wo_ratio * wcy
            if wo != e_y._wo:
                e_y.set_bandwidth(wo)
            l1y, l2y, l3y = e_y._l1, e_y._l2, e_y._l3

    def set_gains(axis: int, b: float, wc_rad_s: float) -> None:
        gs: list[tuple[float, float] | None] = [None, None, None]
        gs[axis] = (b, wc_rad_s)
        _new_gains(gs)

    return AdrcKernel(step, store, set_gains)
