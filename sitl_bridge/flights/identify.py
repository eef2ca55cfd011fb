"""Identification of control effectiveness from flight data: :func:`identify_arrays` and friends.

Owns the estimate, per axis, of the model

    d(omega)/dt (t) = b * u_lag(t - delay) + disturbance,
    tau * du_lag/dt = u - u_lag          (first-order motor lag),

where ``u`` is the actuator differential of the axis through the frame's mixer
(:class:`~sitl_bridge.flights.model.MixerSpec`: for the project's own quad the pitch input is
the differential force (F3+F4)-(F1+F2) in N and the truth is b = l/Jyy = 13.92 (rad/s^2)/N).

Method
------
- Uniform time grid at the gyro's rate; motor outputs held at their previous value onto it.
- Derivative: Savitzky-Golay (local quadratic least squares, window ``FILTER_WINDOW_S``,
  zero phase), implemented here with numpy. The same smoothing (order 0) is applied to the
  input, so the linear relation above holds between the filtered signals and the filter
  does not bias b.
- Grid search over the delay (0..``DELAY_MAX_S`` in samples) and tau
  (``TAU_GRID_S``); for each pair, ordinary least squares of d(omega)/dt on
  [u_lag(t - delay), 1]; the pair with the best R^2 wins.
- Samples dropped: any motor within ``MixerSpec.sat_margin`` of its floor or ceiling, the
  gyro within 2 % of its range, and the filter's reach around them.

Below ``MIN_RATE_HZ`` (a 10-50 Hz log), ``method="auto"`` uses the multi-step prediction
fit of :mod:`sitl_bridge.flights.output_error` instead: no derivatives, the model run over
short horizons from the logged actuator differential with the rate reset to the log, and a
95 % bootstrap interval of b (``b_ci95``).

Honest by construction: an axis is "not identifiable" (``b`` None, with a reason saying
what to log instead) when the gyro or actuator rate is under ``MIN_RATE_HZ``, there are
fewer than ``MIN_SAMPLES`` usable samples, the excitation (std of the differential relative
to the mean motor level) is under ``MIN_EXCITATION``, the fit has R^2 under ``R2_MIN``, or b
comes out with the wrong sign (b <= 0: motor order or mixer wrong).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.model import S_GYRO, S_MOTORS, S_RATES, S_RATES_SP, FlightLog, MixerSpec, sitl_bridge_mixer

log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")
#: Minimum gyro and actuator rate, Hz (published tools, e.g. ulog_tools, need > 200 Hz).
MIN_RATE_HZ = 200.0
#: Minimum R^2 of the fit of d(omega)/dt for a number to be given.
R2_MIN = 0.7
#: Minimum std of the axis differential / (sum |coeff| x mean per-motor level).
MIN_EXCITATION = 0.005
#: Minimum number of usable samples.
MIN_SAMPLES = 200
#: Savitzky-Golay window, s (rounded to an odd number of samples >= 5), and order.
FILTER_WINDOW_S = 0.02
FILTER_ORDER = 2
#: Largest delay searched, s.
DELAY_MAX_S = 0.05
#: Motor time constants searched, s.
TAU_GRID_S = tuple(0.0025 * i for i in range(0, 21))


@dataclass(frozen=True)
class AxisIdentification:
    """Result for one axis.

    Attributes
    ----------
    axis : str
    identifiable : bool
    reason : str
        Why not (empty when identifiable); starts with "not identifiable:".
    b : float or None
        Control effectiveness, rad/s^2 per unit of ``b_unit`` (None when refused).
    r2 : float or None
        Coefficient of determination of the fit of d(omega)/dt.
    delay_s, tau_s : float or None
        Pure delay and first-order motor lag, s.
    disturbance : float or None
        Constant angular acceleration, rad/s^2.
    n_samples : int
        Samples used in the fit.
    rate_hz : float
        Rate of the grid the fit used, Hz.
    b_unit : str
        Unit of the differential (``N``, ``N m``, ``unit arm x output`` ...).
    excitation : float or None
        Relative std of the differential (see module docstring).
    filter : str
        Derivative filter used.
    source : str
        Data the fit came from.
    method : str
        ``"derivative"`` (high-rate least squares of d(omega)/dt) or ``"multistep"``
        (prediction over ``horizon_s`` with the rate reset to the log).
    b_ci95 : (float, float) or None
        95 % interval of b (multi-step: moving-block bootstrap over horizon starts).
    horizon_s : float or None
        Prediction horizon of the multi-step fit, s.
    rms_pred_rad_s : float or None
        RMS prediction error of the rate at the horizon's end, rad/s.
    k_out : float or None
        Closed-loop fit: the logged differential per unit of the vehicle's controller output
        (what flies a firmware PID on the twin; None for the other methods).
    """

    axis: str
    identifiable: bool
    reason: str = ""
    b: float | None = None
    r2: float | None = None
    delay_s: float | None = None
    tau_s: float | None = None
    disturbance: float | None = None
    n_samples: int = 0
    rate_hz: float = 0.0
    b_unit: str = ""
    excitation: float | None = None
    filter: str = ""
    source: str = ""
    method: str = "derivative"
    b_ci95: tuple[float, float] | None = None
    horizon_s: float | None = None
    rms_pred_rad_s: float | None = None
    k_out: float | None = None

    def to_dict(self) -> dict:
        """Plain dict (JSON)."""
        return asdict(self)


@dataclass(frozen=True)
class Identification:
    """Per-axis results.

    Attributes
    ----------
    axes : dict
        Axis name -> :class:`AxisIdentification`.
    mixer : MixerSpec or None
        Mixer description used.
    validation_window : (float, float) or None
        Part of the flight kept for validating the twin, s (:mod:`~sitl_bridge.flights.twin`).
    held_out : bool
        True when that part was not used for fitting (else the validation is in-sample).
    """

    axes: dict[str, AxisIdentification]
    mixer: MixerSpec | None = field(default=None)
    validation_window: tuple[float, float] | None = None
    held_out: bool = False

    def to_dict(self) -> dict:
        """``{axis: {"b", "r2", "delay_s", "tau_s", "disturbance", ...}}``."""
        return {a: r.to_dict() for a, r in self.axes.items()}

    @property
    def any_identifiable(self) -> bool:
        """True when at least one axis gave a number."""
        return any(r.identifiable for r in self.axes.values())


def _refuse(axis: str, reason: str, **kw) -> AxisIdentification:
    if not reason.startswith("not identifiable"):
        reason = f"not identifiable: {reason}"
    return AxisIdentification(axis=axis, identifiable=False, reason=reason, **kw)


def savgol_coefficients(window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """Savitzky-Golay convolution coefficients (applied as ``sum c[j] x[k + j - h]``).

    Parameters
    ----------
    window : int
        Odd number of samples.
    order : int
        Polynomial order (< window).
    deriv : int
        Derivative order (0 smooths).
    dt : float
        Sample interval, s (the derivative is per second).
    """
    h = window // 2
    x = np.arange(-h, h + 1, dtype=float)
    A = np.vander(x, order + 1, increasing=True)
    pinv = np.linalg.pinv(A)
    return pinv[deriv] * math.factorial(deriv) / dt**deriv


def savgol(x: np.ndarray, window: int, order: int, deriv: int, dt: float) -> np.ndarray:
    """Savitzky-Golay filter of ``x`` (zero phase); the ``window // 2`` samples at each end are NaN."""
    c = savgol_coefficients(window, order, deriv, dt)
    y = np.full(x.shape, np.nan)
    h = window // 2
    if x.size >= window:
        y[h : x.size - h] = np.convolve(x, c[::-1], mode="valid")
    return y


def first_order_lag(u: np.ndarray, dt: float, taus: Sequence[float]) -> np.ndarray:
    """Zero-order-hold discretisation of a first-order lag for several time constants.

    Returns an array (len(taus), N); tau = 0 returns ``u`` itself.
    """
    taus = np.asarray(taus, dtype=float)
    a = np.where(taus > 0, 1.0 - np.exp(-dt / np.where(taus > 0, taus, 1.0)), 1.0)
    out = np.empty((taus.size, u.size))
    y = np.full(taus.size, u[0] if u.size else 0.0)
    for k in range(u.size):
        y = y + a * (u[k] - y)
        out[:, k] = y
    return out


def _dilate(bad: np.ndarray, reach: int) -> np.ndarray:
    if reach <= 0 or not bad.any():
        return bad
    k = np.ones(2 * reach + 1)
    return np.convolve(bad.astype(float), k, mode="same") > 0


def _fit_axis(
    axis: str,
    dt: float,
    omega: np.ndarray,
    u: np.ndarray,
    valid: np.ndarray,
    level: float,
    coeff_l1: float,
    *,
    b_unit: str,
    source: str,
    r2_min: float,
    min_excitation: float,
    filter_window_s: float,
    delays_s: Sequence[float] | None,
    taus_s: Sequence[float],
) -> AxisIdentification:
    rate = 1.0 / dt
    window = max(5, int(round(filter_window_s / dt)) | 1)
    fdesc = f"Savitzky-Golay order {FILTER_ORDER}, {window} samples ({window * dt * 1e3:.1f} ms), same smoothing on the input"
    common = {"rate_hz": rate, "b_unit": b_unit, "filter": fdesc, "source": source}
    ok_u = valid & np.isfinite(u)
    if ok_u.sum() < MIN_SAMPLES:
        return _refuse(axis, f"only {int(ok_u.sum())} unsaturated samples (< {MIN_SAMPLES})", n_samples=int(ok_u.sum()), **common)
    exc = float(np.std(u[ok_u]) / max(coeff_l1 * level, 1e-12))
    if exc < min_excitation:
        return _refuse(
            axis,
            f"excitation too small on {axis} (differential std {exc:.2%} of the motor level < {min_excitation:.1%}); "
            f"fly a doublet or chirp on {axis}",
            excitation=exc,
            n_samples=int(ok_u.sum()),
            **common,
        )
    wdot = savgol(omega, window, FILTER_ORDER, 1, dt)
    u0 = np.where(np.isfinite(u), u, 0.0)
    lagged = first_order_lag(u0, dt, taus_s)
    smooth = np.vstack([savgol(row, window, FILTER_ORDER, 0, dt) for row in lagged])
    if delays_s is None:
        n_d = int(round(DELAY_MAX_S / dt))
        delays = list(range(0, n_d + 1))
    else:
        delays = sorted({int(round(d / dt)) for d in delays_s})
    bad_u = _dilate(~valid, window // 2)
    bad_y = bad_u | ~np.isfinite(wdot)
    best = None
    n = omega.size
    for d in delays:
        if d >= n - window:
            break
        rows = ~bad_y[d:] & ~bad_u[: n - d]
        y = wdot[d:][rows]
        if y.size < MIN_SAMPLES:
            continue
        ym = y.mean()
        sst = float(np.sum((y - ym) ** 2))
        if sst <= 0:
            continue
        for j, tau in enumerate(taus_s):
            x = smooth[j, : n - d][rows]
            if not np.all(np.isfinite(x)):
                fin = np.isfinite(x)
                x, yy = x[fin], y[fin]
            else:
                yy = y
            xm = x.mean()
            sxx = float(np.sum((x - xm) ** 2))
            if sxx <= 0:
                continue
            b = float(np.sum((x - xm) * (yy - yy.mean())) / sxx)
            c = float(yy.mean() - b * xm)
            res = yy - (b * x + c)
            r2 = 1.0 - float(np.sum(res**2)) / float(np.sum((yy - yy.mean()) ** 2))
            if best is None or r2 > best[0]:
                best = (r2, b, c, d * dt, float(tau), int(yy.size))
    if best is None:
        return _refuse(axis, "no delay left enough samples for a fit", excitation=exc, **common)
    r2, b, c, delay, tau, nfit = best
    fit = {"r2": r2, "delay_s": delay, "tau_s": tau, "n_samples": nfit, "excitation": exc}
    if r2 < r2_min:
        return _refuse(
            axis,
            f"fit too poor on {axis} (R^2 {r2:.2f} < {r2_min:.2f}; closed-loop or decimated data); "
            "log gyro and actuator outputs at >= 200 Hz and fly open-loop-like excitation (doublets, chirps)",
            **fit,
            **common,
        )
    if b <= 0:
        return _refuse(axis, f"wrong sign on {axis} (b = {b:.3g} <= 0): motor order or mixer description wrong", **fit, **common)
    return AxisIdentification(axis=axis, identifiable=True, b=b, disturbance=c, **fit, **common)


def identify_arrays(
    t_s: np.ndarray,
    rates_rad_s: np.ndarray,
    motors: np.ndarray,
    mixer: MixerSpec,
    axes: Sequence[str] = AXES,
    *,
    motor_t_s: np.ndarray | None = None,
    gyro_range_rad_s: float | None = None,
    min_rate_hz: float = MIN_RATE_HZ,
    r2_min: float = R2_MIN,
    min_excitation: float = MIN_EXCITATION,
    filter_window_s: float = FILTER_WINDOW_S,
    delays_s: Sequence[float] | None = None,
    taus_s: Sequence[float] = TAU_GRID_S,
    source: str = "arrays",
    method: str = "auto",
    seed: int = 0,
) -> Identification:
    """Identify b, delay, motor lag and disturbance per axis from body rates and motor outputs.

    Parameters
    ----------
    t_s : ndarray (N,)
        Gyro time stamps, s.
    rates_rad_s : ndarray (N, 3)
        Body rates p, q, r, rad/s.
    motors : ndarray (M, n)
        Motor outputs: rotor speeds in rad/s or 0..1 (``mixer.unit``).
    mixer : MixerSpec
        How motors combine into each axis' differential.
    axes : sequence of str
        Any of "roll", "pitch", "yaw".
    motor_t_s : ndarray (M,), optional
        Motor time stamps, s; default ``t_s`` (same stamps).
    gyro_range_rad_s : float, optional
        Gyro full scale; samples within 2 % of it are dropped.
    min_rate_hz, r2_min, min_excitation : float
        Refusal thresholds (defaults: module constants).
    filter_window_s : float
        Savitzky-Golay window, s.
    delays_s, taus_s : sequence of float, optional
        Grids searched, s.
    source : str
        Description of the data, kept in the result.
    method : {"auto", "derivative", "multistep"}
        ``"auto"``: derivative when gyro and actuators reach ``min_rate_hz``, else the
        multi-step prediction fit (:mod:`~sitl_bridge.flights.output_error`).
    seed : int
        Seed of the multi-step fit's bootstrap.

    Returns
    -------
    Identification
    """
    if method not in ("auto", "derivative", "multistep"):
        raise ValueError(f"method must be auto, derivative or multistep, got {method!r}")
    t = np.asarray(t_s, dtype=float)
    w = np.asarray(rates_rad_s, dtype=float).reshape(-1, 3)
    m = np.asarray(motors, dtype=float)
    m = m.reshape(m.shape[0], -1)
    mt = t if motor_t_s is None else np.asarray(motor_t_s, dtype=float)
    bad_axes = [a for a in axes if a not in AXES]
    if bad_axes:
        raise ValueError(f"unknown axis {bad_axes[0]!r}; use roll, pitch, yaw")
    if m.shape[1] != mixer.n_motors:
        raise FlightLogError(f"mixer describes {mixer.n_motors} motors but the data has {m.shape[1]}")
    if t.size < 3 or mt.size < 3:
        return Identification({a: _refuse(a, "fewer than 3 samples", source=source) for a in axes}, mixer)
    from sitl_bridge.flights.model import median_rate_hz

    g_rate = median_rate_hz(t)
    m_rate = median_rate_hz(mt)
    low = g_rate < min_rate_hz or m_rate < min_rate_hz
    if method == "multistep" or (method == "auto" and low):
        return _identify_multistep(t, w, mt, m, mixer, axes, gyro_range_rad_s, source, seed, min_excitation)
    if low:
        what = []
        if g_rate < min_rate_hz:
            what.append(f"gyro at {g_rate:.0f} Hz")
        if m_rate < min_rate_hz:
            what.append(f"actuator outputs at {m_rate:.0f} Hz")
        reason = (
            f"not identifiable: {' and '.join(what)} < {min_rate_hz:.0f} Hz needed; "
            f"log the gyro and actuator outputs at >= {min_rate_hz:.0f} Hz"
        )
        return Identification({a: _refuse(a, reason, rate_hz=min(g_rate, m_rate), source=source) for a in axes}, mixer)
    dt = 1.0 / g_rate
    # uniform grid over the gyro's span; gyro interpolated, motors held
    grid = np.arange(t[0], t[-1], dt)
    gap = np.abs(t[np.clip(np.searchsorted(t, grid), 0, t.size - 1)] - grid)
    gap = np.minimum(gap, np.abs(t[np.clip(np.searchsorted(t, grid) - 1, 0, t.size - 1)] - grid))
    valid = gap <= 2.0 * dt
    wg = np.column_stack([np.interp(grid, t, w[:, i]) for i in range(3)])
    idx = np.clip(np.searchsorted(mt, grid, side="right") - 1, 0, mt.size - 1)
    mg = m[idx]
    valid &= grid >= mt[0]
    sat = mixer.saturated(mg)
    if gyro_range_rad_s:
        sat |= np.any(np.abs(wg) >= 0.98 * gyro_range_rad_s, axis=1)
    valid &= ~sat
    forces = mixer.forces(np.where(np.isfinite(mg), mg, 0.0))
    level = float(np.mean(forces[valid])) if valid.any() else 0.0
    out = {}
    for a in axes:
        i = AXES.index(a)
        c = mixer.coefficients(a)
        u = forces @ c
        out[a] = _fit_axis(
            a,
            dt,
            wg[:, i],
            u,
            valid,
            level,
            float(np.sum(np.abs(c))),
            b_unit=mixer.input_unit.get(a, "differential"),
            source=source,
            r2_min=r2_min,
            min_excitation=min_excitation,
            filter_window_s=filter_window_s,
            delays_s=delays_s,
            taus_s=taus_s,
        )
        log.info("identify %s: %s", a, out[a].reason or f"b={out[a].b:.4g} R^2={out[a].r2:.3f}")
    return Identification(out, mixer)


def _identify_multistep(
    t: np.ndarray,
    w: np.ndarray,
    mt: np.ndarray,
    m: np.ndarray,
    mixer: MixerSpec,
    axes: Sequence[str],
    gyro_range_rad_s: float | None,
    source: str,
    seed: int,
    min_excitation: float,
) -> Identification:
    """The multi-step prediction fit per axis (see :mod:`sitl_bridge.flights.output_error`)."""
    from sitl_bridge.flights import output_error as oe
    from sitl_bridge.flights.model import median_rate_hz

    g_rate, m_rate = median_rate_hz(t), median_rate_hz(mt)
    common = {"rate_hz": g_rate, "source": source, "method": "multistep",
              "filter": f"none (gyro {g_rate:.1f} Hz; actuators {m_rate:.1f} Hz interpolated linearly)"}  # fmt: skip
    if g_rate < oe.MIN_RATE_HZ or m_rate < oe.MIN_RATE_HZ:
        reason = (f"gyro at {g_rate:.1f} Hz, actuator outputs at {m_rate:.1f} Hz: the multi-step fit needs "
                  f">= {oe.MIN_RATE_HZ:g} Hz of both")  # fmt: skip
        return Identification({a: _refuse(a, reason, **common) for a in axes}, mixer)
    sat_m = mixer.saturated(m)
    forces = mixer.forces(np.where(np.isfinite(m), m, 0.0))
    level = float(np.mean(forces[~sat_m])) if (~sat_m).any() else 0.0
    dt = 1.0 / g_rate
    # contiguous stretches of the gyro (a gap of more than 5 samples, e.g. between segments, cuts)
    cut = np.nonzero(np.diff(t) > 5.0 * dt)[0]
    bounds = np.split(np.arange(t.size), cut + 1)
    out = {}
    for a in axes:
        i = AXES.index(a)
        c = mixer.coefficients(a)
        u = forces @ c
        ok = ~sat_m
        b_unit = mixer.input_unit.get(a, "differential")
        if ok.sum() < 10:
            out[a] = _refuse(a, f"only {int(ok.sum())} unsaturated actuator samples", b_unit=b_unit, **common)
            continue
        exc = float(np.std(u[ok]) / max(float(np.sum(np.abs(c))) * level, 1e-12))
        if exc < min_excitation:
            out[a] = _refuse(a, f"excitation too small on {a} (differential std {exc:.2%} of the motor level < "
                                f"{min_excitation:.1%}); fly a doublet or chirp on {a}",
                             excitation=exc, b_unit=b_unit, **common)  # fmt: skip
            continue
        stretches = []
        for idx in bounds:
            if idx.size < 5:
                continue
            tt = t[idx]
            grid = np.arange(tt[0], tt[-1] + 1e-9, dt)
            om = np.interp(grid, tt, w[idx, i])
            j = np.clip(np.searchsorted(mt, grid, side="right") - 1, 0, mt.size - 1)
            j2 = np.clip(j + 1, 0, mt.size - 1)
            valid = ~(sat_m[j] | sat_m[j2]) & (grid >= mt[0]) & (grid <= mt[-1])
            if gyro_range_rad_s:
                valid &= np.abs(om) < 0.98 * gyro_range_rad_s
            stretches.append(oe.make_stretch(grid, om, valid, mt[ok], u[ok]))
        fit, why = oe.fit_multistep(stretches, seed=seed)
        if fit is None:
            out[a] = _refuse(a, why, excitation=exc, b_unit=b_unit, **common)
            continue
        res = {"b_ci95": fit.ci95, "horizon_s": fit.horizon_s, "rms_pred_rad_s": fit.rms_pred_rad_s, "r2": fit.r2,
               "delay_s": fit.delay_s, "tau_s": fit.tau_s, "n_samples": fit.n_horizons, "excitation": exc,
               "b_unit": b_unit}  # fmt: skip
        lo, hi = fit.ci95
        half = 0.5 * (hi - lo) if math.isfinite(lo) and math.isfinite(hi) else math.inf
        ci_text = f"95 % interval {lo:.4g}..{hi:.4g}"
        if fit.r2 < oe.R2_MIN:
            out[a] = _refuse(a, f"multi-step prediction too poor on {a} (R^2 {fit.r2:.2f} < {oe.R2_MIN:.2f} over "
                                f"{fit.horizon_s:.2f} s horizons; b {fit.b:.4g}, {ci_text})", **res, **common)  # fmt: skip
        elif fit.b <= 0:
            out[a] = _refuse(a, f"wrong sign on {a} (b = {fit.b:.3g} <= 0, {ci_text}): motor order, prop direction "
                                "or mixer description wrong", **res, **common)  # fmt: skip
        elif half > oe.MAX_REL_CI * fit.b:
            out[a] = _refuse(a, f"b poorly determined on {a} (b {fit.b:.4g}, {ci_text}: wider than "
                                f"+-{oe.MAX_REL_CI:.0%}); log the actuator outputs faster or fly more excitation",
                             **res, **common)  # fmt: skip
        else:
            out[a] = AxisIdentification(axis=a, identifiable=True, b=fit.b, disturbance=fit.disturbance, **res, **common)
        log.info("identify %s (multistep): %s", a, out[a].reason or f"b={fit.b:.4g} {ci_text} R^2={fit.r2:.3f}")
    return Identification(out, mixer)


#: trace.csv columns read by :func:`identify_trace_csv`.
TRACE_RATES = ("p_rad_s", "q_rad_s", "r_rad_s")


def identify_trace_csv(
    path: str | Path,
    axes: Sequence[str] = AXES,
    motors: str = "command",
    mixer: MixerSpec | None = None,
    **kw,
) -> Identification:
    """Identify from a ``trace.csv`` of the project's own runs.

    Parameters
    ----------
    path : str or Path
        trace.csv with ``t_s``, ``p_rad_s``.., ``motor1_rad_s``.. and ``motor1_cmd_rad_s``...
    axes : sequence of str
    motors : str
        ``"command"`` (the controller's rotor speed commands, so the rotor lag is identified)
        or ``"actual"`` (the rotor speeds, lag already applied: tau comes out near 0).
    mixer : MixerSpec, optional
        Default: the project's own mixer (:func:`~sitl_bridge.flights.model.sitl_bridge_mixer`).
    **kw
        Passed to :func:`identify_arrays`.
    """
    path = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise FlightLogError(
            f"{path}: not a readable trace.csv ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
        ) from None
    col = {n: i for i, n in enumerate(header)}
    suffix = "_cmd_rad_s" if motors == "command" else "_rad_s"
    mcols = [f"motor{i}{suffix}" for i in range(1, 5)]
    need = ["t_s", *TRACE_RATES, *mcols]
    lacking = [n for n in need if n not in col]
    if lacking:
        raise FlightLogError(f"{path}: trace.csv lacks column(s) {', '.join(lacking)}")
    mixer = mixer or sitl_bridge_mixer()
    return identify_arrays(
        data[:, col["t_s"]],
        data[:, [col[n] for n in TRACE_RATES]],
        data[:, [col[n] for n in mcols]],
        mixer,
        axes,
        source=f"{path} ({', '.join(TRACE_RATES)}; {mcols[0]}..4)",
        **kw,
    )


def _with_closed_loop(
    flight: FlightLog, axis: str, open_loop: AxisIdentification, window: tuple[float, float], mixer: MixerSpec
) -> AxisIdentification:
    """The open-loop multi-step result, or the closed-loop fit with the vehicle's own controller
    (:mod:`~sitl_bridge.flights.closed_loop`) when the open-loop one is refused for its fit."""
    from sitl_bridge.flights import closed_loop as cl

    if open_loop.identifiable or "excitation too small" in open_loop.reason:
        return open_loop
    ctrl = cl.vehicle_controller(flight, axis)
    if ctrl is None:
        return open_loop
    fit, why = cl.fit_closed_loop(flight, axis, window, mixer, ctrl)
    src = f"{flight.path} {window[0]:.1f}-{window[1]:.1f} s, closed loop with {ctrl.notes}"
    common = {"method": "closed-loop", "rate_hz": open_loop.rate_hz, "b_unit": open_loop.b_unit, "source": src,
              "excitation": open_loop.excitation,
              "filter": "none (simulated at 1 kHz, compared at the log's stamps)"}  # fmt: skip
    if fit is None:
        return _refuse(axis, f"{open_loop.reason.removeprefix('not identifiable: ')}; closed loop: {why}", **common)
    lo, hi = fit.ci95
    half = 0.5 * (hi - lo) if math.isfinite(lo) and math.isfinite(hi) else math.inf
    res = {"b_ci95": fit.ci95, "r2": fit.fit, "tau_s": fit.tau_s, "delay_s": 0.0, "n_samples": fit.n_rate + fit.n_output,
           "rms_pred_rad_s": fit.rate_rms_rad_s, "k_out": fit.k_out, **common}  # fmt: skip
    text = f"b {fit.b:.4g}, 95 % interval {lo:.4g}..{hi:.4g}, fit {fit.fit:.2f}"
    if fit.fit < cl.FIT_MIN:
        return _refuse(axis, f"{open_loop.reason.removeprefix('not identifiable: ')}; the closed loop with the vehicle's "
                             f"controller does not fit either ({text} < {cl.FIT_MIN:g})", **res)  # fmt: skip
    if not fit.b > 0:
        return _refuse(axis, f"wrong sign on {axis} in the closed-loop fit ({text})", **res)
    if half > cl.MAX_REL_CI * fit.b:
        return _refuse(axis, f"b poorly determined on {axis} in the closed-loop fit ({text}, wider than "
                             f"+-{cl.MAX_REL_CI:.0%})", **res)  # fmt: skip
    return AxisIdentification(axis=axis, identifiable=True, b=fit.b, disturbance=0.0, **res)


#: Logged PID-term series whose sum is a rate controller's output (Betaflight blackbox, FLU).
PID_TERM_SERIES = ("pid_p", "pid_i", "pid_d", "pid_f")


def _controller_output_scale(flight: FlightLog, axis: str, spans: Sequence, mixer: MixerSpec) -> float | None:
    """The logged differential per unit of the logged controller output (Betaflight's PID sum
    / 1000, FLU -> FRD): what flies the firmware's PID on a twin (``k_out``); None without PID terms."""
    terms = [flight.get(n) for n in PID_TERM_SERIES]
    terms = [t for t in terms if t is not None]
    mot = flight.get(S_MOTORS)
    if not terms or mot is None or not flight.firmware.startswith(("Betaflight", "Cleanflight")):
        return None
    i = AXES.index(axis)
    sign = (1.0, -1.0, -1.0)[i]  # Betaflight's pitch and yaw are nose down and nose left
    xs, ys = [], []
    for s in spans:
        mw = mot.window(s.start_s, s.end_s)
        if len(mw) < 10:
            continue
        ok = ~mixer.saturated(mw.values)
        out = np.zeros(len(mw))
        for t in terms:
            out += np.nan_to_num(t.at(mw.t_s)[:, i].astype(float))
        xs.append(sign * out[ok] / 1000.0)
        ys.append((mixer.forces(mw.values) @ mixer.coefficients(axis))[ok])
    if not xs:
        return None
    x, y = np.concatenate(xs), np.concatenate(ys)
    x, y = x - x.mean(), y - y.mean()
    return float(x @ y / (x @ x)) if x @ x > 0 else None


def _with_instrument(flight: FlightLog, axis: str, first: AxisIdentification, spans: Sequence,
                     mixer: MixerSpec) -> AxisIdentification:  # fmt: skip
    """The first result, or the fit with the rate setpoint as instrument
    (:mod:`~sitl_bridge.flights.instrumental`) when the first is refused for its fit and the log
    holds gyro, actuator outputs and rate setpoints at >= its ``MIN_RATE_HZ``."""
    from sitl_bridge.flights import instrumental as iv

    if first.identifiable or "excitation too small" in first.reason or "wrong sign" in first.reason:
        return first
    gyro = flight.get(S_GYRO) or flight.get(S_RATES)
    mot, sp = flight.get(S_MOTORS), flight.get(S_RATES_SP)
    if gyro is None or mot is None or sp is None or min(gyro.rate_hz, mot.rate_hz, sp.rate_hz) < iv.MIN_RATE_HZ:
        return first
    i = AXES.index(axis)
    u_all = mixer.forces(np.where(np.isfinite(mot.values), mot.values, 0.0)) @ mixer.coefficients(axis)
    sat_all = mixer.saturated(mot.values)
    pieces = []
    dt = 1.0 / gyro.rate_hz
    for s in spans:
        g = gyro.window(s.start_s, s.end_s)
        if len(g) < 10:
            continue
        cut = np.nonzero(np.diff(g.t_s) > 5.0 * dt)[0]
        for idx in np.split(np.arange(len(g)), cut + 1):
            if idx.size < 10:
                continue
            tt = g.t_s[idx]
            grid = np.arange(tt[0], tt[-1] + 1e-9, dt)
            pieces.append(iv.make_piece(grid, tt, g.values[idx, i], mot.t_s, u_all, sat_all, sp.t_s,
                                        sp.values[:, i].astype(float)))  # fmt: skip
    fit, why, diag = iv.fit_instrumental(pieces)
    lo_b, hi_b = iv.BAND_HZ
    src = (f"{flight.path} {len(spans)} in-air stretch(es): {gyro.source}; {mot.source}; instrument {sp.source}")
    common = {"method": "instrumental", "rate_hz": gyro.rate_hz, "b_unit": first.b_unit, "source": src,
              "excitation": first.excitation,
              "filter": f"band-pass {lo_b:g}-{hi_b:g} Hz (Butterworth order {iv.BAND_ORDER}, zero phase) on every "
                        "signal; rate setpoint as instrument (two-stage least squares); constant disturbance "
                        "removed by the band"}  # fmt: skip
    before = first.reason.removeprefix("not identifiable: ")
    if fit is None:
        return _refuse(axis, f"{before}; setpoint-instrumented: {why}", **common)
    lo, hi = fit.ci95
    half = 0.5 * (hi - lo) if math.isfinite(lo) and math.isfinite(hi) else math.inf
    res = {"b_ci95": fit.ci95, "r2": fit.r2, "tau_s": fit.tau_s, "delay_s": fit.delay_s, "n_samples": fit.n_samples,
           **common}  # fmt: skip
    text = (f"b {fit.b:.4g}, 95 % interval {lo:.4g}..{hi:.4g}, R^2 {fit.r2:.2f}; the setpoint explains "
            f"{fit.first_stage_r2:.0%} of the differential in {lo_b:g}-{hi_b:g} Hz")  # fmt: skip
    if fit.first_stage_r2 < iv.MIN_FIRST_STAGE_R2:
        return _refuse(axis, f"{before}; setpoint-instrumented: weak instrument on {axis} ({text}, < "
                             f"{iv.MIN_FIRST_STAGE_R2:.0%}: the differential is mostly the controller's answer to "
                             "disturbances, not to the pilot)", **res)  # fmt: skip
    if fit.r2 < iv.R2_MIN:
        return _refuse(axis, f"{before}; setpoint-instrumented: fit too poor on {axis} ({text}; R^2 < "
                             f"{iv.R2_MIN:.2f})", **res)  # fmt: skip
    if not fit.b > 0:
        return _refuse(axis, f"wrong sign on {axis} in the setpoint-instrumented fit ({text})", **res)
    if half > iv.MAX_REL_CI * fit.b:
        return _refuse(axis, f"{before}; setpoint-instrumented: b poorly determined on {axis} ({text}: wider than "
                             f"+-{iv.MAX_REL_CI:.0%})", **res)  # fmt: skip
    k_out = _controller_output_scale(flight, axis, spans, mixer)
    log.info("identify %s (instrumental): %s", axis, text)
    return AxisIdentification(axis=axis, identifiable=True, b=fit.b, disturbance=0.0, k_out=k_out, **res)


def _stretches(segs: Sequence) -> list:
    """Contiguous runs of segments merged into one Segment each (mode "segments i-j (modes)")."""
    from sitl_bridge.flights.segments import Segment

    out: list[list] = []
    for s in segs:
        if out and abs(s.start_s - out[-1][-1].end_s) < 1e-6:
            out[-1].append(s)
        else:
            out.append([s])
    merged = []
    for run in out:
        a, b = run[0], run[-1]
        modes = "/".join(dict.fromkeys(x.mode or "-" for x in run))
        label = f"segment {a.index}" if a is b else f"segments {a.index}-{b.index}"
        merged.append(Segment(a.index, a.start_s, b.end_s, f"{label} {modes}", a.control))
    return merged


def identify_flight(
    flight: FlightLog,
    axes: Sequence[str] = AXES,
    segments: Sequence | None = None,
    mixer: MixerSpec | None = None,
    **kw,
) -> Identification:
    """Identify from an imported log, over its in-air segments.

    Parameters
    ----------
    flight : FlightLog
    axes : sequence of str
    segments : sequence of Segment, optional
        Default: all in-air segments (:func:`~sitl_bridge.flights.segments.find_segments`).
    mixer : MixerSpec, optional
        Default: from the log's frame geometry (normalised outputs).
    **kw
        Passed to :func:`identify_arrays` (thresholds, ``method``); ``closed_loop=False``
        keeps a refused low-rate axis refused instead of trying the closed-loop fit with the
        vehicle's own controller (:mod:`~sitl_bridge.flights.closed_loop`); ``instrumental=False``
        skips the fit with the rate setpoint as instrument (:mod:`~sitl_bridge.flights.instrumental`),
        tried first on a refused axis when gyro, actuators and rate setpoints are logged at >= 45 Hz.

    Returns
    -------
    Identification
        Every axis refused, with the reason, when the log cannot support it (did not fly, no
        motor outputs, rates too low, ...).
    """
    from sitl_bridge.flights.segments import find_segments, in_air_windows

    def refuse_all(reason: str) -> Identification:
        return Identification({a: _refuse(a, reason, source=flight.path) for a in axes}, mixer)

    if flight.vehicle_type != "multicopter":
        return refuse_all(f"not a multicopter ({flight.vehicle_type}: {flight.vehicle_evidence})")
    segs = list(segments) if segments is not None else find_segments(flight)
    if not segs:
        return refuse_all(f"the vehicle did not fly ({in_air_windows(flight)[1]})")
    mot = flight.get(S_MOTORS)
    if mot is None:
        return refuse_all(
            f"no motor outputs in the log ({flight.why_missing(S_MOTORS) or 'missing'}); log actuator outputs at >= 200 Hz"
        )
    gyro = flight.get(S_GYRO) or flight.get(S_RATES)
    if gyro is None:
        return refuse_all("no gyro or body rates in the log")
    if mixer is None:
        if flight.frame is None:
            return refuse_all(f"frame geometry unknown ({flight.why_missing('frame geometry')})")
        mixer = flight.frame.mixer()
    if mot.values.shape[1] != mixer.n_motors:
        return refuse_all(f"{mot.values.shape[1]} motor outputs for a {mixer.n_motors}-motor frame")
    from sitl_bridge.flights.segments import Segment
    from sitl_bridge.flights.twin import split_for_validation

    closed_loop = bool(kw.pop("closed_loop", True))
    instrumental = bool(kw.pop("instrumental", True))
    results: dict[str, list[AxisIdentification]] = {a: [] for a in axes}
    spans = _stretches(segs)
    longest = max(spans, key=lambda s: s.duration_s)
    fit_w, val_w, held = split_for_validation(longest.start_s, longest.end_s)
    if held:  # the held-out end of the longest stretch is not fitted
        cut = Segment(longest.index, fit_w[0], fit_w[1], f"{longest.mode} (first {fit_w[1] - fit_w[0]:.1f} s)", longest.control)
        spans = [cut if s is longest else s for s in spans]
        longest = cut

    def done(ident: Identification) -> Identification:
        return Identification(ident.axes, ident.mixer, val_w, held)

    if min(gyro.rate_hz, mot.rate_hz) < kw.get("min_rate_hz", MIN_RATE_HZ) and kw.get("method", "auto") == "auto":
        kw = {**kw, "method": "multistep"}
    if kw.get("method") == "multistep":  # every in-air stretch (the fit sums over them)
        keep_g = np.zeros(len(gyro), dtype=bool)
        keep_m = np.zeros(len(mot), dtype=bool)
        for s in spans:
            keep_g |= (gyro.t_s >= s.start_s) & (gyro.t_s <= s.end_s)
            keep_m |= (mot.t_s >= s.start_s - 1.0 / max(mot.rate_hz, 1e-3)) & (mot.t_s <= s.end_s + 1.0 / max(mot.rate_hz, 1e-3))
        total = sum(s.duration_s for s in spans)
        src = f"{flight.path} {len(spans)} in-air stretch(es), {total:.1f} s: {gyro.source}; {mot.source}"
        if keep_g.sum() < 3 or keep_m.sum() < 3:
            return refuse_all("too few samples in the air")
        ident = identify_arrays(gyro.t_s[keep_g], gyro.values[keep_g], mot.values[keep_m], mixer, axes,
                                motor_t_s=mot.t_s[keep_m], gyro_range_rad_s=flight.gyro_range_rad_s, source=src,
                                **kw)  # fmt: skip
        if instrumental:
            ident = Identification({a: _with_instrument(flight, a, r, spans, mixer) for a, r in ident.axes.items()}, mixer)
        if not closed_loop:
            return done(ident)
        return done(Identification({a: _with_closed_loop(flight, a, r, (longest.start_s, longest.end_s), mixer)
                                    for a, r in ident.axes.items()}, mixer))  # fmt: skip
    # fit over the longest in-air stretch: segments that touch (a mode change in the air)
    # are one stretch, the dynamics do not change with the mode
    seg = longest
    g = gyro.window(seg.start_s, seg.end_s)
    mo = mot.window(seg.start_s - 1.0 / max(mot.rate_hz, 1e-3), seg.end_s)
    src = f"{flight.path} {seg.mode} ({seg.start_s:.1f}-{seg.end_s:.1f} s): {gyro.source}; {mot.source}"
    if len(g) < 3 or len(mo) < 3:
        return refuse_all(f"too few samples in segment {seg.index}")
    ident = identify_arrays(
        g.t_s, g.values, mo.values, mixer, axes, motor_t_s=mo.t_s, gyro_range_rad_s=flight.gyro_range_rad_s, source=src, **kw
    )
    for a in axes:
        r = ident.axes[a]
        results[a].append(_with_instrument(flight, a, r, spans, mixer) if instrumental else r)
    return done(Identification({a: results[a][0] for a in axes}, mixer))
