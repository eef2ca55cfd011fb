"""A run's record and result: the recorder, :class:`RunResult`, comparing traces.

The trace schema is :mod:`sitl_bridge.trace_schema` (one schema for every producer of a
trace), the row files on disk and the merge of the simulator's rows with the controller's
:mod:`sitl_bridge.row_files`; both are importable from here too. ``sitl_bridge.output``
writes the files of a result.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.figures import OSCILLATION_MAX_WINDOW_S, FlightFigures
from sitl_bridge.core.metrics import TERMINATION_PENALTY, TrackingMetrics
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.core.types import AXES, AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.row_files import RowLog, fill_control, iter_rows, merge_records, read_rows
from sitl_bridge.trace_schema import (
    COLUMN_INDEX,
    CONTROL_COLUMNS,
    CONTROL_INDEX,
    CONTROL_READ_COLUMNS,
    SIM_COLUMNS,
    TRACE_COLUMNS,
    columns,
)
from sitl_bridge.twin import airframe_text

__all__ = [
    "COLUMN_INDEX", "CONTROL_COLUMNS", "CONTROL_INDEX", "CONTROL_READ_COLUMNS", "RAW_ROW", "SIM_COLUMNS", "STREAM_FLUSH_S",
    "TRACE_COLUMNS", "Recorder", "RowLog", "RunResult", "columns", "fill_control", "iter_rows", "load_record",
    "merge_records", "new_figures", "read_rows", "result_from_trace", "trace_difference", "trace_figures", "tracking_errors",
]  # fmt: skip

log = logging.getLogger(__name__)
_NAN = math.nan


#: Rows are streamed to disk (:class:`RowLog`) at least this often, wall time, s.
STREAM_FLUSH_S = 0.25
#: Fields of one recorded row as :class:`Recorder` packs it (the objects of a step laid end to
#: end, no attribute read): the 25 of the VehicleState, the four rotor commands, the
#: ControlOutput's thrust and u_roll, u_pitch, u_yaw, then b, wc and z3 per axis, then the
#: step's scenario inputs: the setpoint's three angles and the disturbance torque (the loop has
#: them as one tuple a step, :attr:`sitl_bridge.loop.ScenarioTables.inputs`).
#: :data:`_RAW_TO_TRACE` picks the trace columns.
_RAW_FIELDS = (
    "t_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "qw", "qx", "qy", "qz",
    "roll_rad", "pitch_rad", "yaw_rad", "p_rad_s", "q_rad_s", "r_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2",
    "motor1_rad_s", "motor2_rad_s", "motor3_rad_s", "motor4_rad_s", "alt_m",
    "motor1_cmd_rad_s", "motor2_cmd_rad_s", "motor3_cmd_rad_s", "motor4_cmd_rad_s",
    "thrust_n", "u_roll", "u_pitch", "u_yaw",
    "b_roll", "b_pitch", "b_yaw", "wc_roll", "wc_pitch", "wc_yaw", "z3_roll", "z3_pitch", "z3_yaw",
    "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad", "dist_x_nm", "dist_y_nm", "dist_z_nm",
)  # fmt: skip
_N_RAW = len(_RAW_FIELDS)
_RAW_TO_TRACE = np.array([_RAW_FIELDS.index(c) for c in TRACE_COLUMNS])
#: One recorded row (:data:`_RAW_FIELDS`, little-endian float64): what a loop that records
#: for itself packs into :attr:`Recorder` buffers.
RAW_ROW = struct.Struct(f"<{_N_RAW}d")
_RAW_BYTES = RAW_ROW.size
_NAN3 = (_NAN, _NAN, _NAN)
_NAN4 = (_NAN, _NAN, _NAN, _NAN)
_NAN21 = (_NAN,) * 21


def _raw_to_trace(buf: bytes | bytearray | memoryview) -> np.ndarray:
    """Packed raw rows -> rows of layout :data:`TRACE_COLUMNS` (a new array)."""
    raw = np.frombuffer(buf, dtype="<f8").reshape(-1, _N_RAW)
    out = raw[:, _RAW_TO_TRACE]  # a copy: the buffer is not exported after the return
    del raw
    return out


class Recorder:
    """Collects trace rows (layout :data:`TRACE_COLUMNS`); the array is built once at the end.

    A row is packed into a byte buffer as it is recorded (one ``struct`` call on the step's
    objects: no per-row Python objects stay alive) and the columns are picked out at the end.
    With :meth:`stream_to` the rows also go to a :class:`RowLog` file as the run goes (every
    :data:`STREAM_FLUSH_S` of wall time), and with ``spill`` they are then dropped from memory
    (an unbounded flight).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._sink: RowLog | None = None
        self._spill = False
        self._offset = 0  # rows spilled to the sink and dropped from memory
        self._pending = 0  # byte offset in self._buf of the first row not yet streamed
        self._check_at = 1 << 62  # buffer length (bytes) at which to look at the clock
        self._next_flush = 0.0

    def __len__(self) -> int:
        return self._offset + len(self._buf) // _RAW_BYTES

    @property
    def rows(self) -> list[tuple]:
        """The rows held in memory, as tuples of layout :data:`TRACE_COLUMNS` (a copy)."""
        return [tuple(r) for r in _raw_to_trace(self._buf).tolist()]

    def stream_to(self, path: str | os.PathLike[str], spill: bool = False) -> RowLog:
        """Stream every row to ``path`` as the run goes; ``spill`` drops streamed rows from memory."""
        self._sink = RowLog(path)
        self._spill = spill
        n = len(self._buf)
        if n:
            self._sink.append(_raw_to_trace(self._buf))
        self._pending = n
        self._check_at = n + _RAW_BYTES
        self._next_flush = time.monotonic() + STREAM_FLUSH_S
        return self._sink

    def _tick(self) -> None:
        # Called every few rows: stream when the flush interval has passed.
        self._check_at = len(self._buf) + 16 * _RAW_BYTES
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + STREAM_FLUSH_S
            self.flush()

    def flush(self) -> None:
        """Hand the rows recorded since the last flush to the sink (no-op without one)."""
        sink = self._sink
        if sink is None:
            return
        buf = self._buf
        if len(buf) > self._pending:
            with memoryview(buf) as mv:
                sink.append(_raw_to_trace(mv[self._pending :]))
        if self._spill:
            self._offset += len(buf) // _RAW_BYTES
            del buf[:]
            self._pending = 0
            self._check_at = 16 * _RAW_BYTES
        else:
            self._pending = len(buf)

    def close_stream(self) -> None:
        """Flush and close the sink (idempotent)."""
        if self._sink is not None:
            self.flush()
            self._sink.close()

    def record(self, s: VehicleState, sp: AttitudeSetpoint, out: ControlOutput, motors: tuple, dist: tuple) -> None:
        """Append the whole row of one control step from named types (:meth:`record_flat`)."""
        self.record_flat(s, motors, (out[1], out[2], out[3], out[4], *out[5], *out[6], *out[7]), (sp[0], sp[1], sp[2], *dist))

    def record_flat(self, s: VehicleState, motors: tuple, control: tuple, inputs: tuple) -> None:
        """Append the whole row of one control step (the in-process loop).

        ``control`` is the controller step's tail from the collective on (thrust N, u per axis,
        b, w_c, z3 per axis: ``STEP_OUTPUT_FIELDS[4:]`` of ``core.controller``), ``inputs`` the
        step's (roll, pitch, yaw command rad, disturbance torque x, y, z N m).
        """
        buf = self._buf
        buf += RAW_ROW.pack(*s, *motors, *control, *inputs)
        if len(buf) >= self._check_at:
            self._tick()

    def record_sim(self, s: VehicleState, motors: tuple, dist: tuple) -> None:
        """Append the simulator's part of a row (control columns NaN)."""
        buf = self._buf
        n = _NAN
        buf += RAW_ROW.pack(*s, *motors, *_NAN4, *_NAN3, *_NAN3, *_NAN3, n, n, n, *dist)
        if len(buf) >= self._check_at:
            self._tick()

    def record_control(self, t_s: float, sp: AttitudeSetpoint, out: ControlOutput) -> None:
        """Append the controller's part of a row (``t_s`` as the controller saw it; the rest NaN)."""
        buf = self._buf
        n = _NAN
        buf += RAW_ROW.pack(
            t_s, *_NAN21, n, n, n, *_NAN4, out[1], out[2], out[3], out[4], *out[5], *out[6], *out[7], sp[0], sp[1], sp[2], *_NAN3
        )
        if len(buf) >= self._check_at:
            self._tick()

    def clear(self) -> None:
        """Forget every row (the flight restarted)."""
        del self._buf[:]
        self._offset = 0
        self._pending = 0
        if self._sink is not None:
            self._sink.truncate()
            self._check_at = 16 * _RAW_BYTES

    def array(self) -> np.ndarray:
        """All rows, shape (n, len(TRACE_COLUMNS)) (read back from the sink if spilled)."""
        if self._offset:
            self.flush()
            return read_rows(self._sink.path) if self._sink is not None else np.zeros((0, len(TRACE_COLUMNS)))
        if not self._buf:
            return np.zeros((0, len(TRACE_COLUMNS)))
        return _raw_to_trace(self._buf)

    def arrays(self) -> dict[str, np.ndarray]:
        """Column name -> array, shape (n,)."""
        return columns(self.array())

    def save(self, path: str | Path, report: Any) -> None:
        """Write the rows and a report (a dataclass with ``to_dict`` or a dict) to ``path`` (.npz)."""
        doc = report.to_dict() if hasattr(report, "to_dict") else report
        np.savez(path, rows=self.array(), report=np.array(json.dumps(doc, default=str)))


def load_record(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read what :meth:`Recorder.save` wrote: (rows, report dict)."""
    with np.load(path) as data:
        return np.array(data["rows"]), json.loads(str(data["report"]))


def trace_difference(
    a: dict[str, np.ndarray], b: dict[str, np.ndarray], columns: Iterable[str] | None = None, rows: int | None = None
) -> float:
    """The largest absolute difference between two traces, NaN-aware.

    A NaN on both sides at the same row is equal (a column a path does not fill); a NaN on
    one side only is a difference of ``inf``, as are traces of different lengths (unless
    ``rows`` picks a common prefix) and a column missing from ``b``.

    Parameters
    ----------
    a, b : dict of str -> ndarray
        Traces (``RunResult.trace``).
    columns : iterable of str, optional
        Columns to compare (default: every column of ``a``).
    rows : int, optional
        Compare only the first ``rows`` rows of each.

    Returns
    -------
    float
        In the columns' own units; 0.0 for identical traces.
    """
    worst = 0.0
    for c in a if columns is None else columns:
        if c not in b:
            return math.inf
        x, y = np.asarray(a[c], dtype=float), np.asarray(b[c], dtype=float)
        if rows is not None:
            x, y = x[:rows], y[:rows]
        if x.shape != y.shape:
            return math.inf
        nx, ny = np.isnan(x), np.isnan(y)
        if not np.array_equal(nx, ny):
            return math.inf
        xs, ys = x[~nx], y[~nx]
        if xs.size:
            with np.errstate(invalid="ignore"):
                d = np.where(xs == ys, 0.0, np.abs(xs - ys))  # equal infinities are equal
            worst = max(worst, float(d.max()))
    return worst


def tracking_errors(trace: dict[str, np.ndarray]) -> np.ndarray:
    """Command minus attitude per axis of a trace (or a chunk of one), rad, shape (n, 3), yaw wrapped."""
    e = np.stack([trace[f"{a}_cmd_rad"] - trace[f"{a}_rad"] for a in AXES], axis=1)
    e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return e


def trace_figures(trace: dict[str, np.ndarray], figures: FlightFigures) -> FlightFigures:
    """Feed the steps of ``trace`` (column name -> array, a whole trace or a chunk of one) to ``figures``."""
    cmd = np.stack([trace[f"{a}_cmd_rad"] for a in AXES], axis=1)
    e = tracking_errors(trace)
    u = np.stack([trace["u_roll"], trace["u_pitch"], trace["u_yaw"]], axis=1)
    motors = np.stack([trace[f"motor{i}_cmd_rad_s"] for i in range(1, 5)], axis=1)
    figures.add(trace["t_s"], e, cmd, u, motors)
    return figures


def new_figures(
    n_steps: int, dt_s: float, commanded_axes: tuple[int, ...], max_window_s: float = OSCILLATION_MAX_WINDOW_S
) -> FlightFigures:
    """An empty :class:`~sitl_bridge.core.figures.FlightFigures` for a run of ``n_steps`` (the nominal rotor limit)."""
    return FlightFigures(n_steps, dt_s, commanded_axes, NOMINAL.rotor_max_rad_s, max_window_s)


@dataclass
class RunResult:
    """Everything a run produced: the trace and the figures derived from it.

    ``metrics`` are SI integrals per commanded axis; ``paper_metrics`` the paper's convention
    plus ``reward`` (eqs. 9-11, -1000 if the run diverged). Every figure comes from one
    :class:`~sitl_bridge.core.figures.FlightFigures`: computed from ``trace`` when first asked
    for, or given as ``figures`` by a run summarised a chunk at a time (a long ``up`` flight,
    whose ``trace`` is then empty unless it was asked to keep it; ``plot_lines`` are then its
    plot's thinned lines, see :class:`sitl_bridge.output.PlotLines`).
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
    figures: FlightFigures | None = None
    plot_lines: Any = None
    breaks_s: tuple[tuple[float, float], ...] = ()
    _cache: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    @property
    def steps(self) -> int:
        """Control steps flown."""
        if self.figures is not None:
            return self.figures.n
        return int(len(self.trace["t_s"]))

    def errors_rad(self) -> np.ndarray:
        """Tracking error against the raw command, shape (n, 3), yaw wrapped (:func:`tracking_errors`)."""
        return tracking_errors(self.trace)

    def flight_figures(self) -> FlightFigures:
        """The run's figures: ``figures`` if given, else from the whole trace (computed once per trace)."""
        if self.figures is not None:
            return self.figures
        t = self.trace["t_s"]
        key = (id(self.trace), id(t), len(t), self.dt_s, self.commanded_axes)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, trace_figures(self.trace, new_figures(len(t), self.dt_s, self.commanded_axes)))
        return self._cache[1]

    def metrics(self) -> dict[str, TrackingMetrics]:
        """SI ITAE/ITSE/IAE per commanded axis."""
        return {AXES[i]: m for i, m in self.flight_figures().metrics().items()}

    def paper_metrics(self) -> dict[str, TrackingMetrics]:
        """The paper-convention figures per commanded axis."""
        return {AXES[i]: m for i, m in self.flight_figures().paper_metrics().items()}

    def effort(self) -> dict:
        """Control effort and smoothness (what tracking figures alone do not show).

        ``du_dt_rms``: RMS of the rate of change of each axis's applied u (roll, pitch N/s, yaw
        N m/s); ``motor_power_above_10hz``: power of the four rotor commands above 10 Hz, summed
        ((rad/s)^2); ``time_at_motor_limit``: fraction of steps with any rotor command at 0 or
        at the top speed.
        """
        return self.flight_figures().effort(AXES)

    def oscillation(self) -> dict:
        """Per commanded axis: a sustained oscillation in the quiet windows (``core.metrics.quiet_oscillation``:
        settled after each command change, before and after each disturbance or realism event in
        ``breaks_s``), amplitude in degrees, and the window it was judged on (s); ``detected``
        False where no window is long enough to tell. Judged over the flight's last
        ``core.figures.OSCILLATION_MAX_WINDOW_S`` at most (bounded memory for long flights)."""
        fig = self.flight_figures()
        out = {}
        for i in self.commanded_axes:
            a = AXES[i]
            o = fig.oscillation(i, self.breaks_s)
            out[a] = {"detected": o.detected, "amplitude_deg": math.degrees(o.amplitude), "frequency_hz": o.frequency_hz,
                      "window_s": [o.start_s, o.end_s]}  # fmt: skip
        return out

    def reward(self) -> float:
        """Total reward of eqs. 9-11 over the run, at 1 kHz-equivalent weighting."""
        r = self.flight_figures().reward_sum() * (self.dt_s * 1000.0)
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
            "steps": self.steps,
            "metrics": {k: v.as_dict() for k, v in self.metrics().items()},
            "paper_metrics": pm,
            "effort": self.effort(),
            "oscillation": self.oscillation(),
            **self.extra,
        }


#: The simulator's ``reason`` when SIGINT or SIGTERM ended the flight (``transport.sim_process``).
STOPPED_BY_SIGNAL = "stopped by signal"


def result_from_trace(
    scenario: Scenario,
    controller_name: str,
    trace: dict[str, np.ndarray],
    wall_s: float,
    reason: str,
    transport: str = "inprocess",
    extra: dict | None = None,
    diverged: bool | None = None,
) -> RunResult:
    """Wrap a finished trace of ``scenario`` into a :class:`RunResult`.

    ``diverged`` defaults to "stopped for a reason"; ``extra`` goes into the summary.
    """
    if reason == STOPPED_BY_SIGNAL:  # Ctrl-C or SIGTERM: how a user ends an open-ended flight, not a fault
        log.info("%s: stopped by the user (Ctrl-C or SIGTERM)", scenario.name)
    elif reason:
        log.warning("%s stopped early: %s", scenario.name, reason)
    n = len(trace["t_s"])
    return RunResult(
        scenario=scenario.name,
        controller=controller_name,
        dt_s=scenario.sim.control_dt_s,
        trace=trace,
        sim_time_s=n * scenario.sim.control_dt_s,
        wall_time_s=wall_s,
        diverged=bool(reason) if diverged is None else diverged,
        reason=reason,
        commanded_axes=scenario.commanded_axes,
        transport=transport,
        extra={"airframe": airframe_text(scenario), **(extra or {})},
        breaks_s=outside_changes_s(scenario),
    )


def outside_changes_s(scenario: Scenario) -> tuple[tuple[float, float], ...]:
    """When something outside the controller acts on the flight, s: each ``[[disturbance]]``
    window (start, end) and each realism event at t as (t, t). The oscillation measure judges
    only the quiet windows between them (:meth:`RunResult.oscillation`)."""
    out = [(float(d.start_s), float(d.end_s)) for d in scenario.disturbances]
    out += [(float(ev.t_s), float(ev.t_s)) for ev in scenario.realism.events]
    return tuple(sorted(out))
