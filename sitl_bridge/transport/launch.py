"""Starting, watching and stopping the SITL processes: one scheme for ``run`` and ``up``.

* :class:`StopFlag` and :func:`install_stop_handlers`: SIGINT and SIGTERM set a flag that
  every loop (simulator, autopilot, pilot and the parent) checks; nothing raises out of a
  signal handler, so shutdown itself is never interrupted.
* :func:`fly`: spawn the processes of a :class:`FlightPlan` (simulator, autopilot, optional
  pilot) with the ``spawn`` start method, optionally pinned to one CPU, wait for the
  simulator to finish (or a stop request), stop the rest (join, SIGTERM, SIGKILL), and merge
  the two records into a :class:`~sitl_bridge.results.RunResult`.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl_bridge.config import Scenario
from sitl_bridge.results import RunResult, columns, load_record, merge_records, result_from_trace
from sitl_bridge.transport.reports import ControllerReport, SimReport

log = logging.getLogger(__name__)


class StopFlag:
    """Set when the process was asked to stop (SIGINT, SIGTERM)."""

    requested = False
    signum: int | None = None


def install_stop_handlers() -> None:
    """Make SIGINT and SIGTERM set :class:`StopFlag` instead of raising."""

    def handler(signum: int, frame: Any) -> None:
        StopFlag.requested = True
        StopFlag.signum = signum

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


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
    """

    scenario: Scenario
    sim_options: Any
    controller_options: Any
    pilot_url: str | None = None
    record_dir: Path = Path(".")
    sim_first: bool = False
    pin_cpu: bool = False
    transport: str = "mavlink-lockstep"

    @property
    def sim_record(self) -> Path:
        """The simulator's record file."""
        return self.record_dir / ".sim-record.npz"

    @property
    def controller_record(self) -> Path:
        """The autopilot's record file."""
        return self.record_dir / ".controller-record.npz"


def _sim_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.sim_process import serve_sim

    child_logging(level)
    install_stop_handlers()
    report = profiled("sim", serve_sim, plan.scenario, plan.sim_options, str(plan.sim_record))
    sys.exit(1 if report.error else 0)


def _controller_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.autopilot_process import serve_controller

    child_logging(level)
    install_stop_handlers()
    profiled("controller", serve_controller, plan.scenario, plan.controller_options, str(plan.controller_record))


def _pilot_entry(plan: FlightPlan, level: int) -> None:
    from sitl_bridge.transport.pilot import serve_pilot

    child_logging(level)
    install_stop_handlers()
    serve_pilot(plan.scenario, plan.pilot_url)


def fly(plan: FlightPlan) -> RunResult | None:
    """Start the plan's processes, wait for the simulator to end, stop the rest, merge.

    SIGINT and SIGTERM of this process stop every child cleanly; the result is still merged
    from what was flown. Returns None when the simulator left no record.
    """
    for f in (plan.sim_record, plan.controller_record):
        f.unlink(missing_ok=True)
    level = logging.getLogger().getEffectiveLevel()
    old_handlers = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    StopFlag.requested = False
    install_stop_handlers()
    processes: list[mp.process.BaseProcess] = []
    sim_process = None
    saved_affinity = pin_to_one_cpu() if plan.pin_cpu else None
    try:
        if plan.sim_first:
            sim_process = spawn(_sim_entry, (plan, level))
            processes.append(sim_process)
        controller_process = spawn(_controller_entry, (plan, level))
        processes.append(controller_process)
        if plan.pilot_url:
            processes.append(spawn(_pilot_entry, (plan, level)))
        if sim_process is None:
            sim_process = spawn(_sim_entry, (plan, level))
            processes.append(sim_process)
        if saved_affinity is not None:  # the children have inherited the pinning
            os.sched_setaffinity(0, saved_affinity)
            saved_affinity = None
        while sim_process.is_alive() and not StopFlag.requested:
            sim_process.join(0.1)
        if StopFlag.requested:
            log.info("interrupted, shutting down")
            for p in processes:
                if p.is_alive():
                    os.kill(p.pid, signal.SIGTERM)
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
    if not plan.sim_record.exists():
        code = sim_process.exitcode if sim_process is not None else None
        log.error("the simulator left no record (exit code %s)", code)
        return None
    return merge_flight(plan.scenario, plan.sim_record, plan.controller_record, plan.transport)


def merge_flight(scenario: Scenario, sim_record: Path, controller_record: Path, transport: str) -> RunResult:
    """Join the simulator's and the autopilot's records step by step into a RunResult."""
    sim_rows, sim_doc = load_record(sim_record)
    sim_report = SimReport.from_dict(sim_doc)
    control_rows = None
    controller_report = ControllerReport()
    if controller_record.exists():
        control_rows, ctrl_doc = load_record(controller_record)
        controller_report = ControllerReport.from_dict(ctrl_doc)
    rows, missing = merge_records(sim_rows, control_rows, scenario.sim.control_dt_s)
    ctrl_summary = controller_report.to_dict()
    ctrl_summary.pop("statustexts")
    extra = {
        "lockstep": {
            "resends": sim_report.resends,
            "stale_answers": sim_report.stale_answers,
            "late_answers": sim_report.late_answers,
            "realtime_factor": sim_report.realtime_factor,
        },
        "sim_link": sim_report.to_dict()["link"],
        "controller_report": ctrl_summary,
        "missing_controller_rows": missing,
    }
    return result_from_trace(
        scenario,
        controller_report.controller or scenario.controller.name,
        columns(rows),
        sim_report.wall_s,
        sim_report.reason,
        transport,
        extra,
        sim_report.diverged,
    )
