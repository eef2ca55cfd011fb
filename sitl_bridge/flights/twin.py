"""The twin of a logged vehicle: what ``identify`` writes beside its results, and its validation.

Owns :func:`twin_description` (``twin.json``): per axis the identified b with its 95 %
interval, motor time constant and delay, the method; the vehicle (firmware, frame, hover
thrust); and how well the axis model reproduces the log on a part of the flight **not used
for fitting** (the last ``HOLDOUT_FRACTION`` of the longest in-air stretch when it is at least
``MIN_HOLDOUT_S`` long, else in-sample, and it says so):

- multi-step prediction error of the rate at 0.1, 0.5 and 1 s horizons (the model run from
  the logged actuator differential with the rate reset to the log at each start), beside the
  error of predicting no change over the same horizons (the model helps only below it);
- with the vehicle's own controller in the loop (our ADRC; for a firmware PID only when the
  fit was closed-loop, which gives its output scale ``k_out``), the simulated rate against
  the logged one: correlation and RMS difference (and the angle's), flagged at noise level
  like a replay (:func:`fly_axis_on_twin`).

Also here: the mass the rotors held up (:func:`hover_mass_kg`, for rotor-speed logs), and
:func:`compare_on_twin`, what ``replay --twin`` adds to its report: per axis, the log's own
tracking, the vehicle's own controller on the twin's axis model (its difference to the log
validates the twin) and our ADRC on the same model, from the same setpoints. The axis model
is one axis at a time (d(omega)/dt = b u_lag(t - delay) + d), no coupling, no mixer limits
beyond the firmware's output limit.

A twin in our units (our own flights, b per N) also flies the whole JSBSim model
(:mod:`sitl_bridge.twin`: a scenario's ``twin`` key for run and up, ``--twin`` on evaluate,
campaign, train and replay); a foreign airframe's b is per normalised output and flies on
the axis model only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl_bridge.core.controller import PAPER_WC_RAD_S
from sitl_bridge.core.firmware import AxisController
from sitl_bridge.core.frames import wrap_pi_array
from sitl_bridge.core.params import G_M_S2
from sitl_bridge.core.types import AXES
from sitl_bridge.flights.model import S_GYRO, S_MOTORS, S_RATES, S_RATES_SP, FlightLog, MixerSpec
from sitl_bridge.twin import twin_summary

__all__ = ["HORIZONS_S", "TwinFlight", "compare_on_twin", "fly_axis_on_twin", "hover_mass_kg", "split_for_validation",
           "twin_description", "twin_summary", "validate_axis"]

#: Fraction of the longest in-air stretch held out for validation.
HOLDOUT_FRACTION = 0.3
#: Shortest held-out part, s (shorter flights are validated in-sample).
MIN_HOLDOUT_S = 5.0
#: Horizons of the prediction errors, s.
HORIZONS_S = (0.1, 0.5, 1.0)


def split_for_validation(start_s: float, end_s: float) -> tuple[tuple[float, float], tuple[float, float], bool]:
    """(fit window, validation window, held_out) of an in-air stretch."""
    span = end_s - start_s
    if span * HOLDOUT_FRACTION >= MIN_HOLDOUT_S:
        cut = end_s - HOLDOUT_FRACTION * span
        return (start_s, cut), (cut, end_s), True
    return (start_s, end_s), (start_s, end_s), False


def _stretch(flight: FlightLog, axis: str, window: tuple[float, float], mixer: MixerSpec):
    from sitl_bridge.flights.model import median_rate_hz
    from sitl_bridge.flights.output_error import make_stretch

    g = flight.get(S_GYRO) or flight.get(S_RATES)
    m = flight.get(S_MOTORS)
    gw = g.window(*window)
    mw = m.window(window[0] - 1.0 / max(m.rate_hz, 1e-3), window[1])
    if len(gw) < 5 or len(mw) < 3:
        return None
    i = AXES.index(axis)
    dt = 1.0 / median_rate_hz(gw.t_s)
    grid = np.arange(gw.t_s[0], gw.t_s[-1] + 1e-9, dt)
    om = np.interp(grid, gw.t_s, gw.values[:, i])
    sat = mixer.saturated(mw.values)
    u = mixer.forces(mw.values.astype(float)) @ mixer.coefficients(axis)
    j = np.clip(np.searchsorted(mw.t_s, grid, side="right") - 1, 0, mw.t_s.size - 1)
    valid = ~sat[j] & (grid >= mw.t_s[0])
    return make_stretch(grid, om, valid, mw.t_s[~sat], u[~sat]) if (~sat).sum() > 2 else None


@dataclass(frozen=True)
class TwinFlight:
    """One axis of one controller flown on the twin's axis model, against the log.

    Attributes
    ----------
    axis : str
    flown : str
        ``"logged vehicle"`` (the log itself), ``"<firmware> controller on the twin"`` or
        ``"our ADRC on the twin"``.
    controller : str
        What flew (gains and where they came from).
    tracking_rms : float
        RMS of setpoint minus response: deg in attitude mode, deg/s in rate mode.
    vs_log_angle_rms_deg : float
        RMS of simulated minus logged angle at the logged attitude stamps, deg (NaN for the
        log itself or without an attitude topic).
    vs_log_rate_rms_rad_s : float
        RMS of simulated minus logged rate at the logged rate stamps, rad/s.
    rate_corr : float
        Correlation of simulated and logged rate.
    noise_level : bool
        The logged or simulated rate is at noise level: correlation says nothing there.
    rate_mode : bool
        Flown on the log's rate setpoints (tracking in deg/s).
    """

    axis: str
    flown: str
    controller: str
    tracking_rms: float
    vs_log_angle_rms_deg: float = math.nan
    vs_log_rate_rms_rad_s: float = math.nan
    rate_corr: float = math.nan
    noise_level: bool = False
    rate_mode: bool = False


def _logged_rows(flight: FlightLog, axis: str, window: tuple[float, float], rate_mode: bool):
    """(stamps, logged angle) and (stamps, logged rate) of ``axis`` within ``window``."""
    i = AXES.index(axis)
    att = flight.attitude_euler()
    rates = flight.get(S_GYRO) or flight.get(S_RATES)
    aw = att.window(*window) if att is not None else None
    rw = rates.window(*window)
    return (aw.t_s, aw.values[:, i].astype(float)) if aw is not None else None, (rw.t_s, rw.values[:, i].astype(float))


def logged_on_twin_row(flight: FlightLog, axis: str, window: tuple[float, float], rate_mode: bool,
                       who: str = "") -> TwinFlight:  # fmt: skip
    """The log's own tracking of ``axis`` in ``window`` (the reference row)."""
    i = AXES.index(axis)
    if rate_mode:
        sp = flight.get(S_RATES_SP)
        rates = (flight.get(S_GYRO) or flight.get(S_RATES)).window(*window)
        e = np.degrees(sp.at(rates.t_s)[:, i] - rates.values[:, i]) if sp is not None and len(rates) else np.array([math.nan])
    else:
        sp = flight.setpoint_euler()
        att = flight.attitude_euler().window(*window)
        ok = sp is not None and len(att) > 0
        e = np.degrees(wrap_pi_array(sp.at(att.t_s)[:, i] - att.values[:, i])) if ok else np.array([math.nan])
    return TwinFlight(axis, "logged vehicle", f"the log ({who or flight.firmware})", float(np.sqrt(np.mean(e**2))),
                      rate_mode=rate_mode)  # fmt: skip


def fly_axis_on_twin(flight: FlightLog, axis: str, model: dict, ctrl, window: tuple[float, float], flown: str,
                     u_limit: float | None = None) -> TwinFlight | str:  # fmt: skip
    """Fly ``ctrl`` on the twin's model of ``axis`` from the log's setpoints over ``window`` and
    compare with the log (see :class:`TwinFlight`); a string says why it cannot be flown.

    ``model`` is the axis's entry of ``twin.json`` (b, tau_s, delay_s, disturbance, k_out):
    a firmware PID's normalised output reaches the model through ``k_out`` (known only from a
    closed-loop fit); our ADRC's output is the model's input itself.
    """
    from sitl_bridge.flights import closed_loop as cl
    from sitl_bridge.flights.tracking import at_noise_level

    i = AXES.index(axis)
    b = float(model["b"])
    if ctrl.kind == "pid":
        k_out = model.get("k_out")
        if k_out is None or not math.isfinite(k_out) or k_out == 0:
            return (f"the output scale of the {ctrl.firmware} controller on the twin is not known "
                    f"({model.get('method', '?')} fit; a closed-loop fit gives it)")  # fmt: skip
        b_c = b * float(k_out)
    else:
        b_c = b
    rate_mode = ctrl.gains is not None and ctrl.gains.angle_p == 0.0
    hz = cl.CONTROL_HZ if ctrl.kind == "adrc" else cl.PID_CONTROL_HZ
    dt = 1.0 / hz
    rates = flight.get(S_GYRO) or flight.get(S_RATES)
    t0 = cl.first_sample_at_or_after(rates.t_s, window[0])
    grid = t0 + np.arange(int(max(window[1] - t0, 0.0) * hz)) * dt
    if grid.size < 10:
        return f"window {window[0]:.2f}..{window[1]:.2f} s too short"
    if rate_mode:
        sp = flight.get(S_RATES_SP)
        if sp is None:
            return "no rate setpoint in the log"
        asp, rsp = None, sp.at(grid)[:, i].astype(float)
    else:
        sp = flight.setpoint_euler()
        if sp is None or flight.attitude_euler() is None:
            return "no attitude setpoint or attitude in the log"
        asp, rsp = sp.at(grid)[:, i].astype(float), None
    att = flight.attitude_euler()
    angle0 = float(att.at(grid[:1])[0, i]) if att is not None else 0.0
    rate0 = float(rates.at(grid[:1])[0, i])
    a_sim, w_sim, _ = cl.simulate_axis(ctrl, grid, asp, rsp, angle0, rate0, b_c, float(model.get("tau_s") or 0.0),
                                       float(model.get("disturbance") or 0.0), dt_s=dt,
                                       delay_s=float(model.get("delay_s") or 0.0), u_limit=u_limit)  # fmt: skip
    if not (np.all(np.isfinite(w_sim)) and np.all(np.isfinite(a_sim))):
        return "diverged on the twin"
    track = np.degrees(rsp - w_sim) if rate_mode else np.degrees(wrap_pi_array(asp - a_sim))
    logged_att, (tr, wl) = _logged_rows(flight, axis, (t0, grid[-1]), rate_mode)
    k = np.clip(np.rint((tr - t0) / dt).astype(int), 0, grid.size - 1)
    ws = w_sim[k]
    noisy = at_noise_level(np.degrees(wl)) or at_noise_level(np.degrees(ws))
    corr = float(np.corrcoef(ws, wl)[0, 1]) if ws.size > 2 and np.std(ws) > 0 and np.std(wl) > 0 else math.nan
    ang = math.nan
    if logged_att is not None and logged_att[0].size:
        ka = np.clip(np.rint((logged_att[0] - t0) / dt).astype(int), 0, grid.size - 1)
        ang = float(np.degrees(np.sqrt(np.mean(wrap_pi_array(a_sim[ka] - logged_att[1]) ** 2))))
    return TwinFlight(axis, flown, ctrl.notes, float(np.sqrt(np.mean(track**2))), ang,
                      float(np.sqrt(np.mean((ws - wl) ** 2))) if ws.size else math.nan, corr, bool(noisy), rate_mode)  # fmt: skip


def our_adrc_for_twin(axis: str, model: dict) -> AxisController:
    """Our ADRC for the twin's ``axis``: b = the twin's identified b (in its unit), w_c the
    paper's 22.2 rad/s (10 rad/s on yaw), TD 20 rad/s."""
    b = float(model["b"])
    wc = 10.0 if axis == "yaw" else PAPER_WC_RAD_S
    return AxisController("sitl-bridge", axis, "adrc", None, (b, wc), str(model.get("b_unit", "")),
                          f"our ADRC, b {b:.4g} (the twin's) per {model.get('b_unit', '')}, w_c {wc:g} rad/s")  # fmt: skip


def compare_on_twin(flight: FlightLog, twin: dict, window: tuple[float, float]) -> tuple[list[TwinFlight], list[str]]:
    """Per identified axis of ``twin``: the log's own tracking, the vehicle's own controller on
    the twin (its RMS difference to the log validates the twin) and our ADRC on the twin,
    from the log's setpoints over ``window``. Returns the rows and notes (what was not flown)."""
    from sitl_bridge.flights import closed_loop as cl

    rows: list[TwinFlight] = []
    notes: list[str] = []
    for axis, model in twin.get("axes", {}).items():
        if not isinstance(model, dict) or not model.get("identifiable") or axis not in AXES:
            continue
        fw = cl.vehicle_controller(flight, axis)
        rate_mode = fw is not None and fw.gains is not None and fw.gains.angle_p == 0.0
        rows.append(logged_on_twin_row(flight, axis, window, rate_mode, f"{fw.firmware} controller" if fw else ""))
        if fw is None:
            notes.append(f"{axis}: the {flight.firmware} controller is not known (no gains in the log): not flown on the twin")
        else:
            r = fly_axis_on_twin(flight, axis, model, fw, window, f"{fw.firmware} controller on the twin")
            if isinstance(r, TwinFlight):
                rows.append(r)
            else:
                notes.append(f"{axis}: {fw.firmware} controller: {r}")
        if rate_mode:
            notes.append(f"{axis}: rate setpoints (acro): our ADRC flies attitude setpoints, not flown on the twin")
            continue
        limit = None
        if fw is not None and fw.kind == "pid" and model.get("k_out"):
            limit = abs(float(model["k_out"])) * fw.gains.out_limit  # the firmware's own authority
        r = fly_axis_on_twin(flight, axis, model, our_adrc_for_twin(axis, model), window, "our ADRC on the twin", limit)
        if isinstance(r, TwinFlight):
            rows.append(r)
        else:
            notes.append(f"{axis}: our ADRC: {r}")
    return rows, notes


def validate_axis(flight: FlightLog, axis: str, r, mixer: MixerSpec, window: tuple[float, float], held_out: bool) -> dict:
    """Validation figures of one identified axis (see the module docstring)."""
    from sitl_bridge.flights import closed_loop as cl
    from sitl_bridge.flights.output_error import prediction_rms

    out: dict = {"window_s": list(window), "held_out": held_out,
                 "note": "" if held_out else "in-sample: the flight is too short to hold a part out"}  # fmt: skip
    st = _stretch(flight, axis, window, mixer)
    if st is not None:
        pred = prediction_rms([st], r.b, r.disturbance or 0.0, r.tau_s or 0.0, r.delay_s or 0.0, HORIZONS_S)
        out["prediction_rms_rad_s"] = {f"{h:g}": v for h, (v, _) in pred.items()}
        # the same error of predicting no change (the rate increment over the horizon): the model's
        # figure means something only below it
        still = prediction_rms([st], 0.0, 0.0, r.tau_s or 0.0, r.delay_s or 0.0, HORIZONS_S)
        out["no_change_rms_rad_s"] = {f"{h:g}": v for h, (v, _) in still.items()}
        out["prediction_starts"] = {f"{h:g}": n for h, (_, n) in pred.items()}
        out["logged_rate_std_rad_s"] = float(np.std(st.omega))
    ctrl = cl.vehicle_controller(flight, axis)
    if ctrl is None:
        return out
    model = {"b": r.b, "tau_s": r.tau_s, "delay_s": r.delay_s, "disturbance": r.disturbance, "k_out": r.k_out,
             "method": r.method}  # fmt: skip
    f = fly_axis_on_twin(flight, axis, model, ctrl, window, "own controller")
    if isinstance(f, str):
        out["closed_loop"] = f"skipped: {f}"
        return out
    out["closed_loop"] = {"controller": ctrl.notes, "rate_corr": f.rate_corr, "rate_rms_diff_rad_s": f.vs_log_rate_rms_rad_s,
                          "angle_rms_diff_deg": f.vs_log_angle_rms_deg, "noise_level": f.noise_level}  # fmt: skip
    return out


def hover_mass_kg(flight: FlightLog, mixer: MixerSpec, window: tuple[float, float]) -> float | None:
    """Mass held up by the rotors in ``window``: mean over the motor samples of the total
    thrust times cos(roll) cos(pitch), over g (kg; None unless the outputs are rotor speeds
    of a known thrust coefficient, i.e. forces in N). g is the standard 9.80665 m/s^2 (our
    JSBSim model's is 9.78 at the start point: the mass comes out 0.3 % low there)."""
    mot = flight.get(S_MOTORS)
    att = flight.attitude_euler()
    if mixer.unit != "rad_s" or mot is None or att is None:
        return None
    mw = mot.window(*window)
    if len(mw) < 3:
        return None
    tilt = att.at(mw.t_s)
    lift = mixer.forces(mw.values.astype(float)).sum(axis=1) * np.cos(tilt[:, 0]) * np.cos(tilt[:, 1])
    return float(np.mean(lift) / G_M_S2)


def twin_description(flight: FlightLog, ident, mixer: MixerSpec, window: tuple[float, float], held_out: bool) -> dict:
    """``twin.json`` content: vehicle, per-axis model and its validation."""
    axes = {}
    for a, r in ident.axes.items():
        if not r.identifiable:
            axes[a] = {"identifiable": False, "reason": r.reason}
            continue
        axes[a] = {"identifiable": True, "b": r.b, "b_unit": r.b_unit, "b_ci95": r.b_ci95, "tau_s": r.tau_s,
                   "delay_s": r.delay_s, "disturbance": r.disturbance, "method": r.method, "k_out": r.k_out,
                   "validation": validate_axis(flight, a, r, mixer, window, held_out)}  # fmt: skip
    frame = flight.frame
    mass = hover_mass_kg(flight, mixer, window)
    mass_src = "" if mass is None else f"mean rotor thrust x cos(roll) cos(pitch) / g over {window[0]:.1f}-{window[1]:.1f} s"
    return {
        "log": flight.path,
        "vehicle": {"firmware": f"{flight.firmware} {flight.firmware_version}", "type": flight.vehicle_type,
                    "frame": None if frame is None else f"{frame.name}, {frame.n_motors} motors ({frame.source})",
                    "hover_thrust": flight.hover_thrust, "hover_source": flight.hover_source, "mass_kg": mass,
                    "mass_source": mass_src},  # fmt: skip
        "axes": axes,
        "in_our_units": all(v.get("b_unit") in ("N", "N m") for v in axes.values() if v.get("identifiable")),
    }
