"""Realism of a scenario: sensors, estimator, delay, actuators, battery and in-flight events.

Everything here is off by default (a scenario without a ``[realism]`` table flies the ideal
vehicle of the paper, bit for bit as before). The models themselves live where their layer is:

* :mod:`sitl_bridge.sim.imu` -- gyro and accelerometer errors (simulator side, what
  HIL_SENSOR carries);
* :mod:`sitl_bridge.core.estimator` -- the attitude estimator the controller flies on
  (autopilot side);
* :mod:`sitl_bridge.sim.actuators` -- ESC resolution, thrust curve, idle, spin-up/down lag,
  slew limit, battery sag;
* the delay (computation plus transport, whole control steps) and the events are applied by
  :class:`~sitl_bridge.stages.SimulatorStage`.

This module owns the configuration and its loading from the ``[realism]`` table of a
scenario file (SI units, keys named as the dataclass fields)::

    [realism]
    delay_steps = 2
    seed = 7                      # the noise's own seed (default: the scenario's)
    [realism.imu]                 # sim.imu.ImuConfig fields
    sample_rate_hz = 1000
    [realism.estimator]           # core.estimator.EstimatorConfig fields
    [realism.actuators]           # sim.actuators.ActuatorConfig fields
    tau_up_s = 0.0125
    [realism.battery]             # sim.actuators.BatteryConfig fields
    [[realism.event]]
    t_s = 2.5
    kind = "rotor_loss"           # or "gyro_bias", "wind"
    rotor = 1                     # 1..4
    fraction = 0.3                # of its thrust lost

An empty sub-table turns a model on with its documented defaults.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from typing import Any

from sitl_bridge.core.estimator import EstimatorConfig
from sitl_bridge.sim.actuators import ActuatorConfig, BatteryConfig
from sitl_bridge.sim.imu import ImuConfig

EVENT_KINDS = ("rotor_loss", "gyro_bias", "wind")
#: Longest delay accepted, control steps.
MAX_DELAY_STEPS = 100


class RealismError(ValueError):
    """A ``[realism]`` table that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class Event:
    """Something that changes during a flight, at sim time ``t_s``.

    Attributes
    ----------
    t_s : float
        When, s (applied at the first control step at or after it).
    kind : str
        ``"rotor_loss"``: rotor ``rotor`` (1..4) loses ``fraction`` of its thrust from then on;
        ``"gyro_bias"``: the gyro's bias steps by ``vector`` (rad/s, FRD);
        ``"wind"``: the mean wind becomes ``vector[0]`` m/s from ``vector[1]`` rad (a gust front).
    rotor : int
    fraction : float
    vector : tuple of 3 float
    """

    t_s: float
    kind: str
    rotor: int = 0
    fraction: float = 0.0
    vector: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RealismConfig:
    """Which realism models a scenario flies with (None: off).

    Attributes
    ----------
    imu : ImuConfig or None
    estimator : EstimatorConfig or None
        Needs ``imu``: the controller flies on the estimate made from the IMU.
    actuators : ActuatorConfig or None
        Replaces the FDM's own first-order rotor lag.
    battery : BatteryConfig or None
        Needs ``actuators``.
    delay_steps : int
        Control steps between sensing and actuation (computation plus transport).
    seed : int or None
        Seed of the sensor noise (default: the scenario's seed).
    events : tuple of Event
    """

    imu: ImuConfig | None = None
    estimator: EstimatorConfig | None = None
    actuators: ActuatorConfig | None = None
    battery: BatteryConfig | None = None
    delay_steps: int = 0
    seed: int | None = None
    events: tuple[Event, ...] = ()

    @property
    def active(self) -> bool:
        """True when any model is on."""
        return self != RealismConfig()

    def describe(self) -> str:
        """One line: which models are on."""
        parts = []
        if self.imu is not None:
            parts.append(f"IMU {self.imu.sample_rate_hz} Hz")
        if self.estimator is not None:
            parts.append("attitude estimator")
        if self.actuators is not None:
            a = self.actuators
            parts.append(f"rotors {a.tau_up_s * 1e3:g}/{a.tau_down_s * 1e3:g} ms, {a.esc_protocol} ESC")
        if self.battery is not None:
            parts.append(f"{self.battery.cells}S battery")
        if self.delay_steps:
            parts.append(f"delay {self.delay_steps} steps")
        if self.events:
            parts.append(f"{len(self.events)} event(s)")
        return ", ".join(parts) if parts else "ideal"


def _fail(src: str, where: str, msg: str) -> RealismError:
    return RealismError(f"{src}: {where}: {msg}")


def _known(table: dict, known: tuple[str, ...], where: str, src: str) -> None:
    for key in table:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})"
            raise _fail(src, f"{where}.{key}", "unknown key" + hint)


def _value(v: Any, kind: Any, where: str, src: str) -> Any:
    """A TOML value as the dataclass field's type (float, int, str, bool, tuple of floats)."""
    text = str(kind)
    if "tuple" in text or "Vector3" in text:
        if not (isinstance(v, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
            raise _fail(src, where, f"expected a list of numbers, got {type(v).__name__}")
        out = tuple(float(x) for x in v)
        if not all(math.isfinite(x) for x in out):
            raise _fail(src, where, "every component must be finite")
        return out
    if "bool" in text:
        if not isinstance(v, bool):
            raise _fail(src, where, f"expected true or false, got {type(v).__name__}")
        return v
    if "float" in text:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise _fail(src, where, f"expected a number, got {type(v).__name__}")
        try:
            x = float(v)
        except OverflowError:
            raise _fail(src, where, "number too large") from None
        if not math.isfinite(x):
            raise _fail(src, where, f"must be finite, got {v!r}")
        return x
    if "int" in text:
        if isinstance(v, bool) or not isinstance(v, int):
            raise _fail(src, where, f"expected an integer, got {type(v).__name__}")
        return v
    if "str" in text:
        if not isinstance(v, str):
            raise _fail(src, where, f"expected a string, got {type(v).__name__}")
        return v
    raise _fail(src, where, f"unsupported field type {kind}")


def _model(cls: type, table: Any, where: str, src: str) -> Any:
    """A config dataclass from its TOML table: unknown keys and bad values name the key."""
    if not isinstance(table, dict):
        raise _fail(src, where, f"expected a table, got {type(table).__name__}")
    fields = {f.name: f.type for f in dataclasses.fields(cls)}
    _known(table, tuple(fields), where, src)
    kwargs = {k: _value(v, fields[k], f"{where}.{k}", src) for k, v in table.items()}
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise _fail(src, where, str(exc)) from None


def realism_from_dict(table: Any, src: str = "<memory>") -> RealismConfig:
    """Validate the ``[realism]`` table of a scenario file (see the module docstring)."""
    where = "realism"
    if not isinstance(table, dict):
        raise _fail(src, where, f"expected a table, got {type(table).__name__}")
    _known(table, ("imu", "estimator", "actuators", "battery", "delay_steps", "seed", "event"), where, src)
    imu = _model(ImuConfig, table["imu"], "realism.imu", src) if "imu" in table else None
    est = _model(EstimatorConfig, table["estimator"], "realism.estimator", src) if "estimator" in table else None
    act = _model(ActuatorConfig, table["actuators"], "realism.actuators", src) if "actuators" in table else None
    bat = _model(BatteryConfig, table["battery"], "realism.battery", src) if "battery" in table else None
    if est is not None and imu is None:
        raise _fail(src, "realism.estimator", "needs [realism.imu]: the estimator fuses the IMU's samples")
    if bat is not None and act is None:
        raise _fail(src, "realism.battery", "needs [realism.actuators]: the battery feeds the motors")
    delay = _value(table.get("delay_steps", 0), int, "realism.delay_steps", src)
    if not 0 <= delay <= MAX_DELAY_STEPS:
        raise _fail(src, "realism.delay_steps", f"must be in 0..{MAX_DELAY_STEPS} (got {delay})")
    seed = table.get("seed")
    if seed is not None:
        seed = _value(seed, int, "realism.seed", src)
        if not 0 <= seed < 2**32:
            raise _fail(src, "realism.seed", "must be in 0..2^32-1")
    events = table.get("event", [])
    if not isinstance(events, list):
        raise _fail(src, "realism.event", "expected an array of tables ([[realism.event]])")
    out = []
    for i, e in enumerate(events):
        w = f"realism.event[{i}]"
        if not isinstance(e, dict):
            raise _fail(src, w, "expected a table")
        _known(e, ("t_s", "kind", "rotor", "fraction", "vector"), w, src)
        if "t_s" not in e or "kind" not in e:
            raise _fail(src, w, "t_s and kind are required")
        t = _value(e["t_s"], float, f"{w}.t_s", src)
        kind = _value(e["kind"], str, f"{w}.kind", src)
        if t < 0.0:
            raise _fail(src, f"{w}.t_s", f"must be >= 0 (got {t})")
        if kind not in EVENT_KINDS:
            raise _fail(src, f"{w}.kind", f"must be one of {', '.join(EVENT_KINDS)} (got {kind!r})")
        rotor = _value(e.get("rotor", 0), int, f"{w}.rotor", src)
        frac = _value(e.get("fraction", 0.0), float, f"{w}.fraction", src)
        vec = _value(e.get("vector", [0.0, 0.0, 0.0]), tuple[float, ...], f"{w}.vector", src)
        if kind == "rotor_loss" and not (1 <= rotor <= 4 and 0.0 <= frac <= 1.0):
            raise _fail(src, w, f"rotor_loss needs rotor in 1..4 and fraction in 0..1 (got {rotor}, {frac})")
        if kind != "rotor_loss" and len(vec) != 3:
            raise _fail(src, f"{w}.vector", f"expected 3 numbers, got {len(vec)}")
        if kind == "gyro_bias" and imu is None:
            raise _fail(src, w, "gyro_bias needs [realism.imu]")
        if kind == "wind" and not (0.0 <= vec[0] <= 40.0):
            raise _fail(src, f"{w}.vector", f"wind speed must be in 0..40 m/s (got {vec[0]})")
        out.append(Event(t, kind, rotor, frac, tuple(vec) if len(vec) == 3 else (0.0, 0.0, 0.0)))
    return RealismConfig(imu, est, act, bat, delay, seed, tuple(sorted(out, key=lambda ev: ev.t_s)))
