"""The control step split in its two halves, shared by the in-process loop and the processes.

One control step k of a scenario is

    controller half:  sp_k = setpoint(k);  out_k = controller.update(observe(state_k), sp_k)
    simulator half:   motors_k = actuate(out_k.motor_rad_s); torque_k; FDM steps -> state_{k+1}

:class:`ControlHalf` is what the autopilot process runs per HIL_STATE_QUATERNION, and
:class:`SimHalf` what the simulator process runs per HIL_ACTUATOR_CONTROLS. Both are built
from the runner's own pieces (``ScenarioTables``, ``fdm_config``, ``make_controller``), and
:func:`run_split_inprocess` chains them in one process, which is the order of operations of
``runner.run_inprocess``: so the in-process trace and the lockstep MAVLink trace are the same
numbers.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.controller import AttitudeController
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.runner import (
    Recorder,
    RunResult,
    ScenarioTables,
    diverged_reason,
    fdm_config,
    make_controller,
)
from sitl_bridge.transport.codec import quantize_motors, quantize_state


def step_index(t_s: float, dt_s: float) -> int:
    """Control step index of a sim time (robust to the us rounding of time_usec)."""
    return int(round(t_s / dt_s))


class ControlHalf:
    """Controller half of the step: setpoint from the scenario tables, controller update.

    Parameters
    ----------
    sc : Scenario
    controller : AttitudeController, optional
        Default: the scenario's controller.
    """

    def __init__(self, sc: Scenario, controller: AttitudeController | None = None) -> None:
        self.sc = sc
        self.ctrl = controller if controller is not None else make_controller(sc)
        self.tables = ScenarioTables.from_scenario(sc)
        self.dt_s = sc.sim.control_dt_s
        self.n_steps = sc.n_control_steps

    def reset(self, observed: VehicleState) -> None:
        """Initialise the controller at the first observed state (holds the start height)."""
        self.ctrl.reset(observed, alt_ref_m=self.sc.sim.initial_altitude_m)

    def setpoint(self, k: int) -> AttitudeSetpoint:
        """Scenario setpoint at step k (the last one after the end)."""
        return self.tables.setpoint(min(max(k, 0), self.n_steps - 1))

    def control(
        self, k: int, observed: VehicleState, sp: AttitudeSetpoint | None = None
    ) -> tuple[AttitudeSetpoint, ControlOutput]:
        """One controller update at step k; ``sp`` overrides the scenario setpoint."""
        if sp is None:
            sp = self.setpoint(k)
        return sp, self.ctrl.update(observed, sp)


class SimHalf:
    """Simulator half of the step: disturbance torque, rotor commands, physics substeps.

    Parameters
    ----------
    sc : Scenario
    """

    def __init__(self, sc: Scenario) -> None:
        from sitl_bridge.sim.fdm import QuadrotorFDM

        self.sc = sc
        self.tables = ScenarioTables.from_scenario(sc)
        self.fdm = QuadrotorFDM(fdm_config(sc))
        self.n_sub = sc.sim.substeps
        self.n_steps = sc.n_control_steps
        self.limit_rad = math.radians(sc.sim.divergence_deg)
        self._last_torque = (0.0, 0.0, 0.0)
        self.state: VehicleState | None = None

    def reset(self) -> VehicleState:
        """Start the FDM; returns state_0."""
        self.state = self.fdm.reset()
        self._last_torque = (0.0, 0.0, 0.0)
        return self.state

    def torque(self, k: int) -> np.ndarray:
        """Disturbance torque at step k, N m (zero after the end)."""
        if 0 <= k < self.n_steps:
            return self.tables.torques_nm[k]
        return np.zeros(3)

    def advance(self, k: int, motors: tuple[float, ...]) -> VehicleState:
        """Apply step k's torque and (already decoded) rotor commands; step; return state_{k+1}."""
        tq = self.torque(k)
        tq_t = (float(tq[0]), float(tq[1]), float(tq[2]))
        if tq_t != self._last_torque:
            self.fdm.set_disturbance_torque(*tq_t)
            self._last_torque = tq_t
        self.fdm.set_rotor_commands(*motors)
        self.fdm.step(self.n_sub)
        self.state = self.fdm.state()
        return self.state

    def diverged(self, state: VehicleState) -> str:
        """Why the run must stop at ``state`` ('' if it need not)."""
        return diverged_reason(state, self.limit_rad)

    def close(self) -> None:
        """Release JSBSim."""
        self.fdm.close()


def run_split_inprocess(sc: Scenario, controller: AttitudeController | None = None) -> RunResult:
    """``run_inprocess`` written with the two halves (reference for the lockstep run)."""
    ch = ControlHalf(sc, controller)
    sh = SimHalf(sc)
    rec = Recorder()
    reason = ""
    wall0 = time.perf_counter()
    try:
        state = sh.reset()
        ch.reset(quantize_state(state))
        for k in range(sc.n_control_steps):
            sp, out = ch.control(k, quantize_state(state))
            motors = quantize_motors(out.motor_rad_s)
            rec.record(state, sp, out, motors, sh.torque(k))
            reason = sh.diverged(state)
            if reason:
                break
            state = sh.advance(k, motors)
    finally:
        sh.close()
    return make_result(sc, ch.ctrl, rec, time.perf_counter() - wall0, reason, "inprocess-split")


def make_result(
    sc: Scenario,
    ctrl: Any,
    rec: Recorder,
    wall_s: float,
    reason: str,
    transport: str,
    extra: dict | None = None,
    diverged: bool | None = None,
) -> RunResult:
    """Wrap a recorded trace as a :class:`RunResult`."""
    trace = rec.arrays()
    n = len(trace["t_s"])
    ex = {"saturated_steps": getattr(ctrl, "saturation_count", 0)} if ctrl is not None else {}
    ex.update(extra or {})
    return RunResult(
        scenario=sc.name,
        controller=ctrl.name if ctrl is not None else sc.controller.name,
        dt_s=sc.sim.control_dt_s,
        trace=trace,
        sim_time_s=n * sc.sim.control_dt_s,
        wall_time_s=wall_s,
        diverged=bool(reason) if diverged is None else diverged,
        reason=reason,
        commanded_axes=sc.commanded_axes,
        transport=transport,
        extra=ex,
    )
