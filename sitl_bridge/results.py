"""A run's record and result: the trace schema, the recorder, :class:`RunResult`.

One schema serves every producer of a trace: the in-process loop records whole rows; the
simulator process records the columns it knows (:data:`SIM_COLUMNS`: the true state, the
rotor commands the FDM received, the disturbance) and the autopilot process the columns it
knows (:data:`CONTROL_COLUMNS`: the setpoint and what the controller did), both into the
same row layout with NaN elsewhere; :func:`merge_records` joins the two by control step.
Column names carry their units. ``sitl_bridge.output`` writes the files of a result.
"""

from __future__ import annotations

import json
import logging
import math
import os
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.metrics import TERMINATION_PENALTY, TrackingMetrics, paper_metrics, rewards, tracking_metrics
from sitl_bridge.core.types import AXES, AttitudeSetpoint, ControlOutput, VehicleState
from sitl_bridge.fileio import open_exclusive_replacing

log = logging.getLogger(__name__)

#: Every column of a trace, in ``trace.csv`` order.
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
#: Columns the controller side produces (setpoint and controller output).
CONTROL_COLUMNS = (
    "roll_cmd_rad", "pitch_cmd_rad", "yaw_cmd_rad", "thrust_n",
    "b_roll", "wc_roll", "z3_roll", "u_roll",
    "b_pitch", "wc_pitch", "z3_pitch", "u_pitch",
    "b_yaw", "wc_yaw", "z3_yaw", "u_yaw",
)  # fmt: skip
#: Columns the simulator side produces (everything else, ``t_s`` included).
SIM_COLUMNS = tuple(c for c in TRACE_COLUMNS if c not in CONTROL_COLUMNS)
COLUMN_INDEX = {c: i for i, c in enumerate(TRACE_COLUMNS)}
_CONTROL_IDX = np.array([COLUMN_INDEX[c] for c in CONTROL_COLUMNS])
_NAN = math.nan


#: Rows are streamed to disk (:class:`RowLog`) at least this often, wall time, s.
STREAM_FLUSH_S = 0.25
_ROWLOG_MAGIC = b"SITLROWS"
_ROWLOG_HEADER = 16


class RowLog:
    """An append-only file of trace rows: a 16-byte header, then float64 rows.

    Written as a run goes (:meth:`Recorder.stream_to`), read back with :func:`read_rows`,
    which keeps every whole row a killed writer left (a torn last row is ignored).

    Parameters
    ----------
    path : path
        Created (or truncated) now.
    n_columns : int
    """

    def __init__(self, path: str | os.PathLike[str], n_columns: int = len(TRACE_COLUMNS)) -> None:
        self.path = Path(path)
        self.n_columns = n_columns
        self._f = open_exclusive_replacing(self.path, "wb")  # a new file: a planted link is replaced
        self._f.write(_ROWLOG_MAGIC + int(n_columns).to_bytes(4, "little") + bytes(4))
        self._f.flush()
        self.rows_written = 0
        self._failed = False

    def append(self, rows: list[tuple] | np.ndarray) -> None:
        """Append rows and hand them to the OS (never raises: a full disk is logged once)."""
        if self._f.closed or len(rows) == 0:
            return
        try:
            self._f.write(np.asarray(rows, dtype="<f8").tobytes())
            self._f.flush()
            self.rows_written += len(rows)
        except (OSError, ValueError) as exc:
            if not self._failed:
                log.error("cannot write %s: %s", self.path, exc)
            self._failed = True

    def truncate(self) -> None:
        """Forget every row written (the flight restarted)."""
        if self._f.closed:
            return
        try:
            self._f.flush()
            self._f.truncate(_ROWLOG_HEADER)
            self._f.seek(_ROWLOG_HEADER)
            self.rows_written = 0
        except OSError as exc:
            log.error("cannot truncate %s: %s", self.path, exc)

    def close(self) -> None:
        """Close (idempotent)."""
        if not self._f.closed:
            try:
                self._f.close()
            except OSError as exc:
                log.error("cannot close %s: %s", self.path, exc)


def read_rows(path: str | Path, start_row: int = 0, columns: np.ndarray | None = None) -> np.ndarray:
    """The whole rows of a :class:`RowLog` file from ``start_row`` on, shape (n, n_columns).

    A missing or headerless file gives no rows; a torn last row is left out. The rows are
    read straight into the returned array (no second copy). With ``columns`` (indices), only
    those columns come back, shape (n, len(columns)) (see :func:`iter_rows`).
    """
    if columns is not None:
        parts = list(iter_rows(path, columns, start_row))
        return np.concatenate(parts) if len(parts) > 1 else parts[0] if parts else np.zeros((0, len(columns)))
    p = Path(path)
    try:
        with open(p, "rb") as f:
            ncol, n = _open_rows(f, start_row)
            if ncol == 0:
                return np.zeros((0, len(TRACE_COLUMNS)))
            out = np.empty((n, ncol), dtype="<f8")
            got = f.readinto(memoryview(out).cast("B")) if n else 0
            return out[: got // (8 * ncol)]  # fewer if the file shrank meanwhile
    except OSError:
        return np.zeros((0, len(TRACE_COLUMNS)))


def iter_rows(path: str | Path, columns: np.ndarray, start_row: int = 0, chunk_rows: int = 16384) -> Iterator[np.ndarray]:
    """The rows of a :class:`RowLog` file from ``start_row`` on, ``columns`` only, a chunk at a time.

    Yields arrays of shape (<= chunk_rows, len(columns)) (new arrays), so that a long flight's
    file never sits in memory whole; nothing for a missing or headerless file.
    """
    cols = np.asarray(columns, dtype=np.intp)
    try:
        with open(Path(path), "rb") as f:
            ncol, n = _open_rows(f, start_row)
            if ncol == 0 or n == 0:
                return
            chunk = np.empty((min(n, chunk_rows), ncol), dtype="<f8")
            done = 0
            while done < n:
                m = min(len(chunk), n - done)
                got = f.readinto(memoryview(chunk[:m]).cast("B")) // (8 * ncol)
                if got:
                    yield chunk[:got, cols]
                done += got
                if got < m:
                    return
    except OSError:
        return


def _open_rows(f: BinaryIO, start_row: int) -> tuple[int, int]:
    """Check a RowLog header and seek to ``start_row``: (columns, whole rows from there); (0, 0) if no RowLog."""
    head = f.read(_ROWLOG_HEADER)
    if len(head) < _ROWLOG_HEADER or head[:8] != _ROWLOG_MAGIC:
        return 0, 0
    ncol = int.from_bytes(head[8:12], "little")
    if ncol <= 0:
        return 0, 0
    offset = _ROWLOG_HEADER + start_row * ncol * 8
    n = max(0, os.fstat(f.fileno()).st_size - offset) // (8 * ncol)
    f.seek(offset)
    return ncol, n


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
_RAW = struct.Struct(f"<{_N_RAW}d")
_RAW_BYTES = _RAW.size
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
        """Append the whole row of one control step (the in-process loop)."""
        buf = self._buf
        buf += _RAW.pack(*s, *motors, out[1], out[2], out[3], out[4], *out[5], *out[6], *out[7], sp[0], sp[1], sp[2], *dist)
        if len(buf) >= self._check_at:
            self._tick()

    def record_sim(self, s: VehicleState, motors: tuple, dist: tuple) -> None:
        """Append the simulator's part of a row (control columns NaN)."""
        buf = self._buf
        n = _NAN
        buf += _RAW.pack(*s, *motors, *_NAN4, *_NAN3, *_NAN3, *_NAN3, n, n, n, *dist)
        if len(buf) >= self._check_at:
            self._tick()

    def record_control(self, t_s: float, sp: AttitudeSetpoint, out: ControlOutput) -> None:
        """Append the controller's part of a row (``t_s`` as the controller saw it; the rest NaN)."""
        buf = self._buf
        n = _NAN
        buf += _RAW.pack(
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


def columns(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Rows of layout :data:`TRACE_COLUMNS` -> column name -> array."""
    return {c: rows[:, i] for i, c in enumerate(TRACE_COLUMNS)}


def load_record(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read what :meth:`Recorder.save` wrote: (rows, report dict)."""
    with np.load(path) as data:
        return np.array(data["rows"]), json.loads(str(data["report"]))


def merge_records(sim_rows: np.ndarray, control_rows: np.ndarray | None, dt_s: float) -> tuple[np.ndarray, int]:
    """Join simulator rows with controller rows of the same control step.

    Parameters
    ----------
    sim_rows, control_rows : ndarray, shape (n, len(TRACE_COLUMNS))
        Rows of each side (the other side's columns NaN). For a step recorded twice on the
        controller side, the last row counts.
    dt_s : float
        Control step, s (steps are ``round(t_s / dt_s)``, robust to MAVLink's us rounding).

    Returns
    -------
    rows : ndarray
        One row per simulator row, control columns filled where the controller has them.
    missing : int
        Simulator rows without a controller row (their control columns stay NaN).
    """
    rows = np.array(sim_rows, dtype=float, copy=True)
    if control_rows is None or not len(control_rows):
        return rows, rows.shape[0]
    found = fill_control(rows, control_rows[:, 0], control_rows[:, _CONTROL_IDX], dt_s)
    return rows, int(rows.shape[0] - found.sum())


#: Columns of a controller row file that :func:`fill_control` needs: ``t_s``, then the control columns.
CONTROL_READ_COLUMNS = np.concatenate(([COLUMN_INDEX["t_s"]], _CONTROL_IDX))


def fill_control(rows: np.ndarray, control_t_s: np.ndarray, control_values: np.ndarray, dt_s: float) -> int:
    """Fill the control columns of simulator ``rows`` in place from the controller's, step by step.

    Parameters
    ----------
    rows : ndarray, shape (n, len(TRACE_COLUMNS))
        Simulator rows (changed in place).
    control_t_s : ndarray, shape (m,)
        Time of each controller row, s.
    control_values : ndarray, shape (m, len(CONTROL_COLUMNS))
        The control columns of each controller row; of a step recorded twice, the last counts.
    dt_s : float
        Control step, s.

    Returns
    -------
    ndarray of bool, shape (n,)
        The simulator rows that got a controller row (the others stay as they were).
        Controller rows given in pieces, in order, give the same rows as given at once.
    """
    n = rows.shape[0]
    if n == 0 or len(control_t_s) == 0:
        return np.zeros(n, dtype=bool)
    k_sim = np.rint(rows[:, 0] / dt_s).astype(np.int64)
    k_ctrl = np.rint(np.asarray(control_t_s) / dt_s).astype(np.int64)
    # The last row of each step: the first of the reversed rows.
    steps, first_rev = np.unique(k_ctrl[::-1], return_index=True)
    last = len(k_ctrl) - 1 - first_rev
    pos = np.minimum(np.searchsorted(steps, k_sim), len(steps) - 1)
    found = steps[pos] == k_sim
    at = np.flatnonzero(found)
    src = last[pos[at]]
    for j, c in enumerate(_CONTROL_IDX.tolist()):  # a column at a time: no (n, 16) temporary
        rows[at, c] = control_values[src, j]
    return found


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
    if reason:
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
        extra=dict(extra or {}),
    )
