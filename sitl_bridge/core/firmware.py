"""The logged vehicle's own attitude controller, one axis, per firmware (pure Python, no I/O).

Owns, once per firmware, how a log's parameters become the controller that flew it and one
control step of it, so that a twin can be flown by the vehicle's own controller:

- **PX4** (``MC_*``): angle P ``MC_ROLL_P`` (1/s) -> rate setpoint limited by
  ``MC_ROLLRATE_MAX`` (deg/s) -> rate PID ``MC_ROLLRATE_P/I/D`` scaled by ``MC_ROLLRATE_K``,
  feed-forward ``MC_ROLLRATE_FF``, integrator limit ``MC_RR_INT_LIM``; output a normalised
  torque (-1..1). Pitch ``MC_PITCH*`` / ``MC_PR_INT_LIM``, yaw ``MC_YAW*`` / ``MC_YR_INT_LIM``.
- **ArduPilot** (``ATC_*``, 3.4+; 3.3 ``STB_RLL_P`` / ``RATE_RLL_*``): angle P
  ``ATC_ANG_RLL_P`` -> rate PID ``ATC_RAT_RLL_P/I/D``, ``ATC_RAT_RLL_FF``, ``ATC_RAT_RLL_IMAX``;
  output normalised (-1..1).
- **Betaflight** (``rollPID`` / ``pitchPID`` / ``yawPID`` headers, acro: rate setpoints from
  the log): rate PID on deg/s with Betaflight's term scales (P 0.032029, I 0.244381,
  D 0.000529 per header unit), feed-forward ``feedforward_weight`` x 0.013754 on the setpoint
  change; output in PID-sum units / 1000 (-1..1 at the mixer).
- **sitl-bridge** (our own autopilot, ``STATUSTEXT 'autopilot: controller adrc'``): the
  paper's ADRC (:class:`~sitl_bridge.core.adrc.AdrcAxis`, b 12, w_c 22.2, TD 20 rad/s);
  output the axis differential in N (N m for yaw).

Angles in rad, rates in rad/s, inside and out; the D term acts on the measured rate (all
three firmwares do), derivative by backward difference. What is simplified is said in
:attr:`AxisController.notes`: filters (D-term and gyro low-pass, notch), TPA, anti-gravity,
iterm relax and the PX4/ArduPilot acceleration limits are not modelled.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from sitl_bridge.core.adrc import AdrcAxis
from sitl_bridge.core.controller import PAPER_B, PAPER_WC_RAD_S

AXES = ("roll", "pitch", "yaw")

#: Betaflight's PID term scales (flight/pid.h, 4.x), per header unit.
BF_PTERM_SCALE = 0.032029
BF_ITERM_SCALE = 0.244381
BF_DTERM_SCALE = 0.000529
BF_FF_SCALE = 0.013754


@dataclass(frozen=True)
class PidGains:
    """Cascaded angle-P / rate-PID gains of one axis, SI.

    Attributes
    ----------
    angle_p : float
        Rate setpoint per angle error, 1/s (0: rate mode, the rate setpoint is given).
    rate_p : float
        Output per rad/s of rate error.
    rate_i : float
        Output per rad of integrated rate error.
    rate_d : float
        Output per rad/s^2 of measured angular acceleration (acts on the measurement).
    rate_ff : float
        Output per rad/s of rate setpoint (PX4, ArduPilot) or per rad/s^2 of its change
        (Betaflight, ``ff_on_change``).
    rate_max_rad_s : float
        Limit of the rate setpoint from the angle loop, rad/s.
    i_limit : float
        Limit of the integrator's contribution (output units).
    out_limit : float
        Limit of the output.
    ff_on_change : bool
        Feed-forward on the setpoint's derivative (Betaflight) instead of the setpoint.
    source : str
        Parameters the gains came from.
    """

    angle_p: float
    rate_p: float
    rate_i: float
    rate_d: float
    rate_ff: float = 0.0
    rate_max_rad_s: float = math.radians(220.0)
    i_limit: float = 0.3
    out_limit: float = 1.0
    ff_on_change: bool = False
    source: str = ""


class PidAxis:
    """One axis of a cascaded P / PID attitude-rate controller (PX4, ArduPilot, Betaflight).

    Parameters
    ----------
    gains : PidGains
    dt_s : float
        Control period, s.
    """

    def __init__(self, gains: PidGains, dt_s: float) -> None:
        self.g = gains
        self.dt_s = dt_s
        self.reset(0.0)

    def reset(self, rate: float) -> None:
        """Integrator zero, derivative memory at ``rate`` (rad/s)."""
        self.i = 0.0
        self.prev_rate = rate
        self.prev_sp = 0.0

    def update(self, angle_sp: float | None, rate_sp: float | None, angle: float, rate: float) -> float:
        """One step: angle setpoint (rad) or rate setpoint (rad/s), measured angle and rate in;
        the normalised output (-out_limit..out_limit) out."""
        g = self.g
        dt = self.dt_s
        if rate_sp is None:
            e = math.remainder(angle_sp - angle, 2.0 * math.pi) if angle_sp is not None else 0.0
            rate_sp = max(-g.rate_max_rad_s, min(g.rate_max_rad_s, g.angle_p * e))
        err = rate_sp - rate
        self.i = max(-g.i_limit, min(g.i_limit, self.i + g.rate_i * err * dt))
        d = -g.rate_d * (rate - self.prev_rate) / dt
        ff = g.rate_ff * ((rate_sp - self.prev_sp) / dt if g.ff_on_change else rate_sp)
        self.prev_rate = rate
        self.prev_sp = rate_sp
        out = g.rate_p * err + self.i + d + ff
        return max(-g.out_limit, min(g.out_limit, out))


class AdrcFirmwareAxis:
    """Our own autopilot's ADRC on one axis (the paper's defaults unless given).

    Parameters
    ----------
    b, wc_rad_s : float
        The controller's b ((rad/s^2)/N) and w_c (rad/s).
    dt_s : float
        Control period, s.
    wrap : bool
        Yaw (angle wraps).
    """

    def __init__(self, b: float, wc_rad_s: float, dt_s: float, wrap: bool = False) -> None:
        self.axis = AdrcAxis(b, wc_rad_s, dt_s, wrap=wrap)
        self.dt_s = dt_s

    def reset(self, angle: float) -> None:
        """Start at rest at ``angle`` (rad)."""
        self.axis.reset(angle)

    def update(self, angle_sp: float | None, rate_sp: float | None, angle: float, rate: float) -> float:
        """One step; the axis differential (N, N m for yaw) out."""
        return self.axis.update(angle if angle_sp is None else angle_sp, angle)

    def set_applied(self, u: float) -> None:
        """The control actually applied (after saturation)."""
        self.axis.set_applied(u)


@dataclass(frozen=True)
class AxisController:
    """What flew one axis of the logged vehicle.

    Attributes
    ----------
    firmware : str
        ``"PX4"``, ``"ArduPilot"``, ``"Betaflight"`` or ``"sitl-bridge"``.
    axis : str
    kind : str
        ``"pid"`` or ``"adrc"``.
    gains : PidGains or None
    adrc : (float, float) or None
        ADRC (b, w_c).
    output_unit : str
        ``"normalized"`` (a torque demand -1..1 the mixer turns into motor outputs) or the
        differential's unit (``"N"``, ``"N m"``) for our own ADRC.
    notes : str
        Where the gains came from and what is not modelled.
    """

    firmware: str
    axis: str
    kind: str
    gains: PidGains | None
    adrc: tuple[float, float] | None
    output_unit: str
    notes: str

    def make(self, dt_s: float) -> PidAxis | AdrcFirmwareAxis:
        """A fresh controller of this axis at control period ``dt_s``."""
        if self.kind == "adrc":
            b, wc = self.adrc
            return AdrcFirmwareAxis(b, wc, dt_s, wrap=self.axis == "yaw")
        return PidAxis(self.gains, dt_s)


NOT_MODELLED = "not modelled: gyro/D-term filters, TPA, acceleration limits"


def px4_controller(params: Mapping[str, float], axis: str) -> AxisController | None:
    """PX4 ``MC_*`` gains of ``axis`` (None when the log lacks them)."""
    pre = {"roll": ("MC_ROLL_P", "MC_ROLLRATE", "MC_RR_INT_LIM"), "pitch": ("MC_PITCH_P", "MC_PITCHRATE", "MC_PR_INT_LIM"),
           "yaw": ("MC_YAW_P", "MC_YAWRATE", "MC_YR_INT_LIM")}[axis]  # fmt: skip
    ang, rate, ilim = pre
    if f"{rate}_P" not in params:
        return None
    k = float(params.get(f"{rate}_K", 1.0))
    g = PidGains(
        angle_p=float(params.get(ang, 0.0)),
        rate_p=k * float(params[f"{rate}_P"]),
        rate_i=k * float(params.get(f"{rate}_I", 0.0)),
        rate_d=k * float(params.get(f"{rate}_D", 0.0)),
        rate_ff=float(params.get(f"{rate}_FF", 0.0)),
        rate_max_rad_s=math.radians(float(params.get(f"{rate}_MAX", 220.0))),
        i_limit=float(params.get(ilim, 0.3)),
        source=f"{ang}, {rate}_P/I/D/FF/K, {ilim}",
    )
    return AxisController("PX4", axis, "pid", g, None, "normalized", f"PX4 {g.source}; {NOT_MODELLED}")


def ardupilot_controller(params: Mapping[str, float], axis: str) -> AxisController | None:
    """ArduPilot ``ATC_*`` (3.4+) or ``STB_*``/``RATE_*`` (3.3) gains of ``axis``."""
    a = {"roll": "RLL", "pitch": "PIT", "yaw": "YAW"}[axis]
    if f"ATC_RAT_{a}_P" in params:
        ang, rate = f"ATC_ANG_{a}_P", f"ATC_RAT_{a}"
        p, i, d, ff, imax = (params.get(f"{rate}_{s}", 0.0) for s in ("P", "I", "D", "FF", "IMAX"))
        src = f"{ang}, {rate}_P/I/D/FF/IMAX"
    elif f"RATE_{a}_P" in params:
        ang, rate = f"STB_{a}_P", f"RATE_{a}"
        p, i, d, imax = (params.get(f"{rate}_{s}", 0.0) for s in ("P", "I", "D", "IMAX"))
        ff = 0.0
        imax = imax / 4500.0 if imax > 10 else imax  # 3.3: centidegrees-scaled IMAX
        src = f"{ang}, {rate}_P/I/D/IMAX (ArduCopter 3.3 names)"
    else:
        return None
    g = PidGains(angle_p=float(params.get(ang, 4.5)), rate_p=float(p), rate_i=float(i), rate_d=float(d), rate_ff=float(ff),
                 rate_max_rad_s=math.radians(360.0), i_limit=float(imax) or 0.5, source=src)  # fmt: skip
    return AxisController("ArduPilot", axis, "pid", g, None, "normalized", f"ArduPilot {src}; {NOT_MODELLED}")


def betaflight_controller(params: Mapping[str, float], axis: str) -> AxisController | None:
    """Betaflight ``rollPID``/``pitchPID``/``yawPID`` headers of ``axis`` (rate loop, deg/s)."""
    name = f"{axis}PID"
    if f"{name}[0]" not in params:
        return None
    k = {"roll": 0, "pitch": 1, "yaw": 2}[axis]
    deg = 180.0 / math.pi  # the PID runs on deg/s; gains here are per rad/s
    p = BF_PTERM_SCALE * params[f"{name}[0]"] * deg / 1000.0
    i = BF_ITERM_SCALE * params.get(f"{name}[1]", 0.0) * deg / 1000.0
    d = BF_DTERM_SCALE * params.get(f"{name}[2]", 0.0) * deg / 1000.0
    ff = BF_FF_SCALE * params.get(f"feedforward_weight[{k}]", 0.0) * deg / 1000.0 * 0.01
    g = PidGains(angle_p=0.0, rate_p=p, rate_i=i, rate_d=d, rate_ff=ff, rate_max_rad_s=math.radians(2000.0),
                 i_limit=0.5, out_limit=1.0, ff_on_change=True, source=f"{name}, feedforward_weight[{k}]")  # fmt: skip
    return AxisController("Betaflight", axis, "pid", g, None, "normalized",
                          f"Betaflight {g.source} (PID sum / 1000); {NOT_MODELLED}, iterm relax, anti-gravity")  # fmt: skip


def own_adrc_controller(axis: str, b: float = PAPER_B, wc_rad_s: float = PAPER_WC_RAD_S,
                        b_yaw: float | None = None, wc_yaw: float = 10.0) -> AxisController:  # fmt: skip
    """Our own autopilot's ADRC of ``axis`` (the scenario defaults unless given)."""
    from sitl_bridge.core.params import NOMINAL

    if axis == "yaw":
        bb, wc, unit = (b_yaw if b_yaw is not None else NOMINAL.b_yaw), wc_yaw, "N m"
    else:
        bb, wc, unit = b, wc_rad_s, "N"
    return AxisController("sitl-bridge", axis, "adrc", None, (float(bb), float(wc)), unit,
                          f"sitl-bridge ADRC b {bb:g}, w_c {wc:g} (the scenario defaults: the log carries no gains)")  # fmt: skip
