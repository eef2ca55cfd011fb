"""The recorded vehicle's own tracking: :func:`recorded_tracking`.

Owns how a log's setpoints are compared with what the vehicle did: the setpoint is held at
its previous value onto the attitude (or rate) time stamps, never interpolated; angle errors
are wrapped to (-pi, pi] before squaring; the figures say at which rate and over which
window they were made. Attitude segments compare angles per axis and the quaternion error
angle; rate segments (ACRO, manual rates, no attitude topic) compare body rates only.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from sitl_bridge.core.frames import quat_error_angle, wrap_pi_array
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.model import S_RATES, S_RATES_SP, FlightLog
from sitl_bridge.flights.segments import Segment

#: A signal whose std is under this is at noise level whatever its smoothness, deg.
NOISE_FLOOR_DEG = 0.05
#: A signal whose std is under this many times its sample-to-sample noise is at noise level.
NOISE_RATIO = 2.0


def at_noise_level(x_deg: np.ndarray) -> bool:
    """True when a sampled angle (deg) is indistinguishable from noise.

    Its std is under ``NOISE_FLOOR_DEG``, or under ``NOISE_RATIO`` times the white-noise
    level estimated from sample-to-sample differences (std(diff) / sqrt(2)): a signal that
    changes as much between two samples as over the whole window.
    """
    x = np.asarray(x_deg, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 4:
        return True
    sd = float(np.std(x))
    noise = float(np.std(np.diff(x))) / math.sqrt(2.0)
    return sd < NOISE_FLOOR_DEG or sd < NOISE_RATIO * noise


log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class AxisTracking:
    """Error statistics of one axis (deg for angles, deg/s for rates).

    Attributes
    ----------
    rms, max_abs, mean : float
        RMS, largest magnitude and mean of the wrapped error (setpoint - logged).
    """

    rms: float
    max_abs: float
    mean: float


@dataclass(frozen=True)
class TrackingResult:
    """Recorded tracking over a window.

    Attributes
    ----------
    kind : str
        ``"attitude"`` (errors in deg) or ``"rate"`` (deg/s).
    axes : dict
        Axis name -> :class:`AxisTracking`.
    quat_error_rms_deg, quat_error_max_deg : float
        Quaternion error angle (attitude only, NaN for rate), deg.
    rate_hz : float
        Samples per second actually compared in the window (n-1)/span, Hz.
    native_rate_hz : float
        Median rate of the compared (logged) series, Hz.
    n_samples : int
    start_s, end_s : float
        Window, s from the log start.
    sources : dict
        Log fields of the setpoint and of the logged response.
    """

    kind: str
    axes: dict[str, AxisTracking]
    quat_error_rms_deg: float
    quat_error_max_deg: float
    rate_hz: float
    native_rate_hz: float
    n_samples: int
    start_s: float
    end_s: float
    sources: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain dict (JSON), units in the key names."""
        u = "deg" if self.kind == "attitude" else "deg_s"
        d = {
            "kind": self.kind,
            "rate_hz": self.rate_hz,
            "native_rate_hz": self.native_rate_hz,
            "n_samples": self.n_samples,
            "window_s": [self.start_s, self.end_s],
            "sources": dict(self.sources),
        }
        for a, s in self.axes.items():
            d[a] = {f"{k}_{u}": v for k, v in asdict(s).items()}
        if self.kind == "attitude":
            d["quat_error"] = {"rms_deg": self.quat_error_rms_deg, "max_deg": self.quat_error_max_deg}
        return d


def _stats(err_deg: np.ndarray) -> AxisTracking:
    return AxisTracking(
        rms=float(np.sqrt(np.mean(err_deg**2))), max_abs=float(np.max(np.abs(err_deg))), mean=float(np.mean(err_deg))
    )


def recorded_tracking(
    flight: FlightLog,
    segment: Segment | None = None,
    window: tuple[float, float] | None = None,
    kind: str | None = None,
) -> TrackingResult:
    """How well the recorded vehicle tracked its own setpoints.

    Parameters
    ----------
    flight : FlightLog
    segment : Segment, optional
        Window and control kind; default the whole log (or ``window``).
    window : (float, float), optional
        Explicit window, s from the log start (overrides the segment's).
    kind : str, optional
        ``"attitude"`` or ``"rate"``; default the segment's control (attitude without one).

    Returns
    -------
    TrackingResult

    Raises
    ------
    FlightLogError
        When the log lacks the setpoint or the response needed, or the window holds fewer
        than two samples.
    """
    if window is not None:
        t0, t1 = window
    elif segment is not None:
        t0, t1 = segment.start_s, segment.end_s
    else:
        t0, t1 = 0.0, flight.duration_s
    kind = kind or (segment.control if segment is not None else "attitude")
    if kind == "attitude":
        att = flight.attitude_euler()
        sp = flight.setpoint_euler()
        if att is None:
            raise FlightLogError(f"{flight.path}: no attitude in the log ({flight.why_missing('attitude_q') or 'missing'})")
        if sp is None:
            raise FlightLogError(f"{flight.path}: no attitude setpoint in the log")
        m = (att.t_s >= t0) & (att.t_s <= t1) & (att.t_s >= sp.t_s[0])
        t = att.t_s[m]
        if t.size < 2:
            raise FlightLogError(f"{flight.path}: fewer than 2 attitude samples in {t0:.2f}..{t1:.2f} s")
        err = np.degrees(wrap_pi_array(sp.at(t) - att.values[m]))
        q_sp = flight.setpoint_quaternion()
        q = flight.attitude_quaternion()
        qe = np.degrees(quat_error_angle(q_sp.at(t), q.values[(q.t_s >= t0) & (q.t_s <= t1) & (q.t_s >= sp.t_s[0])]))
        qrms, qmax = float(np.sqrt(np.mean(qe**2))), float(np.max(qe))
        native = att.rate_hz
        sources = {"setpoint": sp.source, "logged": att.source}
    elif kind == "rate":
        r = flight.get(S_RATES)
        rsp = flight.get(S_RATES_SP)
        if r is None or rsp is None:
            raise FlightLogError(f"{flight.path}: rate tracking needs body rates and a rate setpoint")
        m = (r.t_s >= t0) & (r.t_s <= t1) & (r.t_s >= rsp.t_s[0])
        t = r.t_s[m]
        if t.size < 2:
            raise FlightLogError(f"{flight.path}: fewer than 2 rate samples in {t0:.2f}..{t1:.2f} s")
        err = np.degrees(rsp.at(t) - r.values[m])
        qrms = qmax = math.nan
        native = r.rate_hz
        sources = {"setpoint": rsp.source, "logged": r.source}
    else:
        raise ValueError(f"kind must be 'attitude' or 'rate', got {kind!r}")
    rate = float((t.size - 1) / (t[-1] - t[0])) if t[-1] > t[0] else 0.0
    axes = {a: _stats(err[:, i]) for i, a in enumerate(AXES)}
    return TrackingResult(kind, axes, qrms, qmax, rate, float(native), int(t.size), float(t[0]), float(t[-1]), sources)
