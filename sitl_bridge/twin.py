"""The twin of a logged vehicle as the airframe a scenario flies (reading ``twin.json``).

``sitl-bridge identify LOG`` writes ``NAME.twin.json`` (:mod:`sitl_bridge.flights.twin`:
per-axis b with its interval, motor time constant, delay, the vehicle, the validation). This
module owns what flies of it: :func:`load_twin` reads the file into a :class:`VehicleTwin`,
:func:`apply_twin` makes it a scenario's airframe, :func:`airframe_text` says in one line
which airframe a scenario flies (every report prints it).

What the twin changes, and what it does not:

- inertia, per axis: ``inertia_scale = l / (b J)`` from the identified pitch b (else roll) in
  our controller's units, (rad/s^2)/N, for the whole tensor, and ``inertia_axis_scale``
  on top of it for each axis identified apart: Jxx from a roll b (``l / (b Jxx)``), Jzz from a
  yaw b in (rad/s^2)/(N m) (``1 / (b Jzz)``); an axis not identified follows the first scale.
  The plant is JSBSim's model with those principal moments (``FDMConfig.inertia_axis_scale``).
  Moments that no rigid body has (one larger than the sum of the other two: a yaw b lumps
  the rotors' drag coefficient with the inertia) are flown as identified and said so;
- mass: ``mass_scale`` from the identified mass (the mean thrust in the air over g), when the
  twin has one; else Table 1's 1.4 kg, and the text says so;
- the rotor time constant (``[sim] rotor_time_constant_s``, or the actuator model's
  spin-up/down constants when ``[realism.actuators]`` is on) and the delay
  (``[realism] delay_steps``, the delay in whole control steps);
- **not** the controller: its b and w_c stay the scenario's (the twin is the vehicle; telling
  the controller the plant is what ``identify.toml``'s ``[controller] b`` does).

A scenario's ``[payload]`` scales are relative to the airframe flown: with a twin they multiply
the twin's (a campaign's drawn payloads are payloads on the twin).
Only a twin in our units flies here: one identified from a foreign airframe has b per
normalised output, which our rotor model cannot take; ``replay`` flies that one on the axis
model (:mod:`sitl_bridge.flights.twin`). Such a twin is refused in one line saying so.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl_bridge.core.params import NOMINAL
from sitl_bridge.errors import UsageError
from sitl_bridge.schema import SchemaError

#: Largest twin file read, bytes.
MAX_TWIN_BYTES = 1 << 20
#: Accepted ranges of the twin's scales against Table 1 (those of a scenario's [payload]).
INERTIA_RANGE = (0.2, 5.0)
MASS_RANGE = (0.2, 2.2)


class TwinError(UsageError, SchemaError):
    """A twin file that cannot be flown: one line naming the file and why (exit 2)."""


@dataclass(frozen=True)
class VehicleTwin:
    """The identified vehicle, as scales of the paper's quadrotor (Table 1).

    Attributes
    ----------
    path : str
        The twin file.
    log : str
        The log it was identified from.
    vehicle : str
        Firmware and frame, as the log says.
    axis : str
        The axis whose b gives the inertia (``"pitch"`` or ``"roll"``).
    b : float
        That axis's b, (rad/s^2)/N.
    b_ci95 : (float, float)
        Its 95 % interval.
    inertia_scale : float
        l / (b J) against Table 1's J.
    mass_scale : float
        Identified mass over Table 1's 1.4 kg (1.0 when not identified).
    mass_kg : float or None
        The identified mass, kg (None: not identified).
    rotor_time_constant_s : float or None
        Identified motor time constant, s (None: not identified, the scenario's stays).
    delay_s : float
        Identified delay, s.
    yaw_b : float or None
        Identified yaw b, (rad/s^2)/(N m) (gives Jzz).
    inertia_axis_scale : (float, float, float)
        Factors on Jxx, Jyy, Jzz on top of ``inertia_scale`` (1 for an axis not identified apart).
    validation : str
        How well the twin reproduces its log (:func:`twin_summary`).
    """

    path: str
    log: str
    vehicle: str
    axis: str
    b: float
    b_ci95: tuple[float, float]
    inertia_scale: float
    mass_scale: float = 1.0
    mass_kg: float | None = None
    rotor_time_constant_s: float | None = None
    delay_s: float = 0.0
    yaw_b: float | None = None
    validation: str = ""
    inertia_axis_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def inertia_kg_m2(self) -> tuple[float, float, float]:
        """The twin's principal moments Jxx, Jyy, Jzz, kg m^2 (Table 1's times the scales)."""
        kx, ky, kz = self.inertia_axis_scale
        k = self.inertia_scale
        return NOMINAL.jxx_kg_m2 * k * kx, NOMINAL.jyy_kg_m2 * k * ky, NOMINAL.jzz_kg_m2 * k * kz

    @property
    def rigid_body(self) -> bool:
        """True when the moments satisfy the triangle inequality (each <= the sum of the others)."""
        j = self.inertia_kg_m2
        return all(j[i] <= j[(i + 1) % 3] + j[(i + 2) % 3] for i in range(3))

    def describe(self) -> str:
        """One line: which vehicle, what of it flies, how well it reproduces its log."""
        lo, hi = self.b_ci95
        mass = (f"mass {self.mass_kg:.3f} kg (x{self.mass_scale:.3g})" if self.mass_kg is not None
                else f"mass not identified (Table 1's {NOMINAL.mass_kg:g} kg)")  # fmt: skip
        tau = (f"rotor lag {self.rotor_time_constant_s * 1e3:.1f} ms" if self.rotor_time_constant_s is not None
               else "rotor lag not identified (the scenario's)")  # fmt: skip
        inertia = f"inertia x{self.inertia_scale:.4g}"
        if tuple(self.inertia_axis_scale) != (1.0, 1.0, 1.0):
            jx, jy, jz = self.inertia_kg_m2
            inertia += (f", per axis Jxx/Jyy/Jzz {jx:.4g}/{jy:.4g}/{jz:.4g} kg m^2"
                        + ("" if self.rigid_body else " (no rigid body has these moments: flown as identified)"))  # fmt: skip
        yaw = "" if self.yaw_b is None else f"; yaw b {self.yaw_b:.4g} (rad/s^2)/(N m)"
        text = (f"the twin of `{Path(self.log).name}` ({self.vehicle}) from `{self.path}`: {self.axis} b {self.b:.4g} "
                f"(95 % {lo:.4g}..{hi:.4g}) (rad/s^2)/N, i.e. {inertia}; {mass}; {tau}; "
                f"delay {self.delay_s * 1e3:.1f} ms{yaw}")  # fmt: skip
        return text + (f". Validation: {self.validation}" if self.validation else "")


def twin_summary(twin: dict) -> str:
    """One part per identified axis of a ``twin.json`` document: b, interval, validation."""
    parts = []
    for a, v in twin.get("axes", {}).items():
        if not isinstance(v, dict) or not v.get("identifiable"):
            continue
        ci = v.get("b_ci95") or (math.nan, math.nan)
        val = v.get("validation", {})
        pred = val.get("prediction_rms_rad_s", {})
        text = f"{a}: b {v['b']:.4g} (95 % {ci[0]:.4g}..{ci[1]:.4g}) per {v.get('b_unit', '')} by {v.get('method', '')}"
        if pred:
            text += ", prediction RMS " + "/".join(f"{pred[k]:.3g}" for k in pred) + f" rad/s at {'/'.join(pred)} s"
            still = val.get("no_change_rms_rad_s") or {}
            if still:
                text += " (no-change " + "/".join(f"{still[k]:.3g}" for k in still) + ")"
        clp = val.get("closed_loop")
        if isinstance(clp, dict):
            text += f", own controller on the twin: rate corr {clp['rate_corr']:.3f}, RMS {clp['rate_rms_diff_rad_s']:.3g} rad/s"
            text += " (noise level)" if clp.get("noise_level") else ""
        w = val.get("window_s")
        if w:
            text += f" on {w[0]:.1f}-{w[1]:.1f} s" + (" (held out)" if val.get("held_out") else " (in-sample)")
        parts.append(text)
    return "; ".join(parts)


def _number(doc: dict, key: str, where: str) -> float | None:
    v = doc.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TwinError(f"{where}: {key}: expected a finite number, got {str(v)[:40]!r}")
    return float(v)


def twin_from_dict(doc: Any, path: str = "<memory>") -> VehicleTwin:
    """A :class:`VehicleTwin` from a ``twin.json`` document (see the module docstring).

    Raises
    ------
    TwinError
        Not a twin document, no roll/pitch axis identified, b not in our units or giving an
        inertia outside 0.2..5 x Table 1's.
    """
    if not isinstance(doc, dict) or not isinstance(doc.get("axes"), dict):
        raise TwinError(f"{path}: not a twin file (no 'axes' table; `sitl-bridge identify LOG` writes NAME.twin.json)")
    axes = doc["axes"]
    veh = doc.get("vehicle") if isinstance(doc.get("vehicle"), dict) else {}
    vehicle = str(veh.get("firmware") or "firmware unknown").strip() + ", " + str(veh.get("frame") or "frame unknown")
    ax = next((a for a in ("pitch", "roll") if isinstance(axes.get(a), dict) and axes[a].get("identifiable")), None)
    if ax is None:
        raise TwinError(f"{path}: neither pitch nor roll was identified: no inertia to fly")
    a = axes[ax]
    unit = a.get("b_unit")
    if unit != "N":
        raise TwinError(f"{path}: {ax} b is per {unit or 'unknown unit'} of a {vehicle} vehicle, not (rad/s^2)/N: "
                        "our rotor model cannot fly it (`replay LOG --twin` flies it on the axis model)")  # fmt: skip
    where = f"{path}: axes.{ax}"
    b = _number(a, "b", where)
    if b is None or b <= 0:
        raise TwinError(f"{where}: b must be a positive number")
    ci = a.get("b_ci95") or [math.nan, math.nan]
    ci = (float(ci[0]), float(ci[1])) if isinstance(ci, list) and len(ci) == 2 else (math.nan, math.nan)
    nominal = NOMINAL.b_pitch if ax == "pitch" else NOMINAL.b_roll
    k_j = nominal / b
    if not INERTIA_RANGE[0] <= k_j <= INERTIA_RANGE[1]:
        lo_j, hi_j = INERTIA_RANGE
        raise TwinError(f"{where}: b {b:.4g} gives inertia x{k_j:.3g} of Table 1's, outside {lo_j:g}..{hi_j:g}")
    tau = _number(a, "tau_s", where)
    delay = _number(a, "delay_s", where) or 0.0
    if not 0.0 <= delay <= 1.0:
        raise TwinError(f"{where}: delay_s must be in 0..1 s, got {delay:g}")
    mass = _number(veh, "mass_kg", f"{path}: vehicle")
    k_m = 1.0 if mass is None else mass / NOMINAL.mass_kg
    if not MASS_RANGE[0] <= k_m <= MASS_RANGE[1]:
        lo_m, hi_m = MASS_RANGE
        raise TwinError(f"{path}: vehicle.mass_kg {mass:g} is x{k_m:.3g} of Table 1's, outside {lo_m:g}..{hi_m:g}")
    y = axes.get("yaw")
    yaw_ok = isinstance(y, dict) and y.get("identifiable") and y.get("b_unit") == "N m"
    yaw_b = _number(y, "b", f"{path}: axes.yaw") if yaw_ok else None
    factors = [1.0, 1.0, 1.0]
    other = "roll" if ax == "pitch" else "pitch"
    o = axes.get(other)
    if isinstance(o, dict) and o.get("identifiable") and o.get("b_unit") == "N":
        factors[AXIS_INDEX[other]] = _axis_factor(_number(o, "b", f"{path}: axes.{other}"), other, k_j, path)
    if yaw_b is not None:
        factors[2] = _axis_factor(yaw_b, "yaw", k_j, path)
    return VehicleTwin(path=path, log=str(doc.get("log", "?")), vehicle=vehicle, axis=ax, b=b, b_ci95=ci,
                       inertia_scale=k_j, mass_scale=k_m, mass_kg=mass,
                       rotor_time_constant_s=tau if tau is not None and 0.0 < tau <= 1.0 else None,
                       delay_s=delay, yaw_b=yaw_b, validation=twin_summary(doc),
                       inertia_axis_scale=(factors[0], factors[1], factors[2]))  # fmt: skip


AXIS_INDEX = {"roll": 0, "pitch": 1, "yaw": 2}


def _axis_factor(b: float | None, axis: str, k_j: float, path: str) -> float:
    """The factor on the ``axis`` moment over ``k_j`` that an identified b of that axis gives."""
    if b is None or b <= 0:
        raise TwinError(f"{path}: axes.{axis}: b must be a positive number")
    nominal = {"roll": NOMINAL.b_roll, "pitch": NOMINAL.b_pitch, "yaw": NOMINAL.b_yaw}[axis]
    k = nominal / b
    if not INERTIA_RANGE[0] <= k <= INERTIA_RANGE[1]:
        lo_j, hi_j = INERTIA_RANGE
        raise TwinError(f"{path}: axes.{axis}: b {b:.4g} gives {axis} inertia x{k:.3g} of Table 1's, outside {lo_j:g}..{hi_j:g}")
    return k / k_j


def load_twin(path: str | Path) -> VehicleTwin:
    """Read a ``twin.json`` (a regular file of at most 1 MiB) into a :class:`VehicleTwin`."""
    return twin_from_dict(read_twin_document(path), str(path))


def read_twin_document(path: str | Path) -> dict:
    """The JSON document of a twin file (a regular file of at most 1 MiB, with an ``axes`` table)."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{path}: twin file not found" if not p.exists() else f"{path}: not a regular file")
    if p.stat().st_size > MAX_TWIN_BYTES:
        raise TwinError(f"{path}: larger than {MAX_TWIN_BYTES} bytes: not a twin file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise TwinError(f"{path}: cannot read as JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("axes"), dict):
        raise TwinError(f"{path}: not a twin file (no 'axes' table; `sitl-bridge identify LOG` writes NAME.twin.json)")
    return doc


def apply_twin(scenario: Any, twin: VehicleTwin) -> Any:
    """``scenario`` flying ``twin`` (see the module docstring); the controller is unchanged.

    Raises
    ------
    TwinError
        The twin's scales times the scenario's [payload] fall outside the model's ranges.
    """
    k_j = twin.inertia_scale * scenario.payload.inertia_scale
    k_m = twin.mass_scale * scenario.payload.mass_scale
    per_axis = [k_j * a * b for a, b in zip(twin.inertia_axis_scale, scenario.payload.inertia_axis_scale, strict=True)]
    if (not all(INERTIA_RANGE[0] <= k <= INERTIA_RANGE[1] for k in (k_j, *per_axis))
            or not MASS_RANGE[0] <= k_m <= MASS_RANGE[1]):  # fmt: skip
        raise TwinError(f"{twin.path}: the twin with {scenario.source}'s payload (mass x{k_m:.3g}, inertia x{k_j:.3g} of "
                        "Table 1's) is outside the model's ranges")  # fmt: skip
    sim, realism = scenario.sim, scenario.realism
    tau = twin.rotor_time_constant_s
    if tau is not None:
        sim = dataclasses.replace(sim, rotor_time_constant_s=tau)
        if realism.actuators is not None:
            realism = dataclasses.replace(realism, actuators=dataclasses.replace(realism.actuators, tau_up_s=tau, tau_down_s=tau))
    steps = int(round(twin.delay_s * sim.control_rate_hz))
    if steps:
        realism = dataclasses.replace(realism, delay_steps=steps)
    return dataclasses.replace(scenario, sim=sim, realism=realism, twin=twin)


def resolve_twin_path(value: str, naming_file: str | Path | None) -> Path:
    """A twin path as written in a file: relative to that file's folder (absolute as given)."""
    p = Path(value)
    if p.is_absolute() or naming_file is None or str(naming_file).startswith("<"):
        return p
    return (Path(naming_file).parent / p).resolve()


def airframe_text(scenario: Any) -> str:
    """Which airframe ``scenario`` flies, in one line (every report prints it)."""
    pl = scenario.payload
    extra = ""
    if (pl.mass_scale, pl.inertia_scale) != (1.0, 1.0):
        extra = f", payload mass x{pl.mass_scale:g}, inertia x{pl.inertia_scale:g} on top"
    if tuple(pl.inertia_axis_scale) != (1.0, 1.0, 1.0):
        extra += ", Jxx/Jyy/Jzz x" + "/".join(f"{k:g}" for k in pl.inertia_axis_scale) + " on top"
    if scenario.twin is not None:
        return scenario.twin.describe() + extra
    act = scenario.realism.actuators if scenario.realism is not None else None
    if act is not None:  # the realistic actuators replace the FDM's rotor lag
        lag = f"rotor lag {act.tau_up_s * 1e3:.1f} ms up, {act.tau_down_s * 1e3:.1f} ms down (realistic actuators)"
    else:
        lag = f"rotor lag {scenario.sim.rotor_time_constant_s * 1e3:.1f} ms"
    return f"the paper's 1.4 kg quadrotor (Table 1), {lag}{extra}"
