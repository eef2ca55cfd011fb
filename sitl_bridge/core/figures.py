"""The figures of a run's summary, computed a chunk of the trace at a time.

Every figure of ``summary.json`` that comes from the trace (tracking integrals, the reward,
control effort, sustained oscillation) is a sum, a count or a bounded window, so a flight of
any length is summarised in memory bounded by the chunk size and :data:`OSCILLATION_MAX_WINDOW_S`
(``up`` reads its row files a chunk at a time). Fed the whole trace as one chunk, every figure
is bit for bit what :mod:`sitl_bridge.core.metrics` gives on the whole arrays; fed in chunks,
the same to float rounding (sums added in another order).

The one rule that a bounded memory changes: the oscillation is judged over the settled
window's last :data:`OSCILLATION_MAX_WINDOW_S` at most (the same for every run; every
scenario shipped is far shorter, so only long ``up`` flights see the cap).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sitl_bridge.core.metrics import (
    PAPER_RATE_HZ,
    SETTLING_TIME_S,
    Oscillation,
    TrackingMetrics,
    quiet_oscillation,
    rewards,
)

#: Longest stretch after settling that :meth:`FlightFigures.oscillation` looks at, s: the last
#: minute of an hour's flight (memory: rate x this x 4 floats, plus its FFT, 8x zero-padded).
OSCILLATION_MAX_WINDOW_S = 60.0
#: Lower edge of the band of "motor command power", Hz (as ``core.metrics.band_power``'s default).
MOTOR_BAND_LOW_HZ = 10.0
#: Fewest steps for which effort figures are given (fewer: NaN).
EFFORT_MIN_STEPS = 16


class _Welch:
    """Welch's PSD (``scipy.signal.welch`` as ``core.metrics.band_power`` calls it) of a signal fed in chunks.

    The segments (Hann, ``nperseg`` samples, 50 % overlap, mean removed per segment) depend on
    the signal's length only through their count, so each chunk's complete segments are given
    to ``welch`` as one piece and the pieces' means are averaged, weighted by segment count.
    """

    def __init__(self, n_total: int, dt_s: float, n_columns: int) -> None:
        self.fs = 1.0 / dt_s
        self.nper = min(n_total, max(8, int(round(self.fs))))
        self.step = self.nper - self.nper // 2
        self.n_columns = n_columns
        self._buf = np.zeros((0, n_columns))
        self._sum: np.ndarray | None = None
        self._only: np.ndarray | None = None  # the one piece's PSD (bit-equal to welch of the whole)
        self._pieces = 0
        self.segments = 0
        self.f: np.ndarray | None = None

    def add(self, x: np.ndarray) -> None:
        from scipy.signal import welch

        buf = np.concatenate([self._buf, x]) if len(self._buf) else x
        if self.nper < 1 or len(buf) < self.nper:
            self._buf = buf
            return
        m = (len(buf) - (self.nper - self.step)) // self.step
        length = (m - 1) * self.step + self.nper
        f, p = welch(buf[:length], fs=self.fs, nperseg=self.nper, axis=0, detrend="constant")
        self.f = f
        self._pieces += 1
        if self._pieces == 1:
            self._only = p
        else:
            if self._sum is None:
                self._sum = self._only * self.segments
            self._sum += p * m
        self.segments += m
        self._buf = buf[m * self.step :].copy()

    def psd(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(frequencies Hz, mean PSD per column) or None if no segment was complete."""
        if self._pieces == 0:
            return None
        p = self._only if self._pieces == 1 else self._sum / self.segments
        return self.f, p


class FlightFigures:
    """The trace figures of a run's summary, fed a chunk of steps at a time (:meth:`add`).

    Parameters
    ----------
    n_steps : int
        Steps the whole trace will have (fixes the Welch segment length, as for the whole trace).
    dt_s : float
        Control step, s.
    commanded_axes : sequence of int
        Axes (0 roll, 1 pitch, 2 yaw) whose tracking is figured.
    rotor_max_rad_s : float
        Top rotor speed, rad/s (time at a motor limit).
    max_window_s : float
        Oscillation window cap, s (:data:`OSCILLATION_MAX_WINDOW_S`).
    """

    def __init__(
        self,
        n_steps: int,
        dt_s: float,
        commanded_axes: Sequence[int],
        rotor_max_rad_s: float,
        max_window_s: float = OSCILLATION_MAX_WINDOW_S,
    ) -> None:
        self.n_planned = int(n_steps)
        self.dt_s = float(dt_s)
        self.axes = tuple(commanded_axes)
        self.rotor_max_rad_s = float(rotor_max_rad_s)
        self.n = 0
        self._sums = {i: [0.0, 0.0, 0.0] for i in self.axes}  # sum t|e|, sum t e^2, sum |e|
        self._reward = 0.0
        self._u_finite = True
        self._du2: np.ndarray | None = None
        self._last_u: np.ndarray | None = None
        self._at_limit = 0
        self._welch = _Welch(self.n_planned, self.dt_s, 4)
        self._t0 = math.nan
        self._last_cmd: np.ndarray | None = None
        self._change_t = {i: math.nan for i in self.axes}  # t of the step after the last command change
        self._tail_rows = max(8, int(math.ceil(max_window_s / self.dt_s)))
        self._tail: list[tuple[np.ndarray, np.ndarray]] = []
        self._tail_n = 0

    def add(self, t_s: np.ndarray, errors_rad: np.ndarray, commands_rad: np.ndarray, u: np.ndarray, motors: np.ndarray) -> None:
        """Take the next steps.

        Parameters
        ----------
        t_s : ndarray, shape (m,)
            Time per step, s.
        errors_rad : ndarray, shape (m, 3)
            Command minus attitude per axis, rad (yaw wrapped).
        commands_rad : ndarray, shape (m, 3)
            Raw command per axis, rad.
        u : ndarray, shape (m, 3)
            Applied control per axis (roll, pitch N; yaw N m).
        motors : ndarray, shape (m, 4)
            Rotor speed commands, rad/s.
        """
        m = len(t_s)
        if m == 0:
            return
        t = np.asarray(t_s, dtype=float)
        for i in self.axes:
            e = np.abs(np.asarray(errors_rad[:, i], dtype=float))
            s = self._sums[i]
            s[0] += (t * e).sum()
            s[1] += (t * e * e).sum()
            s[2] += e.sum()
        self._reward += float(rewards(errors_rad).sum())
        # effort: du/dt across the chunk boundary too
        ua = np.asarray(u, dtype=float)
        self._u_finite = self._u_finite and bool(np.all(np.isfinite(ua)))
        withprev = np.concatenate([self._last_u, ua]) if self._last_u is not None else ua
        if len(withprev) >= 2:
            d = np.diff(withprev, axis=0) / self.dt_s
            sq = (d * d).sum(axis=0)
            self._du2 = sq if self._du2 is None else self._du2 + sq
        self._last_u = ua[-1:].copy()
        mo = np.asarray(motors, dtype=float)
        tol = 1e-6
        at = (mo <= 0.0 + tol) | (mo >= self.rotor_max_rad_s - tol)
        self._at_limit += int(at.any(axis=1).sum())
        self._welch.add(mo)
        # the settled window: last command change per axis
        if self.n == 0:
            self._t0 = float(t[0])
        c = np.asarray(commands_rad, dtype=float)
        withprev = np.concatenate([self._last_cmd, c]) if self._last_cmd is not None else c
        offset = 1 if self._last_cmd is not None else 0  # withprev row j+1 is this chunk's row j + 1 - offset
        for i in self.axes:
            changes = np.nonzero(np.diff(withprev[:, i]) != 0.0)[0]
            if len(changes):
                self._change_t[i] = float(t[changes[-1] + 1 - offset])
        self._last_cmd = c[-1:].copy()
        # the oscillation window's candidates: the last rows only
        self._tail.append((t.copy(), np.array(errors_rad, dtype=float), c.copy()))  # copies: a chunk's rows are not kept alive
        self._tail_n += m
        while len(self._tail) > 1 and self._tail_n - len(self._tail[0][0]) >= self._tail_rows:
            self._tail_n -= len(self._tail.pop(0)[0])
        self.n += m

    # -- the figures ----------------------------------------------------------------------

    def metrics(self) -> dict[int, TrackingMetrics]:
        """SI ITAE/ITSE/IAE per commanded axis (``core.metrics.tracking_metrics``)."""
        dt = self.dt_s
        return {i: TrackingMetrics(float(s[0] * dt), float(s[1] * dt), float(s[2] * dt)) for i, s in self._sums.items()}

    def paper_metrics(self) -> dict[int, TrackingMetrics]:
        """The paper's convention per commanded axis (``core.metrics.paper_metrics``)."""
        k = PAPER_RATE_HZ
        return {i: TrackingMetrics(m.itae * k, m.itse * k, m.iae * k) for i, m in self.metrics().items()}

    def reward_sum(self) -> float:
        """Sum of the per-step rewards (eqs. 9-11), no weighting, no termination penalty."""
        return self._reward

    def effort(self, axes_names: Sequence[str]) -> dict:
        """RMS du/dt per axis, motor power above 10 Hz, time at a motor limit (``RunResult.effort``)."""
        nan = math.nan
        if self.n < EFFORT_MIN_STEPS or not self._u_finite:
            return {"du_dt_rms": {a: nan for a in axes_names}, "motor_power_above_10hz": nan, "time_at_motor_limit": nan}
        rate = np.sqrt(self._du2 / (self.n - 1))
        psd = self._welch.psd()
        if psd is None:
            power = 0.0
        else:
            f, p = psd
            band = f > MOTOR_BAND_LOW_HZ
            df = f[1] - f[0]
            power = float((p[band].sum(axis=0) * df).sum())
        return {
            "du_dt_rms": {a: float(rate[i]) for i, a in enumerate(axes_names)},
            "motor_power_above_10hz": power,
            "time_at_motor_limit": float(self._at_limit) / self.n,
        }

    def settled_from_s(self, axis: int) -> float:
        """Start of the settled window of an axis, s (``core.metrics.settled_from_s``)."""
        t0 = self._change_t[axis]
        return float((self._t0 if math.isnan(t0) else t0) + SETTLING_TIME_S)

    def oscillation(self, axis: int, breaks_s: Sequence[tuple[float, float]] = ()) -> Oscillation:
        """Sustained oscillation of an axis in its quiet windows (``core.metrics.quiet_oscillation``:
        settled after each command change, outside each break of ``breaks_s``), over at most the
        window cap's last steps.

        A flight no longer than the cap is judged whole, exactly as ``quiet_oscillation`` of its
        trace. Of a longer one the last :data:`OSCILLATION_MAX_WINDOW_S` are judged, with a window
        opening no earlier than the settling time after the last command change before them.
        """
        if not self._tail:
            return quiet_oscillation(np.zeros(0), np.zeros(0), np.zeros(0), breaks_s)
        if len(self._tail) == 1:
            t, e, c = self._tail[0]
        else:
            t = np.concatenate([p[0] for p in self._tail])
            e = np.concatenate([p[1] for p in self._tail])
            c = np.concatenate([p[2] for p in self._tail])
        breaks = tuple(breaks_s)
        if len(t) > self._tail_rows:
            t, e, c = t[-self._tail_rows :], e[-self._tail_rows :], c[-self._tail_rows :]
            # the tail starts mid-flight: its first window opens when the last change before it
            # has settled, not a settling time after the tail's first row (an instant break there)
            x = max(float(t[0]), self.settled_from_s(axis)) - SETTLING_TIME_S
            breaks = breaks + ((x, x),)
        return quiet_oscillation(t, e[:, axis], c[:, axis], breaks)
