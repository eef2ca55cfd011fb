"""The format-independent model of a recorded flight: :class:`FlightLog` and :class:`Series`.

Owns what every adapter (``ulog``, ``dataflash``, ``tlog``) must produce and the helpers a
replay needs on top of it: previous-value hold of setpoints onto a time grid, quaternion and
Euler conversions with wrapped angles, and the frame geometry (:class:`Frame`) from which a
mixer description (:class:`MixerSpec`) for identification is derived.

Conventions inside (all adapters convert to these):

- time: float64 seconds from the log start (int64 arithmetic on the raw stamps first);
- angles in rad, rates in rad/s, thrust and motor outputs 0..1 (thrust positive up);
- quaternions w, x, y, z rotating body FRD into NED (q and -q are the same attitude);
- Euler angles roll, pitch, yaw (ZYX), each wrapped to (-pi, pi].

Standard series names are the ``S_*`` constants below; a log lacking one lists it in
``FlightLog.missing`` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sitl_bridge.core.frames import euler_to_quat_array, quat_to_euler_array, wrap_pi_array

#: Attitude quaternion (N, 4) w, x, y, z body FRD -> NED.
S_ATTITUDE_Q = "attitude_q"
#: Attitude setpoint quaternion (N, 4).
S_ATTITUDE_SP_Q = "attitude_sp_q"
#: Attitude setpoint roll, pitch, yaw (N, 3), rad.
S_ATTITUDE_SP_EULER = "attitude_sp_euler"
#: Attitude roll, pitch, yaw as logged (N, 3), rad, when the log has Euler angles itself.
S_ATTITUDE_EULER = "attitude_euler"
#: Body rates p, q, r the controller used (N, 3), rad/s.
S_RATES = "rates"
#: Raw gyro (N, 3), rad/s, when the log holds a sensor topic at its own rate.
S_GYRO = "gyro"
#: Body rate setpoint (N, 3), rad/s.
S_RATES_SP = "rates_sp"
#: Collective thrust setpoint (N,), 0..1, up.
S_THRUST_SP = "thrust_sp"
#: Motor outputs (N, n_motors), 0..1.
S_MOTORS = "motors"
#: Armed (N,), bool.
S_ARMED = "armed"
#: Landed according to the land detector (N,), bool.
S_LANDED = "landed"
#: Flight mode names (N,), str (object array).
S_MODE = "mode"
#: Height above the log's reference (local origin, home), m, positive up (N,).
S_ALTITUDE = "altitude"
#: Collective throttle output as the autopilot reports it (N,), 0..1 (not a setpoint).
S_THROTTLE = "throttle"

STANDARD_SERIES = (
    S_ATTITUDE_Q,
    S_ATTITUDE_SP_Q,
    S_ATTITUDE_SP_EULER,
    S_RATES,
    S_RATES_SP,
    S_THRUST_SP,
    S_MOTORS,
    S_ARMED,
    S_LANDED,
    S_MODE,
)


def median_rate_hz(t_s: np.ndarray) -> float:
    """Native rate of a series: 1 / median positive sample interval, Hz (0 if < 2 samples)."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return 0.0
    d = np.diff(t)
    d = d[d > 0]
    return float(1.0 / np.median(d)) if d.size else 0.0


def hold_indices(t_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Index of the latest source sample at or before each query time (previous-value hold).

    Query times before the first source sample get index 0 (the first value is held
    backwards); callers that must not extrapolate check ``t_query >= t_src[0]``.
    """
    idx = np.searchsorted(np.asarray(t_src), np.asarray(t_query), side="right") - 1
    return np.clip(idx, 0, max(len(t_src) - 1, 0))


@dataclass(frozen=True)
class Series:
    """One channel of a flight: time stamps, SI values, native rate and provenance.

    Parameters
    ----------
    name : str
        Standard name (``S_*`` of :mod:`sitl_bridge.flights.model`).
    t_s : ndarray, shape (N,)
        Time from the log start, s, float64, non-decreasing.
    values : ndarray, shape (N,) or (N, k)
        Values in SI units (rad, rad/s, 0..1, bool, or mode names as an object array).
    unit : str
        Unit of ``values`` ("rad", "rad/s", "1" for 0..1, "bool", "name", "quaternion").
    source : str
        Log field(s) the values came from, e.g. ``"vehicle_attitude.q[0..3]"``.
    rate_hz : float
        Native median rate, Hz.
    columns : tuple of str
        Names of the columns of a 2-D ``values``.
    """

    name: str
    t_s: np.ndarray
    values: np.ndarray
    unit: str
    source: str
    rate_hz: float
    columns: tuple[str, ...] = ()

    def __len__(self) -> int:
        return int(self.t_s.size)

    def at(self, t_query: np.ndarray) -> np.ndarray:
        """Values held at their previous sample onto ``t_query`` (s); never interpolated."""
        return self.values[hold_indices(self.t_s, t_query)]

    def window(self, t0: float, t1: float) -> Series:
        """The samples with ``t0 <= t_s <= t1`` (s), same metadata."""
        m = (self.t_s >= t0) & (self.t_s <= t1)
        return Series(self.name, self.t_s[m], self.values[m], self.unit, self.source, self.rate_hz, self.columns)


def make_series(
    name: str,
    t_s: np.ndarray,
    values: np.ndarray,
    unit: str,
    source: str,
    columns: tuple[str, ...] = (),
) -> Series:
    """Build a :class:`Series`: sort by time, drop non-finite stamps, compute the native rate."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(values)
    ok = np.isfinite(t)
    if not ok.all():
        t, v = t[ok], v[ok]
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
    return Series(name, t, v, unit, source, median_rate_hz(t), columns)


@dataclass(frozen=True)
class MixerSpec:
    """How motor outputs combine into a per-axis actuator differential (for identification).

    The differential of axis a at a sample is ``sum_i coeff_a[i] * f(m_i)``, where ``m_i`` is
    the motor output and ``f`` is ``ct * m**2`` (N) for ``unit="rad_s"`` or ``m`` itself for
    ``unit="normalized"`` (0..1, taken as proportional to thrust). For the project's own quad
    the coefficients are +-1 (roll, pitch, giving N) and C_M/C_T (yaw, giving N m), so b comes
    out in the controller's units, (rad/s^2)/N and (rad/s^2)/(N m).

    Parameters
    ----------
    roll, pitch, yaw : tuple of float
        Coefficient per motor; roll positive right-wing-down, pitch nose-up, yaw nose-right.
    unit : str
        ``"rad_s"`` (rotor speeds) or ``"normalized"`` (0..1 outputs).
    ct : float
        Thrust coefficient, N/(rad/s)^2, used when ``unit="rad_s"``.
    floor, ceiling : float
        Motor output range; samples with any motor within ``sat_margin`` of either are dropped.
    sat_margin : float
        Fraction of ``ceiling - floor`` treated as saturated at each end.
    input_unit : dict
        Unit of each axis' differential, e.g. ``{"pitch": "N"}``.
    source : str
        Where the description came from.
    """

    roll: tuple[float, ...]
    pitch: tuple[float, ...]
    yaw: tuple[float, ...]
    unit: str = "normalized"
    ct: float = 1.0
    floor: float = 0.0
    ceiling: float = 1.0
    sat_margin: float = 0.01
    input_unit: Mapping[str, str] = field(default_factory=dict)
    source: str = ""

    @property
    def n_motors(self) -> int:
        """Number of motors."""
        return len(self.pitch)

    def coefficients(self, axis: str) -> np.ndarray:
        """Coefficient vector of ``axis`` ("roll", "pitch", "yaw")."""
        return np.asarray(getattr(self, axis), dtype=float)

    def saturated(self, motors: np.ndarray) -> np.ndarray:
        """Per sample (row): any motor within ``sat_margin`` of its floor or ceiling, or not finite."""
        m = np.asarray(motors, dtype=float)
        rng = self.ceiling - self.floor
        with np.errstate(invalid="ignore"):
            sat = np.any((m <= self.floor + self.sat_margin * rng) | (m >= self.ceiling - self.sat_margin * rng), axis=1)
        return sat | ~np.all(np.isfinite(m), axis=1)

    def forces(self, motors: np.ndarray) -> np.ndarray:
        """Per-motor thrust-like quantity (N for rad/s input, else the 0..1 output itself)."""
        m = np.asarray(motors, dtype=float)
        return self.ct * m * m if self.unit == "rad_s" else m


def sitl_bridge_frame(source: str) -> Frame:
    """The project's own quad X (rotor 1 rear-right, 2 rear-left, 3 front-left, 4 front-right,
    at +-arm; 2 and 4 counter-clockwise) with its own mixer (:func:`sitl_bridge_mixer`)."""
    from sitl_bridge.core.params import NOMINAL

    a = NOMINAL.arm_m
    k = NOMINAL.cm_nm_per_rad2_s2 / NOMINAL.ct_n_per_rad2_s2
    return Frame(((-a, a), (-a, -a), (a, -a), (a, a)), (-k, k, -k, k), "sitl-bridge quad X", source, False, own_mixer=True)


def sitl_bridge_mixer() -> MixerSpec:
    """The project's own quad (``core.mixer``): rotor 1 rear-right, 2 rear-left, 3 front-left,
    4 front-right; u_roll = (F2+F3)-(F1+F4) N, u_pitch = (F3+F4)-(F1+F2) N,
    u_yaw = (C_M/C_T)(F2+F4-F1-F3) N m, F = C_T w^2; motors in rad/s, 0..800."""
    from sitl_bridge.core.params import NOMINAL

    k = NOMINAL.cm_nm_per_rad2_s2 / NOMINAL.ct_n_per_rad2_s2
    return MixerSpec(
        roll=(-1.0, 1.0, 1.0, -1.0),
        pitch=(-1.0, -1.0, 1.0, 1.0),
        yaw=(-k, k, -k, k),
        unit="rad_s",
        ct=NOMINAL.ct_n_per_rad2_s2,
        floor=NOMINAL.rotor_min_rad_s,
        ceiling=NOMINAL.rotor_max_rad_s,
        input_unit={"roll": "N", "pitch": "N", "yaw": "N m"},
        source="sitl_bridge.core.mixer (paper Section 2.1)",
    )


@dataclass(frozen=True)
class Frame:
    """Multirotor geometry: rotor positions (x forward, y right, m or unit arm) and yaw sign.

    Parameters
    ----------
    positions_m : tuple of (float, float)
        Rotor position per motor output, x forward and y right.
    yaw_moment : tuple of float
        Yaw moment per unit thrust of each rotor, FRD z (positive nose right).
    name : str
        Frame name ("quad X", ...).
    source : str
        Where the geometry came from (parameters read, or the default assumed).
    unit_arm : bool
        True when positions are the nominal layout on a unit arm (no real dimensions).
    own_mixer : bool
        A sitl-bridge vehicle: motor outputs are rotor speeds (rad/s) and the mixer is the
        project's own (b in the controller's units).
    """

    positions_m: tuple[tuple[float, float], ...]
    yaw_moment: tuple[float, ...]
    name: str
    source: str
    unit_arm: bool = False
    own_mixer: bool = False

    @property
    def n_motors(self) -> int:
        """Number of rotors."""
        return len(self.positions_m)

    def mixer(self) -> MixerSpec:
        """Normalised-output mixer: roll torque -y T, pitch x T, yaw km T per rotor
        (the project's own mixer, on rotor speeds, for a sitl-bridge vehicle)."""
        if self.own_mixer:
            return sitl_bridge_mixer()
        unit = "unit arm" if self.unit_arm else "m"
        return MixerSpec(
            roll=tuple(-y for _, y in self.positions_m),
            pitch=tuple(x for x, _ in self.positions_m),
            yaw=tuple(self.yaw_moment),
            unit="normalized",
            input_unit={"roll": f"{unit} x output", "pitch": f"{unit} x output", "yaw": "km x output"},
            source=f"{self.name} from {self.source}",
        )


def quad_x_frame(source: str) -> Frame:
    """Quad X in the PX4 / ArduPilot numbering (1 front-right CCW, 2 rear-left CCW,
    3 front-left CW, 4 rear-right CW) on a unit arm (45 deg), yaw moment +-0.05 per unit thrust."""
    s = math.sqrt(0.5)
    return Frame(
        positions_m=((s, s), (-s, -s), (s, -s), (-s, s)),
        yaw_moment=(0.05, 0.05, -0.05, -0.05),
        name="quad X",
        source=source,
        unit_arm=True,
    )


@dataclass(frozen=True)
class SetpointGrid:
    """Setpoints held at their previous value on a uniform grid (for replay).

    Attributes
    ----------
    t_s : ndarray (N,)
        Grid, s from the log start.
    euler_rad : ndarray (N, 3) or None
        Roll, pitch, yaw setpoints, rad, each wrapped to (-pi, pi] (never interpolated, so
        never linear across a yaw wrap).
    thrust : ndarray (N,) or None
        Collective thrust setpoint 0..1 (None when the log has none).
    rates_rad_s : ndarray (N, 3) or None
        Body rate setpoints, rad/s.
    rate_hz : float
        Grid rate, Hz.
    sources : dict
        Log field per returned quantity.
    """

    t_s: np.ndarray
    euler_rad: np.ndarray | None
    thrust: np.ndarray | None
    rates_rad_s: np.ndarray | None
    rate_hz: float
    sources: dict[str, str]


@dataclass(frozen=True)
class FlightLog:
    """One recorded flight in SI units, whatever its format.

    Parameters
    ----------
    path : str
        File it was read from.
    format : str
        ``"ulog"``, ``"dataflash"`` or ``"tlog"``.
    firmware : str
        ``"PX4"``, ``"ArduCopter"``, ... ("unknown" when the log does not say).
    firmware_version : str
        Version text or git hash as found in the log.
    vehicle_type : str
        ``"multicopter"``, ``"fixed wing"``, ... or ``"unknown"``.
    vehicle_evidence : str
        Which fields decided ``vehicle_type``.
    frame : Frame or None
        Geometry and where it came from.
    parameters : dict
        Parameter name -> value as logged (first value when logged repeatedly).
    series : dict
        Standard name -> :class:`Series`.
    missing : tuple of (str, str)
        (what, why) for every standard series the log does not provide, and other gaps.
    duration_s : float
        Last minus first time stamp, s.
    hover_thrust : float or None
        Hover collective 0..1 and ``hover_source``, the parameter it came from.
    rate_modes : frozenset of str
        Mode names in which the vehicle flies rate-controlled (ACRO, manual rates).
    messages : tuple of (float, str)
        Text messages of the log (time s, text).
    gyro_range_rad_s : float or None
        Gyro full scale when the log says it, rad/s.
    """

    path: str
    format: str
    firmware: str
    firmware_version: str
    vehicle_type: str
    vehicle_evidence: str
    frame: Frame | None
    parameters: dict[str, float]
    series: dict[str, Series]
    missing: tuple[tuple[str, str], ...]
    duration_s: float
    hover_thrust: float | None = None
    hover_source: str = ""
    rate_modes: frozenset[str] = frozenset()
    messages: tuple[tuple[float, str], ...] = ()
    gyro_range_rad_s: float | None = None

    __hash__ = None  # type: ignore[assignment]  # holds dicts and arrays

    def has(self, name: str) -> bool:
        """True when series ``name`` exists and holds at least one sample."""
        s = self.series.get(name)
        return s is not None and len(s) > 0

    def get(self, name: str) -> Series | None:
        """Series ``name`` or None."""
        return self.series.get(name) if self.has(name) else None

    def why_missing(self, name: str) -> str:
        """The recorded reason why ``name`` is missing ("" when present or unknown)."""
        for what, why in self.missing:
            if what == name:
                return why
        return ""

    def attitude_euler(self) -> Series | None:
        """Logged attitude as roll, pitch, yaw (N, 3), rad, wrapped to (-pi, pi].

        From the log's own Euler angles when it has them (DataFlash ATT, MAVLink ATTITUDE:
        no round trip through a quaternion), else from the attitude quaternion.
        """
        s = self.get(S_ATTITUDE_EULER)
        if s is not None:
            return s
        q = self.get(S_ATTITUDE_Q)
        if q is None:
            return None
        euler = quat_to_euler_array(q.values)
        return Series(S_ATTITUDE_EULER, q.t_s, euler, "rad", q.source, q.rate_hz, ("roll", "pitch", "yaw"))

    def setpoint_euler(self) -> Series | None:
        """Attitude setpoint as roll, pitch, yaw (N, 3), rad, wrapped (quaternion preferred)."""
        q = self.get(S_ATTITUDE_SP_Q)
        if q is not None:
            return Series(
                S_ATTITUDE_SP_EULER, q.t_s, quat_to_euler_array(q.values), "rad", q.source, q.rate_hz, ("roll", "pitch", "yaw")
            )
        return self.get(S_ATTITUDE_SP_EULER)

    def setpoint_quaternion(self) -> Series | None:
        """Attitude setpoint quaternion (N, 4), from the Euler setpoint when the log has no q."""
        q = self.get(S_ATTITUDE_SP_Q)
        if q is not None:
            return q
        e = self.get(S_ATTITUDE_SP_EULER)
        if e is None:
            return None
        q = euler_to_quat_array(e.values)
        return Series(S_ATTITUDE_SP_Q, e.t_s, q, "quaternion", e.source, e.rate_hz, ("w", "x", "y", "z"))

    def attitude_quaternion(self) -> Series | None:
        """Attitude quaternion (N, 4), from the logged Euler angles when the log has no q."""
        q = self.get(S_ATTITUDE_Q)
        if q is not None:
            return q
        e = self.get(S_ATTITUDE_EULER)
        if e is None:
            return None
        return Series(S_ATTITUDE_Q, e.t_s, euler_to_quat_array(e.values), "quaternion", e.source, e.rate_hz, ("w", "x", "y", "z"))

    def setpoints_on_grid(self, t0: float, t1: float, rate_hz: float) -> SetpointGrid:
        """Logged setpoints held at their previous value on a uniform grid ``t0..t1``.

        Parameters
        ----------
        t0, t1 : float
            Window, s from the log start (``t1`` excluded).
        rate_hz : float
            Grid rate, Hz (the control rate of the replay, e.g. 1000).

        Returns
        -------
        SetpointGrid
            Euler setpoints wrapped to (-pi, pi] (no interpolation: a yaw setpoint going
            from +179 to -179 deg jumps, it never sweeps through 0), thrust 0..1, rate
            setpoints rad/s; a quantity the log lacks is None.
        """
        if not (rate_hz > 0 and t1 > t0):
            raise ValueError(f"need t1 > t0 and rate_hz > 0, got {t0}..{t1} at {rate_hz}")
        n = int(math.floor((t1 - t0) * rate_hz + 1e-9))
        t = t0 + np.arange(n) / rate_hz
        src: dict[str, str] = {}
        e = self.setpoint_euler()
        euler = None
        if e is not None:
            euler = wrap_pi_array(e.at(t))
            src["euler"] = e.source
        th = self.get(S_THRUST_SP)
        thrust = None
        if th is not None:
            thrust = th.at(t).astype(float)
            src["thrust"] = th.source
        r = self.get(S_RATES_SP)
        rates = None
        if r is not None:
            rates = r.at(t).astype(float)
            src["rates"] = r.source
        return SetpointGrid(t, euler, thrust, rates, float(rate_hz), src)

    def channels(self) -> list[Series]:
        """All present series, standard ones first."""
        names = [n for n in STANDARD_SERIES if self.has(n)]
        names += sorted(n for n in self.series if n not in names and self.has(n))
        return [self.series[n] for n in names]
