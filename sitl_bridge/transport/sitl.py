"""The two ways to fly a scenario over MAVLink: :func:`run_lockstep` and :func:`up`.

Both build a :class:`~sitl_bridge.transport.launch.FlightPlan` and hand it to
:func:`~sitl_bridge.transport.launch.fly`, which spawns, watches and stops the processes.

* :func:`run_lockstep` (``run --transport mavlink``): simulator and autopilot on a free
  port, the autopilot flying the scenario's own command profile, as fast as lockstep goes;
  the result equals the in-process run's.
* :func:`up` (``sitl-bridge up``): simulator, autopilot and (optionally) the pilot; the
  autopilot takes its setpoints from ground stations; ``flight.tlog`` and the run's files are
  written to the output folder. Without the pilot and without a duration it flies until
  stopped (Ctrl-C, SIGTERM), as PX4 and ArduPilot SITL do: past the scenario's end its last
  setpoint holds and its disturbances are over, and the processes keep no rows in memory (they stream them to disk,
  and ``trace.csv`` grows as the flight goes).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
from pathlib import Path

from sitl_bridge.builders import with_duration
from sitl_bridge.config import Scenario
from sitl_bridge.output import LiveTrace, PlotLines, TraceCsvWriter, write_run
from sitl_bridge.results import RunResult
from sitl_bridge.row_files import count_rows
from sitl_bridge.transport.addresses import free_udp_port, parse_url
from sitl_bridge.transport.autopilot import IN_AIR_ALT_M
from sitl_bridge.transport.autopilot_process import DEFAULT_GCS, ControllerOptions
from sitl_bridge.transport.launch import MAX_RESTARTS, FlightPlan, fly, fly_processes, summarize_flight
from sitl_bridge.transport.signing import SigningKey
from sitl_bridge.transport.sim_process import DEFAULT_SIM_LISTEN, SimOptions

log = logging.getLogger(__name__)


def run_lockstep(
    scenario: Scenario,
    controller_name: str | None = None,
    policy: str | None = None,
    out_dir: str | os.PathLike[str] | None = None,
    *,
    sim_options: SimOptions | None = None,
    tx_loss: float = 0.0,
    sim_first: bool = False,
    gcs_urls: tuple[str, ...] = (),
    pin_cpu: bool = True,
    faults: tuple | None = None,
    signing_key: SigningKey | None = None,
    sim_port: int | None = None,
    authenticate: bool = True,
) -> RunResult:
    """Fly ``scenario`` through a simulator process and an autopilot process in lockstep over UDP.

    Parameters
    ----------
    scenario : Scenario
    controller_name, policy : str, optional
        As for the in-process run (:func:`sitl_bridge.builders.resolve_controller`).
    out_dir : path, optional
        Where ``flight.tlog`` goes when ``gcs_urls`` are given (the caller writes the
        summary/trace/plot with ``output.write_run``).
    sim_options : SimOptions, optional
        Default: lockstep as fast as possible on a free port.
    tx_loss : float
        Injected loss of every outgoing datagram on both sides (tests).
    sim_first : bool
        Start the simulator before the autopilot (start-up order test).
    gcs_urls : tuple of str
        Ground-station links of the autopilot (none by default).
    pin_cpu : bool
        Run both processes on one CPU (measured here 5.4x real time pinned against 3.3x
        unpinned on paper-step).
    faults : tuple, optional
        ``(up, down)`` :class:`~sitl_bridge.transport.faults.FaultSpec` (or ``(up, down, seed)``):
        the simulator link goes through a lossy proxy process.
    signing_key : SigningKey, optional
        Sign the ground-station links.
    sim_port : int, optional
        The simulator's UDP port (default: a free one).
    authenticate : bool
        Sign the simulator link with a secret made for the flight (the default); False
        only to measure its cost (:class:`~sitl_bridge.transport.launch.FlightPlan`).

    Returns
    -------
    RunResult
        ``transport = "mavlink-lockstep"``; ``extra["lockstep"]`` has resends and the
        achieved real-time factor.

    Raises
    ------
    RuntimeError
        The simulator process failed before it wrote its record.
    """
    port = sim_port or free_udp_port()
    sim_opts = dataclasses.replace(sim_options or SimOptions(), url=f"udpin:127.0.0.1:{port}",
                                   tx_loss=tx_loss or (sim_options.tx_loss if sim_options else 0.0))  # fmt: skip
    tlog = str(Path(out_dir) / "flight.tlog") if (out_dir is not None and gcs_urls) else None
    proxy = None
    ctrl_port = port
    if faults is not None:
        ctrl_port = free_udp_port()
        proxy = (ctrl_port, port, faults[0], faults[1], faults[2] if len(faults) > 2 else 0)
    ctrl_opts = ControllerOptions(
        signing_key=signing_key,
        sim_url=f"udpout:127.0.0.1:{ctrl_port}",
        gcs_urls=tuple(gcs_urls),
        setpoints="scenario",
        controller_name=controller_name,
        policy=policy,
        tlog_path=tlog,
        exit_with_sim=True,
        tx_loss=tx_loss,
    )
    with tempfile.TemporaryDirectory(prefix="sitl-lockstep-") as tmp:
        plan = FlightPlan(with_duration(scenario, sim_opts.duration_s), sim_opts, ctrl_opts, record_dir=Path(tmp),
                          sim_first=sim_first or proxy is not None, pin_cpu=pin_cpu, transport="mavlink-lockstep",
                          proxy=proxy, authenticate=authenticate)  # fmt: skip
        result = fly(plan)
    if result is None:
        raise RuntimeError("simulator process failed; see its log above")
    log.info(
        "lockstep run: %d steps, %s resends, real-time factor %.1f",
        result.steps,
        result.extra["lockstep"]["resends"],
        result.realtime_factor,
    )
    return result


def up(
    scenario: Scenario,
    out_dir: Path,
    gcs_url: str = DEFAULT_GCS,
    realtime: bool = False,
    speed: float = 1.0,
    pilot: bool = True,
    sim_url: str = DEFAULT_SIM_LISTEN,
    controller_name: str | None = None,
    policy: str | None = None,
    duration_s: float | None = None,
    lockstep: bool = True,
    write_files: bool = True,
    signing_key: SigningKey | None = None,
    allow_remote: bool = False,
    unbounded: bool | None = None,
    params: tuple[tuple[str, float], ...] = (),
    trace_every: int = 1,
    sysid: int = 1,
    keep_trace: bool = False,
) -> RunResult | None:
    """Start simulator, autopilot and (optionally) the pilot as separate processes; fly; write files.

    Ends after the scenario duration (or ``duration_s``); without the pilot and without
    ``duration_s`` (``unbounded`` None) it flies until stopped. Ctrl-C or SIGTERM stop every
    process cleanly and the run's files (``flight.tlog``, ``summary.json``, ``trace.csv``,
    ``response.png``) are still written from what was flown; ``trace.csv`` and
    ``flight.tlog`` also grow as the flight goes (flushed every 0.25 s), so a ``kill -9``
    leaves them readable. A dead autopilot is restarted (the simulator waits for it in
    lockstep); a dead simulator ends the flight with what it recorded. ``trace_every``:
    ``trace.csv`` holds every ``trace_every``-th control step (the summary uses them all).
    Without the pilot the summary has no reward (no scenario command was flown). ``sysid`` is the
    autopilot's MAVLink system id (``--instance``, ``SYSID_THISMAV``). The summary is computed from
    the processes' row files a chunk at a time (memory independent of the flight's length):
    the result's ``trace`` is empty unless ``keep_trace`` (then the whole merged trace).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if unbounded is None:
        unbounded = duration_s is None and not pilot
    scheme, host, port = parse_url(sim_url.replace("udpout:", "udpin:"))
    sim_url = f"udpin:{host}:{port}"
    gcs_urls = [gcs_url] if gcs_url else []
    pilot_url = None
    if pilot:
        pilot_port = free_udp_port()
        gcs_urls.append(f"udpin:127.0.0.1:{pilot_port}")
        pilot_url = f"udpout:127.0.0.1:{pilot_port}"
    sim_opts = SimOptions(url=sim_url, lockstep=lockstep, realtime=realtime or speed != 1.0, speed=speed,
                          duration_s=duration_s, startup_timeout_s=60.0, stall_limit_s=float("inf"),
                          unbounded=unbounded, allow_remote=allow_remote)  # fmt: skip
    ctrl_opts = ControllerOptions(
        sim_url=f"udpout:{host}:{port}",
        gcs_urls=tuple(gcs_urls),
        setpoints="gcs",
        controller_name=controller_name,
        policy=policy,
        tlog_path=str(out_dir / "flight.tlog"),
        tlog_append=True,  # a restarted autopilot continues the log (the old one is removed below)
        exit_with_sim=False,
        wait_for_gcs=pilot,
        signing_key=signing_key,
        allow_remote=allow_remote,
        params=tuple(params),
        sysid=sysid,
        armed=scenario.sim.initial_altitude_m > IN_AIR_ALT_M,  # a flight that starts on the ground starts disarmed
    )
    plan = FlightPlan(with_duration(scenario, duration_s), sim_opts, ctrl_opts, pilot_url=pilot_url, record_dir=out_dir,
                      transport="mavlink-up", spill=True, restart_controller=True)  # fmt: skip
    log.info("up: sim on %s, autopilot -> GCS %s%s%s; output %s", sim_url, gcs_url or "(none)", " + pilot" if pilot else "",
             ", signed" if signing_key is not None else "", out_dir)  # fmt: skip
    if unbounded:
        log.info("up: flying until stopped (Ctrl-C or SIGTERM); past the scenario's end its last setpoint holds and "
                 "its disturbances are over")  # fmt: skip
    (out_dir / "flight.tlog").unlink(missing_ok=True)
    for f in plan.record_files():  # what a killed earlier flight into this folder left
        f.unlink(missing_ok=True)
    live = None
    if write_files:
        ctrl_files = [plan.controller_rows(i) for i in range(MAX_RESTARTS + 1)]
        live = LiveTrace(out_dir / "trace.csv", plan.sim_rows, lambda: ctrl_files, plan.scenario.sim.control_dt_s,
                         every=trace_every)  # fmt: skip
    try:
        flown = fly_processes(plan, on_tick=live.update if live is not None else None)
    finally:
        if live is not None:
            live.close()
    result = None
    trace_csv = None
    if flown is not None:
        # The summary, the plot's lines and (when the live writer stopped short, e.g. on a
        # full disk) trace.csv again, from the row files a chunk at a time: an hour's flight
        # is summarised in the memory of a minute's.
        consumers: list = []
        n_rows = count_rows(plan.sim_rows)
        if write_files:
            consumers.append(PlotLines(n_rows, plan.scenario.commanded_axes))
            if live.steps_done != n_rows:  # trace.csv is complete when the live writer saw every step
                trace_csv = TraceCsvWriter(out_dir / "trace.csv", trace_every)
                consumers.append(trace_csv.add)
        result = summarize_flight(plan, *flown, consumers=tuple(consumers), keep_trace=keep_trace)
        if write_files:
            result.plot_lines = consumers[0]
    if result is not None and not pilot:
        result.extra["setpoints"] = "gcs"
    # the row files are summarised now: removed first, so that on a full disk their space
    # goes to summary.json (the live trace.csv stays if the new one could not be written)
    for f in plan.record_files():
        f.unlink(missing_ok=True)
    if result is not None and write_files:
        write_run(result, out_dir, trace=False, every=trace_every)
        if trace_csv is not None:
            trace_csv.close()  # raises the write error (after the other files are written)
    return result
