"""The two stages of a control step and the scenario's inputs on the control grid.

:class:`ControllerStage` (setpoint and controller update) runs in the autopilot process,
:class:`SimulatorStage` (disturbance, rotor commands, physics) in the simulator process, and
both in one process in :class:`~sitl_bridge.loop.ScenarioLoop`. :class:`ScenarioTables` holds
a scenario's commands and disturbances per control step. Nothing here knows MAVLink.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from itertools import chain, repeat

import numpy as np

from sitl_bridge.builders import fdm_config, make_controller
from sitl_bridge.config import Scenario
from sitl_bridge.core.controller import AttitudeController
from sitl_bridge.core.profiles import command_table, hold, torque_table
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.sim.vehicle import Vehicle, plant_step

_new_tuple = tuple.__new__


def _runs(rows: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Start index and length of each run of bit-identical rows of a float array (n, m)."""
    n = rows.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.intp), []
    bits = np.ascontiguousarray(rows, dtype=np.float64).view(np.int64)
    change = np.flatnonzero((bits[1:] != bits[:-1]).any(axis=1)) + 1
    starts = np.concatenate(([0], change))
    return starts, np.diff(np.append(starts, n)).tolist()


@dataclass(frozen=True)
class ScenarioTables:
    """A scenario's inputs on the control-time grid.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
    commands_rad : ndarray, shape (n, 3)
        Raw roll, pitch, yaw commands.
    torques_nm : ndarray, shape (n, 3)
        Body torque disturbance, FRD.
    thrust : ndarray, shape (n,), or None
        Commanded collective 0..1, or None for altitude hold.
    """

    t_s: np.ndarray
    commands_rad: np.ndarray
    torques_nm: np.ndarray
    thrust: np.ndarray | None

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> ScenarioTables:
        """Evaluate every profile of ``scenario`` at the control steps."""
        t = np.arange(scenario.n_control_steps) * scenario.sim.control_dt_s
        thrust = None if scenario.thrust_steps is None else hold(scenario.thrust_steps, t)
        return cls(t, command_table(scenario.commands, t), torque_table(scenario.disturbances, t), thrust)

    def __post_init__(self) -> None:
        # Per-step Python objects built once: indexing numpy scalars in the loop is slow. A run
        # of bit-identical rows shares one tuple (steps and torque windows are piecewise
        # constant; an episode of the gymnasium environment builds these anew).
        n = len(self.t_s)
        cols = [self.commands_rad.reshape(n, 3)]
        if self.thrust is not None:
            cols.append(self.thrust.reshape(n, 1))
        rows = np.hstack(cols) if len(cols) > 1 else cols[0]
        starts, counts = _runs(rows)
        firsts = rows[starts].tolist()
        if self.thrust is None:
            sps = [_new_tuple(AttitudeSetpoint, (r, p, y, None)) for r, p, y in firsts]
        else:
            sps = [_new_tuple(AttitudeSetpoint, (r, p, y, t)) for r, p, y, t in firsts]
        object.__setattr__(self, "_setpoints", tuple(chain.from_iterable(map(repeat, sps, counts))))
        tq = self.torques_nm.reshape(n, 3)
        starts, counts = _runs(tq)
        tqs = map(tuple, tq[starts].tolist())
        object.__setattr__(self, "_torques", tuple(chain.from_iterable(map(repeat, tqs, counts))))

    @property
    def setpoints(self) -> tuple[AttitudeSetpoint, ...]:
        """Every control step's setpoint (Python floats), indexed by step."""
        return self._setpoints

    @property
    def torques(self) -> tuple[tuple[float, float, float], ...]:
        """Every control step's disturbance torque (Python floats, N m), indexed by step."""
        return self._torques

    @cached_property
    def inputs(self) -> tuple[tuple[float, ...], ...]:
        """Every control step's (roll, pitch, yaw command, disturbance x, y, z) as one tuple.

        For the trace rows; built when first asked for (the gymnasium environment records
        no trace).
        """
        n = len(self.t_s)
        both = np.hstack([self.commands_rad.reshape(n, 3), self.torques_nm.reshape(n, 3)])
        starts, counts = _runs(both)
        rows6 = map(tuple, both[starts].tolist())
        return tuple(chain.from_iterable(map(repeat, rows6, counts)))

    def setpoint(self, k: int) -> AttitudeSetpoint:
        """The setpoint at control step k."""
        return self._setpoints[k]

    def torque(self, k: int) -> tuple[float, float, float]:
        """The disturbance torque at control step k, N m."""
        return self._torques[k]


def diverged_reason(s: VehicleState, limit_rad: float) -> str:
    """Empty string if the state is fine, else why the run must stop."""
    if not (abs(s.roll_rad) <= limit_rad and abs(s.pitch_rad) <= limit_rad):
        if not (math.isfinite(s.roll_rad) and math.isfinite(s.pitch_rad)):
            return f"non-finite attitude at t = {s.t_s:.3f} s"
        return (
            f"attitude beyond {math.degrees(limit_rad):.0f} deg at t = {s.t_s:.3f} s "
            f"(roll {math.degrees(s.roll_rad):.1f}, pitch {math.degrees(s.pitch_rad):.1f} deg)"
        )
    if not (math.isfinite(s.alt_m) and math.isfinite(s.yaw_rad)):
        return f"non-finite state at t = {s.t_s:.3f} s"
    return ""


def step_index(t_s: float, dt_s: float) -> int:
    """Control step index of a sim time (robust to the us rounding of MAVLink's time_usec)."""
    return int(round(t_s / dt_s))


class ControllerStage:
    """Controller stage of a control step: the scenario setpoint and the controller update.

    This is what the autopilot process runs per received state; :class:`ScenarioLoop`
    chains it with :class:`SimulatorStage` in one process.

    Parameters
    ----------
    scenario : Scenario
    controller : AttitudeController, optional
        Default: the scenario's controller.
    tables : ScenarioTables, optional
        Default: evaluated from ``scenario``.
    """

    def __init__(
        self, scenario: Scenario, controller: AttitudeController | None = None, tables: ScenarioTables | None = None
    ) -> None:
        self.scenario = scenario
        self.controller = controller if controller is not None else make_controller(scenario)
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(scenario)
        self.dt_s = scenario.sim.control_dt_s
        self.n_steps = min(scenario.n_control_steps, len(self.tables.t_s))

    def reset(self, observed: VehicleState) -> None:
        """Initialise the controller at the first observed state (holds the start height)."""
        self.controller.reset(observed, alt_ref_m=self.scenario.sim.initial_altitude_m)

    def setpoint(self, k: int) -> AttitudeSetpoint:
        """Scenario setpoint at step k (the last one after the end)."""
        return self.tables._setpoints[min(max(k, 0), self.n_steps - 1)]

    def control(
        self, k: int, observed: VehicleState, sp: AttitudeSetpoint | None = None
    ) -> tuple[AttitudeSetpoint, ControlOutput]:
        """One controller update at step k; ``sp`` overrides the scenario setpoint."""
        if sp is None:
            sp = self.tables._setpoints[k] if 0 <= k < self.n_steps else self.setpoint(k)
        return sp, self.controller.update(observed, sp)


class SimulatorStage:
    """Simulator stage of a control step: disturbance torque, rotor commands, physics substeps.

    This is what the simulator process runs per received actuator message.

    Parameters
    ----------
    scenario : Scenario
    tables : ScenarioTables, optional
    fdm : QuadrotorFDM, optional
        Reuse an FDM (it is reset); default a new one from ``scenario``.
    """

    ZERO_TORQUE = (0.0, 0.0, 0.0)

    def __init__(self, scenario: Scenario, tables: ScenarioTables | None = None, fdm: QuadrotorFDM | None = None) -> None:
        self.scenario = scenario
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(scenario)
        self.fdm = fdm if fdm is not None else QuadrotorFDM(fdm_config(scenario))
        self.n_sub = scenario.sim.substeps
        self.n_steps = min(scenario.n_control_steps, len(self.tables.t_s))
        self.limit_rad = math.radians(scenario.sim.divergence_deg)
        self.state: VehicleState | None = None
        r = scenario.realism
        if r.has_payload_events and not self.fdm.config.payload_slot:
            raise ValueError("the scenario picks up or drops a payload: its FDM needs FDMConfig(payload_slot=True)")
        self.vehicle = Vehicle(r, self.fdm, scenario.sim.control_rate_hz, self.n_sub, scenario.seed) if r.active else None
        self.control_dt_s = scenario.sim.control_dt_s
        self.plant: Callable[[int, float, tuple], VehicleState] | None = None

    def reset(self) -> VehicleState:
        """Start the FDM at the scenario's initial conditions; returns state_0.

        :attr:`plant` is then the step of the plant, ``plant(k, t_s, motors) -> state_{k+1}``
        (:func:`~sitl_bridge.sim.vehicle.plant_step`).
        """
        self.fdm.set_disturbance_torque(0.0, 0.0, 0.0)
        self.state = self.fdm.reset()
        if self.vehicle is not None:
            self.vehicle.reset(self.state)
        self.plant = plant_step(self.fdm, self.n_sub, self.tables.torques[: self.n_steps], self.vehicle)
        return self.state

    @property
    def sensor(self) -> tuple[float, ...] | None:
        """The IMU's latest sample (gyro rad/s, specific force m/s^2, FRD), None without an IMU."""
        return self.vehicle.sensor if self.vehicle is not None else None

    def torque(self, k: int) -> tuple[float, float, float]:
        """Disturbance torque at step k, N m (zero after the end)."""
        return self.tables._torques[k] if 0 <= k < self.n_steps else self.ZERO_TORQUE

    def diverged(self, state: VehicleState) -> str:
        """Why the run must stop at ``state`` ('' if it need not)."""
        lim = self.limit_rad
        if -lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m:
            return ""
        return diverged_reason(state, lim)

    def advance(self, k: int, motors: tuple[float, ...]) -> VehicleState:
        """Apply step k's torque and rotor commands (rad/s), step the plant; return state_{k+1}."""
        self.state = self.plant(k, k * self.control_dt_s, motors)
        return self.state

    def close(self) -> None:
        """Release JSBSim."""
        self.fdm.close()
