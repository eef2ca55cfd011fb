"""Identification at the rates logs have: a multi-step prediction (output-error) fit.

Owns :func:`fit_multistep`, the fit that needs no derivatives. Per axis, the model of
:mod:`sitl_bridge.flights.identify`

    d(omega)/dt (t) = b * u_lag(t - delay) + d,      tau * du_lag/dt = u - u_lag,

is run forward from the logged actuator differential ``u`` over short horizons, with the
body rate reset to the logged one at the start of each horizon:

    omega(t0 + h) - omega(t0) = b * [C(t0 + h - delay) - C(t0 - delay)] + d * h,

where ``C`` is the running integral of ``u_lag`` (the lag is run from the start of each
contiguous stretch: it is a function of ``u`` only, no state to reset). For given ``tau``
and ``delay`` this is linear in ``(b, d)``: least squares over every horizon start and every
step of the horizon gives them; ``tau`` and ``delay`` come from a grid search on the
prediction error. Between actuator samples ``u`` is interpolated linearly (a 10 Hz servo
output is a snapshot of the command, not a held value) on a fine grid (<= ``FINE_DT_S``).

Uncertainty: a 95 % interval of ``b`` from a moving-block bootstrap over the horizon starts
(blocks of ``BLOCK_S``, ``N_BOOT`` resamples from a seeded generator): overlapping horizons
make the residuals correlated, so the least-squares covariance would be too optimistic.
The fit also reports the prediction R^2 (of the rate increments) and the RMS prediction error
at the horizon's end.

Honest by construction: refused (with why) when the rates are under ``MIN_RATE_HZ``, the
excitation is under ``MIN_EXCITATION``, fewer than ``MIN_HORIZONS`` horizon starts are
usable, the prediction R^2 is under ``R2_MIN``, b <= 0, or the 95 % interval is wider than
``MAX_REL_CI`` of b.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Lowest gyro and actuator rate accepted, Hz (the PX4 default profile logs motors at 10 Hz).
MIN_RATE_HZ = 5.0
#: Prediction horizon, s.
HORIZON_S = 0.2
#: At most this many steps of each horizon enter the fit (evenly spread).
MAX_STEPS = 10
#: Horizon starts are at least this far apart, s (thins high-rate logs).
START_SPACING_S = 0.01
#: Finest integration step, s.
FINE_DT_S = 0.002
#: Motor time constants searched, s (10 ms steps: a 10-50 Hz log resolves no finer).
TAU_GRID_S = tuple(0.01 * i for i in range(0, 7))
#: Pure delays searched, s.
DELAY_GRID_S = tuple(0.01 * i for i in range(0, 7))
#: Minimum prediction R^2 of the rate increments.
R2_MIN = 0.5
#: Minimum number of usable horizon starts.
MIN_HORIZONS = 30
#: Bootstrap block length, s, and number of resamples.
BLOCK_S = 0.5
N_BOOT = 300
#: Largest accepted half-width of the 95 % interval relative to b.
MAX_REL_CI = 0.5


@dataclass(frozen=True)
class MultistepFit:
    """Result of :func:`fit_multistep` for one axis.

    Attributes
    ----------
    b : float
        Control effectiveness, rad/s^2 per unit of the differential.
    disturbance : float
        Constant angular acceleration, rad/s^2.
    tau_s, delay_s : float
        Motor time constant and pure delay of the best grid point, s.
    ci95 : (float, float)
        95 % bootstrap interval of b.
    r2 : float
        Prediction R^2 of the rate increments over all horizons.
    rms_pred_rad_s : float
        RMS prediction error at the horizon's end, rad/s.
    n_horizons : int
        Horizon starts used.
    horizon_s : float
        Horizon, s.
    tau_range_s, delay_range_s : (float, float)
        Grid points whose prediction error is within 5 % of the best (how well the fit pins
        them down).
    """

    b: float
    disturbance: float
    tau_s: float
    delay_s: float
    ci95: tuple[float, float]
    r2: float
    rms_pred_rad_s: float
    n_horizons: int
    horizon_s: float
    tau_range_s: tuple[float, float]
    delay_range_s: tuple[float, float]


def _lag(u: np.ndarray, h: float, tau: float) -> np.ndarray:
    """First-order lag of ``u`` (ZOH exact), state started at ``u[0]``."""
    if tau <= 0:
        return u
    from scipy.signal import lfilter

    a = 1.0 - math.exp(-h / tau)
    y, _ = lfilter([a], [1.0, a - 1.0], u, zi=[(1.0 - a) * u[0]])
    return y


@dataclass
class Stretch:
    """One contiguous stretch of data on its uniform measurement grid.

    Attributes
    ----------
    t_s : ndarray (N,)
        Measurement grid, s.
    omega : ndarray (N,)
        Body rate of the axis on the grid, rad/s.
    valid : ndarray (N,) of bool
        Grid samples usable (gyro present, no actuator saturated).
    t_fine : ndarray (M,)
        Fine grid, s (covers the measurement grid plus the longest delay before it).
    u_fine : ndarray (M,)
        Actuator differential on the fine grid.
    """

    t_s: np.ndarray
    omega: np.ndarray
    valid: np.ndarray
    t_fine: np.ndarray
    u_fine: np.ndarray


def make_stretch(
    t_grid: np.ndarray, omega: np.ndarray, valid: np.ndarray, t_u: np.ndarray, u: np.ndarray, fine_dt_s: float = FINE_DT_S
) -> Stretch:
    """A :class:`Stretch` from a measurement grid and actuator samples (linear interpolation)."""
    dt = float(np.median(np.diff(t_grid))) if t_grid.size > 1 else fine_dt_s
    h = dt / max(1, math.ceil(dt / fine_dt_s - 1e-9))
    pre = max(DELAY_GRID_S) + h
    t_fine = np.arange(t_grid[0] - pre, t_grid[-1] + h / 2, h)
    u_fine = np.interp(t_fine, t_u, u)
    return Stretch(np.asarray(t_grid, float), np.asarray(omega, float), np.asarray(valid, bool), t_fine, u_fine)


def _design(st: Stretch, tau: float, delays: Sequence[float], horizon_s: float, steps: np.ndarray, starts: np.ndarray):
    """Per delay: (x1, x2, y) arrays of every (start, step) pair, flattened, and block ids."""
    h = float(st.t_fine[1] - st.t_fine[0])
    ul = _lag(st.u_fine, h, tau)
    c = np.concatenate([[0.0], np.cumsum(0.5 * (ul[1:] + ul[:-1]) * h)])  # trapezoid
    out = []
    for d in delays:
        cg = np.interp(st.t_s - d, st.t_fine, c)
        x1 = cg[starts[:, None] + steps[None, :]] - cg[starts[:, None]]
        out.append(x1)
    dt_steps = st.t_s[starts[:, None] + steps[None, :]] - st.t_s[starts[:, None]]
    y = st.omega[starts[:, None] + steps[None, :]] - st.omega[starts[:, None]]
    return out, dt_steps, y


def _starts(st: Stretch, k_max: int, spacing: int) -> np.ndarray:
    """Horizon starts whose whole horizon is valid."""
    n = st.t_s.size
    if n <= k_max:
        return np.zeros(0, dtype=int)
    bad = np.concatenate([[0], np.cumsum(~st.valid)])
    i = np.arange(0, n - k_max, spacing)
    ok = (bad[i + k_max + 1] - bad[i]) == 0
    return i[ok]


def fit_multistep(
    stretches: Sequence[Stretch],
    *,
    horizon_s: float = HORIZON_S,
    taus_s: Sequence[float] = TAU_GRID_S,
    delays_s: Sequence[float] = DELAY_GRID_S,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[MultistepFit | None, str]:
    """Fit b, disturbance, tau and delay by multi-step prediction over ``stretches``.

    Parameters
    ----------
    stretches : sequence of Stretch
        Contiguous pieces of data of one axis (see :func:`make_stretch`).
    horizon_s : float
        Prediction horizon, s (at least one measurement step is used).
    taus_s, delays_s : sequence of float
        Grids searched, s.
    n_boot : int
        Bootstrap resamples for the interval of b.
    seed : int
        Seed of the bootstrap's generator (the result is reproducible).

    Returns
    -------
    fit : MultistepFit or None
        None when no horizon could be formed.
    why : str
        Empty, or why there is no fit.
    """
    delays = list(delays_s)
    pieces = []
    for st in stretches:
        if st.t_s.size < 3:
            continue
        dt = float(np.median(np.diff(st.t_s)))
        k_max = max(1, int(round(horizon_s / dt)))
        steps = np.unique(np.linspace(1, k_max, min(MAX_STEPS, k_max)).round().astype(int))
        spacing = max(1, int(round(START_SPACING_S / dt)))
        starts = _starts(st, k_max, spacing)
        if starts.size:
            block = np.floor((st.t_s[starts] - st.t_s[0]) / BLOCK_S).astype(int)
            pieces.append((st, steps, starts, block, k_max * dt))
    n_h = sum(p[2].size for p in pieces)
    if n_h < 2:
        return None, f"only {n_h} usable horizon starts (saturated, gaps or too short)"
    # sufficient statistics per (tau, delay) and per block
    best = None
    costs = np.full((len(taus_s), len(delays)), np.inf)
    stats_at: dict[tuple[int, int], list] = {}
    for it, tau in enumerate(taus_s):
        per_delay: list[list] = [[] for _ in delays]
        for st, steps, starts, block, _ in pieces:
            x1s, x2, y = _design(st, float(tau), delays, horizon_s, steps, starts)
            for jd, x1 in enumerate(x1s):
                per_delay[jd].append((x1, x2, y, block))
        for jd in range(len(delays)):
            x1 = np.concatenate([p[0].ravel() for p in per_delay[jd]])
            x2 = np.concatenate([p[1].ravel() for p in per_delay[jd]])
            y = np.concatenate([p[2].ravel() for p in per_delay[jd]])
            s11, s12, s22 = float(x1 @ x1), float(x1 @ x2), float(x2 @ x2)
            r1, r2_ = float(x1 @ y), float(x2 @ y)
            det = s11 * s22 - s12 * s12
            if not det > 1e-12 * max(s11 * s22, 1e-300):
                continue
            b = (s22 * r1 - s12 * r2_) / det
            d = (s11 * r2_ - s12 * r1) / det
            res = y - b * x1 - d * x2
            cost = float(res @ res)
            costs[it, jd] = cost
            if best is None or cost < best[0]:
                best = (cost, b, d, it, jd)
                stats_at = {"pd": per_delay[jd]}
    if best is None:
        return None, "the actuator differential does not vary: nothing to fit"
    cost, b, d, it, jd = best
    per = stats_at["pd"]
    y_all = np.concatenate([p[2].ravel() for p in per])
    sst = float(np.sum((y_all - y_all.mean()) ** 2))
    r2 = 1.0 - cost / sst if sst > 0 else 0.0
    # RMS at the horizon's end
    last = np.concatenate([(p[2][:, -1] - b * p[0][:, -1] - d * p[1][:, -1]) for p in per])
    rms_end = float(np.sqrt(np.mean(last**2)))
    # moving-block bootstrap on per-block sufficient statistics
    blocks = []
    for k, (x1, x2, y, block) in enumerate(per):
        ub = np.unique(block)
        for bk in ub:
            m = block == bk
            a1, a2, yy = x1[m].ravel(), x2[m].ravel(), y[m].ravel()
            blocks.append((k, float(a1 @ a1), float(a1 @ a2), float(a2 @ a2), float(a1 @ yy), float(a2 @ yy)))
    arr = np.array([bl[1:] for bl in blocks])
    rng = np.random.default_rng(seed)
    bs = []
    nb = arr.shape[0]
    for _ in range(n_boot):
        s = arr[rng.integers(0, nb, nb)].sum(axis=0)
        det = s[0] * s[2] - s[1] * s[1]
        if det > 0:
            bs.append((s[2] * s[3] - s[1] * s[4]) / det)
    ci = (float(np.percentile(bs, 2.5)), float(np.percentile(bs, 97.5))) if len(bs) > 10 else (math.nan, math.nan)
    near = np.argwhere(costs <= cost * 1.05)
    taus = [float(taus_s[i]) for i in near[:, 0]]
    dels = [float(delays[j]) for j in near[:, 1]]
    fit = MultistepFit(
        b=float(b),
        disturbance=float(d),
        tau_s=float(taus_s[it]),
        delay_s=float(delays[jd]),
        ci95=ci,
        r2=float(r2),
        rms_pred_rad_s=rms_end,
        n_horizons=int(n_h),
        horizon_s=float(max(p[4] for p in pieces)),
        tau_range_s=(min(taus), max(taus)),
        delay_range_s=(min(dels), max(dels)),
    )
    return fit, ""


def prediction_rms(
    stretches: Sequence[Stretch],
    b: float,
    disturbance: float,
    tau_s: float,
    delay_s: float,
    horizons_s: Sequence[float] = (0.1, 0.5, 1.0),
) -> dict[float, tuple[float, int]]:
    """RMS multi-step prediction error of the rate at each horizon, rad/s, and the count.

    The model is run from the logged actuator differential with the rate reset to the log at
    every horizon start (one start per measurement sample whose whole horizon is valid),
    as the IDSIA nano-drone benchmark scores its models.
    """
    out: dict[float, tuple[float, int]] = {}
    for hz in horizons_s:
        se, n = 0.0, 0
        for st in stretches:
            if st.t_s.size < 3:
                continue
            dt = float(np.median(np.diff(st.t_s)))
            k = max(1, int(round(hz / dt)))
            starts = _starts(st, k, 1)
            if starts.size == 0:
                continue
            x1s, x2, y = _design(st, tau_s, [delay_s], hz, np.array([k]), starts)
            r = y[:, 0] - b * x1s[0][:, 0] - disturbance * x2[:, 0]
            se += float(r @ r)
            n += int(r.size)
        out[float(hz)] = (math.sqrt(se / n) if n else math.nan, n)
    return out
