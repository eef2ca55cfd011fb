"""Closed-loop identification with the pilot's rate setpoint as instrument: :func:`fit_instrumental`.

Why: in a log flown by a rate controller (a Betaflight acro flight), the actuator
differential ``u`` is mostly the controller's answer to the rate itself. At low frequency the
PID cancels disturbances (its I term against trims, thrust asymmetry, propwash), at high
frequency it feeds gyro noise back through the D term: both make ``u`` correlated with the
equation error, and least squares of d(omega)/dt on ``u`` is biased (on the shipped
Betaflight logs the gain from ``u`` to d(omega)/dt measured by cross-spectra grows 5-10x
from 1 Hz to 20-40 Hz, and the derivative fit gives R^2 0.34-0.47). The pilot's rate
setpoint is outside the loop: it moves ``u`` but is not driven by the disturbance or the
noise. It is the textbook instrument (two-stage least squares).

Model, per axis, band-limited (``BAND_HZ``, zero-phase Butterworth of order ``BAND_ORDER``
applied alike to every signal, so b is unchanged and the constant disturbance drops out):

    y(t) = d/dt omega_f(t) = b * x(t),    x(t) = [lag_tau(u)]_f (t - delay),

instruments ``z(t - k)`` for ``k`` in ``INSTRUMENT_LAGS_S`` of the band-limited setpoint and
of its derivative. For each ``(tau, delay)`` of the grids, ``x`` is projected on the
instruments (first stage), and ``b = <x_hat, y> / <x_hat, x>`` (second stage); the pair
with the smallest second-stage residual ``|y - b x_hat|^2`` wins.

Uncertainty: a 95 % interval of b from a moving-block bootstrap (blocks of ``BLOCK_S``) of
the 2SLS sufficient statistics, widened to every b of the grid pairs whose criterion is within
``NEAR_BEST`` of the best (the lag-delay trade-off is part of what is not known).

Refused (with why) when the rates are under ``MIN_RATE_HZ``, there are fewer than
``MIN_SAMPLES`` usable samples, the setpoint explains less than ``MIN_FIRST_STAGE_R2`` of the
band-limited differential (a weak instrument), the second-stage R^2 is under ``R2_MIN``,
b <= 0, or the interval is wider than ``MAX_REL_CI`` of b.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Band of the fit, Hz (the top fits under a 50 Hz log's Nyquist frequency).
BAND_HZ = (1.0, 20.0)
#: Order of the Butterworth band-pass (applied forward and backward: zero phase).
BAND_ORDER = 2
#: Lowest gyro, actuator and setpoint rate, Hz (the band's top must be under Nyquist).
MIN_RATE_HZ = 45.0
#: Lags of the instruments, s (the setpoint leads the differential and the rate).
INSTRUMENT_LAGS_S = (0.0, 0.02, 0.04, 0.06, 0.08, 0.1)
#: Motor time constants searched, s.
TAU_GRID_S = tuple(0.005 * i for i in range(0, 11))
#: Pure delays searched, s.
DELAY_GRID_S = tuple(0.0025 * i for i in range(0, 13))
#: Samples dropped at each end of a contiguous stretch (filter transients), s.
EDGE_S = 0.5
#: Samples within this time of a saturated actuator sample are dropped, s.
SAT_REACH_S = 0.05
#: Shortest contiguous stretch used, s.
MIN_STRETCH_S = 2.0
#: Minimum usable samples.
MIN_SAMPLES = 500
#: First stage: minimum share of the band-limited differential the setpoint explains.
MIN_FIRST_STAGE_R2 = 0.3
#: Second stage: minimum R^2 of d(omega)/dt explained by b x the setpoint-driven differential.
R2_MIN = 0.5
#: Largest accepted half-width of the 95 % interval relative to b.
MAX_REL_CI = 0.25
#: The band-limited signals are compared on a grid of at most this rate, Hz (every q-th sample:
#: nothing above ``BAND_HZ[1]`` is left, the fit's cost falls q-fold).
FIT_RATE_HZ = 250.0
#: Bootstrap block length, s, and number of resamples.
BLOCK_S = 0.5
N_BOOT = 300
#: Grid pairs whose criterion is within this fraction of the best widen the interval.
NEAR_BEST = 0.02


@dataclass(frozen=True)
class InstrumentalFit:
    """Result of :func:`fit_instrumental` for one axis.

    Attributes
    ----------
    b : float
        Control effectiveness, rad/s^2 per unit of the differential.
    tau_s, delay_s : float
        Motor time constant and pure delay of the best grid pair, s.
    ci95 : (float, float)
        95 % interval of b (bootstrap, widened to the near-best grid pairs).
    r2 : float
        Second-stage R^2 of the band-limited d(omega)/dt.
    first_stage_r2 : float
        Share of the band-limited differential the setpoint explains.
    n_samples : int
        Samples used.
    rate_hz : float
        Grid rate, Hz.
    b_near_best : (float, float)
        Range of b over the near-best grid pairs.
    """

    b: float
    tau_s: float
    delay_s: float
    ci95: tuple[float, float]
    r2: float
    first_stage_r2: float
    n_samples: int
    rate_hz: float
    b_near_best: tuple[float, float]


@dataclass
class Piece:
    """One contiguous stretch on a uniform grid: rate, differential, setpoint, usable samples."""

    t_s: np.ndarray
    omega: np.ndarray
    u: np.ndarray
    sp: np.ndarray
    valid: np.ndarray


def make_piece(t_grid: np.ndarray, t_w: np.ndarray, w: np.ndarray, t_u: np.ndarray, u: np.ndarray,
               sat: np.ndarray, t_sp: np.ndarray, sp: np.ndarray) -> Piece:
    """A :class:`Piece` on ``t_grid``: rate and setpoint interpolated, differential held, saturation
    (any motor at a limit, held like the differential) and its reach dropped."""  # fmt: skip
    g = np.asarray(t_grid, float)
    om = np.interp(g, t_w, w)
    j = np.clip(np.searchsorted(t_u, g, side="right") - 1, 0, max(t_u.size - 1, 0))
    ug = np.asarray(u, float)[j]
    bad = np.asarray(sat, bool)[j] | (g < t_u[0]) | ~np.isfinite(ug)
    s = np.interp(g, t_sp, sp)
    dt = float(np.median(np.diff(g))) if g.size > 1 else 1.0
    reach = int(round(SAT_REACH_S / dt))
    if reach and bad.any():
        bad = np.convolve(bad.astype(float), np.ones(2 * reach + 1), mode="same") > 0
    return Piece(g, om, np.where(np.isfinite(ug), ug, 0.0), s, ~bad)


def _lag(u: np.ndarray, dt: float, tau: float) -> np.ndarray:
    if tau <= 0:
        return u
    from scipy.signal import lfilter

    a = 1.0 - math.exp(-dt / tau)
    return lfilter([a], [1.0, a - 1.0], u, zi=[(1.0 - a) * u[0]])[0]


def _shift_at(x: np.ndarray, pos: np.ndarray, dt: float, d_s: float) -> np.ndarray:
    """``x(t - d_s)`` at the sample positions ``pos`` (linear interpolation; the first value
    held before the start)."""
    if d_s <= 0:
        return x[pos.astype(np.intp)]
    return np.interp(pos - d_s / dt, np.arange(x.size, dtype=float), x)


def fit_instrumental(
    pieces: Sequence[Piece],
    *,
    band_hz: tuple[float, float] = BAND_HZ,
    taus_s: Sequence[float] = TAU_GRID_S,
    delays_s: Sequence[float] = DELAY_GRID_S,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> tuple[InstrumentalFit | None, str, dict]:
    """Fit b, tau and delay of one axis by two-stage least squares with the setpoint as instrument.

    Parameters
    ----------
    pieces : sequence of Piece
        Contiguous stretches of one axis (:func:`make_piece`), all on grids of one rate.
    band_hz : (float, float)
        Band of the fit, Hz.
    taus_s, delays_s : sequence of float
        Grids searched, s.
    n_boot : int
        Bootstrap resamples.
    seed : int
        Seed of the bootstrap's generator.

    Returns
    -------
    fit : InstrumentalFit or None
        None when no fit could be formed (``why`` says why).
    why : str
        Empty, or the reason.
    diag : dict
        ``first_stage_r2``, ``r2``, ``b``, ``n_samples`` when computed (what a refusal reports).
    """
    from scipy.signal import butter, sosfiltfilt

    use = [p for p in pieces if p.t_s.size > 2 and p.t_s[-1] - p.t_s[0] >= MIN_STRETCH_S]
    if not use:
        return None, f"no contiguous stretch of {MIN_STRETCH_S:g} s or more", {}
    dt = float(np.median(np.diff(use[0].t_s)))
    rate = 1.0 / dt
    if rate < MIN_RATE_HZ:
        return None, f"log at {rate:.1f} Hz: the setpoint-instrumented fit needs >= {MIN_RATE_HZ:g} Hz", {}
    sos = butter(BAND_ORDER, band_hz, btype="bandpass", fs=rate, output="sos")
    edge = int(round(EDGE_S / dt))
    lags = sorted({int(round(k / dt)) for k in INSTRUMENT_LAGS_S})
    kmax = max(lags)
    q = max(1, int(rate / FIT_RATE_HZ + 1e-6))
    ys, zs, keeps, blocks, lagged_src = [], [], [], [], []
    for ip, p in enumerate(use):
        n = p.t_s.size
        if n <= 2 * edge + kmax + 10:
            continue
        y = np.gradient(sosfiltfilt(sos, p.omega), dt)
        zf = sosfiltfilt(sos, p.sp)
        zd = np.gradient(zf, dt)
        cols = []
        for k in lags:
            for z in (zf, zd):
                c = np.empty(n)
                c[k:] = z[: n - k]
                c[:k] = z[0]
                cols.append(c)
        keep = p.valid.copy()
        keep[: edge + kmax] = False
        keep[n - edge :] = False
        keep[np.arange(n) % q != 0] = False
        if keep.sum() == 0:
            continue
        ys.append(y[keep])
        zs.append(np.column_stack(cols)[keep])
        keeps.append(keep)
        blocks.append(ip * 1_000_000 + np.floor((p.t_s[keep] - p.t_s[0]) / BLOCK_S).astype(np.int64))
        lagged_src.append(p)
    positions = [np.nonzero(k)[0].astype(float) for k in keeps]
    n_use = int(sum(y.size for y in ys))
    if n_use < MIN_SAMPLES:
        return None, f"only {n_use} usable samples (< {MIN_SAMPLES}) after saturation and filter edges", {}
    Y = np.concatenate(ys)
    Z = np.vstack(zs)
    B = np.concatenate(blocks)
    zscale = np.sqrt(np.mean(Z * Z, axis=0))
    zscale[zscale == 0] = 1.0
    Z = Z / zscale
    ZtZ = Z.T @ Z
    try:
        L = np.linalg.cholesky(ZtZ + 1e-9 * np.trace(ZtZ) / ZtZ.shape[0] * np.eye(ZtZ.shape[0]))
    except np.linalg.LinAlgError:
        return None, "the setpoint does not vary in the band: no instrument", {}
    syy = float(Y @ Y)
    zy = np.einsum("i,ij->j", Y, Z)
    best = None
    grid = np.full((len(taus_s), len(delays_s)), np.inf)
    bs_grid = np.full_like(grid, np.nan)
    for it, tau in enumerate(taus_s):
        xl = [sosfiltfilt(sos, _lag(p.u, dt, float(tau))) for p in lagged_src]
        for jd, d in enumerate(delays_s):
            X = np.concatenate([_shift_at(x, pos, dt, float(d)) for x, pos in zip(xl, positions, strict=True)])
            # in the instruments' space: x_hat = Z c with c = (Z'Z)^-1 Z'x, so x_hat.x = x_hat.x_hat
            # = c.Z'x and x_hat.y = c.Z'y; Z'x by einsum's own loop (a tall BLAS product spins
            # threads on a loaded machine: 13 ms against 0.2 ms here)
            zx = np.einsum("i,ij->j", X, Z)
            coef = np.linalg.solve(L.T, np.linalg.solve(L, zx))
            den = float(coef @ zx)
            if not abs(den) > 0:
                continue
            b = float(coef @ zy) / den
            cost = syy - 2.0 * b * float(coef @ zy) + b * b * den
            grid[it, jd] = cost
            bs_grid[it, jd] = b
            if best is None or cost < best[0]:
                xx = float(np.einsum("i,i->", X, X))
                best = (cost, b, it, jd, X, den / xx if xx > 0 else 0.0)
    if best is None:
        return None, "the actuator differential does not vary in the band: nothing to fit", {}
    cost, b, it, jd, X, fs_r2 = best
    r2 = 1.0 - cost / syy if syy > 0 else 0.0
    diag = {"first_stage_r2": fs_r2, "r2": r2, "b": b, "n_samples": n_use}
    # moving-block bootstrap of the 2SLS statistics at the best pair
    ub, inv = np.unique(B, return_inverse=True)
    nb = ub.size
    k = Z.shape[1]
    szz = np.zeros((nb, k, k))
    szx = np.zeros((nb, k))
    szy = np.zeros((nb, k))
    np.add.at(szz, inv, Z[:, :, None] * Z[:, None, :])
    np.add.at(szx, inv, Z * X[:, None])
    np.add.at(szy, inv, Z * Y[:, None])
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(n_boot):
        pick = rng.integers(0, nb, nb)
        a, zx, zy = szz[pick].sum(0), szx[pick].sum(0), szy[pick].sum(0)
        try:
            w = np.linalg.solve(a, zx)
        except np.linalg.LinAlgError:
            continue
        den = float(w @ zx)
        if den > 0:
            boots.append(float(w @ zy) / den)
    near = bs_grid[np.isfinite(grid) & (grid <= cost * (1.0 + NEAR_BEST))]
    lo_n, hi_n = float(np.min(near)), float(np.max(near))
    if len(boots) > 10:
        lo, hi = float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))
        ci = (min(lo, lo_n), max(hi, hi_n))
    else:
        ci = (math.nan, math.nan)
    fit = InstrumentalFit(b=b, tau_s=float(taus_s[it]), delay_s=float(delays_s[jd]), ci95=ci, r2=float(r2),
                          first_stage_r2=float(fs_r2), n_samples=n_use, rate_hz=rate,
                          b_near_best=(lo_n, hi_n))  # fmt: skip
    return fit, "", diag
