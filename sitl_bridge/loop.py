"""The in-process loop: one scenario, JSBSim and the controller stepped together in sim time.

Data flow of one control step k (t_k = k dt):

    scenario tables (command, torque at t_k) -> controller.update(observed state, setpoint)
    -> rotor commands -> FDM (substeps physics steps) -> state at t_{k+1}

The step is two stages: :class:`ControllerStage` (setpoint and controller update) and
:class:`SimulatorStage` (disturbance, rotor commands, physics). :class:`ScenarioLoop` chains
them in one process for ``run``, the gymnasium environment and the benchmarks; the MAVLink
processes run the same two stages on either side of the link, so a lockstep run and an
in-process run give the same numbers. The controller sees the state through ``observe``
(by default exactly what the MAVLink codec delivers, :func:`~sitl_bridge.transport.codec.
quantize_state`, computed without pymavlink). A run returns a
:class:`~sitl_bridge.results.RunResult`; ``sitl_bridge.output`` writes its files once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from itertools import chain, repeat

import numpy as np

from sitl_bridge.builders import fdm_config, make_controller
from sitl_bridge.config import Scenario
from sitl_bridge.core.adrc_kernel import AdrcKernel, adrc_kernel
from sitl_bridge.core.controller import AttitudeController
from sitl_bridge.core.frames import quat_to_euler
from sitl_bridge.core.profiles import command_table, hold, torque_table
from sitl_bridge.core.types import AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.results import RAW_ROW as _RAW
from sitl_bridge.results import Recorder, RunResult, result_from_trace
from sitl_bridge.sim.fdm import FT_TO_M, QuadrotorFDM
from sitl_bridge.sim.sensors import HOME, Home
from sitl_bridge.transport.codec import (
    _F32X4,
    _ROUND_LIMIT,
    _ROUND_MAGIC,
    ROTOR_MAX_RAD_S,
    quantize_motors,
    quantize_state,
)

_new_tuple = tuple.__new__


def _control_output(o: tuple) -> ControlOutput:
    """The :class:`ControlOutput` of an :class:`~sitl_bridge.core.adrc_kernel.AdrcKernel` step's flat tuple."""
    return _new_tuple(ControlOutput, ((o[0], o[1], o[2], o[3]), o[4], o[5], o[6], o[7], o[8:11], o[11:14], o[14:17]))


def _runs(rows: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Start index and length of each run of bit-identical rows of a float array (n, m)."""
    n = rows.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.intp), []
    bits = np.ascontiguousarray(rows, dtype=np.float64).view(np.int64)
    change = np.flatnonzero((bits[1:] != bits[:-1]).any(axis=1)) + 1
    starts = np.concatenate(([0], change))
    return starts, np.diff(np.append(starts, n)).tolist()


def fused_advance(fdm: QuadrotorFDM, n_sub: int, home: Home = HOME) -> Callable[..., tuple]:
    """``quantize_motors``, ``fdm.advance`` and the fields of ``quantize_state`` an ADRC reads, in one call.

    Returns ``advance(w1, w2, w3, w4) -> (c1, c2, c3, c4, state, roll_rad, pitch_rad, yaw_rad,
    vd_m_s, alt_m)``: for four rotor speed commands (rad/s) the commands the FDM got
    (:func:`~sitl_bridge.transport.codec.quantize_motors`), the true state after ``n_sub``
    physics steps (:meth:`QuadrotorFDM.state`) and, of what the controller sees of it
    (:func:`~sitl_bridge.transport.codec.quantize_state`), the attitude, down velocity and
    height, which is all :func:`~sitl_bridge.core.adrc_kernel.adrc_kernel` reads. The
    operations are those of the three functions, in the same order on the values read from
    JSBSim (every number is the same bit for bit; the reference traces, the lockstep equality
    test and ``tests/test_loop.py`` check it), with their constants bound once: this is the
    in-process loop's hot path. A controller that reads more takes ``quantize_state(state)``.
    """
    (s1, s2, s3, s4), getters, run = fdm.io()
    (g_t, g_n, g_e, g_h, g_vn, g_ve, g_vd, g_phi, g_theta, g_psi, g_p, g_q, g_r, g_ax, g_ay, g_az,
     g_w1, g_w2, g_w3, g_w4) = getters  # fmt: skip
    alt0 = home.alt_m
    m = ROTOR_MAX_RAD_S
    pack4, unpack4 = _F32X4.pack, _F32X4.unpack
    big, lim = _ROUND_MAGIC, _ROUND_LIMIT
    ft = FT_TO_M
    pi, two_pi = math.pi, 2.0 * math.pi
    cos, sin, sqrt, atan2, asin, isfinite = math.cos, math.sin, math.sqrt, math.atan2, math.asin, math.isfinite
    new = _new_tuple
    vs = VehicleState
    steps = range(n_sub)
    one = n_sub == 1

    def advance(w1: float, w2: float, w3: float, w4: float) -> tuple:
        # codec.quantize_motors
        c1, c2, c3, c4 = w1 / m, w2 / m, w3 / m, w4 / m
        c1, c2, c3, c4 = unpack4(pack4(
            (c1 if c1 < 1.0 else 1.0) if c1 > 0.0 else 0.0,
            (c2 if c2 < 1.0 else 1.0) if c2 > 0.0 else 0.0,
            (c3 if c3 < 1.0 else 1.0) if c3 > 0.0 else 0.0,
            (c4 if c4 < 1.0 else 1.0) if c4 > 0.0 else 0.0,
        ))  # fmt: skip
        c1 = (c1 if c1 < 1.0 else 1.0) * m if c1 > 0.0 else 0.0
        c2 = (c2 if c2 < 1.0 else 1.0) * m if c2 > 0.0 else 0.0
        c3 = (c3 if c3 < 1.0 else 1.0) * m if c3 > 0.0 else 0.0
        c4 = (c4 if c4 < 1.0 else 1.0) * m if c4 > 0.0 else 0.0
        # QuadrotorFDM.advance
        s1(c1)
        s2(c2)
        s3(c3)
        s4(c4)
        if one:
            run()
        else:
            for _ in steps:
                run()
        # QuadrotorFDM.state
        t, n_ft, e_ft, h_ft, vn, ve, vd = g_t(), g_n(), g_e(), g_h(), g_vn(), g_ve(), g_vd()
        phi, theta, psi, p, q, r = g_phi(), g_theta(), g_psi(), g_p(), g_q(), g_r()
        ax, ay, az, w1, w2, w3, w4 = g_ax(), g_ay(), g_az(), g_w1(), g_w2(), g_w3(), g_w4()
        if psi > pi:
            psi -= two_pi
        # core.frames.euler_to_quat
        cr, sr = cos(0.5 * phi), sin(0.5 * phi)
        cp, sp = cos(0.5 * theta), sin(0.5 * theta)
        cy, sy = cos(0.5 * psi), sin(0.5 * psi)
        qw = cr * cp * cy + sr * sp * sy
        qx = sr * cp * cy - cr * sp * sy
        qy = cr * sp * cy + sr * cp * sy
        qz = cr * cp * sy - sr * sp * cy
        alt_m = h_ft * ft
        vd *= ft
        state = new(vs, (
            t, n_ft * ft, e_ft * ft, -alt_m, vn * ft, ve * ft, vd, qw, qx, qy, qz, phi, theta, psi, p, q, r,
            ax * ft, ay * ft, az * ft, w1, w2, w3, w4, alt_m,
        ))  # fmt: skip
        # codec.quantize_state: the quaternion through float32, vd and the height rounded
        # (float constants where it compares with ints: the same values, no int-float comparison)
        qw, qx, qy, qz = unpack4(pack4(qw, qx, qy, qz))
        x = vd * 100.0
        vd = (0.0 if x != x else 32767.0 if x >= 32767.0 else -32768.0 if x <= -32768.0 else (x + big) - big) * 0.01
        x = (alt0 + alt_m) * 1000.0
        alt = ((x + big) - big if -lim < x < lim else round(x)) * 1e-3 - alt0
        n = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if n == 0.0 or not isfinite(n):
            quat_to_euler(qw, qx, qy, qz)  # raises with its message
        w, i, j, k = qw / n, qx / n, qy / n, qz / n
        s = 2.0 * (w * j - k * i)
        return (
            c1, c2, c3, c4, state,
            atan2(2.0 * (w * i + j * k), 1.0 - 2.0 * (i * i + j * j)),
            asin(-1.0 if s < -1.0 else 1.0 if s > 1.0 else s),
            atan2(2.0 * (w * k + i * j), 1.0 - 2.0 * (j * j + k * k)),
            vd, alt,
        )  # fmt: skip

    return advance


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

    _ZERO = (0.0, 0.0, 0.0)

    def __init__(self, scenario: Scenario, tables: ScenarioTables | None = None, fdm: QuadrotorFDM | None = None) -> None:
        self.scenario = scenario
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(scenario)
        self.fdm = fdm if fdm is not None else QuadrotorFDM(fdm_config(scenario))
        self.n_sub = scenario.sim.substeps
        self.n_steps = min(scenario.n_control_steps, len(self.tables.t_s))
        self.limit_rad = math.radians(scenario.sim.divergence_deg)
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
        self.state = fdm.advance(*motors, self.n_sub)
        return self.state

    def close(self) -> None:
        """Release JSBSim."""
        self.fdm.close()


class ScenarioLoop:
    """The scenario stepped one control step at a time: :class:`ControllerStage` then
    :class:`SimulatorStage`, in one process. Shared by ``run``, the gymnasium environment and the
    benchmarks; the MAVLink processes run the same two stages on either side of the link.

    Parameters
    ----------
    scenario : Scenario
    controller : AttitudeController
    observe : callable, optional
        What the controller sees of the true state; default the MAVLink codec's round trip.
    actuate : callable, optional
        What the FDM receives of the rotor commands; default the codec's round trip.
    tables : ScenarioTables, optional
        Inputs on the control grid (default: evaluated from ``scenario``).
    fdm : QuadrotorFDM, optional
        Reuse an FDM (it is reset); default a new one from ``scenario``.
    """

    def __init__(
        self,
        scenario: Scenario,
        controller: AttitudeController,
        observe: Callable[[VehicleState], VehicleState] | None = None,
        actuate: Callable[[tuple], tuple] | None = None,
        tables: ScenarioTables | None = None,
        fdm: QuadrotorFDM | None = None,
    ) -> None:
        self.scenario = scenario
        self.controller = controller
        self.observe = observe or quantize_state
        self.actuate = actuate or quantize_motors
        self.tables = tables if tables is not None else ScenarioTables.from_scenario(scenario)
        self.controller_stage = ControllerStage(scenario, controller, self.tables)
        self.simulator_stage = SimulatorStage(scenario, self.tables, fdm)
        self.fdm = self.simulator_stage.fdm
        self.n_steps = self.simulator_stage.n_steps
        self._setpoints = self.tables._setpoints
        self._torques = self.tables._torques
        self._n_sub = self.simulator_stage.n_sub
        self.k = 0
        self.state: VehicleState | None = None
        self._observed: VehicleState | None = None
        self._observed_of: VehicleState | None = None
        # fly's: the fused FDM I/O (built once per FDM) and, of the state a stretch ended at,
        # the fields an ADRC reads of its observation (state, roll, pitch, yaw, vd, alt)
        self._fused: Callable[..., tuple] | None = None
        self._fused_of: QuadrotorFDM | None = None
        self._slim: tuple = (None,)
        self._held_kernel: AdrcKernel | None = None  # fly(hold=True)'s

    def reset(self) -> VehicleState:
        """Back to the scenario's start; returns the true initial state."""
        self._held_kernel = None
        self.state = self.simulator_stage.reset()
        self.controller_stage.reset(self.observed())
        self.k = 0
        return self.state

    def set_axis_gains(self, axis: int, b: float, wc_rad_s: float) -> None:
        """Give one ADRC axis (0 roll, 1 pitch, 2 yaw) new (b, w_c) from the next step on.

        As a gain scheduler's answer sets them (:meth:`AdrcAxis.set_gains`): the controller's
        ``fixed_gains``, which :meth:`reset` restores, stay. A kernel held by ``fly(hold=True)``
        takes them too (this is not a change the promise excludes).
        """
        if self._held_kernel is not None:
            self._held_kernel.set_gains(axis, b, wc_rad_s)
        else:
            self.controller.axes[axis].set_gains(b, wc_rad_s)

    def observed(self) -> VehicleState:
        """What the controller sees of the current state, ``observe(state)``, computed once per state."""
        state = self.state
        if self._observed_of is not state:
            self._observed = self.observe(state)
            self._observed_of = state
        return self._observed  # type: ignore[return-value]

    def observed_attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) of :meth:`observed`, rad: kept from :meth:`fly` when its stretch ended here."""
        slim = self._slim
        if slim[0] is self.state:
            return slim[1], slim[2], slim[3]
        o = self.observed()
        return o.roll_rad, o.pitch_rad, o.yaw_rad

    def step(self, recorder: Recorder | None = None) -> str:
        """Fly control step k: control from the state at t_k, then physics to t_{k+1}.

        Returns an empty string, or the reason the run must stop (divergence); the row of
        step k (state at t_k, its command and control) goes to ``recorder``.

        :meth:`ControllerStage.control` and :meth:`SimulatorStage.advance` written out (the
        same calls in the same order, so a lockstep run still gives the same numbers): this
        is the in-process hot path.
        """
        self._held_kernel = None
        k = self.k
        state = self.state
        stage = self.simulator_stage
        if 0 <= k < self.n_steps:
            sp = self._setpoints[k]
            tq = self._torques[k]
        else:
            sp = self.controller_stage.setpoint(k)
            tq = stage.torque(k)
        if self._observed_of is state:
            observed = self._observed
        else:
            observed = self.observe(state)
        out = self.controller.update(observed, sp)
        motors = self.actuate(out[0])
        if recorder is not None:
            recorder.record(state, sp, out, motors, tq)
        lim = stage.limit_rad
        if not (-lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m):
            reason = diverged_reason(state, lim)
            if reason:
                return reason
        fdm = self.fdm
        if tq != stage._last_torque:
            fdm.set_disturbance_torque(*tq)
            stage._last_torque = tq
        self.state = stage.state = fdm.advance(*motors, self._n_sub)
        self.k = k + 1
        return ""

    def fly(
        self,
        n: int,
        recorder: Recorder | None = None,
        on_step: Callable[[VehicleState, int], str] | None = None,
        hold: bool = False,
    ) -> str:
        """Fly up to ``n`` control steps (not beyond the scenario's end), as ``n`` :meth:`step` calls.

        Returns '' or the reason the run stopped. ``on_step(state, k)``, if given, is called
        after each step with the new true state and its step index k (the loop's own
        :attr:`state` and :attr:`k` are set when ``fly`` returns); a non-empty string it
        returns stops the flight there and is returned (the gymnasium environment's reward
        and termination). ``hold=True`` promises that nothing changes the controller before
        the next ``fly`` of this loop (reading it is fine: its state is written back every
        time), so that call goes on with this one's ADRC kernel instead of building it again
        (the environment's short stretches); :meth:`reset` and :meth:`step` end the promise.

        :meth:`step` with its attribute traffic moved into locals (the same calls in the same
        order, so the trace is the same bit for bit): this is the loop of ``sitl-bridge run``.
        With the default observation and actuation (the codec's rounding), the FDM I/O is
        :func:`fused_advance`, and an ADRC controller (the default) steps as
        :func:`~sitl_bridge.core.adrc_kernel.adrc_kernel`, which owns the controller's state
        until the stretch ends.
        """
        k0 = self.k
        n = min(n, self.n_steps - k0)
        if n <= 0:
            return ""
        stage = self.simulator_stage
        setpoints, torques = self._setpoints, self._torques
        observe, actuate, update = self.observe, self.actuate, self.controller.update
        ctrl = self.controller
        flat = type(ctrl) is AttitudeController and "update" not in vars(ctrl) and ctrl._flat_adrc
        if flat:
            update = ctrl._update_adrc  # what update() calls (one call less)
        set_torque = self.fdm.set_disturbance_torque
        record = recorder.record if recorder is not None else None
        lim, n_sub = stage.limit_rad, self._n_sub
        last_tq = stage._last_torque
        state = self.state
        cached, cached_of = self._observed, self._observed_of
        k_next = k0
        fdm = self.fdm
        fused = (
            observe is quantize_state
            and actuate is quantize_motors
            and type(fdm).advance is QuadrotorFDM.advance
            and type(fdm).state is QuadrotorFDM.state
        )
        if not fused:
            advance = fdm.advance
            try:
                for k in range(k0, k0 + n):
                    observed = cached if state is cached_of else observe(state)
                    sp = setpoints[k]
                    tq = torques[k]
                    out = update(observed, sp)
                    motors = actuate(out[0])
                    if record is not None:
                        record(state, sp, out, motors, tq)
                    if not (-lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m):
                        reason = diverged_reason(state, lim)
                        if reason:
                            return reason
                    if tq != last_tq:
                        set_torque(*tq)
                        stage._last_torque = last_tq = tq
                    state = advance(*motors, n_sub)
                    k_next = k + 1
                    if on_step is not None:
                        stop = on_step(state, k_next)
                        if stop:
                            return stop
            finally:  # where step() would have left the loop, an exception included
                self.k = k_next
                self.state = stage.state = state
            return ""
        # The default: the codec's rounding both ways, fused with the FDM I/O.
        adv = self._fused
        if adv is None or self._fused_of is not fdm:
            adv = self._fused = fused_advance(fdm, n_sub)
            self._fused_of = fdm
        slim = self._slim
        observed = None if slim[0] is state else cached if state is cached_of else observe(state)
        buf = None
        if recorder is not None and type(recorder) is Recorder:
            # Recorder.record written out; Recorder._tick when its check is due
            buf, pack, inputs = recorder._buf, _RAW.pack, self.tables.inputs
            due = max(1, -((len(buf) - recorder._check_at) // _RAW.size))
        kernel = None
        if flat:
            kernel = self._held_kernel if hold else None
            if kernel is None:
                kernel = adrc_kernel(ctrl)
            self._held_kernel = kernel if hold else None
        try:
            if kernel is not None:
                step = kernel.step
                if observed is None:  # where the last stretch ended
                    _, roll, pitch, yaw, vd, alt = slim
                else:
                    roll, pitch, yaw, vd, alt = observed[11], observed[12], observed[13], observed[6], observed[24]
                for k in range(k0, k0 + n):
                    sp = setpoints[k]
                    tq = torques[k]
                    o = step(roll, pitch, yaw, vd, alt, *sp)
                    if not (-lim <= state[11] <= lim and -lim <= state[12] <= lim and state[24] == state[24]):
                        reason = diverged_reason(state, lim)
                        if reason:
                            if record is not None:
                                out = _control_output(o)
                                record(state, sp, out, actuate(out[0]), tq)
                            return reason
                    if tq is not last_tq and tq != last_tq:
                        set_torque(*tq)
                        stage._last_torque = last_tq = tq
                    c1, c2, c3, c4, new_state, roll, pitch, yaw, vd, alt = adv(o[0], o[1], o[2], o[3])
                    if buf is not None:
                        buf += pack(*state, c1, c2, c3, c4, *o[4:], *inputs[k])
                        due -= 1
                        if not due:
                            if len(buf) >= recorder._check_at:
                                recorder._tick()
                            due = max(1, -((len(buf) - recorder._check_at) // _RAW.size))
                    elif record is not None:
                        record(state, sp, _control_output(o), (c1, c2, c3, c4), tq)
                    state = new_state
                    k_next = k + 1
                    if on_step is not None:
                        stop = on_step(state, k_next)
                        if stop:
                            self._slim = (state, roll, pitch, yaw, vd, alt)
                            return stop
                self._slim = (state, roll, pitch, yaw, vd, alt)
                return ""
            if observed is None:
                observed = observe(state)
            for k in range(k0, k0 + n):
                sp = setpoints[k]
                tq = torques[k]
                out = update(observed, sp)
                if not (-lim <= state.roll_rad <= lim and -lim <= state.pitch_rad <= lim and state.alt_m == state.alt_m):
                    reason = diverged_reason(state, lim)
                    if reason:
                        if record is not None:
                            record(state, sp, out, actuate(out[0]), tq)
                        return reason
                if tq is not last_tq and tq != last_tq:
                    set_torque(*tq)
                    stage._last_torque = last_tq = tq
                c1, c2, c3, c4, new_state, *_ = adv(*out[0])
                observed = observe(new_state)
                if buf is not None:
                    buf += pack(*state, c1, c2, c3, c4, out[1], out[2], out[3], out[4], *out[5], *out[6], *out[7],
                                *inputs[k])  # fmt: skip
                    due -= 1
                    if not due:
                        if len(buf) >= recorder._check_at:
                            recorder._tick()
                        due = max(1, -((len(buf) - recorder._check_at) // _RAW.size))
                elif record is not None:
                    record(state, sp, out, (c1, c2, c3, c4), tq)
                state = new_state
                k_next = k + 1
                if on_step is not None:
                    stop = on_step(state, k_next)
                    if stop:
                        return stop
            return ""
        finally:  # where step() would have left the loop, an exception included
            if kernel is not None:
                kernel.store()
            self.k = k_next
            self.state = stage.state = state
            if k_next != k0:  # the observed state of the new state is computed when asked for
                self._observed_of = None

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
    observe: Callable[[VehicleState], VehicleState] | None = None,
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
