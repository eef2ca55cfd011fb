"""Plain functions behind ``sitl-bridge log info`` and ``sitl-bridge identify`` (no argparse).

Owns what those commands do and write; the CLI maps :class:`FlightLogError` to one line on
stderr and exit status 2.

- :func:`log_info` returns the text of :func:`~sitl_bridge.flights.summary.format_info`;
- :func:`identify_log` identifies a log (or a project ``trace.csv``), writes
  ``identify.json`` (``{axis: {"b", "r2", "delay_s", "tau_s", ...}}``) and beside it
  ``identify.toml``, a scenario override with ``[controller] b`` / ``b_yaw`` and
  ``[payload] inertia_scale = l / (b Jyy)`` when b is in the controller's units (N, N m);
  for a flight log also ``NAME.twin.json``, whose per-axis ``validation`` (on the held-out
  end of the flight when it is long enough: prediction RMS at 0.1/0.5/1 s, the vehicle's
  own controller on the twin) is copied into each axis of ``identify.json``.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

from sitl_bridge.fileio import write_text
from sitl_bridge.flights.errors import FlightLogError
from sitl_bridge.flights.identify import AXES, Identification, identify_flight, identify_trace_csv
from sitl_bridge.flights.loader import flight_count, load_flight
from sitl_bridge.flights.summary import format_info
from sitl_bridge.output import json_safe

log = logging.getLogger(__name__)


def log_info(path: str) -> str:
    """Readable summary of a recorded flight (of each flight, for a file that holds several).

    Parameters
    ----------
    path : str
        ULog, DataFlash .bin, .tlog or blackbox file.

    Raises
    ------
    FlightLogError
        Unknown, truncated or corrupt file.
    """
    n = flight_count(path)
    if n == 1:
        return format_info(load_flight(path))
    parts = [f"flights   {n} in the file (--flight N picks one)"]
    for i in range(1, n + 1):
        parts += ["", f"## flight {i} of {n}", format_info(load_flight(path, i))]
    return "\n".join(parts)


def _is_trace_csv(path: str) -> bool:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.readline().startswith("t_s,")
    except OSError:
        return False


def override_toml(ident: Identification, source: str) -> str:
    """Scenario-override TOML text from an identification.

    Only values in the controller's own units are written: roll/pitch b in (rad/s^2)/N (the
    controller has one b for both; pitch preferred) and yaw b in (rad/s^2)/(N m). The
    payload ``inertia_scale`` is the nominal l/Jyy over the identified b (= l / (b Jyy)),
    written when it lies in the scenario's accepted range 0.2..5; ``inertia_axis_scale`` on top
    of it when the other of roll/pitch or yaw was identified too (Jxx, Jzz apart, as the twin).
    """
    from sitl_bridge.core.params import NOMINAL

    lines = [f"# identify: {source}", "# b in (rad/s^2)/N (roll, pitch) and (rad/s^2)/(N m) (yaw)"]
    ctrl: list[str] = []
    payload: list[str] = []
    rp = next((ident.axes[a] for a in ("pitch", "roll") if a in ident.axes and ident.axes[a].identifiable), None)
    if rp is not None and rp.b_unit == "N":
        ctrl.append(f"b = {rp.b:.4f}  # {rp.axis}, R^2 {rp.r2:.3f}, delay {rp.delay_s * 1e3:.1f} ms, tau {rp.tau_s * 1e3:.1f} ms")
        nominal = NOMINAL.b_pitch if rp.axis == "pitch" else NOMINAL.b_roll
        k = nominal / rp.b
        line = f"inertia_scale = {k:.4f}  # l/(b J) with l = {NOMINAL.arm_m} m, J = {NOMINAL.jyy_kg_m2} kg m^2"
        payload.append(line if 0.2 <= k <= 5.0 else f"# {line} (outside 0.2..5, not applied)")
        factors = [1.0, 1.0, 1.0]
        other = ident.axes.get("roll" if rp.axis == "pitch" else "pitch")
        if other is not None and other.identifiable and other.b_unit == "N" and other.b > 0:
            nominal_o = NOMINAL.b_roll if other.axis == "roll" else NOMINAL.b_pitch
            factors[("roll", "pitch").index(other.axis)] = nominal_o / other.b / k
        yy = ident.axes.get("yaw")
        if yy is not None and yy.identifiable and yy.b_unit == "N m" and yy.b > 0:
            factors[2] = NOMINAL.b_yaw / yy.b / k
        if factors != [1.0, 1.0, 1.0] and 0.2 <= k <= 5.0:
            line = (f"inertia_axis_scale = [{factors[0]:.4f}, {factors[1]:.4f}, {factors[2]:.4f}]  # Jxx, Jyy, Jzz "
                    "from each axis' b, on top of inertia_scale")  # fmt: skip
            ok = all(0.2 <= k * f <= 5.0 for f in factors)
            payload.append(line if ok else f"# {line} (outside 0.2..5, not applied)")
    elif rp is not None:
        lines.append(f"# {rp.axis} b = {rp.b:.4g} per {rp.b_unit}: not in the controller's units (N), not written")
    y = ident.axes.get("yaw")
    if y is not None and y.identifiable and y.b_unit == "N m":
        ctrl.append(f"b_yaw = {y.b:.4f}  # R^2 {y.r2:.3f}")
    for a, r in ident.axes.items():
        if not r.identifiable:
            lines.append(f"# {a}: {r.reason}")
    sim: list[str] = []
    if rp is not None and rp.b_unit == "N" and rp.tau_s is not None and 0.0 < rp.tau_s <= 1.0:
        sim.append(f"rotor_time_constant_s = {rp.tau_s:.4f}  # identified motor lag ({rp.method})")
    if ctrl:
        lines += ["", "[controller]", *ctrl]
    if payload:
        lines += ["", "[payload]", *payload]
    if sim:
        lines += ["", "[sim]", *sim]
    return "\n".join(lines) + "\n"


def twin_path(identify_json: str | Path) -> Path:
    """``twin.json`` beside an identify JSON (``NAME.json`` -> ``NAME.twin.json``)."""
    p = Path(identify_json)
    return p.with_name(p.stem + ".twin.json")


def identify_log(
    path: str,
    axes: Sequence[str] = AXES,
    out_path: str | Path = "identify.json",
    strict: bool = False,
    flight_index: int = 1,
    **kw,
) -> dict:
    """Identify control effectiveness from a log or a trace.csv and write the results.

    Parameters
    ----------
    path : str
        ULog, DataFlash, tlog, or a project ``trace.csv`` (recognised by its ``t_s,`` header).
    axes : sequence of str
        Axes to identify.
    out_path : str or Path
        JSON file (``{axis: {...}}``); ``identify.toml`` is written beside it (same stem).
    strict : bool
        Refuse (raise) when any requested axis is not identifiable; by default only when none is.
    flight_index : int
        Flight in the file, 1-based (a blackbox holds several).
    **kw
        Thresholds passed to :func:`~sitl_bridge.flights.identify.identify_arrays`.

    Returns
    -------
    dict
        The JSON content.

    Raises
    ------
    FlightLogError
        Unreadable file, or refusal (the reason of the first refused axis). The JSON and TOML
        are written before a refusal so the reasons are on disk.
    """
    axes = tuple(axes)
    unknown = [a for a in axes if a not in AXES]
    if unknown:
        raise FlightLogError(f"unknown axis {unknown[0]!r}: use roll, pitch, yaw")
    out = Path(out_path)
    for p in (out, out.with_suffix(".toml")):  # before the work, not after it
        if p.is_dir() and not p.is_symlink():
            raise FlightLogError(f"--out {p}: is a folder, not a file name")
    flight = None
    if _is_trace_csv(path):
        ident = identify_trace_csv(path, axes, **kw)
    else:
        flight = load_flight(path, flight_index)
        ident = identify_flight(flight, axes, **kw)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = ident.to_dict()
    write_text(out, json.dumps(json_safe(data), indent=2) + "\n")
    write_text(out.with_suffix(".toml"), override_toml(ident, path))
    log.info("wrote %s and %s", out, out.with_suffix(".toml"))
    if flight is not None and ident.validation_window is not None and ident.mixer is not None and ident.any_identifiable:
        from sitl_bridge.flights.twin import twin_description

        twin = twin_description(flight, ident, ident.mixer, ident.validation_window, ident.held_out)
        twin["override"] = str(out.with_suffix(".toml"))
        twin_path(out).write_text(json.dumps(json_safe(twin), indent=2) + "\n", encoding="utf-8")
        log.info("wrote %s", twin_path(out))
        for a, v in twin["axes"].items():  # the twin's validation, per axis, in identify.json too
            if "validation" in v and isinstance(data.get(a), dict):
                data[a]["validation"] = v["validation"]
        write_text(out, json.dumps(json_safe(data), indent=2) + "\n")
    refused = [r for r in ident.axes.values() if not r.identifiable]
    if refused and (strict or len(refused) == len(ident.axes)):
        r = refused[0]
        reason = r.reason if r.reason.startswith("not identifiable") else f"not identifiable: {r.reason}"
        raise FlightLogError(f"{path}: {r.axis}: {reason}")
    return data
