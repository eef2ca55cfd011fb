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
    [[realism.event]]
    t_s = 4.0
    kind = "payload"              # picked up (mass_kg > 0) or dropped (mass_kg = 0)
    mass_kg = 0.3                 # the payload carried from then on, kg
    offset_m = [0.05, 0.0, 0.0]   # where it sits, m, FRD from the geometric centre

An empty sub-table turns a model on with its documented defaults.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from sitl_bridge.core.estimator import EstimatorConfig
from sitl_bridge.schema import SchemaError, Table, dataclass_from_table
from sitl_bridge.sim.actuators import ActuatorConfig, BatteryConfig
from sitl_bridge.sim.imu import ImuConfig

EVENT_KINDS = ("rotor_loss", "gyro_bias", "wind", "payload")
#: Heaviest payload accepted, kg.
MAX_PAYLOAD_KG = 10.0
#: Farthest payload offset accepted (each FRD component), m.
MAX_PAYLOAD_OFFSET_M = 1.0
#: Longest delay accepted, control steps.
MAX_DELAY_STEPS = 100


class RealismError(SchemaError):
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
        ``"wind"``: the mean wind becomes ``vector[0]`` m/s from ``vector[1]`` rad (a gust front);
        ``"payload"``: from then on the vehicle carries ``mass_kg`` (0: the payload dropped)
        at ``offset_m`` (a point mass: mass, CG and inertia change; it replaces any earlier one).
    rotor : int
    fraction : float
    vector : tuple of 3 float
    mass_kg : float
        Payload mass, kg (``"payload"``).
    offset_m : tuple of 3 float
        Payload position relative to the geometric centre, m, body FRD (``"payload"``).
    """

    t_s: float
    kind: str
    rotor: int = 0
    fraction: float = 0.0
    vector: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mass_kg: float = 0.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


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

    @property
    def has_payload_events(self) -> bool:
        """True when a payload is picked up or dropped during the flight (the FDM needs its slot)."""
        return any(e.kind == "payload" for e in self.events)


MODEL_KEYS = ("imu", "estimator", "actuators", "battery")
TOP_KEYS = (*MODEL_KEYS, "delay_steps", "seed", "event")
EVENT_KEYS = ("t_s", "kind", "rotor", "fraction", "vector", "mass_kg", "offset_m")


def _model(defaults: Any, top: Table, key: str) -> Any:
    """A model's config dataclass from its sub-table (an empty one: the defaults), or None."""
    if key not in top:
        return None
    return dataclass_from_table(defaults, top.table(key, tuple(f.name for f in dataclasses.fields(defaults))))


def realism_from_dict(table: Any, src: str = "<memory>") -> RealismConfig:
    """Validate the ``[realism]`` table of a scenario file (see the module docstring)."""
    top = Table(table, "realism", src, TOP_KEYS, RealismError)
    imu = _model(ImuConfig(), top, "imu")
    est = _model(EstimatorConfig(), top, "estimator")
    act = _model(ActuatorConfig(), top, "actuators")
    bat = _model(BatteryConfig(), top, "battery")
    if est is not None and imu is None:
        raise top.err("estimator", "needs [realism.imu]: the estimator fuses the IMU's samples")
    if bat is not None and act is None:
        raise top.err("battery", "needs [realism.actuators]: the battery feeds the motors")
    delay = top.get("delay_steps", int, 0, lambda v: 0 <= v <= MAX_DELAY_STEPS, f"must be in 0..{MAX_DELAY_STEPS}")
    seed = top.get("seed", int, None, lambda v: 0 <= v < 2**32, "must be in 0..2^32-1")
    events = []
    for e in top.tables("event", EVENT_KEYS):
        t = e.get("t_s", float, check=lambda v: v >= 0.0, msg="must be >= 0")
        kind = e.get("kind", str, check=lambda v: v in EVENT_KINDS, msg=f"must be one of {', '.join(EVENT_KINDS)}")
        rotor = e.get("rotor", int, 0)
        frac = e.get("fraction", float, 0.0)
        vec = e.vector("vector", 3, (0.0, 0.0, 0.0))
        mass = e.get("mass_kg", float, 0.0)
        off = e.vector("offset_m", 3, (0.0, 0.0, 0.0))
        if kind == "payload":
            if "mass_kg" not in e:
                raise e.err("mass_kg", "a payload event needs mass_kg (0: the payload dropped)")
            if not (0.0 <= mass <= MAX_PAYLOAD_KG):
                raise e.err("mass_kg", f"must be in 0..{MAX_PAYLOAD_KG:g} kg (got {mass})")
            if not all(abs(c) <= MAX_PAYLOAD_OFFSET_M for c in off):
                raise e.err("offset_m", f"each component must be within +-{MAX_PAYLOAD_OFFSET_M:g} m (got {list(off)})")
        elif "mass_kg" in e or "offset_m" in e:
            raise e.err("mass_kg" if "mass_kg" in e else "offset_m", "only a payload event takes it")
        if kind == "rotor_loss" and not (1 <= rotor <= 4 and 0.0 <= frac <= 1.0):
            raise e.err("rotor", f"rotor_loss needs rotor in 1..4 and fraction in 0..1 (got {rotor}, {frac})")
        if kind == "gyro_bias" and imu is None:
            raise e.err("kind", "gyro_bias needs [realism.imu]")
        if kind == "wind" and not (0.0 <= vec[0] <= 40.0):
            raise e.err("vector", f"wind speed must be in 0..40 m/s (got {vec[0]})")
        vector = (float(vec[0]), float(vec[1]), float(vec[2]))
        events.append(Event(t, kind, rotor, frac, vector, float(mass), (float(off[0]), float(off[1]), float(off[2]))))
    return RealismConfig(imu, est, act, bat, delay, seed, tuple(sorted(events, key=lambda ev: ev.t_s)))
