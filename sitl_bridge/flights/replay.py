"""Replaying a recorded flight: its setpoints flown by our controllers, compared with the log.

``replay(flight, window, controllers)`` writes the window as a scenario
(:mod:`sitl_bridge.flights.export`), flies it with each controller through the same loop as
``run`` (in-process, or the lockstep MAVLink processes, which give the same numbers), and
compares, per axis with angles wrapped:

* the real vehicle's own tracking (logged setpoint against logged attitude) at the log's
  attitude rate (:func:`~sitl_bridge.flights.tracking.recorded_tracking`);
* each simulated controller's tracking of the same setpoints at the control rate (RMS, max,
  ITAE/ITSE/IAE, quaternion error angle);
* simulated against logged attitude at the logged attitude stamps (RMS, correlation, and the
  lag from the cross-correlation peak on a uniform grid at the log's attitude rate). The lag
  is a whole number of log samples: its resolution is one sample (100 ms at 10 Hz) and it is
  positive when the simulation is behind the log. A correlation (and a lag) of signals at
  noise level is flagged (:func:`at_noise_level`): it says nothing about the controllers.

A rate-controlled segment (ACRO, manual rates, no attitude topic) gets the rate comparison
of the recorded vehicle only: our controllers fly attitude setpoints.
Every figure says at which rate and over which window it was made.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import load_scenario
from sitl_bridge.core.frames import euler_to_quat_array, quat_error_angle, wrap_pi_array
from sitl_bridge.core.types import AXES
from sitl_bridge.fileio import save_figure
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.export import Window, write_scenario
from sitl_bridge.flights.model import FlightLog
from sitl_bridge.flights.tracking import NOISE_FLOOR_DEG, NOISE_RATIO, TrackingResult, at_noise_level, recorded_tracking
from sitl_bridge.loop import run_inprocess
from sitl_bridge.results import RunResult

log = logging.getLogger(__name__)

#: Largest lag searched by the cross-correlation, s.
MAX_LAG_S = 0.5


@dataclass(frozen=True)
class AxisComparison:
    """One axis of one simulated controller (angles in deg).

    Attributes
    ----------
    sim_rms_deg, sim_max_deg : float
        Simulated tracking of the setpoint, at the control rate.
    itae, itse, iae : float
        SI integrals of the simulated tracking error (rad, s).
    vs_log_rms_deg : float
        Simulated minus logged attitude, at the logged attitude stamps.
    vs_log_corr : float
        Correlation of simulated and logged attitude (yaw unwrapped), at those stamps.
    lag_s : float
        Lag of the simulated attitude behind the logged one (cross-correlation peak; > 0:
        the simulation is late), on a uniform grid at the log's attitude rate.
    lag_resolution_s : float
        One sample of that grid, s: the lag is a multiple of it.
    logged_std_deg : float
        Standard deviation of the logged angle over the window (yaw unwrapped), deg.
    noise_level : bool
        The logged or the simulated angle is at noise level (:func:`at_noise_level`):
        ``vs_log_corr`` and ``lag_s`` carry no information.
    """

    sim_rms_deg: float
    sim_max_deg: float
    itae: float
    itse: float
    iae: float
    vs_log_rms_deg: float
    vs_log_corr: float
    lag_s: float
    lag_resolution_s: float = math.nan
    logged_std_deg: float = math.nan
    noise_level: bool = False


@dataclass
class ControllerReplay:
    """What one controller did with the log's setpoints."""

    controller: str
    diverged: bool
    reason: str
    axes: dict[str, AxisComparison]
    quat_error_rms_deg: float
    quat_error_max_deg: float
    realtime_factor: float
    result: RunResult = field(repr=False)


@dataclass
class ReplayReport:
    """A whole replay: the window, the recorded tracking and every controller's figures."""

    log_path: str
    log_format: str
    window: Window
    recorded: TrackingResult
    controllers: list[ControllerReplay]
    scenario_path: str
    transport: str
    control_rate_hz: float
    log_attitude_rate_hz: float
    notes: list[str]
    airframe: str = ""
    on_twin: list = field(default_factory=list)
    twin_path: str = ""

    def to_dict(self) -> dict:
        """Every number of the report (JSON)."""
        return {
            "log": self.log_path,
            "airframe": self.airframe,
            "format": self.log_format,
            "window": {"start_s": self.window.start_s, "end_s": self.window.end_s, "label": self.window.label,
                       "control": self.recorded.kind},  # fmt: skip
            "scenario": self.scenario_path,
            "transport": self.transport,
            "rates_hz": {"control": self.control_rate_hz, "log_attitude": self.log_attitude_rate_hz},
            "recorded_tracking": self.recorded.to_dict(),
            "controllers": {
                c.controller: {
                    "diverged": c.diverged,
                    "reason": c.reason,
                    "realtime_factor": c.realtime_factor,
                    "quat_error_rms_deg": c.quat_error_rms_deg,
                    "quat_error_max_deg": c.quat_error_max_deg,
                    "axes": {a: vars(m) for a, m in c.axes.items()},
                }
                for c in self.controllers
            },
            "on_twin": {"twin": self.twin_path, "rows": [vars(r) for r in self.on_twin]},
            "notes": self.notes,
        }


def _unwrap_cols(e: np.ndarray) -> np.ndarray:
    out = e.copy()
    out[:, 2] = np.unwrap(out[:, 2])
    return out


def _lag_s(sim: np.ndarray, logged: np.ndarray, rate_hz: float) -> float:
    """Lag of ``sim`` behind ``logged`` (both on one uniform grid) by the xcorr peak, s."""
    a = logged - logged.mean()
    b = sim - sim.mean()
    if a.size < 4 or not (np.std(a) > 0 and np.std(b) > 0):
        return math.nan
    max_lag = min(int(MAX_LAG_S * rate_hz), a.size // 2)
    lags = np.arange(-max_lag, max_lag + 1)
    scores = [float(np.dot(a[max(0, -k) : a.size - max(0, k)], b[max(0, k) : b.size - max(0, -k)])) for k in lags]
    return float(lags[int(np.argmax(scores))] / rate_hz)


def compare(result: RunResult, flight: FlightLog, window: Window) -> ControllerReplay:
    """Figures of one simulated run against its setpoints and against the logged attitude."""
    tr = result.trace
    dt = result.dt_s
    t_sim = tr["t_s"]
    sim_att = np.stack([tr[f"{a}_rad"] for a in AXES], axis=1)
    sim_cmd = np.stack([tr[f"{a}_cmd_rad"] for a in AXES], axis=1)
    err = wrap_pi_array(sim_cmd - sim_att)
    if t_sim.size:
        qe = np.degrees(quat_error_angle(euler_to_quat_array(sim_cmd), euler_to_quat_array(sim_att)))
    else:
        qe = np.array([math.nan])
    si = result.metrics()
    att = flight.attitude_euler()
    m = (att.t_s >= window.start_s) & (att.t_s <= window.start_s + t_sim.size * dt - dt)
    t_log = att.t_s[m] - window.start_s
    logged = att.values[m]
    k = np.clip(np.rint(t_log / dt).astype(int), 0, max(t_sim.size - 1, 0))
    sim_at_log = sim_att[k] if t_sim.size else np.full_like(logged, math.nan)
    diff = np.degrees(wrap_pi_array(sim_at_log - logged))
    rate = att.rate_hz
    grid = np.arange(0.0, t_log[-1] if t_log.size else 0.0, 1.0 / rate) if rate > 0 else np.zeros(0)
    log_grid = sim_grid = np.zeros((0, 3))
    if grid.size:
        log_grid = _unwrap_cols(att.values[np.clip(np.searchsorted(att.t_s, grid + window.start_s, side="right") - 1, 0, None)])
        sim_grid = _unwrap_cols(sim_att[np.clip(np.rint(grid / dt).astype(int), 0, t_sim.size - 1)])
    axes = {}
    for i, a in enumerate(AXES):
        e = np.degrees(err[:, i])
        corr = math.nan
        noisy, ystd = True, math.nan
        if t_log.size > 2:
            x, y = _unwrap_cols(sim_at_log)[:, i], _unwrap_cols(logged)[:, i]
            ystd = float(np.degrees(np.std(y)))
            noisy = at_noise_level(np.degrees(x)) or at_noise_level(np.degrees(y))
            if np.std(x) > 0 and np.std(y) > 0:
                corr = float(np.corrcoef(x, y)[0, 1])
        metric = si.get(a)
        axes[a] = AxisComparison(
            sim_rms_deg=float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
            sim_max_deg=float(np.max(np.abs(e))) if e.size else math.nan,
            itae=metric.itae if metric else math.nan,
            itse=metric.itse if metric else math.nan,
            iae=metric.iae if metric else math.nan,
            vs_log_rms_deg=float(np.sqrt(np.mean(diff[:, i] ** 2))) if diff.size else math.nan,
            vs_log_corr=corr,
            lag_s=_lag_s(sim_grid[:, i], log_grid[:, i], rate) if grid.size else math.nan,
            lag_resolution_s=1.0 / rate if rate > 0 else math.nan,
            logged_std_deg=ystd,
            noise_level=bool(noisy),
        )
    return ControllerReplay(
        controller=result.controller,
        diverged=result.diverged,
        reason=result.reason,
        axes=axes,
        quat_error_rms_deg=float(np.sqrt(np.mean(qe**2))),
        quat_error_max_deg=float(np.max(qe)),
        realtime_factor=result.realtime_factor,
        result=result,
    )


def airframe_text(scenario, overrides: tuple[str, ...]) -> str:
    """Which airframe the simulated controllers fly: the twin the scenario flies (``--twin``),
    the paper's, or a twin (``*.twin.json`` beside an override written by ``identify``) and
    how well it reproduces its log."""
    import json

    from sitl_bridge.core.params import NOMINAL
    from sitl_bridge.twin import airframe_text as scenario_airframe

    if scenario.twin is not None:
        return scenario_airframe(scenario)

    k = scenario.payload.inertia_scale
    tau = scenario.sim.rotor_time_constant_s
    body = (f"inertia x{k:g} (Jyy {NOMINAL.jyy_kg_m2 * k:.5f} kg m^2, b = l/J = {NOMINAL.b_pitch / k:.2f} (rad/s^2)/N), "
            f"rotor lag {tau * 1e3:.1f} ms")  # fmt: skip
    for ov in overrides:
        twin = Path(ov).with_name(Path(ov).stem + ".twin.json")
        if twin.is_file():
            try:
                t = json.loads(twin.read_text())
            except (OSError, ValueError):
                continue
            from sitl_bridge.twin import twin_summary

            how = twin_summary(t) or "no axis identified"
            return (f"the twin of `{t.get('log', '?')}` ({t.get('vehicle', {}).get('frame') or 'frame unknown'}) from "
                    f"`{ov}`: {body}. How well it reproduces the logged vehicle: {how}")  # fmt: skip
    if overrides:
        return f"the paper's 1.4 kg quadrotor with {', '.join(f'`{o}`' for o in overrides)} (no twin description): {body}"
    return (f"the paper's 1.4 kg quadrotor (Table 1), not the logged vehicle: {body}. No twin given "
            "(`identify LOG` writes one; pass its identify.toml with --override)")


def replay(
    flight: FlightLog,
    window: Window,
    controllers: list[str | None],
    out_dir: str | Path,
    transport: str = "inprocess",
    policy: str | None = None,
    collective: str = "hold",
    overrides: tuple[str, ...] = (),
    twin: str | None = None,
) -> ReplayReport:
    """Fly the window's setpoints with each controller and compare (see the module docstring).

    Parameters
    ----------
    flight : FlightLog
    window : Window
    controllers : list of str or None
        Controller names (None: the best available, as ``run``).
    out_dir : path
        Where the scenario (``scenario/replay.toml`` + CSV) goes.
    transport : {"inprocess", "mavlink"}
    policy : str, optional
        Policy folder for ``ddpg-adrc``.
    overrides : tuple of str
        Partial scenario files merged over the replay's (e.g. ``identify.toml``).
    collective : {"hold", "logged"}
        Our altitude hold, or the log's collective open loop (see
        :func:`~sitl_bridge.flights.export.write_scenario`).
    twin : str, optional
        A twin file (``identify``'s NAME.twin.json): the vehicle's own controller and our ADRC
        fly its axis model from the window's setpoints
        (:func:`~sitl_bridge.flights.twin.compare_on_twin`); a twin in our units is also the
        airframe of the JSBSim flights (:mod:`sitl_bridge.twin`).

    Raises
    ------
    FlightLogError
        The log lacks what the replay needs (e.g. no attitude topic: attitude replay
        unavailable).
    """
    out_dir = Path(out_dir)
    control = window.segment.control if window.segment is not None else "attitude"
    notes: list[str] = []
    twin_doc, flyable = None, None
    on_twin: list = []
    if twin is not None:
        from sitl_bridge.flights.twin import compare_on_twin
        from sitl_bridge.twin import TwinError, read_twin_document, twin_from_dict

        twin_doc = read_twin_document(twin)
        try:
            flyable = twin_from_dict(twin_doc, str(twin))
        except TwinError as exc:
            notes.append(f"the JSBSim flights fly the paper's airframe, not the twin: {exc}")
        on_twin, twin_notes = compare_on_twin(flight, twin_doc, (window.start_s, window.end_s))
        notes += [f"on the twin: {n}" for n in twin_notes]
    if control == "rate" or flight.attitude_euler() is None:
        recorded = recorded_tracking(flight, window=(window.start_s, window.end_s), kind="rate")
        why = flight.why_missing("attitude_q") or "rate-controlled segment"
        notes.append(f"rate-controlled window ({why}): compared is the logged body rate against the logged rate "
                     "setpoint (the recorded vehicle's own rate tracking); our controllers fly attitude setpoints, "
                     "so none is flown")  # fmt: skip
        return ReplayReport(flight.path, flight.format, window, recorded, [], "", transport, math.nan,
                            math.nan, notes, "none flown (rate-controlled window)", on_twin, str(twin or ""))  # fmt: skip
    recorded = recorded_tracking(flight, window=(window.start_s, window.end_s), kind="attitude")
    scenario_dir = out_dir / "scenario"
    if scenario_dir.is_symlink():  # a planted link would send the scenario files elsewhere
        raise FlightLogError(f"{scenario_dir}: a symbolic link where the replay's scenario folder goes: refused")
    scenario_path = write_scenario(flight, window, scenario_dir / "replay.toml", collective=collective)
    scenario = load_scenario(scenario_path, overrides)
    if flyable is not None:
        from sitl_bridge.twin import apply_twin

        scenario = apply_twin(scenario, flyable)
    runs: list[ControllerReplay] = []
    for i, name in enumerate(controllers):
        controller = resolve_controller(scenario, name, policy)
        log.info("replay: flying %s (%d/%d), %.1f s of setpoints, %s", controller.name, i + 1, len(controllers),
                 scenario.duration_s, transport)  # fmt: skip
        if transport == "mavlink":
            from sitl_bridge.transport.sitl import run_lockstep

            result = run_lockstep(scenario, controller_name=controller.name, policy=policy)
        else:
            result = run_inprocess(scenario, controller)
        runs.append(compare(result, flight, window))
    if scenario.thrust_steps is None:
        notes.append("collective: our altitude hold at the start height" + (
            " (the log gives no usable collective or hover thrust)" if collective == "logged" else ""))
    else:
        notes.append("collective: the log's, open loop, scaled to our hover")
    return ReplayReport(flight.path, flight.format, window, recorded, runs, str(scenario_path), transport,
                        1.0 / scenario.sim.control_dt_s, flight.attitude_euler().rate_hz, notes,
                        airframe_text(scenario, tuple(overrides)), on_twin, str(twin or ""))  # fmt: skip


def _fmt_lag(lag_s: float, res_s: float) -> str:
    """Lag in ms at its resolution (half a sample either way)."""
    if not math.isfinite(lag_s):
        return "-"
    return f"{lag_s * 1e3:+.0f} +- {res_s * 0.5e3:.0f}"


def format_report(rep: ReplayReport) -> str:
    """The ``report.md`` text."""
    w = rep.window
    rec = rep.recorded
    unit = "deg" if rec.kind == "attitude" else "deg/s"
    lines = [
        f"# Replay of `{Path(rep.log_path).name}` ({rep.log_format}), {w.label}",
        "",
        f"Window {w.start_s:.3f}..{w.end_s:.3f} s of the log ({w.end_s - w.start_s:.2f} s), control: {rec.kind}. "
        f"Transport: {rep.transport}. Scenario: `{rep.scenario_path or '-'}`.",
        "",
        f"Simulated airframe: {rep.airframe or '-'}.",
        "",
        f"## Recorded vehicle: its own tracking ({rec.kind}, {unit}, at {rec.rate_hz:.1f} Hz over "
        f"{rec.n_samples} samples, native {rec.native_rate_hz:.1f} Hz)",
        "",
        "| axis | RMS | max | mean |",
        "|---|---:|---:|---:|",
    ]
    for a, s in rec.axes.items():
        lines.append(f"| {a} | {s.rms:.3f} | {s.max_abs:.3f} | {s.mean:.3f} |")
    if rec.kind == "attitude":
        lines.append(f"\nQuaternion error angle: RMS {rec.quat_error_rms_deg:.3f} deg, max {rec.quat_error_max_deg:.3f} deg.")
    if rep.controllers:
        lines += [
            "",
            f"## Simulated controllers on the same setpoints (tracking at {rep.control_rate_hz:.0f} Hz; "
            f"against the log at the logged attitude stamps, {rep.log_attitude_rate_hz:.1f} Hz)",
            "",
            "| controller | axis | sim RMS deg | sim max deg | ITAE | ITSE | IAE | sim-log RMS deg | logged std deg | corr "
            "| lag ms |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        flagged = False
        for c in rep.controllers:
            for a, m in c.axes.items():
                flag = " (noise)" if m.noise_level else ""
                flagged |= m.noise_level
                lines.append(
                    f"| {c.controller} | {a} | {m.sim_rms_deg:.3f} | {m.sim_max_deg:.3f} | {m.itae:.4g} | {m.itse:.4g} | "
                    f"{m.iae:.4g} | {m.vs_log_rms_deg:.3f} | {m.logged_std_deg:.3f} | {m.vs_log_corr:.3f}{flag} | "
                    f"{_fmt_lag(m.lag_s, m.lag_resolution_s)}{flag} |"
                )
        res = next(iter(rep.controllers[0].axes.values())).lag_resolution_s
        lines += ["", f"Lag: cross-correlation peak of simulated against logged attitude on a {1.0 / res:.1f} Hz grid; "
                  f"a whole number of samples, resolution {res * 1e3:.0f} ms; > 0: the simulation is behind "
                  "the log."]  # fmt: skip
        if flagged:
            lines.append("(noise): the logged or simulated angle is at noise level on that axis "
                         f"(std < {NOISE_FLOOR_DEG:g} deg or < {NOISE_RATIO:g} x its sample-to-sample noise): "
                         "correlation and lag say nothing there.")  # fmt: skip
        lines += ["", "| controller | quaternion error RMS deg | max deg | diverged | real-time factor |"]
        lines += ["|---|---:|---:|---|---:|"]
        for c in rep.controllers:
            lines.append(f"| {c.controller} | {c.quat_error_rms_deg:.3f} | {c.quat_error_max_deg:.3f} | "
                         f"{'yes: ' + c.reason if c.diverged else 'no'} | {c.realtime_factor:.1f} |")  # fmt: skip
        lines += ["", "ITAE/ITSE/IAE: SI integrals of the simulated tracking error (rad, s) over the window."]
    if rep.on_twin:
        lines += ["", *_twin_section(rep)]
    if rep.notes:
        lines += ["", "## Notes", "", *[f"- {n}" for n in rep.notes]]
    return "\n".join(lines) + "\n"


def _twin_section(rep: ReplayReport) -> list[str]:
    """The ``--twin`` comparison: the log, the vehicle's own controller and ours on the twin."""
    w = rep.window
    lines = [
        f"## On the twin `{rep.twin_path}`: the logged vehicle, its own controller and ours (axis model)",
        "",
        f"Each axis's identified model (d(omega)/dt = b u_lag(t - delay) + d, motor lag tau) flown from the log's own "
        f"setpoints over {w.start_s:.2f}..{w.end_s:.2f} s, one axis at a time. The vehicle's own controller on the twin "
        "against the log validates the twin (it should give back the logged flight); our ADRC on the same twin answers "
        "how it would have flown this vehicle. Tracking in deg (deg/s for rate setpoints); against the log at the "
        "logged stamps.",
        "",
        "| axis | flown | tracking RMS | sim-log angle RMS deg | sim-log rate RMS rad/s | rate corr | controller |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in rep.on_twin:
        unit = " deg/s" if r.rate_mode else ""
        flag = " (noise)" if r.noise_level else ""
        lines.append(f"| {r.axis} | {r.flown} | {r.tracking_rms:.3f}{unit} | {r.vs_log_angle_rms_deg:.3f} | "
                     f"{r.vs_log_rate_rms_rad_s:.4f} | {r.rate_corr:.3f}{flag} | {r.controller} |")  # fmt: skip
    return lines


def plot_overlays(rep: ReplayReport, flight: FlightLog, out_dir: Path) -> list[Path]:
    """One PNG per axis: setpoint, logged attitude, each controller (deg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rep.controllers:
        return []
    w = rep.window
    att = flight.attitude_euler()
    sp = flight.setpoint_euler()
    ma = (att.t_s >= w.start_s) & (att.t_s <= w.end_s)
    ms = (sp.t_s >= w.start_s) & (sp.t_s <= w.end_s)
    paths = []
    for i, a in enumerate(AXES):
        fig, ax = plt.subplots(figsize=(9, 3.2))
        ax.step(sp.t_s[ms] - w.start_s, np.degrees(sp.values[ms, i]), "k--", where="post", lw=1.0, label="setpoint (log)")
        ax.plot(att.t_s[ma] - w.start_s, np.degrees(att.values[ma, i]), "k", lw=1.6, alpha=0.6, label="logged")
        for c in rep.controllers:
            tr = c.result.trace
            ax.plot(tr["t_s"], np.degrees(tr[f"{a}_rad"]), lw=1.0, label=c.controller)
        ax.set_xlabel(f"t (s) from {w.start_s:.2f} s of the log")
        ax.set_ylabel(f"{a} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.set_title(f"{Path(rep.log_path).name} {w.label}: {a}", fontsize=10)
        fig.tight_layout()
        path = out_dir / f"replay-{a}.png"
        save_figure(fig, path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def require_replayable(flight: FlightLog) -> None:
    """Refuse logs that are not a multicopter (one line, naming what is missing)."""
    if flight.vehicle_type not in ("multicopter", "unknown"):
        raise FlightLogError(f"{flight.path}: not a multicopter ({flight.vehicle_type}: {flight.vehicle_evidence})")
