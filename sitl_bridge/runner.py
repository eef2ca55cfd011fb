"""The in-process loop: one scenario, JSBSim and the controller stepped together in sim time.

Data flow of one control step k (t_k = k dt):

    scenario tables (command, torque at t_k) -> controller.update(observed state, setpoint)
    -> rotor commands -> FDM (substeps physics steps) -> state at t_{k+1}

The controller sees the state through ``observe`` (by default exactly what the MAVLink
codec delivers, so an in-process run and a lockstep MAVLink run give the same numbers).
A run returns a :class:`RunResult`; ``sitl_bridge.output`` writes its files once.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.controller import AdrcGains, AttitudeController, ControllerSpec, GainScheduler
from sitl_bridge.core.metrics import TERMINATION_PENALTY, TrackingMetrics, paper_metrics, rewards, tracking_metrics
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.profiles import command_table, torque_table
from sitl_bridge.core.types import AXES, AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.sim.fdm import FDMConfig, QuadrotorFDM
from sitl_bridge.transport.codec import quantize_motors, quantize_state

log = logging.getLogger(__name__)

TRACE_COLUMNS = (
    "t_s",
    "roll_rad", "pitch_rad", "yaw_rad",
    "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "north_m", "east_m", "alt_m", "vd_m_s",
    "motor1_rad_s", "motor2_rad_s", "motor3_rad_s", "motor4_rad_s",
    "motor1_cmd_rad_s", "motor2_cmd_rad_s", "motor3_cmd_rad_s", "motor4_cmd_rad_s",
    "thrust_n",
    "b_roll", "wc_roll", "z3_roll", "u_roll",
    "b_pitch", "wc_pitch", "z3_pitch", "u_pitch",
    "b_yaw", "wc_yaw", "z3_yaw", "u_yaw",
    "dist_x_nm", "dist_y_nm", "dist_z_nm",
)  # fmt: skip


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
    def from_scenario(cls, sc: Scenario) -> ScenarioTables:
        """Evaluate every profile of ``sc`` at the control steps."""
        t = np.arange(sc.n_control_steps) * sc.sim.control_dt_s
        thrust = None
        if sc.thrust_steps is not None:
            thrust = np.zeros_like(t)
            for t0, v in sc.thrust_steps:
                thrust[t >= t0 - 1e-12] = v
        return cls(t, command_table(sc.commands, t), torque_table(sc.disturbances, t), thrust)

    def __post_init__(self) -> None:
        # Per-step Python objects built once: indexing numpy scalars in the loop is slow.
        c = self.commands_rad.tolist()
        th = [None] * len(c) if self.thrust is None else self.thrust.tolist()
        sps = tuple(AttitudeSetpoint(r, p, y, t) for (r, p, y), t in zip(c, th))
        object.__setattr__(self, "_setpoints", sps)
        object.__setattr__(self, "_torques", tuple(tuple(x) for x in self.torques_nm.tolist()))

    def setpoint(self, k: int) -> AttitudeSetpoint:
        """The setpoint at control step k."""
        return self._setpoints[k]

    def torque(self, k: int) -> tuple[float, float, float]:
        """The disturbance torque at control step k, N m."""
        return self._torques[k]


@dataclass
class RunResult:
    """Everything a run produced: the trace and the figures derived from it.

    ``metrics`` are SI integrals per commanded axis; ``paper_metrics`` the paper's convention
    plus ``reward`` (eqs. 9-11, -1000 if the run diverged).
    """

    scenario: str
    controller: str
    dt_s: float
    trace: dict[str, np.ndarray]
    sim_time_s: float
    wall_time_s: float
    diverged: bool
    reason: str = ""
    commanded_axes: tuple[int, ...] = ()
    transport: str = "inprocess"
    extra: dict = field(default_factory=dict)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    def errors_rad(self) -> np.ndarray:
        """Tracking error against the raw command, shape (n, 3), yaw wrapped."""
        tr = self.trace
        e = np.stack([tr[f"{a}_cmd_rad"] - tr[f"{a}_rad"] for a in AXES], axis=1)
        e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return e

    def metrics(self) -> dict[str, TrackingMetrics]:
        """SI ITAE/ITSE/IAE per commanded axis."""
        e = self.errors_rad()
        return {AXES[i]: tracking_metrics(self.trace["t_s"], e[:, i], self.dt_s) for i in self.commanded_axes}

    def paper_metrics(self) -> dict[str, TrackingMetrics]:
        """The paper-convention figures per commanded axis."""
        e = self.errors_rad()
        return {AXES[i]: paper_metrics(self.trace["t_s"], e[:, i], self.dt_s) for i in self.commanded_axes}

    def reward(self) -> float:
        """Total reward of eqs. 9-11 over the run, at 1 kHz-equivalent weighting."""
        r = float(rewards(self.errors_rad()).sum()) * (self.dt_s * 1000.0)
        return r + (TERMINATION_PENALTY if self.diverged else 0.0)

    def summary(self) -> dict:
        """The ``summary.json`` document."""
        pm = {k: v.as_dict() for k, v in self.paper_metrics().items()}
        pm["reward"] = self.reward()
        return {
            "scenario": self.scenario,
            "controller": self.controller,
            "transport": self.transport,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "realtime_factor": self.realtime_factor,
            "diverged": self.diverged,
            "reason": self.reason,
            "control_rate_hz": round(1.0 / self.dt_s),
            "steps": int(len(self.trace["t_s"])),
            "metrics": {k: v.as_dict() for k, v in self.metrics().items()},
            "paper_metrics": pm,
            **self.extra,
        }


def fdm_config(sc: Scenario) -> FDMConfig:
    """The FDM configuration a scenario asks for."""
    return FDMConfig(
        physics_rate_hz=sc.sim.physics_rate_hz,
        initial_altitude_m=sc.sim.initial_altitude_m,
        mass_scale=sc.payload.mass_scale,
        inertia_scale=sc.payload.inertia_scale,
        cg_offset_m=sc.payload.cg_offset_m,
        rotor_time_constant_s=sc.sim.rotor_time_constant_s,
        wind_speed_m_s=sc.wind.speed_m_s,
        wind_from_rad=sc.wind.from_rad,
        turbulence=sc.wind.turbulence,
        seed=sc.seed,
    )


def controller_spec(sc: Scenario, name: str | None = None) -> ControllerSpec:
    """Controller spec from the scenario's [controller] table, optionally another name."""
    c = sc.controller
    gains = AdrcGains(
        b_roll=c.b, b_pitch=c.b, b_yaw=c.b_yaw,
        wc_roll_rad_s=c.wc, wc_pitch_rad_s=c.wc, wc_yaw_rad_s=c.wc_yaw,
        td_wn_rad_s=c.td_wn,
    )  # fmt: skip
    return ControllerSpec(name=name or c.name, adrc=gains)


def make_controller(sc: Scenario, name: str | None = None, scheduler: GainScheduler | None = None) -> AttitudeController:
    """Build the scenario's controller (``name`` overrides the scenario's choice)."""
    return AttitudeController(controller_spec(sc, name), sc.sim.control_dt_s, NOMINAL, scheduler)


class Recorder:
    """Collects one trace row per control step; arrays are built once at the end."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def record(self, s: VehicleState, sp: AttitudeSetpoint, out: ControlOutput, motors: tuple, dist: tuple) -> None:
        """Append the row of one control step."""
        b, wc, z3 = out.b, out.wc, out.z3
        self.rows.append((
            s.t_s, s.roll_rad, s.pitch_rad, s.yaw_rad, sp.roll_rad, sp.pitch_rad, sp.yaw_rad,
            s.p_rad_s, s.q_rad_s, s.r_rad_s, s.north_m, s.east_m, s.alt_m, s.vd_m_s,
            s.motor1_rad_s, s.motor2_rad_s, s.motor3_rad_s, s.motor4_rad_s, *motors, out.thrust_n,
            b[0], wc[0], z3[0], out.u_roll, b[1], wc[1], z3[1], out.u_pitch, b[2], wc[2], z3[2], out.u_yaw,
            dist[0], dist[1], dist[2],
        ))  # fmt: skip

    def arrays(self) -> dict[str, np.ndarray]:
        """Column name -> array, shape (n,)."""
        if not self.rows:
            return {c: np.zeros(0) for c in TRACE_COLUMNS}
        a = np.asarray(self.rows, dtype=float)
        return {c: a[:, i] for i, c in enumerate(TRACE_COLUMNS)}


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


class ControlHalf:
    """Controller half of a control step: the scenario setpoint and the controller update.

    This is what the autopilot process runs per received state; :class:`ScenarioLoop`
    chains it with :class:`SimHalf` in one process.

    Parameters
    ----------
    sc : Scenario
    controller : AttitudeController, optional
        Default: the scenario's controller.
    tables : ScenarioTables, optional
        Default: evaluated from ``sc``.
    """

    def __init__(self, sc: Scenario, controller: AttitudeController | None = None, tables: ScenarioTables | None = None) -> None:
        self.sc = sc
        self.ctrl = controller if controller is not None else make_controller(sc)
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(sc)
        self.dt_s = sc.sim.control_dt_s
        self.n_steps = min(sc.n_control_steps, len(self.tables.t_s))

    def reset(self, observed: VehicleState) -> None:
        """Initialise the controller at the first observed state (holds the start height)."""
        self.ctrl.reset(observed, alt_ref_m=self.sc.sim.initial_altitude_m)

    def setpoint(self, k: int) -> AttitudeSetpoint:
        """Scenario setpoint at step k (the last one after the end)."""
        return self.tables._setpoints[min(max(k, 0), self.n_steps - 1)]

    def control(
        self, k: int, observed: VehicleState, sp: AttitudeSetpoint | None = None
    ) -> tuple[AttitudeSetpoint, ControlOutput]:
        """One controller update at step k; ``sp`` overrides the scenario setpoint."""
        if sp is None:
            sp = self.tables._setpoints[k] if 0 <= k < self.n_steps else self.setpoint(k)
        return sp, self.ctrl.update(observed, sp)


class SimHalf:
    """Simulator half of a control step: disturbance torque, rotor commands, physics substeps.

    This is what the simulator process runs per received actuator message.

    Parameters
    ----------
    sc : Scenario
    tables : ScenarioTables, optional
    fdm : QuadrotorFDM, optional
        Reuse an FDM (it is reset); default a new one from ``sc``.
    """

    _ZERO = (0.0, 0.0, 0.0)

    def __init__(self, sc: Scenario, tables: ScenarioTables | None = None, fdm: QuadrotorFDM | None = None) -> None:
        self.sc = sc
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(sc)
        self.fdm = fdm if fdm is not None else QuadrotorFDM(fdm_config(sc))
        self.n_sub = sc.sim.substeps
        self.n_steps = min(sc.n_control_steps, len(self.tables.t_s))
        self.limit_rad = math.radians(sc.sim.divergence_deg)
        self._last_torque = self._ZERO
        self.state: VehicleState | None = None

    def reset(self) -> VehicleState:
        """Start the FDM at the scenario's initial conditions; returns state_0."""
        self.fdm.set_disturbance_torque(0.0, 0.0, 0.0)
        self._last_torque = self._ZERO
        self.state = self.fdm.reset()
        return self.state

    def torque(self, k: int) -> tuple[float, float, float]:
        """Disturbance torque at step k, N m (zero after the end)."""
        return self.tables._torques[k] if 0 <= k < self.n_steps else self._ZERO

    def diverged(self, state: VehicleState) -> str:
        """Why the run must stop at ``state`` ('' if it need not)."""
        lim = self.limit_rad
        if -lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m:
            return ""
        return diverged_reason(state, lim)

    def advance(self, k: int, motors: tuple[float, ...]) -> VehicleState:
        """Apply step k's torque and rotor commands (rad/s), step the physics; return state_{k+1}."""
        tq = self.torque(k)
        fdm = self.fdm
        if tq != self._last_torque:
            fdm.set_disturbance_torque(*tq)
            self._last_torque = tq
        fdm.set_rotor_commands(*motors)
        fdm.step(self.n_sub)
        self.state = fdm.state()
        return self.state

    def close(self) -> None:
        """Release JSBSim."""
        self.fdm.close()


class ScenarioLoop:
    """The scenario stepped one control step at a time: :class:`ControlHalf` then
    :class:`SimHalf`, in one process. Shared by ``run``, the gymnasium environment and the
    benchmarks; the MAVLink processes run the same two halves on either side of the link.

    Parameters
    ----------
    sc : Scenario
    controller : AttitudeController
    observe : callable, optional
        What the controller sees of the true state; default the MAVLink codec's round trip.
    actuate : callable, optional
        What the FDM receives of the rotor commands; default the codec's round trip.
    tables : ScenarioTables, optional
        Inputs on the control grid (default: evaluated from ``sc``).
    fdm : QuadrotorFDM, optional
        Reuse an FDM (it is reset); default a new one from ``sc``.
    """

    def __init__(
        self,
        sc: Scenario,
        controller: AttitudeController,
        observe: Callable[[VehicleState], VehicleState] | None = None,
        actuate: Callable[[tuple], tuple] | None = None,
        tables: ScenarioTables | None = None,
        fdm: QuadrotorFDM | None = None,
    ) -> None:
        self.sc = sc
        self.controller = controller
        self.observe = observe or quantize_state
        self.actuate = actuate or quantize_motors
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(sc)
        self.control_half = ControlHalf(sc, controller, self.tables)
        self.sim_half = SimHalf(sc, self.tables, fdm)
        self.fdm = self.sim_half.fdm
        self.n_steps = self.sim_half.n_steps
        self.k = 0
        self.state: VehicleState | None = None

    def reset(self) -> VehicleState:
        """Back to the scenario's start; returns the true initial state."""
        self.state = self.sim_half.reset()
        self.control_half.reset(self.observe(self.state))
        self.k = 0
        return self.state

    def step(self, recorder: Recorder | None = None) -> str:
        """Fly control step k: control from the state at t_k, then physics to t_{k+1}.

        Returns an empty string, or the reason the run must stop (divergence); the row of
        step k (state at t_k, its command and control) goes to ``recorder``.
        """
        k = self.k
        state = self.state
        sp, out = self.control_half.control(k, self.observe(state))
        motors = self.actuate(out.motor_rad_s)
        sim = self.sim_half
        if recorder is not None:
            recorder.record(state, sp, out, motors, sim.torque(k))
        reason = sim.diverged(state)
        if reason:
            return reason
        self.state = sim.advance(k, motors)
        self.k = k + 1
        return ""

    @property
    def done(self) -> bool:
        """True when the scenario's duration has been flown."""
        return self.k >= self.n_steps

    def close(self) -> None:
        """Release the FDM."""
        self.sim_half.close()


def run_inprocess(
    sc: Scenario,
    controller: AttitudeController | None = None,
    observe: Callable[[VehicleState], VehicleState] | None = None,
    actuate: Callable[[tuple], tuple] | None = None,
) -> RunResult:
    """Fly scenario ``sc`` with JSBSim and the controller in this process.

    Parameters
    ----------
    sc : Scenario
    controller : AttitudeController, optional
        Default: :func:`make_controller` of the scenario.
    observe, actuate : callable, optional
        See :class:`ScenarioLoop`.
    """
    ctrl = controller if controller is not None else make_controller(sc)
    loop = ScenarioLoop(sc, ctrl, observe, actuate)
    rec = Recorder()
    reason = ""
    wall0 = time.perf_counter()
    try:
        loop.reset()
        while not loop.done:
            reason = loop.step(rec)
            if reason:
                break
    finally:
        loop.close()
    wall = time.perf_counter() - wall0
    return result_from_trace(sc, ctrl, rec.arrays(), wall, reason)


def result_from_trace(
    sc: Scenario,
    ctrl: AttitudeController | None,
    trace: dict,
    wall_s: float,
    reason: str,
    transport: str = "inprocess",
    extra: dict | None = None,
    diverged: bool | None = None,
) -> RunResult:
    """Wrap a finished trace into a :class:`RunResult` (``ctrl`` None: it ran elsewhere)."""
    if reason:
        log.warning("%s stopped early: %s", sc.name, reason)
    n = len(trace["t_s"])
    ex = {"saturated_steps": ctrl.saturation_count} if ctrl is not None else {}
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


def default_out_dir(sc: Scenario, controller_name: str) -> Path:
    """``runs/<scenario>-<controller>/``."""
    return Path("runs") / f"{sc.name}-{controller_name}"
