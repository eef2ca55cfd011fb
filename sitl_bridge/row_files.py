"""A run's rows on disk and their merge: :class:`RowLog` files, read back whole or in chunks,
and the join of the simulator's rows with the controller's by control step.

A RowLog is a 16-byte header (``SITLROWS``, the number of columns) and then little-endian
float64 rows of :data:`~sitl_bridge.trace_schema.TRACE_COLUMNS`; a killed writer leaves every
whole row readable (a torn last row is ignored).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from sitl_bridge.fileio import open_exclusive_replacing
from sitl_bridge.trace_schema import CONTROL_INDEX, CONTROL_READ_COLUMNS, TRACE_COLUMNS

log = logging.getLogger(__name__)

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
            ncol, n = open_rows(f, start_row)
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
            ncol, n = open_rows(f, start_row)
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


def open_rows(f: BinaryIO, start_row: int) -> tuple[int, int]:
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
    found = fill_control(rows, control_rows[:, 0], control_rows[:, CONTROL_INDEX], dt_s)
    return rows, int(rows.shape[0] - found.sum())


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
    for j, c in enumerate(CONTROL_INDEX.tolist()):  # a column at a time: no (n, 16) temporary
        rows[at, c] = control_values[src, j]
    return found


def count_rows(path: str | Path) -> int:
    """Whole rows in a :class:`RowLog` file (0 for a missing or headerless file)."""
    try:
        with open(Path(path), "rb") as f:
            return open_rows(f, 0)[1]
    except OSError:
        return 0


class MergedRows:
    """The simulator's rows joined with the controllers', a chunk of steps at a time.

    Iterating yields the merged rows (what :func:`merge_records` gives, in order, shape
    (<= chunk_rows, len(TRACE_COLUMNS))), reading each file a chunk at a time: memory is a few
    chunks whatever the flight's length. The controllers' files are read ahead up to the step
    of the simulator's chunk; a controller row that comes after its step's chunk was merged
    (out of order by more than a chunk, which neither a lockstep nor a loopback link produces)
    is counted in :attr:`late` and not merged. Later files win for a step in several, and the
    last row of a step in one file (as :func:`fill_control`).

    Parameters
    ----------
    sim_path : path
        The simulator's row file (its steps in increasing order).
    controller_paths : sequence of path
        The autopilots' row files, oldest incarnation first (missing files are skipped).
    dt_s : float
        Control step, s.
    chunk_rows : int
        Rows per chunk.
    """

    def __init__(self, sim_path: str | Path, controller_paths: list[Path], dt_s: float, chunk_rows: int = 16384) -> None:
        self.sim_path = Path(sim_path)
        self.controller_paths = [Path(p) for p in controller_paths]
        self.dt_s = dt_s
        self.chunk_rows = int(chunk_rows)
        #: Whole simulator rows in the file (the number of rows the iteration yields).
        self.n_rows = count_rows(self.sim_path)
        #: Simulator rows that got no controller row (after the iteration).
        self.missing = 0
        #: Controller rows that came too late to be merged (after the iteration).
        self.late = 0

    def __iter__(self) -> Iterator[np.ndarray]:
        self.missing = self.late = 0
        dt = self.dt_s
        sources = [iter_rows(p, CONTROL_READ_COLUMNS, chunk_rows=self.chunk_rows) for p in self.controller_paths]
        pending = [np.zeros((0, len(CONTROL_READ_COLUMNS))) for _ in sources]
        pending_k = [np.zeros(0, dtype=np.int64) for _ in sources]
        done = [False] * len(sources)
        first_k: int | None = None
        all_cols = np.arange(len(TRACE_COLUMNS))
        for rows in iter_rows(self.sim_path, all_cols, chunk_rows=self.chunk_rows):
            k_sim = np.rint(rows[:, 0] / dt).astype(np.int64)
            k_lo, k_hi = int(k_sim.min()), int(k_sim.max())
            if first_k is None:
                first_k = k_lo
            found = np.zeros(len(rows), dtype=bool)
            for j, src in enumerate(sources):
                # read ahead until this file's last row read is past the chunk
                while not done[j] and (not len(pending_k[j]) or pending_k[j][-1] <= k_hi):
                    part = next(src, None)
                    if part is None:
                        done[j] = True
                        break
                    k = np.rint(part[:, 0] / dt).astype(np.int64)
                    self.late += int(((k < k_lo) & (k >= first_k)).sum())  # steps of chunks already merged
                    pending[j] = np.concatenate([pending[j], part]) if len(pending[j]) else part
                    pending_k[j] = np.concatenate([pending_k[j], k]) if len(pending_k[j]) else k
                now = pending_k[j] <= k_hi
                if now.any():
                    use = pending[j][now]
                    found |= fill_control(rows, use[:, 0], use[:, 1:], dt)
                    keep = ~now
                    pending[j], pending_k[j] = pending[j][keep], pending_k[j][keep]
            self.missing += int(len(rows) - found.sum())
            yield rows
