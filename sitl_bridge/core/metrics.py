"""Tracking metrics and the paper's reward (eqs. 9-12).

Two conventions, both computed from the error against the *raw* command, in radians:

* SI integrals (primary): ITAE = sum t_k |e_k| dt, ITSE = sum t_k e_k^2 dt, IAE = sum |e_k| dt
  (rectangle rule over control steps), i.e. eq. 12 in rad and s.
* Paper convention (for comparing with Tables 2-4): the same sums without dt, over 1 kHz
  samples. This is inferred from the size of the paper's numbers (../shared/NOTES.md), not
  stated by the paper: at other control rates the paper figures are resampled to 1 kHz by
  multiplying the sums by (1 kHz * dt).

Reward per step (eqs. 9-11): R1 = -||e||_2 over the three axes in radians; +5 if every axis
is within 0.5 deg, else +3 if every axis is within 1 deg; -1000 on early termination.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

BONUS_TIGHT_RAD = math.radians(0.5)
BONUS_LOOSE_RAD = math.radians(1.0)
BONUS_TIGHT = 5.0
BONUS_LOOSE = 3.0
TERMINATION_PENALTY = -1000.0
PAPER_RATE_HZ = 1000.0


class TrackingMetrics(NamedTuple):
    """ITAE (rad s^2 or paper units), ITSE (rad^2 s^2 ...), IAE of one axis."""

    itae: float
    itse: float
    iae: float

    def as_dict(self) -> dict[str, float]:
        """Plain dict for JSON."""
        return {"itae": self.itae, "itse": self.itse, "iae": self.iae}


def step_reward(e_roll_rad: float, e_pitch_rad: float, e_yaw_rad: float, terminated: bool = False) -> float:
    """Reward of one step, eqs. 9-11 (errors in rad)."""
    r = -math.sqrt(e_roll_rad * e_roll_rad + e_pitch_rad * e_pitch_rad + e_yaw_rad * e_yaw_rad)
    m = max(abs(e_roll_rad), abs(e_pitch_rad), abs(e_yaw_rad))
    if m <= BONUS_TIGHT_RAD:
        r += BONUS_TIGHT
    elif m <= BONUS_LOOSE_RAD:
        r += BONUS_LOOSE
    if terminated:
        r += TERMINATION_PENALTY
    return r


def rewards(errors_rad: np.ndarray) -> np.ndarray:
    """Vectorised :func:`step_reward` (without termination) for errors of shape (n, 3)."""
    e = np.asarray(errors_rad, dtype=float)
    r = -np.sqrt((e * e).sum(axis=1))
    m = np.abs(e).max(axis=1)
    r += np.where(m <= BONUS_TIGHT_RAD, BONUS_TIGHT, np.where(m <= BONUS_LOOSE_RAD, BONUS_LOOSE, 0.0))
    return r


def tracking_metrics(t_s: np.ndarray, e_rad: np.ndarray, dt_s: float) -> TrackingMetrics:
    """SI integrals of one axis's error: t_s and e_rad shape (n,), dt_s the step, s."""
    t = np.asarray(t_s, dtype=float)
    e = np.abs(np.asarray(e_rad, dtype=float))
    return TrackingMetrics(float((t * e).sum() * dt_s), float((t * e * e).sum() * dt_s), float(e.sum() * dt_s))


def paper_metrics(t_s: np.ndarray, e_rad: np.ndarray, dt_s: float) -> TrackingMetrics:
    """The paper's convention: sums over 1 kHz samples without dt (see module docstring)."""
    si = tracking_metrics(t_s, e_rad, dt_s)
    scale = PAPER_RATE_HZ
    return TrackingMetrics(si.itae * scale, si.itse * scale, si.iae * scale)


# --- Control effort, smoothness, saturation and sustained oscillation --------------------
#
# Tracking figures alone reward a controller that chatters: these measure what it costs the
# actuators and whether the response ever settles.

#: Lower edge of the "high-frequency" band of the motor commands, Hz.
HIGH_FREQUENCY_HZ = 10.0
#: Default settling time after the last command change before oscillation is looked for, s.
SETTLING_TIME_S = 1.0
#: Smallest amplitude that counts as a sustained oscillation, rad (0.25 deg).
OSCILLATION_MIN_AMPLITUDE_RAD = math.radians(0.25)
#: Smallest ratio of the second half's RMS to the first half's for "not decaying".
OSCILLATION_MIN_DECAY_RATIO = 0.7
#: Smallest share of the window's power within +-20 % of the dominant frequency.
OSCILLATION_MIN_PEAK_SHARE = 0.3
#: Shortest window analysed, s.
OSCILLATION_MIN_WINDOW_S = 0.5


class Oscillation(NamedTuple):
    """What remains of a response after its settling time (:func:`sustained_oscillation`).

    Attributes
    ----------
    detected : bool
        Whether the rule of :func:`sustained_oscillation` flags a sustained oscillation.
    amplitude : float
        sqrt(2) times the RMS of the detrended signal over the window's second half (the
        amplitude of a sinusoid of that RMS), in the signal's unit (rad for an angle error).
    frequency_hz : float
        Dominant frequency of the detrended window, Hz.
    decay_ratio : float
        RMS of the window's second half over its first half (1: steady, < 1: decaying).
    peak_share : float
        Share of the window's power within +-20 % of ``frequency_hz`` (1: a pure tone).
    start_s, end_s : float
        The analysed window, s.
    """

    detected: bool
    amplitude: float
    frequency_hz: float
    decay_ratio: float
    peak_share: float
    start_s: float
    end_s: float

    def as_dict(self) -> dict[str, float | bool]:
        """Plain dict for JSON."""
        return self._asdict()


def _columns(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    return a.reshape(-1, 1) if a.ndim == 1 else a


def control_rate_rms(u: np.ndarray, dt_s: float) -> np.ndarray:
    """RMS of the control's rate of change, du/dt, per column.

    Parameters
    ----------
    u : numpy.ndarray, shape (n,) or (n, k)
        Control per step (e.g. the ADRC's u per axis, N or N m; or rotor commands, rad/s).
    dt_s : float
        Control step, s.

    Returns
    -------
    numpy.ndarray, shape (k,)
        sqrt(mean(((u_{i+1} - u_i) / dt)^2)) per column, in u's unit per second (0 with
        fewer than two samples).
    """
    a = _columns(u)
    if a.shape[0] < 2:
        return np.zeros(a.shape[1])
    d = np.diff(a, axis=0) / dt_s
    return np.sqrt(np.mean(d * d, axis=0))


def band_power(x: np.ndarray, dt_s: float, low_hz: float = HIGH_FREQUENCY_HZ, high_hz: float | None = None) -> np.ndarray:
    """Power of a signal between two frequencies (Welch PSD integrated), per column.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,) or (n, k)
        Signal per step (e.g. the four rotor commands, rad/s).
    dt_s : float
        Sample step, s.
    low_hz : float
        Lower edge, Hz (10 Hz by default: "motor command power above 10 Hz").
    high_hz : float, optional
        Upper edge, Hz (default: the Nyquist frequency).

    Returns
    -------
    numpy.ndarray, shape (k,)
        Integral of the one-sided PSD over (low_hz, high_hz], in x's unit squared: the
        variance of the signal's content in that band. Welch's method, Hann segments of
        1 s (or the whole signal if shorter), 50 % overlap, mean removed per segment.
    """
    from scipy.signal import welch

    a = _columns(x)
    fs = 1.0 / dt_s
    if a.shape[0] < 8:
        return np.zeros(a.shape[1])
    nper = min(a.shape[0], max(8, int(round(fs))))
    f, p = welch(a, fs=fs, nperseg=nper, axis=0, detrend="constant")
    hi = fs / 2.0 if high_hz is None else high_hz
    m = (f > low_hz) & (f <= hi)
    df = f[1] - f[0]
    return p[m].sum(axis=0) * df


def time_at_limit(x: np.ndarray, lower: float, upper: float, tolerance: float = 0.0) -> tuple[np.ndarray, float]:
    """Fraction of the time each column spends at (or beyond) a limit, and any of them does.

    Parameters
    ----------
    x : numpy.ndarray, shape (n,) or (n, k)
        Signal per step, e.g. the rotor speed commands, rad/s.
    lower, upper : float
        The limits (e.g. 0 and 800 rad/s).
    tolerance : float
        A sample within ``tolerance`` of a limit counts as at it (same unit as x).

    Returns
    -------
    per_column : numpy.ndarray, shape (k,)
        Fraction of samples at a limit, per column.
    any_column : float
        Fraction of samples at which at least one column is at a limit.
    """
    a = _columns(x)
    at = (a <= lower + tolerance) | (a >= upper - tolerance)
    if a.shape[0] == 0:
        return np.zeros(a.shape[1]), 0.0
    return at.mean(axis=0), float(at.any(axis=1).mean())


def settled_from_s(t_s: np.ndarray, command: np.ndarray, settling_time_s: float = SETTLING_TIME_S) -> float:
    """Start of the "settled" window: the last change of the command plus the settling time, s.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time per step, s.
    command : numpy.ndarray, shape (n,)
        Command per step (a step command is piecewise constant; a sweep changes every step,
        so its window starts at its end and is empty).
    settling_time_s : float
        Time allowed to settle after the last change, s.

    Returns
    -------
    float
        t of the last step where the command differs from the step before, plus the
        settling time (the first time plus the settling time if it never changes).
    """
    t = np.asarray(t_s, dtype=float)
    c = np.asarray(command, dtype=float)
    changes = np.nonzero(np.diff(c) != 0.0)[0]
    t0 = t[changes[-1] + 1] if len(changes) else t[0]
    return float(t0 + settling_time_s)


def sustained_oscillation(
    t_s: np.ndarray,
    x: np.ndarray,
    start_s: float,
    min_amplitude: float = OSCILLATION_MIN_AMPLITUDE_RAD,
    min_decay_ratio: float = OSCILLATION_MIN_DECAY_RATIO,
    min_peak_share: float = OSCILLATION_MIN_PEAK_SHARE,
    min_window_s: float = OSCILLATION_MIN_WINDOW_S,
    end_s: float | None = None,
) -> Oscillation:
    """Amplitude and frequency of what remains of a response after it should have settled.

    Detection rule: take the samples with ``start_s <= t < end_s`` (e.g. from
    :func:`settled_from_s`, or one window of :func:`quiet_windows`),
    remove their least-squares straight line (an offset or a slow drift is not an
    oscillation), split them into two halves. The oscillation is *sustained* when all three
    hold:

    1. amplitude (sqrt(2) x RMS of the second half) >= ``min_amplitude`` (0.25 deg for an
       attitude error);
    2. it does not decay: RMS(second half) / RMS(first half) >= ``min_decay_ratio`` (0.7; a
       mode that decays with a time constant tau over a window of length W has about
       exp(-W / (2 tau)), so a ringing that dies out within the window is not flagged);
    3. it is periodic: at least ``min_peak_share`` (0.3) of the window's power lies within
       +-20 % of the dominant frequency (Hann-windowed FFT, zero-padded 8x; white noise of
       the same RMS has a small share).

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time per step, s (uniform steps).
    x : numpy.ndarray, shape (n,)
        The signal, e.g. the tracking error of one axis, rad.
    start_s : float
        Start of the window, s.
    min_amplitude, min_decay_ratio, min_peak_share : float
        Thresholds of the rule (above).
    min_window_s : float
        Shortest window analysed, s (its samples times the step); a shorter one gives
        ``detected=False`` and NaN figures.
    end_s : float, optional
        End of the window (exclusive), s; default: the end of the signal.

    Returns
    -------
    Oscillation
        The figures and the verdict.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(x, dtype=float)
    m = t >= start_s
    if end_s is not None:
        m &= t < end_s
    n = int(m.sum())
    nan = float("nan")
    end = float(t[m][-1]) if n else (float(t[-1]) if len(t) else nan)
    dt = float(np.median(np.diff(t[m]))) if n >= 2 else nan
    # the window's length is its samples times the step (n samples cover n dt seconds)
    if n < 8 or n * dt < min_window_s * (1.0 - 1e-9) or not np.all(np.isfinite(v[m])):
        return Oscillation(False, nan, nan, nan, nan, float(start_s), end)
    tw, w = t[m], v[m]
    coef = np.polyfit(tw - tw[0], w, 1)
    r = w - np.polyval(coef, tw - tw[0])
    half = n // 2
    rms1 = float(np.sqrt(np.mean(r[:half] ** 2)))
    rms2 = float(np.sqrt(np.mean(r[half:] ** 2)))
    amplitude = math.sqrt(2.0) * rms2
    decay = rms2 / rms1 if rms1 > 0.0 else (1.0 if rms2 == 0.0 else math.inf)
    nfft = 8 * int(2 ** math.ceil(math.log2(n)))
    spec = np.abs(np.fft.rfft(r * np.hanning(n), nfft)) ** 2
    f = np.fft.rfftfreq(nfft, dt)
    spec[0] = 0.0
    total = float(spec.sum())
    if total == 0.0:
        return Oscillation(False, 0.0, nan, decay, 0.0, float(tw[0]), end)
    k = int(np.argmax(spec))
    f0 = float(f[k])
    share = float(spec[(f >= 0.8 * f0) & (f <= 1.2 * f0)].sum() / total)
    detected = amplitude >= min_amplitude and decay >= min_decay_ratio and share >= min_peak_share
    return Oscillation(bool(detected), amplitude, f0, decay, share, float(tw[0]), end)


def quiet_windows(
    t_s: np.ndarray,
    command: np.ndarray,
    breaks: Sequence[tuple[float, float]] = (),
    settling_time_s: float = SETTLING_TIME_S,
) -> list[tuple[float, float]]:
    """The windows in which a response should have settled and nothing from outside acts on it.

    A sustained oscillation is the controller's own only where neither the command nor the
    world changes: a window opens ``settling_time_s`` after the start of the flight, after each
    change of the command and after the end of each break (a disturbance window, or an event
    such as a rotor loss or a gust front, given as ``(t, t)``), and closes at the next change of
    the command or the start of the next break. The response to the disturbance itself (and
    the time it needs to settle after it) is never judged.

    Parameters
    ----------
    t_s : numpy.ndarray, shape (n,)
        Time per step, s.
    command : numpy.ndarray, shape (n,)
        Command per step (a sweep changes every step: no window).
    breaks : sequence of (start_s, end_s)
        Intervals of outside action, s (``end_s == start_s`` for an instant event).
    settling_time_s : float
        Time allowed to settle after each change, s.

    Returns
    -------
    list of (start_s, end_s)
        Windows in time order; ``end_s`` exclusive (the next change, or one step after the
        last sample).
    """
    t = np.asarray(t_s, dtype=float)
    c = np.asarray(command, dtype=float)
    if len(t) == 0:
        return []
    changes = t[np.nonzero(np.diff(c) != 0.0)[0] + 1]
    starts = [float(t[0]), *map(float, changes), *(float(b[1]) for b in breaks)]
    stops = [*map(float, changes), *(float(b[0]) for b in breaks)]
    step = float(t[1] - t[0]) if len(t) > 1 else 0.0
    last = float(t[-1]) + step
    out = []
    for s0 in sorted(set(starts)):
        w0 = s0 + settling_time_s
        # the window ends at the first change or break start after its opening instant
        w1 = min([x for x in stops if x > s0] + [last])
        inside = any(b0 <= s0 < b1 for b0, b1 in breaks)  # opened during a longer break
        if w1 > w0 and not inside:
            out.append((w0, w1))
    return out


def quiet_oscillation(
    t_s: np.ndarray,
    x: np.ndarray,
    command: np.ndarray,
    breaks: Sequence[tuple[float, float]] = (),
    settling_time_s: float = SETTLING_TIME_S,
) -> Oscillation:
    """:func:`sustained_oscillation` in every window of :func:`quiet_windows`; the verdict of all.

    Returns the figures of the detected window of largest amplitude; if none is detected,
    those of the longest window long enough to judge (NaN figures if there is none).
    """
    wins = quiet_windows(t_s, command, breaks, settling_time_s)
    results = [sustained_oscillation(t_s, x, w0, end_s=w1) for w0, w1 in wins]
    hits = [o for o in results if o.detected]
    if hits:
        return max(hits, key=lambda o: o.amplitude)
    judged = [o for o in results if math.isfinite(o.amplitude)]
    if judged:
        return max(judged, key=lambda o: o.end_s - o.start_s)
    nan = float("nan")
    end = float(np.asarray(t_s)[-1]) if len(t_s) else nan
    return Oscillation(False, nan, nan, nan, nan, wins[-1][0] if wins else end, end)
