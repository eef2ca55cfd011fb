"""The vehicle around the FDM: what happens between an autopilot's rotor commands and its sensors.

:func:`plant_step` builds the one per-step plant function of a scenario, used by the
in-process loop and the simulator process alike: disturbance torque of the step, then, with
the scenario's realism (:mod:`sitl_bridge.sim.realism`) on,

1. the delay: the commands computed ``delay_steps`` control steps ago are applied
   (computation plus transport; before the first commands arrive the rotors hold their
   initial speeds);
2. the events due (rotor thrust loss, gyro bias step, wind change, payload picked up or
   dropped: the FDM's point mass, so JSBSim's mass, CG and inertia change);
3. the actuators (:class:`~sitl_bridge.sim.actuators.Actuators`: ESC resolution, thrust
   curve, idle, spin-up/down lag, slew, battery sag), stepped once per physics step, whose
   rotor speeds the FDM takes directly (its own first-order lag skipped); without them the
   FDM's lag follows the commands;
4. the physics steps, and the IMU (:class:`~sitl_bridge.sim.imu.ImuModel`) sampled on the
   new state.

Without realism it is the FDM's ``advance`` and the torque, nothing else (the paper's
vehicle, bit for bit). Randomness: one ``numpy.random.Generator`` seeded by the realism seed
(default: the scenario's), re-created at every reset; the IMU draws from it only.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

from sitl_bridge.core.types import VehicleState
from sitl_bridge.sim.actuators import Actuators
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.sim.imu import ImuModel
from sitl_bridge.sim.realism import RealismConfig

ZERO_TORQUE = (0.0, 0.0, 0.0)
# Where the IMU's inputs sit in a VehicleState (ImuCore.locate: the first of each run of fields).
_FIELDS = VehicleState._fields
_RATES_AT, _FORCE_AT, _ROTORS_AT = _FIELDS.index("p_rad_s"), _FIELDS.index("ax_m_s2"), _FIELDS.index("motor1_rad_s")
assert _FIELDS[_RATES_AT : _RATES_AT + 3] == ("p_rad_s", "q_rad_s", "r_rad_s")
assert _FIELDS[_FORCE_AT : _FORCE_AT + 3] == ("ax_m_s2", "ay_m_s2", "az_m_s2")
assert _FIELDS[_ROTORS_AT : _ROTORS_AT + 4] == ("motor1_rad_s", "motor2_rad_s", "motor3_rad_s", "motor4_rad_s")


class Vehicle:
    """The realism models of one flight, around ``fdm``.

    Parameters
    ----------
    realism : RealismConfig
    fdm : QuadrotorFDM
    control_rate_hz : int
        Rate of :meth:`step`, Hz (the IMU is sampled at most once per control step).
    n_sub : int
        Physics steps per control step.
    seed : int
        The noise's seed when ``realism.seed`` is None.

    Attributes
    ----------
    sensor : tuple of 6 float or None
        The IMU's latest sample: gyro p, q, r (rad/s) then specific force x, y, z (m/s^2),
        FRD; None without an IMU.
    samples : int
        IMU samples taken since :meth:`reset` (a new one each ``control_rate_hz /
        sample_rate_hz`` steps).
    """

    def __init__(self, realism: RealismConfig, fdm: QuadrotorFDM, control_rate_hz: int, n_sub: int, seed: int) -> None:
        self.realism = realism
        self.fdm = fdm
        self.control_rate_hz = control_rate_hz
        self.n_sub = n_sub
        self.seed = realism.seed if realism.seed is not None else seed
        self.sensor: tuple[float, ...] | None = None
        self.samples = 0
        self.imu: ImuModel | None = None
        self.actuators: Actuators | None = None
        self._substeps = range(n_sub)

    def reset(self, state0: VehicleState) -> None:
        """Start a flight at ``state0`` (the FDM's reset state): models anew, the noise re-seeded."""
        r = self.realism
        rng = np.random.default_rng(self.seed)
        w0 = (state0.motor1_rad_s, state0.motor2_rad_s, state0.motor3_rad_s, state0.motor4_rad_s)
        self._pending: deque[tuple[float, float, float, float]] = deque([w0] * r.delay_steps)
        self._events = list(r.events)
        self._loss: list[float] | None = None  # speed factor sqrt(1 - thrust lost) per rotor, once one lost any
        self._bias_step: tuple[float, float, float] | None = None  # the gyro_bias events' sum, rad/s
        dt_phys = 1.0 / (self.control_rate_hz * self.n_sub)
        self.actuators = Actuators(r.actuators, dt_phys, r.battery, initial_rad_s=w0) if r.actuators is not None else None
        self.imu = ImuModel(r.imu, self.control_rate_hz, rng) if r.imu is not None else None
        if self.imu is not None:
            self.imu.locate(_RATES_AT, _FORCE_AT, _ROTORS_AT)
        self.samples = 0
        self.sensor = None
        if self.imu is not None:
            self._sample(state0)

    def _sample(self, s: VehicleState) -> None:
        imu = self.imu
        # ImuModel's first call is a sample, then every control_rate_hz / sample_rate_hz calls
        sample = imu.step_state(s)
        self.samples = imu.samples
        b = self._bias_step
        self.sensor = sample if b is None else (sample[0] + b[0], sample[1] + b[1], sample[2] + b[2], *sample[3:])

    def _apply_events(self, t_s: float) -> None:
        events = self._events
        while events and events[0].t_s <= t_s + 1e-9:
            e = events.pop(0)
            if e.kind == "rotor_loss":
                if self._loss is None:
                    self._loss = [1.0, 1.0, 1.0, 1.0]
                self._loss[e.rotor - 1] = math.sqrt(max(0.0, 1.0 - e.fraction))
            elif e.kind == "gyro_bias":
                b = self._bias_step if self._bias_step is not None else (0.0, 0.0, 0.0)
                self._bias_step = (b[0] + e.vector[0], b[1] + e.vector[1], b[2] + e.vector[2])
            elif e.kind == "wind":
                self.fdm.set_wind(e.vector[0], e.vector[1])
            elif e.kind == "payload":
                self.fdm.set_payload(e.mass_kg, e.offset_m)

    def step(self, t_s: float, w1: float, w2: float, w3: float, w4: float) -> VehicleState:
        """Rotor commands (rad/s) computed at sim time ``t_s`` in; the state one control step later out."""
        pending = self._pending
        if pending:
            pending.append((w1, w2, w3, w4))
            w1, w2, w3, w4 = pending.popleft()
        if self._events:
            self._apply_events(t_s)
        loss = self._loss  # None: every rotor at full thrust (the factors would all be 1.0)
        act = self.actuators
        if act is None:
            if loss is not None:
                w1, w2, w3, w4 = w1 * loss[0], w2 * loss[1], w3 * loss[2], w4 * loss[3]
            state = self.fdm.advance(w1, w2, w3, w4, self.n_sub)
        else:
            spin, advance = act.step_speeds, self.fdm.advance_speeds
            for _ in self._substeps:
                s1, s2, s3, s4 = spin(w1, w2, w3, w4)
                if loss is not None:
                    s1, s2, s3, s4 = s1 * loss[0], s2 * loss[1], s3 * loss[2], s4 * loss[3]
                state = advance(s1, s2, s3, s4, 1)
        if self.imu is not None:
            self._sample(state)
        return state


def plant_step(
    fdm: QuadrotorFDM, n_sub: int, torques: tuple[tuple[float, float, float], ...], vehicle: Vehicle | None
) -> Callable[[int, float, tuple], VehicleState]:
    """The plant's control step: ``step(k, t_s, motors) -> state_{k+1}``.

    ``motors`` is a sequence whose first four items are the rotor commands (rad/s) of step
    ``k`` at sim time ``t_s``; the step's disturbance torque is ``torques[k]`` (zero after
    the end), set on the FDM when it changes. ``vehicle`` None: the ideal vehicle. Build it
    anew after every reset of the FDM.
    """
    n_table = len(torques)
    set_torque = fdm.set_disturbance_torque
    last = ZERO_TORQUE  # the torque the FDM has (a fresh reset: zero)
    advance = fdm.advance
    vstep = vehicle.step if vehicle is not None else None

    def step(k: int, t_s: float, motors: tuple) -> VehicleState:
        nonlocal last
        tq = torques[k] if k < n_table else ZERO_TORQUE
        if tq is not last and tq != last:
            set_torque(*tq)
            last = tq
        if vstep is None:
            return advance(motors[0], motors[1], motors[2], motors[3], n_sub)
        return vstep(t_s, motors[0], motors[1], motors[2], motors[3])

    return step
