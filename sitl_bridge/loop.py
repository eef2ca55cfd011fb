"""The in-process loop: one scenario, JSBSim and the controller stepped together in sim time.

Data flow of one control step k (t_k = k dt), written once in :meth:`ScenarioLoop.fly`:

    scenario tables (setpoint, torque at t_k)
    -> controller view of the state (``observe``: the MAVLink round trip,
       :func:`~sitl_bridge.transport.codec.controller_view`)
    -> controller step (:attr:`~sitl_bridge.core.controller.AttitudeController.step`)
    -> rotor commands as the simulator decodes them (``actuate``:
       :func:`~sitl_bridge.transport.codec.quantize_motors`)
    -> FDM (:meth:`~sitl_bridge.sim.fdm.QuadrotorFDM.advance`, ``substeps`` physics steps)
    -> state at t_{k+1}

The MAVLink processes run the same parts on either side of the link
(:class:`~sitl_bridge.stages.ControllerStage`, :class:`~sitl_bridge.stages.SimulatorStage`),
so a lockstep run and an in-process run give the same numbers. A run returns a
:class:`~sitl_bridge.results.RunResult`; ``sitl_bridge.output`` writes its files once.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sitl_bridge.builders import make_controller
from sitl_bridge.config import Scenario
from sitl_bridge.core.controller import AttitudeController, control_output
from sitl_bridge.core.types import VehicleState
from sitl_bridge.results import Recorder, RunResult, result_from_trace
from sitl_bridge.sim.fdm import QuadrotorFDM
from sitl_bridge.stages import ScenarioTables, SimulatorStage, diverged_reason
from sitl_bridge.transport.codec import controller_view, quantize_motors, quantize_state
from sitl_bridge.transport.observation import View, make_observe


class ScenarioLoop:
    """The scenario stepped one control step at a time in one process.

    Shared by ``run``, the gymnasium environment and the benchmarks.

    Parameters
    ----------
    scenario : Scenario
    controller : AttitudeController
    observe : callable, optional
        ``observe(state) -> View``: what the controller reads of the true state; default the
        MAVLink codec's round trip (:func:`~sitl_bridge.transport.codec.controller_view`).
    actuate : callable, optional
        ``actuate(motor_rad_s) -> (w1, w2, w3, w4)``: what the FDM receives of the rotor
        commands; default the codec's round trip.
    tables : ScenarioTables, optional
        Inputs on the control grid (default: evaluated from ``scenario``).
    fdm : QuadrotorFDM, optional
        Reuse an FDM (it is reset); default a new one from ``scenario``.
    """

    def __init__(
        self,
        scenario: Scenario,
        controller: AttitudeController,
        observe: Callable[[VehicleState], View] | None = None,
        actuate: Callable[[tuple], tuple] | None = None,
        tables: ScenarioTables | None = None,
        fdm: QuadrotorFDM | None = None,
    ) -> None:
        self.scenario = scenario
        self.controller = controller
        self._observe_given = observe
        self.observe = observe or controller_view
        self.actuate = actuate or quantize_motors
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(scenario)
        self.simulator_stage = SimulatorStage(scenario, self.tables, fdm)
        self.fdm = self.simulator_stage.fdm
        self.n_steps = self.simulator_stage.n_steps
        self.k = 0
        self.state: VehicleState | None = None
        self._view: View | None = None
        self._view_of: VehicleState | None = None

    def reset(self) -> VehicleState:
        """Back to the scenario's start; returns the true initial state."""
        stage = self.simulator_stage
        self.state = stage.reset()
        if self._observe_given is None:  # the autopilot's view, its estimator started anew
            v = stage.vehicle
            sensor = (lambda: (v.samples, v.sensor)) if v is not None else None
            self.observe = make_observe(self.scenario.realism, sensor, self.scenario.sim.control_rate_hz)
        self._view_of = None
        # the controller starts at what the autopilot would decode of state_0 (rotor speeds
        # unknown: no hover seeding) and holds the start height, as ControllerStage.reset
        self.controller.reset(quantize_state(self.state), alt_ref_m=self.scenario.sim.initial_altitude_m)
        self.k = 0
        return self.state

    def set_axis_gains(self, axis: int, b: float, wc_rad_s: float) -> None:
        """Give one ADRC axis (0 roll, 1 pitch, 2 yaw) new (b, w_c) from the next step on.

        As a gain scheduler's answer sets them: the controller's fixed gains, which
        :meth:`reset` restores, stay.
        """
        self.controller.set_axis_gains(axis, b, wc_rad_s)

    def view(self) -> View:
        """What the controller reads of the current state, ``observe(state)``, computed once per state."""
        state = self.state
        if self._view_of is not state:
            self._view = self.observe(state)
            self._view_of = state
        return self._view  # type: ignore[return-value]

    def observed_attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) the controller sees of the current state, rad."""
        v = self.view()
        return v[0], v[1], v[2]

    def step(self, recorder: Recorder | None = None) -> str:
        """Fly control step k (``fly(1)``): control from the state at t_k, then physics to t_{k+1}.

        Returns an empty string, or the reason the run must stop (divergence); the row of
        step k (state at t_k, its command and control) goes to ``recorder``. After the
        scenario's end the last setpoint and no disturbance are held.
        """
        return self.fly(1, recorder, _past_end=True)

    def fly(
        self,
        n: int,
        recorder: Recorder | None = None,
        on_step: Callable[[VehicleState, int], str] | None = None,
        *,
        _past_end: bool = False,
    ) -> str:
        """Fly up to ``n`` control steps (not beyond the scenario's end): the control step.

        Returns '' or the reason the run stopped. ``on_step(state, k)``, if given, is called
        after each step with the new true state and its step index k (the loop's own
        :attr:`state` and :attr:`k` are set when ``fly`` returns, an exception included); a
        non-empty string it returns stops the flight there and is returned (the gymnasium
        environment's reward and termination).
        """
        k0 = self.k
        stage = self.simulator_stage
        n = min(n, self.n_steps - k0) if not _past_end else n
        if n <= 0:
            return ""
        setpoints = self.tables.setpoints
        inputs = self.tables.inputs if recorder is not None else ()
        last_sp = setpoints[-1]
        n_table = self.n_steps
        observe, actuate = self.observe, self.actuate
        cstep = self.controller.step
        plant = stage.plant
        dt = stage.control_dt_s
        record = recorder.record_flat if recorder is not None else None
        lim = stage.limit_rad
        state = self.state
        view = self.view()
        k_next = k0
        try:
            for k in range(k0, k0 + n):
                sp = setpoints[k] if k < n_table else last_sp
                o = cstep(*view, *sp)
                motors = actuate(o)
                if record is not None:
                    record(state, motors, o[4:], inputs[k] if k < n_table else (*sp[:3], 0.0, 0.0, 0.0))
                if not (-lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m):
                    reason = diverged_reason(state, lim)
                    if reason:
                        return reason
                state = plant(k, k * dt, motors)
                view = observe(state)
                k_next = k + 1
                if on_step is not None:
                    stop = on_step(state, k_next)
                    if stop:
                        return stop
            return ""
        finally:  # where the flight stopped, an exception included
            self.k = k_next
            self.state = stage.state = state
            self._view, self._view_of = view, state

    @property
    def done(self) -> bool:
        """True when the scenario's duration has been flown."""
        return self.k >= self.n_steps

    def close(self) -> None:
        """Release the FDM."""
        self.simulator_stage.close()


def run_inprocess(
    scenario: Scenario,
    controller: AttitudeController | None = None,
    observe: Callable[[VehicleState], View] | None = None,
    actuate: Callable[[tuple], tuple] | None = None,
) -> RunResult:
    """Fly scenario ``scenario`` with JSBSim and the controller in this process.

    Parameters
    ----------
    scenario : Scenario
    controller : AttitudeController, optional
        Default: :func:`make_controller` of the scenario.
    observe, actuate : callable, optional
        See :class:`ScenarioLoop`.
    """
    ctrl = controller if controller is not None else make_controller(scenario)
    loop = ScenarioLoop(scenario, ctrl, observe, actuate)
    rec = Recorder()
    reason = ""
    wall0 = time.perf_counter()
    try:
        loop.reset()
        reason = loop.fly(loop.n_steps, rec)
    finally:
        loop.close()
    wall = time.perf_counter() - wall0
    return result_from_trace(scenario, ctrl.name, rec.arrays(), wall, reason, extra={"saturated_steps": ctrl.saturation_count})


__all__ = ["ScenarioLoop", "run_inprocess", "control_output", "View"]
