"""One flight of an evaluation as a picklable task, and its small picklable outcome.

:func:`fly` is what every executor runs (in this process, in a worker process or on a Ray
worker): it builds the controller the scenario's [controller] asks for with
:func:`sitl_bridge.builders.resolve_controller`, flies with
:func:`sitl_bridge.loop.run_inprocess` and keeps only the figures (and, when asked, a few
trace columns for plots). A flight depends on nothing but its task, so its numbers are the
same whichever process flies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sitl_bridge.builders import resolve_controller
from sitl_bridge.config import Scenario
from sitl_bridge.loop import run_inprocess

METRICS = ("itae", "itse", "iae")
#: Trace columns kept for figures (pitch channel: the paper's figures are all pitch).
PLOT_COLUMNS = ("t_s", "pitch_rad", "pitch_cmd_rad", "b_pitch", "wc_pitch", "z3_pitch", "roll_rad", "yaw_rad")


@dataclass(frozen=True)
class FlightTask:
    """A flight to make.

    Attributes
    ----------
    task_id : str
        Unique within a batch; outcomes are keyed by it.
    key : str
        Controller key (see :mod:`.controllers`), copied to the outcome.
    scenario : Scenario
        The scenario with the controller choice already in its [controller].
    policy : str or None
        Policy folder for ``ddpg-adrc`` (None: the scenario's, else the shipped one).
    keep_trace : bool
        Keep :data:`PLOT_COLUMNS` of the trace in the outcome.
    """

    task_id: str
    key: str
    scenario: Scenario
    policy: str | None = None
    keep_trace: bool = False


@dataclass
class FlightOutcome:
    """The figures of one flight.

    Attributes
    ----------
    task_id, key, scenario : str
    paper : dict
        ``itae``, ``itse``, ``iae`` in the paper's convention (sums over 1 kHz samples of
        the error in rad), summed over the commanded axes.
    si : dict
        The same as SI integrals: rad s^2, rad^2 s^2, rad s.
    per_axis : dict
        Paper-convention figures per commanded axis.
    reward : float
        Eqs. 9-11 over the run (-1000 added when it diverged).
    diverged : bool
    reason : str
        Why the run stopped early ("" if it did not).
    steps : int
        Control steps flown.
    wall_s : float
        Wall time of the flight, s (not part of any result: it varies).
    trace : dict or None
        :data:`PLOT_COLUMNS` arrays when the task asked for them.
    effort : dict
        ``du_dt_rms``: RMS of du/dt of roll and pitch together, sqrt(roll^2 + pitch^2), N/s
        (:meth:`~sitl_bridge.results.RunResult.effort`); ``time_at_motor_limit``: fraction of
        steps with a rotor command at a limit.
    oscillation : dict
        ``detected``: a sustained oscillation on any commanded axis
        (:meth:`~sitl_bridge.results.RunResult.oscillation`); ``amplitude_deg`` and
        ``frequency_hz`` of the largest detected one (0 and NaN when none).
    """

    task_id: str
    key: str
    scenario: str
    paper: dict
    si: dict
    per_axis: dict
    reward: float
    diverged: bool
    reason: str
    steps: int
    wall_s: float
    trace: dict | None = field(default=None, repr=False)
    effort: dict = field(default_factory=dict)
    oscillation: dict = field(default_factory=dict)

    def figures(self) -> dict:
        """The paper-convention figures of results.json: itae, itse, iae, reward, diverged."""
        return {**self.paper, "reward": self.reward, "diverged": self.diverged}


def fly(task: FlightTask) -> FlightOutcome:
    """Fly one task in this process and reduce it to its outcome."""
    sc = task.scenario
    controller = resolve_controller(sc, sc.controller.name, task.policy)
    res = run_inprocess(sc, controller)
    paper = res.paper_metrics()
    si = res.metrics()
    trace = None
    if task.keep_trace:
        trace = {c: np.asarray(res.trace[c], dtype=np.float64).copy() for c in PLOT_COLUMNS}
    return FlightOutcome(
        task_id=task.task_id,
        key=task.key,
        scenario=sc.name,
        paper={m: float(sum(getattr(v, m) for v in paper.values())) for m in METRICS},
        si={m: float(sum(getattr(v, m) for v in si.values())) for m in METRICS},
        per_axis={ax: v.as_dict() for ax, v in paper.items()},
        reward=float(res.reward()),
        diverged=bool(res.diverged),
        reason=res.reason,
        steps=int(len(res.trace["t_s"])),
        wall_s=float(res.wall_time_s),
        trace=trace,
        effort=_effort(res),
        oscillation=_oscillation(res),
    )


def _effort(res) -> dict:
    e = res.effort()
    rate = e["du_dt_rms"]
    return {"du_dt_rms": math.hypot(rate["roll"], rate["pitch"]), "time_at_motor_limit": e["time_at_motor_limit"]}


def _oscillation(res) -> dict:
    hits = [o for o in res.oscillation().values() if o["detected"]]
    if not hits:
        return {"detected": False, "amplitude_deg": 0.0, "frequency_hz": math.nan}
    top = max(hits, key=lambda o: o["amplitude_deg"])
    return {"detected": True, "amplitude_deg": top["amplitude_deg"], "frequency_hz": top["frequency_hz"]}
