"""Writes a run's files, once, in one place: summary.json, trace.csv, response.png, report.html.

Also owns where a run's files go by default (``runs/<scenario>-<controller>/``, always inside
``runs/`` whatever the scenario is called), the check that an output folder is writable
*before* a run starts (:func:`check_writable`), the trace written as a flight goes
(:class:`LiveTrace`) and the plain-text metrics table the commands print. Files are replaced
atomically (written to a new, exclusively created temporary file in the folder, then
renamed: :mod:`sitl_bridge.fileio`), so a reader never sees half a summary and a link planted
at a file's name is replaced, never written through. On a full disk the file being written
is abandoned (its temporary removed) and the error says so; files already written stay.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.types import AXES
from sitl_bridge.errors import UsageError
from sitl_bridge.fileio import atomic_writer, open_exclusive_replacing, save_figure, write_text
from sitl_bridge.results import TRACE_COLUMNS, RunResult, merge_records, read_rows

#: Default output root.
RUNS_DIR = Path("runs")

log = logging.getLogger(__name__)


def json_safe(x):
    """``x`` with non-finite floats as None, recursively (JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    return x


def check_writable(out_dir: str | os.PathLike[str], flag: str = "--out") -> Path:
    """Make sure ``out_dir`` is (or can be made) a writable folder, before anything runs.

    Creates the folder and writes and removes a probe file in it.

    Raises
    ------
    UsageError
        One line naming the flag, the path and the problem.
    """
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {p}: exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag} {p}: cannot create the folder: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{flag} {p}: not writable: {exc.strerror or exc}") from None
    return p


_CSV_CHUNK_ROWS = 8192


def trace_every(control_rate_hz: int, trace_hz: float | None) -> int:
    """Control steps per ``trace.csv`` row for a trace rate of ``trace_hz`` (None: every step).

    Raises
    ------
    UsageError
        ``trace_hz`` above the control rate or not dividing it (the rows would not be evenly spaced).
    """
    if trace_hz is None:
        return 1
    every = control_rate_hz / trace_hz
    if trace_hz > control_rate_hz or abs(every - round(every)) > 1e-9:
        raise UsageError(f"--trace-hz {trace_hz:g}: must divide the control rate, {control_rate_hz} Hz "
                         f"(e.g. {control_rate_hz}, {control_rate_hz // 10}, {control_rate_hz // 20})")  # fmt: skip
    return int(round(every))


def write_trace_csv(result: RunResult, path: Path, every: int = 1) -> None:
    """One row per control step (or per ``every`` steps), columns :data:`sitl_bridge.results.TRACE_COLUMNS`.

    Replaced atomically. Every value is ``repr`` of its float (the shortest text that reads
    back to the same double); lines end in CRLF, as ``csv.writer`` writes them. Formatted a
    block of rows at a time (Python floats of one block only: a long flight's trace is not
    held twice). With ``every`` > 1 the rows of steps 0, every, 2 every, ... are written.
    """
    writer = TraceCsvWriter(path, every)
    n = len(result.trace["t_s"]) if "t_s" in result.trace else 0
    for i in range(0, n, _CSV_CHUNK_ROWS):
        writer.add(np.column_stack([result.trace[c][i : i + _CSV_CHUNK_ROWS] for c in TRACE_COLUMNS]))
    writer.close()


class TraceCsvWriter:
    """``trace.csv`` (:func:`write_trace_csv`'s format) from rows given a chunk at a time.

    The file appears (atomically) at :meth:`close`; the first write error (a full disk)
    abandons it (its temporary removed, an existing ``path`` left as it was) and is raised
    by :meth:`close`, so that the chunks' other consumers still see every chunk.

    Parameters
    ----------
    path : Path
    every : int
        Keep the rows 0, every, 2 every, ... of all rows given.
    """

    def __init__(self, path: Path, every: int = 1) -> None:
        self.path = Path(path)
        self.every = max(1, int(every))
        self.error: OSError | None = None
        self._seen = 0
        self._closed = False
        self._cm = atomic_writer(self.path, newline="")
        try:
            self._f = self._cm.__enter__()
        except OSError as exc:  # no temporary could be made (a full disk, a folder at ``path``)
            self.error = exc
            self._closed = True
            return
        self._write(",".join(TRACE_COLUMNS) + "\r\n")

    def _write(self, text: str) -> None:
        if self.error is not None:
            return
        try:
            self._f.write(text)
        except OSError as exc:
            try:
                self._cm.__exit__(type(exc), exc, exc.__traceback__)
            except OSError as named:  # the same error, naming the file
                exc = named
            self.error = exc

    def add(self, rows: np.ndarray) -> None:
        """Append the kept ones of the next ``rows`` (layout ``TRACE_COLUMNS``)."""
        first = (-self._seen) % self.every
        self._seen += len(rows)
        for i in range(first, len(rows), _CSV_CHUNK_ROWS * self.every):
            block = np.asarray(rows[i : i + _CSV_CHUNK_ROWS * self.every : self.every], dtype=float).tolist()
            self._write("".join(",".join(map(repr, row)) + "\r\n" for row in block))

    def close(self) -> None:
        """Put the file in place, or raise the write error that abandoned it."""
        if self.error is None and not self._closed:
            self._closed = True
            try:
                self._cm.__exit__(None, None, None)
            except OSError as exc:
                self.error = exc
        if self.error is not None:
            raise self.error


class LiveTrace:
    """``trace.csv`` written as a flight goes, from the processes' row files.

    Every :meth:`update` reads the rows the simulator and the autopilot(s) streamed since the
    last one, joins them by control step and appends the rows that are complete (the
    autopilot has a row for that step or a later one), or older than ``lag_s`` of simulation
    time. After a SIGKILL of everything the file holds the flight up to the last update.

    Parameters
    ----------
    path : Path
        The ``trace.csv`` to write (created now, with its header).
    sim_rows : Path
        The simulator's row file.
    controller_rows : callable
        Returns the autopilots' row files (more after a restart).
    dt_s : float
        Control step, s.
    lag_s : float
        Write simulator rows without their controller columns once they are this old, s.
    every : int
        Write the rows of every ``every``-th control step only (steps 0, every, ...): a lower
        trace rate for long flights (:func:`trace_every`).
    """

    def __init__(
        self,
        path: Path,
        sim_rows: Path,
        controller_rows: Callable[[], list[Path]],
        dt_s: float,
        lag_s: float = 1.0,
        every: int = 1,
    ) -> None:
        self.path = Path(path)
        self.sim_rows = sim_rows
        self.controller_rows = controller_rows
        self.dt_s = dt_s
        self.lag_steps = max(1, round(lag_s / dt_s))
        self._sim_off = 0
        self._ctrl_off: dict[Path, int] = {}
        self._pending = np.zeros((0, len(TRACE_COLUMNS)))
        self._ctrl: dict[int, np.ndarray] = {}
        self._max_ctrl_k = -1
        self.every = max(1, int(every))
        self.rows_written = 0
        self.steps_done = 0
        #: The write error that stopped the trace (a full disk), or None.
        self.failed: OSError | None = None
        self._f = open_exclusive_replacing(self.path, newline="")
        self._f.write(",".join(TRACE_COLUMNS) + "\n")
        self._f.flush()

    def update(self, final: bool = False) -> int:
        """Append what is complete now (everything with ``final``); returns the rows written.

        A write error (``ENOSPC``) stops the trace for good: it is logged once, the rows
        written so far stay in the file, later calls write nothing.
        """
        if self._f.closed or self.failed is not None:
            return 0
        try:
            return self._update(final)
        except OSError as exc:
            self.failed = exc
            log.error("%s: trace stopped after %d rows: %s", self.path, self.rows_written, exc.strerror or exc)
            return 0

    def _update(self, final: bool) -> int:
        new = read_rows(self.sim_rows, self._sim_off)
        self._sim_off += len(new)
        if len(new):
            self._pending = np.concatenate([self._pending, new]) if len(self._pending) else new
        for p in self.controller_rows():
            rows = read_rows(p, self._ctrl_off.get(p, 0))
            self._ctrl_off[p] = self._ctrl_off.get(p, 0) + len(rows)
            if len(rows):
                ks = np.rint(rows[:, 0] / self.dt_s).astype(np.int64)
                for k, row in zip(ks.tolist(), rows):
                    self._ctrl[k] = row
                self._max_ctrl_k = max(self._max_ctrl_k, int(ks.max()))
        pending = self._pending
        if not len(pending):
            return 0
        ks = np.rint(pending[:, 0] / self.dt_s).astype(np.int64)
        if final:
            n = len(pending)
        else:
            n = int(np.searchsorted(ks, self._max_ctrl_k, side="right"))
            n = max(n, len(pending) - self.lag_steps)
        if n <= 0:
            return 0
        part, ks_part = pending[:n], ks[:n]
        ctrl = [self._ctrl[k] for k in ks_part.tolist() if k in self._ctrl]
        merged, _ = merge_records(part, np.array(ctrl) if ctrl else None, self.dt_s)
        if self.every > 1:
            merged = merged[ks_part % self.every == 0]
        np.savetxt(self._f, merged, delimiter=",", fmt="%.17g")
        self._f.flush()
        last_k = int(ks_part[-1])
        for k in [k for k in self._ctrl if k <= last_k]:
            del self._ctrl[k]
        self._pending = pending[n:]
        self.rows_written += len(merged)
        self.steps_done += n
        return n

    def close(self) -> None:
        """Write what is left and close (idempotent; a full disk is logged, not raised)."""
        if not self._f.closed:
            try:
                self.update(final=True)
            finally:
                try:
                    self._f.close()
                except OSError as exc:  # the buffered tail could not be written (full disk)
                    if self.failed is None:
                        self.failed = exc
                        log.error("%s: trace stopped after %d rows: %s", self.path, self.rows_written, exc.strerror or exc)


def read_trace_csv(path: Path) -> dict[str, np.ndarray]:
    """Read a ``trace.csv`` back into column arrays."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: np.atleast_1d(data[name]) for name in data.dtype.names}


#: Points per line of a plot above which :func:`envelope` thins the line (the figure is 880 px wide).
PLOT_MAX_POINTS = 8000


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = PLOT_MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A line of at most about ``max_points`` points that draws as ``(t, y)`` does at screen resolution.

    Short lines come back as they are. A longer one is cut into ``max_points / 2`` runs of
    consecutive samples and keeps each run's smallest and largest value, in time order (the
    min/max envelope: every peak stays), so the plot of a long flight costs what a short one's
    does. NaN samples are taken as they come (a run with one keeps it: the gap stays).
    :class:`Envelope` gives the same line from samples given a chunk at a time.
    """
    if len(t) <= max_points:
        return t, y
    env = Envelope(len(t), max_points)
    env.add(np.asarray(t), np.asarray(y))
    return env.line()


class Envelope:
    """:func:`envelope` of a line of ``n`` samples given a chunk at a time (memory: the line drawn).

    Parameters
    ----------
    n : int
        Samples the whole line will have (fixes the runs, as for the whole line).
    max_points : int
    """

    def __init__(self, n: int, max_points: int = PLOT_MAX_POINTS) -> None:
        self.n = int(n)
        self.per = 1 if self.n <= max_points else -(-self.n // (max_points // 2))
        self.runs = self.n if self.per == 1 else self.n // self.per  # whole runs; the rest kept as it is
        self._seen = 0
        self._carry_t = np.zeros(0)
        self._carry_y = np.zeros(0)
        self._t: list[np.ndarray] = []
        self._y: list[np.ndarray] = []
        #: Whether any sample given was finite.
        self.any_finite = False

    def add(self, t: np.ndarray, y: np.ndarray) -> None:
        """The next samples of the line."""
        self.any_finite = self.any_finite or bool(np.isfinite(y).any())
        if self.per == 1:
            self._t.append(np.array(t, dtype=float))
            self._y.append(np.array(y, dtype=float))
            return
        body_end = self.runs * self.per  # samples [0, body_end) are in runs
        start = self._seen - len(self._carry_t)
        tt = np.concatenate([self._carry_t, t]) if len(self._carry_t) else np.asarray(t, dtype=float)
        yy = np.concatenate([self._carry_y, y]) if len(self._carry_y) else np.asarray(y, dtype=float)
        self._seen += len(t)
        in_body = max(0, min(len(tt), body_end - start))
        whole = in_body // self.per
        if whole:
            body = yy[: whole * self.per].reshape(whole, self.per)
            base = np.arange(whole) * self.per
            lo, hi = base + np.argmin(body, axis=1), base + np.argmax(body, axis=1)
            idx = np.column_stack([np.minimum(lo, hi), np.maximum(lo, hi)]).ravel()
            self._t.append(tt[idx])
            self._y.append(yy[idx])
        used = whole * self.per
        if start + used >= body_end:  # past the runs: kept as it is
            self._t.append(tt[used:].copy())
            self._y.append(yy[used:].copy())
            self._carry_t, self._carry_y = np.zeros(0), np.zeros(0)
        else:
            self._carry_t, self._carry_y = tt[used:].copy(), yy[used:].copy()

    def line(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, y) of the line to draw."""
        parts_t = self._t + ([self._carry_t] if len(self._carry_t) else [])
        parts_y = self._y + ([self._carry_y] if len(self._carry_y) else [])
        if not parts_t:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(parts_t), np.concatenate(parts_y)


def plot_columns(commanded_axes: tuple[int, ...]) -> list[str]:
    """The trace columns :func:`plot_response` draws."""
    out = []
    for i in commanded_axes or (1,):
        a = AXES[i]
        out += [f"{a}_cmd_rad", f"{a}_rad", f"wc_{a}", f"b_{a}"]
    return out


class PlotLines:
    """The thinned lines of :func:`plot_response` for a flight given a chunk of rows at a time.

    Call with every chunk of rows (layout ``TRACE_COLUMNS``, in order); the result's
    ``plot_lines``. Memory: the points drawn, whatever the flight's length.
    """

    def __init__(self, n_rows: int, commanded_axes: tuple[int, ...]) -> None:
        self.lines = {c: Envelope(n_rows) for c in plot_columns(commanded_axes)}

    def __call__(self, rows: np.ndarray) -> None:
        t = rows[:, 0]
        for c, env in self.lines.items():
            env.add(t, rows[:, TRACE_COLUMNS.index(c)])

    def line(self, column: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, y) of a column's line."""
        return self.lines[column].line()

    def any_finite(self, column: str) -> bool:
        """Whether a column had any finite sample."""
        return self.lines[column].any_finite


def _b_unit(axis: str) -> str:
    """The unit of an axis's b: roll and pitch u is a differential force (N), yaw u a torque."""
    return "(rad/s^2)/(N m)" if axis == "yaw" else "(rad/s^2)/N"


def plot_response(result: RunResult, path: Path) -> None:
    """Command and response per commanded axis (paper Fig. 6a) and the gains (Fig. 6b).

    Lines of long flights are thinned to their min/max :func:`envelope` (or come thinned
    already: a result's ``plot_lines``, :class:`PlotLines`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = result.plot_lines
    if lines is None:
        tr = result.trace

        def line(c: str) -> tuple[np.ndarray, np.ndarray]:
            return envelope(tr["t_s"], tr[c])

        def any_finite(c: str) -> bool:
            return bool(np.isfinite(tr[c]).any())
    else:
        line, any_finite = lines.line, lines.any_finite

    def degrees(c: str) -> tuple[np.ndarray, np.ndarray]:
        t, y = line(c)
        return t, np.degrees(y)

    axes_idx = result.commanded_axes or (1,)
    n = len(axes_idx)
    fig, ax = plt.subplots(n + 1, 1, figsize=(8, 2.6 * (n + 1)), sharex=True, squeeze=False)
    for row, i in enumerate(axes_idx):
        a = AXES[i]
        ax[row, 0].plot(*degrees(f"{a}_cmd_rad"), "k--", lw=1.0, label="command")
        ax[row, 0].plot(*degrees(f"{a}_rad"), lw=1.4, label=result.controller)
        ax[row, 0].set_ylabel(f"{a} (deg)")
        ax[row, 0].grid(alpha=0.3)
        ax[row, 0].legend(loc="best", fontsize=8)
    g = ax[n, 0]
    gr = g.twinx()
    shown = False
    for i in axes_idx:
        a = AXES[i]
        if any_finite(f"wc_{a}"):
            g.plot(*line(f"wc_{a}"), lw=1.2, label=f"w_c {a} (rad/s)")
            gr.plot(*line(f"b_{a}"), lw=1.2, ls=":", label=f"b {a} ({_b_unit(a)})")
            shown = True
    if shown:
        g.set_ylabel("w_c (rad/s)")
        gr.set_ylabel("b ((rad/s^2)/N; yaw (rad/s^2)/(N m))" if 2 in axes_idx and len(axes_idx) > 1 else
                      f"b ({_b_unit(AXES[axes_idx[0]])})")  # fmt: skip
        g.legend(loc="upper left", fontsize=8)
        gr.legend(loc="upper right", fontsize=8)
    else:
        g.text(0.5, 0.5, f"{result.controller}: no ADRC gains", ha="center", va="center", transform=g.transAxes)
    g.set_xlabel("t (s)")
    g.grid(alpha=0.3)
    title = f"{result.scenario} / {result.controller}"
    if result.diverged:
        title += f" (DIVERGED: {result.reason})"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def run_markdown(summary: dict, plot: str | None = "response.png") -> str:
    """A run's report as Markdown: what was flown, the metrics table, the plot (for ``report.html``)."""
    si, pc = METRICS_TABLE_GROUPS
    pm = summary["paper_metrics"]
    lines = [
        f"# Run {summary['scenario']} / {summary['controller']}",
        "",
        f"Transport `{summary.get('transport', '')}`, {summary['steps']} control steps at {summary['control_rate_hz']} Hz "
        f"({summary['sim_time_s']:.3f} s simulated, {summary['wall_time_s']:.3f} s wall, real-time factor "
        f"{summary['realtime_factor']:.1f})" + (f"; trace.csv at {summary['trace_rate_hz']:g} Hz" if "trace_rate_hz" in summary
                                                else "") + ".",  # fmt: skip
        "",
    ]
    if summary.get("airframe"):
        lines += [f"Airframe: {summary['airframe']}.", ""]
    if summary["diverged"]:
        lines += [f"**Diverged**: {summary['reason']}.", ""]
    elif summary.get("reason"):
        lines += [f"Ended early: {summary['reason']}.", ""]
    lines += [
        f"Both groups of columns are this run's figures: {si}, and {pc} (sums over 1 kHz samples without dt, the "
        "convention inferred for the paper's Tables 2-4, so they can be set beside them).",
        "",
        f"| axis | ITAE ({si}) | ITSE | IAE | ITAE ({pc}) | ITSE | IAE |",
        "|---|---|---|---|---|---|---|",
    ]
    for axis, m in summary["metrics"].items():
        p = pm[axis]
        lines.append(f"| {axis} | {m['itae']:.5f} | {m['itse']:.6f} | {m['iae']:.5f} | {p['itae']:.3f} | {p['itse']:.4f} | "
                     f"{p['iae']:.3f} |")  # fmt: skip
    lines.append("")
    if pm.get("reward") is not None:
        lines += [f"Reward (eqs. 9-11, ours): {pm['reward']:.0f}.", ""]
    elif summary.get("setpoints") == "gcs":
        lines += ["No reward: the setpoints came from a ground station, not from the scenario's commands.", ""]
    faults = summary.get("process_faults") or []
    if faults:
        lines += ["Process faults: " + "; ".join(faults) + ".", ""]
    if plot:
        lines += [f"- [{plot}]({plot}): command and response per commanded axis (paper Fig. 6a) and the gains (Fig. 6b)", ""]
    return "\n".join(lines)


def write_run(result: RunResult, out_dir: Path, plot: bool = True, trace: bool = True, every: int = 1) -> dict:
    """Write summary.json, trace.csv, response.png (optional) and report.html into ``out_dir`` (each atomically).

    Parameters
    ----------
    result : RunResult
    out_dir : Path
    plot : bool
        Write response.png.
    trace : bool
        Write trace.csv (False: it is already there, written as the flight went).
    every : int
        trace.csv holds every ``every``-th control step (:func:`trace_every`); the summary's
        figures always come from every step.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = result.summary()
    if every > 1:
        summary["trace_rate_hz"] = summary["control_rate_hz"] / every
    if result.extra.get("setpoints") == "gcs":
        # no scenario command was flown: a reward (eqs. 9-11, a training episode's score) means nothing
        summary["paper_metrics"].pop("reward", None)
    text = json.dumps(json_safe(summary), indent=2) + "\n"
    write_text(out_dir / "summary.json", text)
    if trace:
        write_trace_csv(result, out_dir / "trace.csv", every)
    if plot:
        try:
            plot_response(result, out_dir / "response.png")
        except Exception as exc:  # a plotting failure must not lose the run's data
            log.error("could not plot %s: %s", out_dir / "response.png", exc)
    from sitl_bridge.report_html import write_html_report

    try:
        shown = "response.png" if plot and (out_dir / "response.png").is_file() else None
        write_html_report(out_dir / "report.html", f"{result.scenario} / {result.controller}", run_markdown(summary, shown))
    except OSError as exc:  # the data files are written; a report that cannot be is said, not raised
        log.error("could not write %s: %s", out_dir / "report.html", exc)
    return summary


#: Header of the two groups of columns of :func:`metrics_table`: both are our run's figures.
METRICS_TABLE_GROUPS = ("ours, SI (rad, s)", "ours, paper convention")


def metrics_table(summary: dict) -> str:
    """A plain-text table of the SI and paper-convention metrics.

    Both groups of columns are this run's figures: the SI integrals and the same errors in the
    convention inferred for the paper's Tables 2-4 (sums over 1 kHz samples without dt), so
    they can be set beside the paper's; the paper's own values are in ``evaluate``'s report.
    The reward line is left out when the summary has none (a flight without a scenario
    command: ``up --no-pilot``).
    """
    si, pc = METRICS_TABLE_GROUPS
    lines = [
        f"scenario {summary['scenario']}  controller {summary['controller']}  "
        f"sim {summary['sim_time_s']:.3f} s  wall {summary['wall_time_s']:.3f} s  "
        f"realtime x{summary['realtime_factor']:.1f}" + ("  DIVERGED: " + summary["reason"] if summary["diverged"] else ""),
        f"{'':<6} {si:<33} | {pc}",
        f"{'axis':<6} {'ITAE':>10} {'ITSE':>11} {'IAE':>10} | {'ITAE':>10} {'ITSE':>9} {'IAE':>9}",
    ]
    pm = summary["paper_metrics"]
    for axis, m in summary["metrics"].items():
        p = pm[axis]
        lines.append(
            f"{axis:<6} {m['itae']:>10.5f} {m['itse']:>11.6f} {m['iae']:>10.5f} | "
            f"{p['itae']:>10.3f} {p['itse']:>9.4f} {p['iae']:>9.3f}"
        )
    if pm.get("reward") is not None:
        lines.append(f"reward (eqs. 9-11, ours) {pm['reward']:.0f}")
    eff = summary.get("effort")
    if eff:
        du = eff["du_dt_rms"]
        lines.append(
            f"effort: RMS du/dt roll {du['roll']:.1f} pitch {du['pitch']:.1f} N/s yaw {du['yaw']:.2f} N m/s, "
            f"motor power > 10 Hz {eff['motor_power_above_10hz']:.3g} (rad/s)^2, "
            f"at a motor limit {100 * eff['time_at_motor_limit']:.1f} %"
        )
    for axis, o in (summary.get("oscillation") or {}).items():
        if o["detected"]:
            lines.append(
                f"SUSTAINED OSCILLATION on {axis}: {o['amplitude_deg']:.2f} deg at {o['frequency_hz']:.1f} Hz after settling"
            )
    return "\n".join(lines)


def safe_folder_name(text: str) -> str:
    """``text`` as one harmless path component: letters, digits, ``.``, ``_``, ``-`` (others -> ``_``).

    Never empty, never ``.`` or ``..``, never starts with a dot or a dash, at most 100 characters.
    """
    name = re.sub(r"[^A-Za-z0-9._-]", "_", str(text))[:100].lstrip(".-")
    return name if name.strip("._-") else "run"


def default_out_dir(scenario: Scenario, controller_name: str, suffix: str | None = None, root: Path = RUNS_DIR) -> Path:
    """``runs/<scenario>-<controller>/`` (or ``-<suffix>``), always one folder inside ``root``."""
    return Path(root) / safe_folder_name(f"{scenario.name}-{suffix or controller_name}")
