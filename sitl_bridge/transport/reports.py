"""Typed reports the SITL processes hand back: what each side counted during a flight.

A report crosses a process boundary as JSON inside the process's record file
(:meth:`sitl_bridge.results.Recorder.save`); :meth:`from_dict` reads it back into the same
dataclass, so the parent reads attributes, not string keys. Unknown keys are an error.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from sitl_bridge.transport.link import LinkStats


def _from_dict(cls: type, data: dict[str, Any]) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = set(data) - known
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
    return cls(**data)


@dataclass
class SimReport:
    """What the simulator process counted.

    Attributes
    ----------
    steps : int
        Control steps flown.
    reason : str
        Why the run ended early ('' if it flew its duration).
    error : str
        A failure (no autopilot, a lockstep stall), '' if none.
    diverged : bool
        The run failed: attitude limit, non-finite state, or a stall.
    resends, stale_answers, late_answers : int
        State re-sent after a timeout; answers for another step; steps whose answer came too
        late in real time (the last command was held).
    wall_s, sim_s : float
        Wall and simulated time of the flight, s.
    link : LinkStats
        Counters of the simulator link.
    controller_losses : int
        Times the autopilot went silent for the controller timeout.
    paused_s : float
        Lockstep: wall time paused waiting for a lost autopilot, s.
    failsafe_steps : int
        Real time without lockstep: control steps flown by the failsafe.
    detection_latency_s : float
        Real time without lockstep: simulation time from the last answer to the failsafe, s.
    """

    steps: int = 0
    reason: str = ""
    error: str = ""
    diverged: bool = False
    resends: int = 0
    stale_answers: int = 0
    late_answers: int = 0
    wall_s: float = 0.0
    sim_s: float = 0.0
    link: LinkStats = field(default_factory=LinkStats)
    controller_losses: int = 0
    paused_s: float = 0.0
    failsafe_steps: int = 0
    detection_latency_s: float = 0.0

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second of the flight."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (``link`` as a dict)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimReport:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        data["link"] = LinkStats(**data.get("link", {}))
        return _from_dict(cls, data)


@dataclass
class ControllerReport:
    """What the autopilot process counted.

    Attributes
    ----------
    controller : str
        Controller name (``adrc``, ``pid``, ``ddpg-adrc``...).
    answers : int
        Control steps computed and answered.
    duplicates : int
        States received again (a re-send) and answered from the cache.
    restarts : int
        Times the simulation time went back (a new simulator run).
    invalid_states : int
        Unusable states dropped.
    failsafes, setpoints_received, setpoints_rejected : int
        Setpoint-loss failsafes; SET_ATTITUDE_TARGET accepted and rejected.
    stale_states : int
        States older than the last one (late datagrams of a lossy link), dropped.
    sim_losses : int
        Times the simulator's states stopped for the telemetry timeout.
    commands_rejected, params_rejected, handler_errors : int
        COMMAND_LONG/COMMAND_INT with unusable parameters (denied); PARAM_SETs refused (wrong
        type, non-finite, out of range, unknown); messages whose handling failed.
    gcs_dropped : int
        Everything received from ground stations and thrown away (SYS_STATUS errors_comm).
    sim_link : LinkStats
    gcs_links : list of LinkStats
    statustexts : list of str
        The last STATUSTEXTs sent.
    """

    controller: str = ""
    answers: int = 0
    duplicates: int = 0
    restarts: int = 0
    invalid_states: int = 0
    failsafes: int = 0
    setpoints_received: int = 0
    setpoints_rejected: int = 0
    stale_states: int = 0
    sim_losses: int = 0
    commands_rejected: int = 0
    params_rejected: int = 0
    handler_errors: int = 0
    gcs_dropped: int = 0
    sim_link: LinkStats = field(default_factory=LinkStats)
    gcs_links: list[LinkStats] = field(default_factory=list)
    statustexts: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ControllerReport:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        data["sim_link"] = LinkStats(**data.get("sim_link", {}))
        data["gcs_links"] = [LinkStats(**d) for d in data.get("gcs_links", [])]
        return _from_dict(cls, data)
