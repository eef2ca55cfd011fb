"""In-air segments of a flight: :func:`in_air_windows` and :func:`find_segments`.

Owns the decision "when did this vehicle fly, in which mode, under which kind of control":

1. in-air windows from the land detector (``landed`` False) when the log has one;
2. else armed and collective thrust above ``HOVER_FRACTION`` of hover (hover from the
   firmware's hover parameter, else the median thrust while armed);
3. else the vehicle is "not flying" (no windows);

windows shorter than ``MIN_SEGMENT_S`` are dropped, then each window is split at flight mode
changes. A segment is ``"rate"`` controlled when its mode is a rate mode of the firmware
(ACRO, RATTITUDE, ...) or when the log has no attitude topic, else ``"attitude"``: a rate
segment gets rate comparisons only.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from sitl_bridge.flights.model import S_ARMED, S_LANDED, S_MODE, S_THRUST_SP, FlightLog, hold_indices

log = logging.getLogger(__name__)

#: Fraction of hover thrust above which an armed vehicle without land detector counts as flying.
HOVER_FRACTION = 0.5
#: Segments and windows shorter than this are dropped, s.
MIN_SEGMENT_S = 1.0
#: Gaps shorter than this between two in-air windows are bridged, s.
MERGE_GAP_S = 0.5


@dataclass(frozen=True)
class Segment:
    """A stretch of flight in one mode.

    Attributes
    ----------
    index : int
        0-based position in the flight.
    start_s, end_s : float
        Window, s from the log start.
    mode : str
        Flight mode name ("" when the log has no mode).
    control : str
        ``"attitude"`` or ``"rate"``.
    """

    index: int
    start_s: float
    end_s: float
    mode: str
    control: str

    @property
    def duration_s(self) -> float:
        """Length, s."""
        return self.end_s - self.start_s

    def to_dict(self) -> dict:
        """Plain dict (JSON)."""
        return asdict(self)


def _runs(t: np.ndarray, flag: np.ndarray, t_end: float) -> list[tuple[float, float]]:
    """Intervals where a previous-value-held boolean step signal is True."""
    out = []
    start = None
    for ti, f in zip(t, flag):
        if f and start is None:
            start = float(ti)
        elif not f and start is not None:
            out.append((start, float(ti)))
            start = None
    if start is not None:
        out.append((start, float(t_end)))
    return out


def _merge(w: list[tuple[float, float]], gap: float, min_len: float) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(w):
        if out and a - out[-1][1] <= gap:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out if b - a >= min_len]


def hover_estimate(flight: FlightLog) -> tuple[float | None, str]:
    """Hover thrust 0..1 and where it came from (parameter, or median thrust while armed)."""
    if flight.hover_thrust is not None and flight.hover_thrust > 0:
        return float(flight.hover_thrust), flight.hover_source
    th = flight.get(S_THRUST_SP)
    armed = flight.get(S_ARMED)
    if th is None:
        return None, ""
    v = th.values.astype(float)
    if armed is not None:
        v = v[armed.at(th.t_s).astype(bool)]
    v = v[np.isfinite(v) & (v > 0.02)]
    if v.size < 10:
        return None, ""
    return float(np.median(v)), "median thrust setpoint while armed"


def in_air_windows(flight: FlightLog, hover_fraction: float = HOVER_FRACTION) -> tuple[list[tuple[float, float]], str]:
    """In-air windows (s from log start) and the method that found them.

    Parameters
    ----------
    flight : FlightLog
    hover_fraction : float
        Thrust threshold as a fraction of hover, for logs without a land detector.

    Returns
    -------
    windows : list of (float, float)
        Empty when the vehicle did not fly.
    method : str
        How: "land detector (...)", "armed and thrust > ...", or why "not flying".
    """
    end = flight.duration_s
    landed = flight.get(S_LANDED)
    armed = flight.get(S_ARMED)
    if landed is not None:
        w = _runs(landed.t_s, ~landed.values.astype(bool), end)
        if armed is not None:
            aw = _runs(armed.t_s, armed.values.astype(bool), end)
            w = [(max(a, c), min(b, d)) for a, b in w for c, d in aw if min(b, d) > max(a, c)]
        w = _merge(w, MERGE_GAP_S, MIN_SEGMENT_S)
        method = f"land detector ({landed.source})"
        return w, method if w else f"not flying: land detector ({landed.source}) never reports in air while armed"
    if armed is None:
        return [], "not flying: no land detector and no armed state in the log"
    if not armed.values.astype(bool).any():
        return [], f"not flying: never armed ({armed.source})"
    th = flight.get(S_THRUST_SP)
    if th is None:
        return [], "not flying: armed but no land detector and no thrust setpoint to judge flight"
    hover, hsrc = hover_estimate(flight)
    if hover is None:
        return [], "not flying: armed but the thrust setpoint never rises above idle"
    thr = hover_fraction * hover
    flying = armed.at(th.t_s).astype(bool) & (th.values.astype(float) > thr)
    w = _merge(_runs(th.t_s, flying, min(end, float(th.t_s[-1]))), MERGE_GAP_S, MIN_SEGMENT_S)
    method = f"armed and thrust > {hover_fraction:g} x hover ({hover:.3f} from {hsrc}) = {thr:.3f}"
    return w, method if w else f"not flying: {method} never holds for {MIN_SEGMENT_S:g} s"


def is_rate_mode(flight: FlightLog, mode: str) -> bool:
    """True when ``mode`` is flown on rate setpoints by the log's firmware."""
    return mode in flight.rate_modes


def find_segments(flight: FlightLog, hover_fraction: float = HOVER_FRACTION) -> list[Segment]:
    """In-air windows split by flight mode, each labelled attitude or rate controlled.

    Parameters
    ----------
    flight : FlightLog
    hover_fraction : float
        See :func:`in_air_windows`.

    Returns
    -------
    list of Segment
        Empty when the vehicle did not fly (see :func:`in_air_windows` for why).
    """
    windows, _ = in_air_windows(flight, hover_fraction)
    mode = flight.get(S_MODE)
    no_att = flight.attitude_euler() is None
    segs: list[Segment] = []
    for a, b in windows:
        cuts = [a]
        if mode is not None:
            inside = mode.t_s[(mode.t_s > a) & (mode.t_s < b)]
            cuts += [float(x) for x in inside]
        cuts.append(b)
        pieces = []
        for c0, c1 in zip(cuts[:-1], cuts[1:]):
            name = str(mode.values[hold_indices(mode.t_s, np.array([c0]))[0]]) if mode is not None else ""
            if pieces and pieces[-1][2] == name:
                pieces[-1][1] = c1
            else:
                pieces.append([c0, c1, name])
        for c0, c1, name in pieces:
            if c1 - c0 < MIN_SEGMENT_S:
                continue
            control = "rate" if (no_att or is_rate_mode(flight, name)) else "attitude"
            segs.append(Segment(len(segs), float(c0), float(c1), name, control))
    return segs
