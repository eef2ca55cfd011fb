"""The twin of a logged vehicle: what ``identify`` writes beside its results, and its validation.

Owns :func:`twin_description` (``twin.json``): per axis the identified b with its 95 %
interval, motor time constant and delay, the method; the vehicle (firmware, frame, hover
thrust); and how well the axis model reproduces the log on a part of the flight **not used
for fitting** (the last ``HOLDOUT_FRACTION`` of the longest in-air stretch when it is at least
``MIN_HOLDOUT_S`` long, else in-sample, and it says so):

- multi-step prediction error of the rate at 0.1, 0.5 and 1 s horizons (the model run from
  the logged actuator differential with the rate reset to the log at each start);
- with the vehicle's own controller in the loop (our ADRC; for a firmware PID only when the
  fit was closed-loop, which gives its output scale), the simulated rate against the logged
  one: correlation and RMS difference, flagged at noise level like a replay.

The twin in our simulator is the scenario override ``identify.toml`` (``[payload]
inertia_scale = l / (b J)``, ``[sim] rotor_time_constant_s``): only for a vehicle whose b is in
our controller's units (N), i.e. our own flights; a foreign airframe's b is per normalised
output and says so.
"""

from __future__ import annotations

import math

import numpy as np

from sitl_bridge.flights.model import S_GYRO, S_MOTORS, S_RATES, FlightLog, MixerSpec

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
    from sitl_bridge.core.types import AXES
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


def validate_axis(flight: FlightLog, axis: str, r, mixer: MixerSpec, window: tuple[float, float], held_out: bool) -> dict:
    """Validation figures of one identified axis (see the module docstring)."""
    from sitl_bridge.flights import closed_loop as cl
    from sitl_bridge.flights.output_error import prediction_rms
    from sitl_bridge.flights.tracking import at_noise_level

    out: dict = {"window_s": list(window), "held_out": held_out,
                 "note": "" if held_out else "in-sample: the flight is too short to hold a part out"}  # fmt: skip
    st = _stretch(flight, axis, window, mixer)
    if st is not None:
        pred = prediction_rms([st], r.b, r.disturbance or 0.0, r.tau_s or 0.0, r.delay_s or 0.0, HORIZONS_S)
        out["prediction_rms_rad_s"] = {f"{h:g}": v for h, (v, _) in pred.items()}
        out["logged_rate_std_rad_s"] = float(np.std(st.omega))
    ctrl = cl.vehicle_controller(flight, axis)
    if ctrl is not None and (ctrl.kind == "adrc" or r.method == "closed-loop"):
        k_out = 1.0
        if ctrl.kind != "adrc":
            out["closed_loop"] = "skipped: the output scale of a firmware PID is not kept in the result"
            return out
        dt = 1.0 / cl.CONTROL_HZ
        grid = window[0] + np.arange(int((window[1] - window[0]) * cl.CONTROL_HZ)) * dt
        sp = flight.setpoint_euler()
        att = flight.attitude_euler()
        rates = flight.get(S_GYRO) or flight.get(S_RATES)
        if sp is None or att is None or grid.size < 10:
            return out
        i = ("roll", "pitch", "yaw").index(axis)
        _, w_sim, _ = cl.simulate_axis(ctrl, grid, sp.at(grid)[:, i].astype(float), None,
                                       float(att.at(grid[:1])[0, i]), float(rates.at(grid[:1])[0, i]),
                                       r.b * k_out, r.tau_s or 0.0)  # fmt: skip
        rw = rates.window(*window)
        k = np.clip(np.rint((rw.t_s - window[0]) / dt).astype(int), 0, grid.size - 1)
        ws, wl = w_sim[k], rw.values[:, i]
        noisy = at_noise_level(np.degrees(wl)) or at_noise_level(np.degrees(ws))
        corr = float(np.corrcoef(ws, wl)[0, 1]) if np.std(ws) > 0 and np.std(wl) > 0 else math.nan
        rms = float(np.sqrt(np.mean((ws - wl) ** 2)))
        out["closed_loop"] = {"controller": ctrl.notes, "rate_corr": corr, "rate_rms_diff_rad_s": rms,
                              "noise_level": bool(noisy)}  # fmt: skip
    return out


def twin_description(flight: FlightLog, ident, mixer: MixerSpec, window: tuple[float, float], held_out: bool) -> dict:
    """``twin.json`` content: vehicle, per-axis model and its validation."""
    axes = {}
    for a, r in ident.axes.items():
        if not r.identifiable:
            axes[a] = {"identifiable": False, "reason": r.reason}
            continue
        axes[a] = {"identifiable": True, "b": r.b, "b_unit": r.b_unit, "b_ci95": r.b_ci95, "tau_s": r.tau_s,
                   "delay_s": r.delay_s, "disturbance": r.disturbance, "method": r.method,
                   "validation": validate_axis(flight, a, r, mixer, window, held_out)}  # fmt: skip
    frame = flight.frame
    return {
        "log": flight.path,
        "vehicle": {"firmware": f"{flight.firmware} {flight.firmware_version}", "type": flight.vehicle_type,
                    "frame": None if frame is None else f"{frame.name}, {frame.n_motors} motors ({frame.source})",
                    "hover_thrust": flight.hover_thrust, "hover_source": flight.hover_source},  # fmt: skip
        "axes": axes,
        "in_our_units": all(v.get("b_unit") in ("N", "N m") for v in axes.values() if v.get("identifiable")),
    }


def twin_summary(twin: dict) -> str:
    """One line per identified axis: b, interval, validation (for a replay report's header)."""
    parts = []
    for a, v in twin.get("axes", {}).items():
        if not v.get("identifiable"):
            continue
        ci = v.get("b_ci95") or (math.nan, math.nan)
        val = v.get("validation", {})
        pred = val.get("prediction_rms_rad_s", {})
        text = f"{a}: b {v['b']:.4g} (95 % {ci[0]:.4g}..{ci[1]:.4g}) per {v.get('b_unit', '')} by {v.get('method', '')}"
        if pred:
            text += ", prediction RMS " + "/".join(f"{pred[k]:.3g}" for k in pred) + f" rad/s at {'/'.join(pred)} s"
        clp = val.get("closed_loop")
        if isinstance(clp, dict):
            text += f", own controller on the twin: rate corr {clp['rate_corr']:.3f}, RMS {clp['rate_rms_diff_rad_s']:.3g} rad/s"
            text += " (noise level)" if clp.get("noise_level") else ""
        w = val.get("window_s")
        if w:
            text += f" on {w[0]:.1f}-{w[1]:.1f} s" + (" (held out)" if val.get("held_out") else " (in-sample)")
        parts.append(text)
    return "; ".join(parts)
