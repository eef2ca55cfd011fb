"""Closed-loop output-error identification: the vehicle's own controller flies the axis model.

Owns :func:`vehicle_controller` (which controller flew the log, from its firmware and
parameters, built by :mod:`sitl_bridge.core.firmware`) and :func:`fit_closed_loop`.

A 10 Hz servo log cannot say what the actuators did between two samples (a step response
is over in 0.3 s), so an open-loop fit that rebuilds the input from those samples fails. With
the controller known, the whole loop can be run instead: the logged setpoints drive the
vehicle's own controller at ``CONTROL_HZ`` (a firmware PID at ``PID_CONTROL_HZ``), its
output drives the axis model

    d(omega)/dt = b_c * u_lag(t - delay) + d,   tau * du_lag/dt = u - u_lag,

and the simulated rate and controller output are compared with the logged rate and the
logged actuator differential *at their own time stamps* (no interpolation of the log). The
cost is the sum of both squared errors, each normalised by the logged signal's variance.
For a controller whose output is a normalised torque, the logged differential is
``k_out`` times the output (``k_out`` by least squares at each evaluation) and
``b = b_c / k_out`` is per unit of the differential like every other fit here; for our own
ADRC the output is the differential itself (``k_out = 1``).

Search: a log-spaced grid of ``b_c`` over ``B_SPAN`` around a start value for each ``tau``
of ``TAU_GRID_S``, refined by a bounded scalar minimisation; then the time the logged
setpoint changed within its sample interval (``SHIFT_FRACTIONS``; a 50 Hz setpoint is 20 ms
uncertain, which matters when a 10 Hz servo sample falls in a step response). Uncertainty: a 95 % interval of
b from the Gauss-Newton covariance of log b (numerical Jacobian of the residuals), inflated
by the residuals' lag-1 autocorrelation (effective sample size).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from sitl_bridge.core.firmware import (
    AxisController,
    ardupilot_controller,
    betaflight_controller,
    own_adrc_controller,
    px4_controller,
)
from sitl_bridge.flights.model import S_RATES_SP, FlightLog, MixerSpec

log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")
#: Rate the controller and the model run at, Hz (our own ADRC runs at 1 kHz).
CONTROL_HZ = 1000.0
#: Rate a firmware PID is run at here, Hz (PX4 and ArduPilot run their rate loops at 400 Hz
#: and more; a pure-Python loop is the cost of the fit).
PID_CONTROL_HZ = 400.0
#: Motor time constants tried, s.
TAU_GRID_S = (0.0, 0.005, 0.0125, 0.025)
#: The b grid spans this factor either side of the start value.
B_SPAN = 8.0
#: Longest stretch simulated for a fit, s (a pure-Python loop at CONTROL_HZ).
FIT_MAX_S = 10.0
#: Largest accepted half-width of the 95 % interval relative to b.
MAX_REL_CI = 0.25
#: Lowest fit quality accepted (1 - normalised cost / 2: 1 perfect, 0 no better than zero).
FIT_MIN = 0.5
#: Shifts of the logged setpoint tried, as fractions of its sample interval.
SHIFT_FRACTIONS = (0.0, 0.2, 0.4, 0.6, 0.8, 0.95)


def vehicle_controller(flight: FlightLog, axis: str) -> AxisController | None:
    """The controller that flew ``axis`` of the log, or None when its firmware is unknown."""
    own = any(text.startswith("autopilot: controller adrc") for _, text in flight.messages)
    if flight.frame is not None and flight.frame.own_mixer and own:
        return own_adrc_controller(axis)
    fw = flight.firmware
    if fw.startswith("PX4"):
        return px4_controller(flight.parameters, axis)
    if fw.startswith(("ArduCopter", "ArduPilot")):
        return ardupilot_controller(flight.parameters, axis)
    if fw.startswith(("Betaflight", "Cleanflight", "INAV")):
        return betaflight_controller(flight.parameters, axis)
    return None


def first_sample_at_or_after(t_s: np.ndarray, start_s: float) -> float:
    """The first stamp of ``t_s`` at or after ``start_s`` (``start_s`` when there is none).

    A fit starts on a logged rate sample, not on a segment boundary: in a tlog the boundary
    comes from a HEARTBEAT (no vehicle time stamp, placed by its receive time), which lands
    a few milliseconds differently in every flight of the same scenario; started there, the
    fit's grid and initial state moved with it (pitch b 13.32..13.45 over four identical
    flights, where it is now one number)."""
    later = t_s[t_s >= start_s]
    return float(later[0]) if later.size else float(start_s)


@dataclass(frozen=True)
class ClosedLoopFit:
    """Result of :func:`fit_closed_loop` for one axis.

    Attributes
    ----------
    b : float
        rad/s^2 per unit of the logged differential.
    ci95 : (float, float)
        95 % interval of b.
    k_out : float
        Logged differential per unit of controller output.
    tau_s : float
        Motor time constant, s.
    fit : float
        1 - (normalised rate error + normalised output error) / 2.
    rate_rms_rad_s : float
        RMS of simulated minus logged rate, rad/s.
    n_rate, n_output : int
        Logged samples compared.
    controller : str
        The controller flown (its notes).
    setpoint_shift_s : float
        How much earlier than its logged stamp the setpoint is taken to change, s (searched
        within one setpoint sample interval).
    """

    b: float
    ci95: tuple[float, float]
    k_out: float
    tau_s: float
    fit: float
    rate_rms_rad_s: float
    n_rate: int
    n_output: int
    controller: str
    setpoint_shift_s: float = 0.0


def simulate_axis(
    ctrl: AxisController,
    t_s: np.ndarray,
    angle_sp: np.ndarray | None,
    rate_sp: np.ndarray | None,
    angle0: float,
    rate0: float,
    b_c: float,
    tau_s: float,
    disturbance: float = 0.0,
    dt_s: float = 1.0 / CONTROL_HZ,
    delay_s: float = 0.0,
    u_limit: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fly the axis model with the vehicle's controller on the setpoints held on ``t_s``.

    ``delay_s`` holds the controller's output back by whole steps (rounded) before the motor
    lag; ``u_limit`` clips it to +-``u_limit`` (in the model's input unit) before the
    controller is told what was applied.

    Returns the angle (rad), rate (rad/s) and controller output on ``t_s`` (uniform, ``dt_s``).
    """
    c = ctrl.make(dt_s)
    c.reset(angle0 if ctrl.kind == "adrc" else rate0)
    a = 1.0 - math.exp(-dt_s / tau_s) if tau_s > 0 else 1.0
    n = t_s.size
    th, w, ul = float(angle0), float(rate0), 0.0
    out_a, out_w, out_u = np.empty(n), np.empty(n), np.empty(n)
    asp = angle_sp.tolist() if angle_sp is not None else None
    rsp = rate_sp.tolist() if rate_sp is not None else None
    adrc = ctrl.kind == "adrc"
    n_delay = int(round(delay_s / dt_s)) if delay_s > 0 else 0
    pending = [0.0] * n_delay  # outputs on their way to the motors, oldest first
    for k in range(n):
        u = c.update(asp[k] if asp is not None else None, rsp[k] if rsp is not None else None, th, w)
        if u_limit is not None:
            u = max(-u_limit, min(u_limit, u))
        if adrc:
            c.set_applied(u)
        if n_delay:
            pending.append(u)
            u_in = pending.pop(0)
        else:
            u_in = u
        ul += a * (u_in - ul)
        w += dt_s * (b_c * ul + disturbance)
        th += dt_s * w
        out_a[k], out_w[k], out_u[k] = th, w, u
    return out_a, out_w, out_u


def fit_closed_loop(
    flight: FlightLog,
    axis: str,
    window: tuple[float, float],
    mixer: MixerSpec,
    ctrl: AxisController | None = None,
) -> tuple[ClosedLoopFit | None, str]:
    """Fit b (and the motor lag) of ``axis`` with the vehicle's own controller in the loop.

    Parameters
    ----------
    flight : FlightLog
    axis : str
    window : (float, float)
        Part of the log, s (at most ``FIT_MAX_S`` of it is used).
    mixer : MixerSpec
        Turns the logged motor outputs into the axis differential.
    ctrl : AxisController, optional
        Default :func:`vehicle_controller`.

    Returns
    -------
    fit : ClosedLoopFit or None
    why : str
        Empty, or why there is no fit.
    """
    from scipy.optimize import minimize_scalar

    ctrl = ctrl or vehicle_controller(flight, axis)
    if ctrl is None:
        return None, f"no model of the {flight.firmware} controller (or its gains are not in the log)"
    i = AXES.index(axis)
    rates = flight.get("gyro") or flight.get("rates")
    mot = flight.get("motors")
    if rates is None or mot is None:
        return None, "closed-loop fit needs body rates and motor outputs"
    t0, t1 = first_sample_at_or_after(rates.t_s, window[0]), window[1]
    t1 = min(t1, t0 + FIT_MAX_S)
    rate_mode = ctrl.gains is not None and ctrl.gains.angle_p == 0.0
    hz = CONTROL_HZ if ctrl.kind == "adrc" else PID_CONTROL_HZ
    dt = 1.0 / hz
    grid = t0 + np.arange(int((t1 - t0) * hz)) * dt
    if grid.size < 100:
        return None, f"window {t0:.2f}..{t1:.2f} s too short"
    sp_series = flight.get(S_RATES_SP) if rate_mode else flight.setpoint_euler()
    if sp_series is None:
        return None, "rate-mode controller but no rate setpoint in the log" if rate_mode else "no attitude setpoint in the log"

    def setpoints(shift_s: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The logged setpoint held on the grid, seen ``shift_s`` earlier (a logged sample says
        the setpoint changed at some time since the previous sample)."""
        v = sp_series.at(grid + shift_s)[:, i].astype(float)
        return (None, v) if rate_mode else (v, None)

    asp, rsp = setpoints(0.0)
    att = flight.attitude_euler()
    angle0 = float(att.at(np.array([t0]))[0, i]) if att is not None else 0.0
    rw = rates.window(t0, t1)
    mw = mot.window(t0, t1)
    if len(rw) < 10 or len(mw) < 5:
        return None, f"too few logged samples in {t0:.2f}..{t1:.2f} s"
    rate0 = float(rates.at(np.array([t0]))[0, i])
    w_log = rw.values[:, i].astype(float)
    kr = np.clip(np.rint((rw.t_s - t0) / dt).astype(int), 0, grid.size - 1)
    u_log = mixer.forces(mw.values.astype(float)) @ mixer.coefficients(axis)
    ku = np.clip(np.rint((mw.t_s - t0) / dt).astype(int), 0, grid.size - 1)
    ok_u = ~mixer.saturated(mw.values)
    var_w = float(np.var(w_log)) or 1e-12
    var_u = float(np.var(u_log[ok_u])) if ok_u.sum() > 2 else 0.0
    if var_u <= 0:
        return None, "the logged actuator differential does not vary"
    fixed_k = ctrl.kind == "adrc"

    def residuals(log_bc: float, tau: float) -> tuple[np.ndarray, float]:
        _, w_sim, u_sim = simulate_axis(ctrl, grid, sp_now[0], sp_now[1], angle0, rate0, math.exp(log_bc), tau, dt_s=dt)
        us = u_sim[ku][ok_u]
        k = 1.0 if fixed_k else (float(us @ u_log[ok_u]) / float(us @ us) if float(us @ us) > 0 else 1.0)
        rw_ = (w_sim[kr] - w_log) / math.sqrt(var_w * w_log.size)
        ru_ = (k * us - u_log[ok_u]) / math.sqrt(var_u * us.size)
        return np.concatenate([rw_, ru_]), k

    def cost(log_bc: float, tau: float) -> float:
        r, _ = residuals(log_bc, tau)
        v = float(r @ r)
        return v if math.isfinite(v) else 1e9

    sp_now = [asp, rsp]
    b0 = ctrl.adrc[0] if ctrl.adrc is not None else 50.0
    span = B_SPAN if ctrl.adrc is not None else 40.0
    lgrid = np.linspace(math.log(b0 / span), math.log(b0 * span), 13)
    best = None
    for tau in TAU_GRID_S:
        cs = [cost(x, tau) for x in lgrid]
        j = int(np.argmin(cs))
        lo, hi = lgrid[max(j - 1, 0)], lgrid[min(j + 1, lgrid.size - 1)]
        res = minimize_scalar(lambda x, tau=tau: cost(x, tau), bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
        if best is None or res.fun < best[0]:
            best = (float(res.fun), float(res.x), tau)
    c_best, x_best, tau_best = best
    # the setpoint's change time within its sample interval: a few shifts, b refined at each
    sp_dt = 1.0 / sp_series.rate_hz if sp_series.rate_hz > 0 else 0.0
    shift_best = 0.0
    for frac in SHIFT_FRACTIONS[1:]:
        shift = frac * sp_dt
        if shift < dt:
            continue
        sp_now[:] = list(setpoints(shift))
        res = minimize_scalar(lambda x: cost(x, tau_best), bounds=(x_best - 0.4, x_best + 0.4), method="bounded",
                              options={"xatol": 1e-3})  # fmt: skip
        if res.fun < c_best:
            c_best, x_best, shift_best = float(res.fun), float(res.x), shift
    sp_now[:] = list(setpoints(shift_best))
    asp, rsp = sp_now
    r, k_out = residuals(x_best, tau_best)
    h = 1e-3
    r_plus, _ = residuals(x_best + h, tau_best)
    jac = (r_plus - r) / h
    n = r.size
    s2 = float(r @ r) / max(n - 2, 1)
    jj = float(jac @ jac)
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if n > 3 and np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    inflate = (1.0 + rho) / (1.0 - rho)
    sd = math.sqrt(s2 * inflate / jj) if jj > 0 else math.inf
    bc = math.exp(x_best)
    b = bc / k_out if k_out else math.nan
    ci = (b * math.exp(-1.96 * sd), b * math.exp(1.96 * sd)) if math.isfinite(sd) else (math.nan, math.nan)
    if k_out < 0:
        ci = (min(ci), max(ci))
    _, w_sim, _ = simulate_axis(ctrl, grid, asp, rsp, angle0, rate0, bc, tau_best, dt_s=dt)
    rms = float(np.sqrt(np.mean((w_sim[kr] - w_log) ** 2)))
    fit = ClosedLoopFit(b=float(b), ci95=(float(ci[0]), float(ci[1])), k_out=float(k_out), tau_s=float(tau_best),
                        fit=1.0 - c_best / 2.0, rate_rms_rad_s=rms, n_rate=int(w_log.size), n_output=int(ok_u.sum()),
                        controller=ctrl.notes, setpoint_shift_s=shift_best)  # fmt: skip
    log.info("closed-loop %s: b %.4g (95 %% %.4g..%.4g), k_out %.4g, tau %.4f s, fit %.3f", axis, fit.b, *fit.ci95,
             fit.k_out, fit.tau_s, fit.fit)  # fmt: skip
    return fit, ""
