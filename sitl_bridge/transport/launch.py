"""Starting, watching and stopping the SITL processes: one scheme for ``run`` and ``up``.

* Every process makes its own :class:`~sitl_bridge.transport.stop.StopRequest` here (the
  parent in :func:`fly`, each child in its entry point), has SIGINT and SIGTERM set it
  (:func:`~sitl_bridge.transport.stop.install_stop_handlers`) and passes it to its loop
  (simulator, autopilot, pilot, proxy, the parent's wait); nothing raises out of a signal
  handler, so shutdown itself is never interrupted.
* :func:`fly`: spawn the processes of a :class:`FlightPlan` (simulator, autopilot, optional
  pilot) with the ``spawn`` start method, optionally pinned to one CPU, wait for the
  simulator to finish (or a stop request), stop the rest (join, SIGTERM, SIGKILL), and merge
  the two records into a :class:`~sitl_bridge.results.RunResult`.
* Each child streams its rows to a :class:`~sitl_bridge.results.RowLog` as it flies and
  writes its report (JSON) when it ends, so a child killed with SIGKILL still leaves its rows
  up to its last 0.25 s; the result is merged from those files.
* A child watches its parent (:func:`~sitl_bridge.transport.stop.watch_parent`): when the
  parent dies (``kill -9``), the child stops as on SIGTERM, closing its files.
* A dead autopilot (``restart_controller``) is started again, up to :data:`MAX_RESTARTS`
  times; a dead simulator ends the flight, and the result is merged from what it left.
  Neither makes :func:`fly` raise.
* The simulator link is authenticated (:func:`with_flight_key`): :func:`fly` makes a secret
  for the flight (32 bytes of :mod:`secrets`) and gives it to the simulator and every
  autopilot it starts inside their options, which ``spawn`` pickles through the pipe to the
  child (never on a command line or in the environment, where ``ps`` and ``/proc`` show it).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import secrets
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sitl_bridge.config import Scenario
from sitl_bridge.core.figures import OSCILLATION_MAX_WINDOW_S
from sitl_bridge.results import (
    CONTROL_READ_COLUMNS,
    TRACE_COLUMNS,
    RunResult,
    columns,
    fill_control,
    iter_rows,
    new_figures,
    read_rows,
    result_from_trace,
    trace_figures,
)
from sitl_bridge.row_files import MergedRows
from sitl_bridge.transport.reports import ControllerReport, SimReport
from sitl_bridge.transport.signing import SigningKey
from sitl_bridge.transport.stop import StopRequest, install_stop_handlers, watch_parent

log = logging.getLogger(__name__)

#: A dead autopilot is restarted at most this many times per flight.
MAX_RESTARTS = 5
#: The fault noted when the simulator ended by itself but left no report: its record could not
#: be written (a full disk), so its rows may end before the flight did.
RECORD_NOT_WRITTEN = "simulator left no report (it ended by itself; the report could not be written)"


def child_logging(level: int) -> None:
    """Logging of a child process (its pid in every line)."""
    logging.basicConfig(level=level, format="%(levelname)s %(name)s[%(process)d]: %(message)s")


def profiled(name: str, fn: Any, *args: Any) -> Any:
    """Run ``fn`` under cProfile when SITL_BRIDGE_PROFILE_DIR is set (a developer's aid)."""
    out_dir = os.environ.get("SITL_BRIDGE_PROFILE_DIR")
    if not out_dir:
        return fn(*args)
    import cProfile

    prof = cProfile.Profile()
    try:
        return prof.runcall(fn, *args)
    finally:
        prof.dump_stats(str(Path(out_dir) / f"{name}-{os.getpid()}.prof"))


def spawn(target: Any, args: tuple) -> mp.process.BaseProcess:
    """Start ``target(*args)`` in a new interpreter (``spawn``: no inherited sockets or JSBSim)."""
    process = mp.get_context("spawn").Process(target=target, args=args, daemon=False)
    process.start()
    return process


def stop_process(process: mp.process.BaseProcess, timeout_s: float = 5.0) -> None:
    """Join ``process``; if it does not end, SIGTERM it, then SIGKILL it."""
    if process.is_alive():
        process.join(timeout_s)
    if process.is_alive():
        os.kill(process.pid, signal.SIGTERM)
        process.join(timeout_s)
    if process.is_alive():
        process.kill()
        process.join(1.0)


def pin_to_one_cpu() -> set[int] | None:
    """Pin this process (and so the children it spawns next) to one CPU; return the old set."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        saved = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(saved)})
    except OSError:
        return None
    return saved


@dataclass(frozen=True)
class FlightPlan:
    """The processes of one SITL flight.

    Attributes
    ----------
    scenario : Scenario
        The scenario as flown (duration already overridden if asked).
    sim_options : SimOptions
    controller_options : ControllerOptions
    pilot_url : str or None
        Start the pilot on this link (``up --pilot``).
    record_dir : Path
        Where the two processes leave their records.
    sim_first : bool
        Start the simulator before the autopilot (start-up order test).
    pin_cpu : bool
        Run the processes on one CPU. Lockstep is serial (one process waits while the other
        works), and a wake-up across vCPUs costs far more than a context switch on one.
    transport : str
        Label of the result (``mavlink-lockstep``, ``mavlink-up``).
    spill : bool
        The children keep no rows in memory (an unbounded flight).
    restart_controller : bool
        Start a dead autopilot again (``up``).
    proxy : tuple, optional
        ``(front_port, back_port, up, down, seed)``: run a
        :class:`~sitl_bridge.transport.faults.LossyProxy` between autopilot (which must send
        to ``front_port``) and simulator (listening on ``back_port``).
    authenticate : bool
        Sign the simulator link with a secret made for the flight (:func:`with_flight_key`);
        False only to measure what that costs (``benchmarks/bench_mavlink.py``).
    """

    scenario: Scenario
    sim_options: Any
    controller_options: Any
    pilot_url: str | None = None
    record_dir: Path = Path(".")
    sim_first: bool = False
    pin_cpu: bool = False
    transport: str = "mavlink-lockstep"
    spill: bool = False
    restart_controller: bool = False
    proxy: tuple | None = None
    authenticate: bool = True

    @property
    def sim_rows(self) -> Path:
        """The simulator's rows (:class:`~sitl_bridge.results.RowLog`)."""
        return self.record_dir / ".sim-rows.bin"

    @property
    def sim_report(self) -> Path:
        """The simulator's report (JSON, written when it ends)."""
        return self.record_dir / ".sim-report.json"

    def controller_rows(self, incarnation: int = 0) -> Path:
        """The rows of the ``incarnation``-th autopilot process (0: the first)."""
        return self.record_dir / (".controller-rows.bin" if incarnation == 0 else f".controller-rows-{incarnation}.bin")

    def controller_report(self, incarnation: int = 0) -> Path:
        """The report of the ``incarnation``-th autopilot process."""
        return self.record_dir / (".controller-report.json" if incarnation == 0 else f".controller-report-{incarnation}.json")

    def record_files(self) -> list[Path]:
        """Every file the children may leave."""
        files = [self.sim_rows, self.sim_report, self.sim_rows.with_name(self.sim_report.name + ".tmp")]
        for i in range(MAX_RESTARTS + 1):
            files += [self.controller_rows(i), self.controller_report(i),
                      self.controller_report(i).with_name(self.controller_report(i).name + ".tmp")]  # fmt: skip
        return files


def with_flight_key(plan: FlightPlan) -> FlightPlan:
    """``plan`` with one new secret as the simulator key of its simulator and autopilot.

    A key already set in either's options (a caller's own) is kept; ``plan.authenticate``
    False leaves the link unauthenticated.
    """
    if not plan.authenticate or plan.sim_options.sim_key is not None or plan.controller_options.sim_key is not None:
        return plan
    key = SigningKey(secrets.token_bytes(32))
    return replace(plan, sim_options=replace(plan.sim_options, sim_key=key),
                   controller_options=replace(plan.controller_options, sim_key=key))  # fmt: skip


def _child_stop() -> StopRequest:
    """A child's stop request: set by SIGINT, SIGTERM and its parent's death."""
    stop = install_stop_handlers(StopRequest())
    watch_parent(stop)
    return stop


def _sim_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.sim_process import serve_sim

    child_logging(level)
    stop = _child_stop()
    report = profiled("sim", serve_sim, plan.scenario, plan.sim_options, None, str(plan.sim_rows), str(plan.sim_report),
                      plan.spill, stop)  # fmt: skip
    sys.exit(1 if report.error else 0)


def _controller_entry(plan: FlightPlan, level: int, incarnation: int = 0) -> None:
    from sitl_bridge.transport.autopilot_process import serve_controller

    child_logging(level)
    stop = _child_stop()
    profiled("controller", serve_controller, plan.scenario, plan.controller_options, None,
             str(plan.controller_rows(incarnation)), str(plan.controller_report(incarnation)), plan.spill, stop)  # fmt: skip


def _pilot_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.pilot import serve_pilot

    child_logging(level)
    stop = _child_stop()
    serve_pilot(plan.scenario, plan.pilot_url, signing_key=getattr(plan.controller_options, "signing_key", None), stop=stop)


def _proxy_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.faults import serve_proxy

    child_logging(level)
    serve_proxy(*plan.proxy, stop=_child_stop())


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def fly(plan: FlightPlan, on_tick: Callable[[], None] | None = None, tick_s: float = 0.25) -> RunResult | None:
    """Start the plan's processes, wait for the simulator to end, stop the rest, merge.

    :func:`fly_processes`, then :func:`merge_flight` (the whole trace in memory: a flight of
    known length). Returns None when the simulator left no rows.
    """
    flown = fly_processes(plan, on_tick, tick_s)
    return None if flown is None else merge_flight(plan, *flown)


def fly_processes(
    plan: FlightPlan, on_tick: Callable[[], None] | None = None, tick_s: float = 0.25
) -> tuple[int, list[str]] | None:
    """Start the plan's processes, wait for the simulator to end, stop the rest.

    SIGINT and SIGTERM of this process stop every child cleanly; the rows flown stay in the
    plan's record files. A child that dies never makes this raise: a dead autopilot is
    restarted when the plan says so, a dead simulator ends the flight. ``on_tick`` is called
    every ``tick_s`` of wall time while the flight goes (e.g. to write the trace as it goes).
    The simulator link is signed with a key made here for the flight (:func:`with_flight_key`).

    Returns
    -------
    (incarnations, notes) or None
        How many autopilot processes flew and the process faults seen (the arguments of
        :func:`merge_flight` and :func:`summarize_flight`); None when the simulator left no rows.
    """
    plan = with_flight_key(plan)
    for f in plan.record_files():
        f.unlink(missing_ok=True)
    level = logging.getLogger().getEffectiveLevel()
    old_handlers = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    stop = install_stop_handlers(StopRequest())
    processes: list[mp.process.BaseProcess] = []
    sim_process = None
    controller_process = None
    incarnation = 0
    saved_affinity = pin_to_one_cpu() if plan.pin_cpu else None
    notes: list[str] = []
    try:
        if plan.proxy is not None:
            processes.append(spawn(_proxy_entry, (plan, level)))
        if plan.sim_first:
            sim_process = spawn(_sim_entry, (plan, level))
            processes.append(sim_process)
        controller_process = spawn(_controller_entry, (plan, level, 0))
        processes.append(controller_process)
        if plan.pilot_url:
            processes.append(spawn(_pilot_entry, (plan, level)))
        if sim_process is None:
            sim_process = spawn(_sim_entry, (plan, level))
            processes.append(sim_process)
        if saved_affinity is not None:  # the children have inherited the pinning
            os.sched_setaffinity(0, saved_affinity)
            saved_affinity = None
        next_tick = time.monotonic() + tick_s
        while sim_process.is_alive() and not stop.requested:
            sim_process.join(0.05)
            if plan.restart_controller and not controller_process.is_alive() and sim_process.is_alive() and not stop.requested:
                text = _exit_text(controller_process.exitcode)
                if incarnation >= MAX_RESTARTS:
                    log.error("the autopilot died (%s) %d times: giving up", text, incarnation + 1)
                    notes.append(f"autopilot died ({text}), not restarted")
                    break
                incarnation += 1
                log.warning("the autopilot died (%s): starting it again (%d of %d)", text, incarnation, MAX_RESTARTS)
                notes.append(f"autopilot died ({text}), restarted")
                controller_process = spawn(_controller_entry, (plan, level, incarnation))
                processes.append(controller_process)
            if on_tick is not None and time.monotonic() >= next_tick:
                next_tick = time.monotonic() + tick_s
                try:
                    on_tick()
                except Exception as exc:  # noqa: BLE001 - a live writer must not end the flight
                    log.error("live output failed: %s", exc)
        if stop.requested:
            log.info("interrupted, shutting down")
            for p in processes:
                if p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
        elif sim_process.exitcode not in (0, 1, None):
            text = _exit_text(sim_process.exitcode)
            log.error("the simulator died (%s): ending the flight with what it recorded", text)
            notes.append(f"simulator died ({text})")
        else:
            stop_process(controller_process, 3.0)
    finally:
        for p in processes:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        for p in processes:
            stop_process(p)
        if saved_affinity is not None:
            os.sched_setaffinity(0, saved_affinity)
        signal.signal(signal.SIGINT, old_handlers[0])
        signal.signal(signal.SIGTERM, old_handlers[1])
    if not plan.sim_rows.exists():
        code = sim_process.exitcode if sim_process is not None else None
        log.error("the simulator left no record (%s)", _exit_text(code))
        return None
    return incarnation + 1, notes


def _read_report(path: Path, cls: type) -> Any:
    import json

    try:
        return cls.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as exc:
        log.warning("no report in %s (%s): its process did not end cleanly", path.name, exc)
        return None


def _reports(plan: FlightPlan, incarnations: int, notes: list[str] | None, n_rows: int) -> tuple[Any, Any, list, list[str]]:
    """The processes' reports: (simulator's, last autopilot's, every autopilot's, process faults)."""
    sim_report = _read_report(plan.sim_report, SimReport)
    faults = list(notes or [])
    if sim_report is None:
        died = any(n.startswith("simulator died") for n in faults)
        # a simulator that ended by itself but could not write its report (a full disk) did
        # not die: its rows say how far it flew
        sim_report = SimReport(steps=n_rows, reason="simulator died" if died else "", diverged=died,
                               sim_s=n_rows * plan.scenario.sim.control_dt_s)  # fmt: skip
        if not died:
            faults.append(RECORD_NOT_WRITTEN)
    controller_report = ControllerReport()
    reports = [r for r in (_read_report(plan.controller_report(i), ControllerReport) for i in range(incarnations)) if r]
    if reports:
        controller_report = reports[-1]
    return sim_report, controller_report, reports, faults


def _flight_extra(sim_report: Any, controller_report: Any, reports: list, faults: list[str], missing: int) -> dict:
    """The summary's record of the processes: lockstep figures, links, drops, faults."""
    ctrl_summary = controller_report.to_dict()
    ctrl_summary.pop("statustexts")
    return {
        "lockstep": {
            "resends": sim_report.resends,
            "stale_answers": sim_report.stale_answers,
            "late_answers": sim_report.late_answers,
            "realtime_factor": sim_report.realtime_factor,
            "controller_losses": sim_report.controller_losses,
            "paused_s": sim_report.paused_s,
            "failsafe_steps": sim_report.failsafe_steps,
        },
        "sim_link": sim_report.to_dict()["link"],
        "controller_report": ctrl_summary,
        "missing_controller_rows": missing,
        "dropped": {
            "gcs": sum(r.gcs_dropped for r in reports),
            "sim_link_foreign": sim_report.link.foreign,
            "sim_link": sim_report.link.dropped,
        },
        "process_faults": faults,
    }


def merge_flight(plan: FlightPlan, incarnations: int = 1, notes: list[str] | None = None) -> RunResult:
    """Join the simulator's and the autopilots' rows step by step into a RunResult (the whole trace).

    Rows of later autopilot incarnations win for a step recorded twice. A process that left
    no report (killed) still contributes its rows; the summary says what happened in
    ``process_faults``. For a flight of any length, :func:`summarize_flight`.
    """
    scenario = plan.scenario
    sim_rows = read_rows(plan.sim_rows)
    sim_report, controller_report, reports, faults = _reports(plan, incarnations, notes, len(sim_rows))
    # The controllers' rows, only the columns the merge takes, a chunk at a time, into the
    # simulator's rows in place (a long flight's rows are never held twice); later
    # incarnations' rows win for a step recorded twice.
    dt_s = scenario.sim.control_dt_s
    found = np.zeros(len(sim_rows), dtype=bool)
    for i in range(incarnations):
        for part in iter_rows(plan.controller_rows(i), CONTROL_READ_COLUMNS):
            found |= fill_control(sim_rows, part[:, 0], part[:, 1:], dt_s)
    missing = int(len(sim_rows) - found.sum())
    return result_from_trace(
        scenario,
        controller_report.controller or scenario.controller.name,
        columns(sim_rows),
        sim_report.wall_s,
        sim_report.reason,
        plan.transport,
        _flight_extra(sim_report, controller_report, reports, faults, missing),
        sim_report.diverged,
    )


def summarize_flight(
    plan: FlightPlan,
    incarnations: int = 1,
    notes: list[str] | None = None,
    consumers: tuple[Callable[[np.ndarray], None], ...] = (),
    keep_trace: bool = False,
    chunk_rows: int = 4096,
    max_window_s: float = OSCILLATION_MAX_WINDOW_S,
) -> RunResult:
    """The flight's RunResult from its row files a chunk at a time: memory independent of its length.

    The same summary as ``merge_flight(...).summary()`` to float rounding (the figures are
    sums and counts, :class:`~sitl_bridge.core.figures.FlightFigures`; the rows are joined by
    :class:`~sitl_bridge.row_files.MergedRows`). The result's ``trace`` is empty unless
    ``keep_trace`` (then it is the merged trace, as :func:`merge_flight`'s).

    Parameters
    ----------
    plan : FlightPlan
    incarnations : int
    notes : list of str, optional
        As for :func:`merge_flight`.
    consumers : tuple of callable
        Each is called with every merged chunk (rows of layout ``TRACE_COLUMNS``, in step
        order), e.g. the plot's thinned lines or a ``trace.csv`` written again.
    keep_trace : bool
        Also return the whole merged trace (a flight of known, short length: tests).
    chunk_rows : int
        Rows read at a time (4096: about 12 MB at the peak for any length, measured with
        tracemalloc; 16384: about 40 MB).
    max_window_s : float
        Oscillation window cap, s (:data:`~sitl_bridge.core.figures.OSCILLATION_MAX_WINDOW_S`).
    """
    scenario = plan.scenario
    dt_s = scenario.sim.control_dt_s
    merged = MergedRows(plan.sim_rows, [plan.controller_rows(i) for i in range(incarnations)], dt_s, chunk_rows)
    sim_report, controller_report, reports, faults = _reports(plan, incarnations, notes, merged.n_rows)
    figures = new_figures(merged.n_rows, dt_s, scenario.commanded_axes, max_window_s)
    kept: list[np.ndarray] = []
    for rows in merged:
        trace_figures(columns(rows), figures)
        for consume in consumers:
            consume(rows)
        if keep_trace:
            kept.append(rows)
    if merged.late:
        log.warning("%d autopilot rows came after their step was merged: left out of the summary", merged.late)
        faults.append(f"{merged.late} autopilot rows out of order, not merged")
    extra = _flight_extra(sim_report, controller_report, reports, faults, merged.missing)
    all_rows = np.concatenate(kept) if kept else np.zeros((0, len(TRACE_COLUMNS)))
    result = result_from_trace(
        scenario,
        controller_report.controller or scenario.controller.name,
        columns(all_rows),
        sim_report.wall_s,
        sim_report.reason,
        plan.transport,
        extra,
        sim_report.diverged,
    )
    result.figures = figures
    result.sim_time_s = figures.n * dt_s
    return result
