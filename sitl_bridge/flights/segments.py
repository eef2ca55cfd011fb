"""In-air segments of a flight: :func:`in_air_windows` and :func:`find_segments`.

Owns the decision "when did this vehicle fly, in which mode, under which kind of control":

1. in-air windows from the land detector (``landed`` False) when the log has one;
2. else armed and any of: collective thrust setpoint or reported throttle above
   ``HOVER_FRACTION`` of hover (hover from the firmware's hover parameter, else the median
   while armed), height above the start more than ``IN_AIR_HEIGHT_M``, mean motor output above
   ``HOVER_FRACTION`` of hover (a telemetry log often has no land detector and no thrust
   setpoint, but altitude, throttle and servo outputs);
3. else the vehicle is "not flying" (no windows);

windows shorter than ``MIN_SEGMENT_S`` are dropped; a window whose start finds the vehicle
on the ground (height within ``LIFTOFF_HEIGHT_M`` of the level it was disarmed at) starts at
lift-off instead (a land detector reports "in air" while the motors spin up: PX4's
AUTO_TAKEOFF about 2 s early); then each window is split at flight mode changes. A segment
is ``"rate"`` controlled when its mode is a rate mode of the firmware (ACRO, RATTITUDE, ...)
or when the log has no attitude topic, else ``"attitude"``: a rate segment gets rate
comparisons only.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from sitl_bridge.flights.model import (
    S_ALTITUDE,
    S_ARMED,
    S_LANDED,
    S_MODE,
    S_MOTORS,
    S_THROTTLE,
    S_THRUST_SP,
    FlightLog,
    Series,
    hold_indices,
)

log = logging.getLogger(__name__)

#: Fraction of hover thrust above which an armed vehicle without land detector counts as flying.
HOVER_FRACTION = 0.5
#: Segments and windows shorter than this are dropped, s.
MIN_SEGMENT_S = 1.0
#: Gaps shorter than this between two in-air windows are bridged, s.
MERGE_GAP_S = 0.5
#: Height above the disarmed level that counts as in the air (logs without land detector), m.
IN_AIR_HEIGHT_M = 1.0
#: A climb of this much above the ground level marks a lift-off, m.
LIFTOFF_HEIGHT_M = 0.1
#: The lift-off is the last sample before that climb within this of the ground level, m.
GROUND_BAND_M = 0.03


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


def hover_estimate(flight: FlightLog, series: str = S_THRUST_SP) -> tuple[float | None, str]:
    """Hover thrust 0..1 and where it came from (parameter, or median of ``series`` while armed)."""
    if flight.hover_thrust is not None and flight.hover_thrust > 0:
        return float(flight.hover_thrust), flight.hover_source
    th = flight.get(series)
    armed = flight.get(S_ARMED)
    if th is None:
        return None, ""
    v = th.values.astype(float)
    if armed is not None:
        v = v[armed.at(th.t_s).astype(bool)]
    v = v[np.isfinite(v) & (v > 0.02)]
    if v.size < 10:
        return None, ""
    what = "thrust setpoint" if series == S_THRUST_SP else series
    return float(np.median(v)), f"median {what} while armed"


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
    indicators = _in_air_indicators(flight, hover_fraction)
    if not indicators:
        return [], (
            "not flying: armed but no land detector and no thrust setpoint, throttle, altitude or motor outputs to judge flight"
        )
    t = np.unique(np.concatenate([x[0] for x in indicators] + [armed.t_s]))
    flying = np.zeros(t.size, dtype=bool)
    for ti, fl, _ in indicators:
        flying |= fl[hold_indices(ti, t)] & (t >= ti[0]) & (t <= ti[-1])
    flying &= armed.at(t).astype(bool)
    t_end = min(end, max(float(x[0][-1]) for x in indicators))
    w = _merge(_runs(t, flying, t_end), MERGE_GAP_S, MIN_SEGMENT_S)
    method = "armed and (" + " or ".join(x[2] for x in indicators) + ")"
    return w, method if w else f"not flying: {method} never holds for {MIN_SEGMENT_S:g} s"


def ground_level(flight: FlightLog, before_s: float) -> float | None:
    """Median height while disarmed before ``before_s`` (s), m; None without both series."""
    alt = flight.get(S_ALTITUDE)
    armed = flight.get(S_ARMED)
    if alt is None or armed is None:
        return None
    m = (alt.t_s <= before_s) & ~armed.at(alt.t_s).astype(bool) & (alt.t_s >= armed.t_s[0])
    v = alt.values[m].astype(float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def _in_air_indicators(flight: FlightLog, hover_fraction: float) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(t_s, flying flag, description) per usable channel, for logs without land detector."""
    out = []
    for name in (S_THRUST_SP, S_THROTTLE):
        th = flight.get(name)
        if th is None:
            continue
        hover, hsrc = hover_estimate(flight, name)
        if hover is None:
            continue
        thr = hover_fraction * hover
        what = "thrust" if name == S_THRUST_SP else f"throttle ({th.source})"
        desc = f"{what} > {hover_fraction:g} x hover ({hover:.3f} from {hsrc}) = {thr:.3f}"
        out.append((th.t_s, th.values.astype(float) > thr, desc))
    alt = flight.get(S_ALTITUDE)
    if alt is not None:
        armed = flight.get(S_ARMED)
        first_arm = float(armed.t_s[np.argmax(armed.values.astype(bool))]) if armed is not None else 0.0
        g = ground_level(flight, first_arm)
        ref, how = (g, "the disarmed level") if g is not None else (float(alt.values[0]), "the first sample")
        out.append((alt.t_s, alt.values.astype(float) - ref > IN_AIR_HEIGHT_M,
                    f"height > {IN_AIR_HEIGHT_M:g} m above {how} ({alt.source})"))  # fmt: skip
    mot = flight.get(S_MOTORS)
    hover, hsrc = hover_estimate(flight, S_THROTTLE if flight.has(S_THROTTLE) else S_THRUST_SP)
    if mot is not None and mot.unit == "1" and hover is not None:
        thr = hover_fraction * hover
        mean = np.nanmean(mot.values.astype(float), axis=1)
        out.append((mot.t_s, mean > thr, f"mean motor output > {hover_fraction:g} x hover ({hover:.3f} from {hsrc}) = {thr:.3f}"))
    return out


def liftoff_s(flight: FlightLog, t0: float, t1: float) -> tuple[float, str]:
    """Lift-off time in a window that starts on the ground, s (``t0`` when it does not).

    The window starts on the ground when the height at ``t0`` is within ``LIFTOFF_HEIGHT_M``
    of the level the vehicle was disarmed at before ``t0``; lift-off is then the last sample
    within ``GROUND_BAND_M`` of that level before the height first exceeds it by
    ``LIFTOFF_HEIGHT_M``. Returns the time and how it was found ("" when unchanged).
    """
    alt = flight.get(S_ALTITUDE)
    g = ground_level(flight, t0)
    if alt is None or g is None:
        return t0, ""
    w: Series = alt.window(t0, t1)
    if len(w) < 3:
        return t0, ""
    h = w.values.astype(float) - g
    if abs(h[0]) > LIFTOFF_HEIGHT_M:
        return t0, ""
    above = np.nonzero(h > LIFTOFF_HEIGHT_M)[0]
    if above.size == 0:
        return t0, ""
    low = np.nonzero(h[: above[0]] <= GROUND_BAND_M)[0]
    k = int(low[-1]) if low.size else 0
    t_lift = float(w.t_s[k])
    return t_lift, f"lift-off at {t_lift:.2f} s ({alt.source} leaves the ground level)"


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
    for a0, b in windows:
        a, _ = liftoff_s(flight, a0, b)
        if b - a < MIN_SEGMENT_S:
            continue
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
