"""The evaluation suites: the controller matrix of Tables 2-4, the adrc-best search, results.json.

The matrix (Section 4): ``mpc-b12`` .. ``mpc-b15`` (MPC on y'' = b u), ``adrc-b12`` ..
``adrc-b15`` (fixed ADRC, w_c = 22.2 rad/s), ``adrc-best`` (see :mod:`.search`) and
``ddpg-adrc`` (the policy), on ``paper-step`` (4.1, Table 2), ``paper-gust`` (4.2, Table 3)
and ``paper-sweep`` (4.3, Table 4). Every flight is a :class:`~.flight.FlightTask` given to
an executor; results are keyed by task, so the numbers are the same for any number of jobs.

:data:`SUITES` holds ``paper`` (the full runs), ``quick`` (2.5 s runs, a 2 x 2 search
grid: a smoke test of the whole pipeline in seconds) and ``realistic`` (issue 18: the same
matrix on the shipped realistic scenarios, ``realistic-step``, ``realistic-gust`` and
``slow-rotors``, plus the realistic best constant ``adrc-rbest``, the ``[adrc_rbest]`` of
``scenarios/campaigns/realistic.toml``, and PID; :func:`suite_spec` reads the constant).
Every flight's oscillation verdict and RMS du/dt go into results.json and the report beside
the tracking figures: in the realistic world tracking alone hides a chattering controller.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from sitl_bridge.builders import with_duration
from sitl_bridge.config import Scenario, load_scenario
from sitl_bridge.core.controller import PAPER_WC_RAD_S
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.controllers import BEST_KEY, RBEST_KEY, ControllerChoice, adrc_key, parse_controller
from sitl_bridge.evaluation.executors import LocalExecutor, RayExecutor, run_all
from sitl_bridge.evaluation.flight import METRICS, FlightOutcome, FlightTask, fly
from sitl_bridge.evaluation.paper import PAPER_TABLES
from sitl_bridge.evaluation.search import GridSpec, best_point, score
from sitl_bridge.fileio import write_text
from sitl_bridge.output import json_safe
from sitl_bridge.policy import load_policy
from sitl_bridge.twin import airframe_text, apply_twin, load_twin

log = logging.getLogger(__name__)

PAPER_SCENARIOS = ("paper-step", "paper-gust", "paper-sweep")
#: The realistic suite's scenarios: realistic vehicles, and the paper's with slow rotors.
REALISTIC_SCENARIOS = ("realistic-step", "realistic-gust", "slow-rotors")
#: Where the realistic best constant (``adrc-rbest``) is defined, relative to ``scenarios/``.
REALISTIC_CAMPAIGN = "campaigns/realistic.toml"
REFERENCE_KEY = "adrc-b12"
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class SuiteSpec:
    """What a suite flies.

    Attributes
    ----------
    name : str
    scenarios : tuple of str
        Scenario names or files.
    mpc_b, adrc_b : tuple of float
        b of the MPC and fixed-ADRC columns, (rad/s^2)/N.
    adrc_wc_rad_s : float
        w_c of the fixed ADRC columns, rad/s.
    grid_b, grid_wc : int
        Coarse search grid size (see :class:`~.search.GridSpec`).
    refine : bool
        Refine the search around the best coarse point.
    duration_s : float or None
        Override every scenario's duration, s (None: the scenarios' own).
    twin : str or None
        A twin file (``identify``'s NAME.twin.json): every scenario flies that vehicle
        (:mod:`sitl_bridge.twin`); None: the scenarios' own airframe.
    rbest : (float, float) or None
        (b, w_c rad/s) of an ``adrc-rbest`` column (the realistic best constant); None: none.
    pid : bool
        Add a PID column.
    """

    name: str
    scenarios: tuple[str, ...] = PAPER_SCENARIOS
    mpc_b: tuple[float, ...] = (12.0, 13.0, 14.0, 15.0)
    adrc_b: tuple[float, ...] = (12.0, 13.0, 14.0, 15.0)
    adrc_wc_rad_s: float = PAPER_WC_RAD_S
    grid_b: int = 5
    grid_wc: int = 6
    refine: bool = True
    duration_s: float | None = None
    twin: str | None = None
    rbest: tuple[float, float] | None = None
    pid: bool = False

    def matrix(self) -> tuple[ControllerChoice, ...]:
        """The fixed columns (MPC, fixed ADRC, [adrc-rbest, PID,] DDPG-ADRC); adrc-best comes from the search."""
        keys = [f"mpc-b{b:g}" for b in self.mpc_b] + [adrc_key(b, self.adrc_wc_rad_s) for b in self.adrc_b]
        if self.rbest is not None:
            keys.append(RBEST_KEY)
        if self.pid:
            keys.append("pid")
        return tuple(parse_controller(k, rbest=self.rbest) for k in keys) + (parse_controller("ddpg-adrc"),)


#: The suites that need no file: paper and quick. :func:`suite_spec` gives every suite.
SUITES = {
    "paper": SuiteSpec("paper"),
    "quick": SuiteSpec("quick", grid_b=2, grid_wc=2, refine=False, duration_s=2.5),
}
#: Every suite name ``evaluate --suite`` takes.
SUITE_NAMES = (*SUITES, "realistic")


def suite_spec(name: str) -> SuiteSpec:
    """The suite ``name`` (:data:`SUITE_NAMES`); the realistic one reads its best constant from
    :data:`REALISTIC_CAMPAIGN` (UsageError for an unknown name; CampaignError, a UsageError, for
    a bad file)."""
    if name == "realistic":
        from sitl_bridge.evaluation.campaign import load_campaign
        from sitl_bridge.paths import scenarios_dir

        rbest = load_campaign(scenarios_dir() / REALISTIC_CAMPAIGN).rbest
        return SuiteSpec("realistic", scenarios=REALISTIC_SCENARIOS, pid=True, rbest=rbest)
    if name not in SUITES:
        raise UsageError(f"unknown suite {name!r} (use {', '.join(SUITE_NAMES)})")
    return SUITES[name]


@dataclass
class SuiteResult:
    """Everything a suite produced.

    Attributes
    ----------
    spec : SuiteSpec
    scenarios : tuple of str
        Scenario names, in order.
    controllers : tuple of str
        Controller keys, in table order.
    outcomes : dict
        ``{scenario: {key: FlightOutcome}}`` (adrc-best's is its grid point's flight).
    best : dict
        ``b``, ``wc_rad_s``, ``score``, ``ratio_to_reference``, ``tuned_on``, ``grid``.
    search : list of dict
        Every grid point: ``b``, ``wc_rad_s``, ``score``, ``stage``.
    policy : str
        The policy folder of ddpg-adrc.
    mpc : dict
        The MPC settings used (horizon, weights), from the scenarios' [controller].
    """

    spec: SuiteSpec
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...]
    outcomes: dict
    best: dict
    search: list
    policy: str
    mpc: dict = field(default_factory=dict)
    airframe: dict = field(default_factory=dict)

    def results_json(self) -> dict:
        """The results.json document (paper convention under ``scenarios``, SI under ``si``)."""
        doc: dict = {
            "suite": self.spec.name,
            "convention": "paper: sums over 1 kHz samples of the pitch error in rad (no dt); reward eqs. 9-11",
            "scenarios": {},
            "si": {},
            "si_units": {"itae": "rad s^2", "itse": "rad^2 s^2", "iae": "rad s"},
            "runs": {},
            "adrc_best": self.best,
            "search": self.search,
            "controllers": {},
            "policy": self.policy,
            "mpc": self.mpc,
            "airframe": self.airframe,
            "paper": {s: PAPER_TABLES[s] for s in self.scenarios if s in PAPER_TABLES},
            "effort": {},
            "oscillation": {},
        }
        for s in self.scenarios:
            doc["scenarios"][s] = {k: self.outcomes[s][k].figures() for k in self.controllers}
            doc["si"][s] = {k: dict(self.outcomes[s][k].si) for k in self.controllers}
            oc = self.outcomes[s]
            doc["runs"][s] = {k: {"steps": oc[k].steps, "reason": oc[k].reason} for k in self.controllers}
            doc["effort"][s] = {k: dict(oc[k].effort) for k in self.controllers}
            doc["oscillation"][s] = {k: dict(oc[k].oscillation) for k in self.controllers}
        for k in self.controllers:
            c = parse_controller(k, (self.best["b"], self.best["wc_rad_s"]), self.spec.rbest)
            doc["controllers"][k] = {"name": c.name, "b": c.b, "wc_rad_s": c.wc_rad_s}
        return doc


def _load(spec: SuiteSpec) -> list[Scenario]:
    twin = load_twin(spec.twin) if spec.twin else None
    out = []
    for name in spec.scenarios:
        sc = with_duration(load_scenario(name), spec.duration_s)
        out.append(sc if twin is None else apply_twin(sc, twin))
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise UsageError(f"--scenarios: scenario names must differ, got {', '.join(names)}")
    return out


def _cost(task: FlightTask) -> float:
    """Rough relative cost, to start the slow flights (MPC) first."""
    return task.scenario.duration_s * (6.0 if task.scenario.controller.name == "mpc" else 1.0)


def run_suite(
    spec: SuiteSpec,
    executor: LocalExecutor | RayExecutor | None = None,
    policy: str | None = None,
    progress: Progress | None = None,
) -> SuiteResult:
    """Fly the suite and run the adrc-best search.

    Parameters
    ----------
    spec : SuiteSpec
    executor : executor, optional
        Default: this process.
    policy : str, optional
        Policy folder or name for ddpg-adrc (default the shipped one); its actor's action
        bounds are the search bounds.
    progress : callable(done, total), optional

    Raises
    ------
    PolicyError, ScenarioError
        Missing policy, bad scenario.
    """
    executor = executor or LocalExecutor(1)
    scenarios = _load(spec)
    pdir, actor, _ = load_policy(policy)
    grid = GridSpec(
        b_bounds=(float(actor.action_low[0]), float(actor.action_high[0])),
        wc_bounds_rad_s=(float(actor.action_low[1]), float(actor.action_high[1])),
        n_b=spec.grid_b,
        n_wc=spec.grid_wc,
        refine=spec.refine,
    )
    matrix = spec.matrix()
    coarse = grid.coarse()
    n_fine = 8 * len(scenarios) if spec.refine else 0
    total = len(matrix) * len(scenarios) + len(coarse) * len(scenarios) + n_fine
    done = [0]

    def tick(_i: int, _r: FlightOutcome) -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    def point_tasks(points: list[tuple[float, float]], stage: str) -> list[FlightTask]:
        tasks = []
        for b, w in points:
            c = ControllerChoice(f"grid-b{b:g}-wc{w:g}", "adrc", b, w)
            tasks += [FlightTask(f"{stage}:{c.key}:{sc.name}", c.key, c.apply(sc), policy) for sc in scenarios]
        return tasks

    tasks = [FlightTask(f"matrix:{c.key}:{sc.name}", c.key, c.apply(sc), str(pdir), True) for c in matrix for sc in scenarios]
    tasks += point_tasks(coarse, "coarse")
    order = sorted(range(len(tasks)), key=lambda i: -_cost(tasks[i]))  # stable: ties keep task order
    ordered = [tasks[i] for i in order]
    results = run_all(executor, fly, ordered, tick)
    by_id = {t.task_id: r for t, r in zip(ordered, results)}

    grid_out: dict[tuple[float, float], list[FlightOutcome]] = {}
    stage_of: dict[tuple[float, float], str] = {}
    for b, w in coarse:
        key = f"grid-b{b:g}-wc{w:g}"
        grid_out[(b, w)] = [by_id[f"coarse:{key}:{sc.name}"] for sc in scenarios]
        stage_of[(b, w)] = "coarse"
    scores = {p: score(v) for p, v in grid_out.items()}
    centre = best_point(scores)
    fine = [p for p in grid.fine(centre) if p not in grid_out]
    if spec.refine:
        # the total stays what the bar showed from the start: the refinement points that fall
        # outside the bounds or on the coarse grid count as done now (at most 8 per scenario)
        done[0] += n_fine - len(fine) * len(scenarios)
        if progress is not None:
            progress(done[0], total)
        ftasks = point_tasks(fine, "fine")
        fres = run_all(executor, fly, ftasks, tick)
        fby = {t.task_id: r for t, r in zip(ftasks, fres)}
        for b, w in fine:
            key = f"grid-b{b:g}-wc{w:g}"
            grid_out[(b, w)] = [fby[f"fine:{key}:{sc.name}"] for sc in scenarios]
            stage_of[(b, w)] = "fine"
            scores[(b, w)] = score(grid_out[(b, w)])
    bb, bw = best_point(scores)

    outcomes: dict[str, dict[str, FlightOutcome]] = {sc.name: {} for sc in scenarios}
    for c in matrix:
        for sc in scenarios:
            outcomes[sc.name][c.key] = by_id[f"matrix:{c.key}:{sc.name}"]
    for sc, o in zip(scenarios, grid_out[(bb, bw)]):
        outcomes[sc.name][BEST_KEY] = dataclasses.replace(o, key=BEST_KEY, task_id=f"best:{sc.name}")
    keys = [c.key for c in matrix]
    keys.insert(len(keys) - 1, BEST_KEY)  # before ddpg-adrc
    ref = score([outcomes[sc.name][REFERENCE_KEY] for sc in scenarios]) if REFERENCE_KEY in keys else math.nan
    s_best = scores[(bb, bw)]
    best = {
        "b": bb,
        "wc_rad_s": bw,
        "score": s_best,
        "reference": REFERENCE_KEY,
        "ratio_to_reference": math.exp(s_best - ref) if math.isfinite(s_best) and math.isfinite(ref) else None,
        "tuned_on": [sc.name for sc in scenarios],
        "method": "grid" + (" + 3x3 refinement" if spec.refine else ""),
        "objective": "mean over scenarios and ITAE/ITSE/IAE (paper convention) of log(metric); diverged = inf",
        "grid": {
            "b_bounds": list(grid.b_bounds),
            "wc_bounds_rad_s": list(grid.wc_bounds_rad_s),
            "n_b": grid.n_b,
            "n_wc": grid.n_wc,
            "refined_around": list(centre) if spec.refine else None,
            "points": len(scores),
        },
    }
    search = [
        {"b": p[0], "wc_rad_s": p[1], "score": (scores[p] if math.isfinite(scores[p]) else None), "stage": stage_of[p]}
        for p in sorted(scores)
    ]
    c0 = scenarios[0].controller
    mpc = {"horizon": c0.mpc_horizon, "pred_dt_s": c0.mpc_pred_dt_s, "q_angle": c0.mpc_q_angle,
           "q_rate": c0.mpc_q_rate, "r": c0.mpc_r, "td": c0.mpc_td}  # fmt: skip
    log.info("adrc-best: b = %g, w_c = %g rad/s (score %.4f)", bb, bw, s_best)
    airframe = {sc.name: airframe_text(sc) for sc in scenarios}
    return SuiteResult(spec, tuple(sc.name for sc in scenarios), tuple(keys), outcomes, best, search, str(pdir), mpc,
                       airframe)  # fmt: skip


def write_results(result: SuiteResult, out_dir: Path) -> Path:
    """Write ``results.json`` (non-finite numbers as null) and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    p = out_dir / "results.json"
    write_text(p, json.dumps(json_safe(result.results_json()), indent=2) + "\n")
    return p


__all__ = [
    "METRICS",
    "PAPER_SCENARIOS",
    "REALISTIC_CAMPAIGN",
    "REALISTIC_SCENARIOS",
    "SUITES",
    "SUITE_NAMES",
    "SuiteResult",
    "SuiteSpec",
    "run_suite",
    "suite_spec",
    "write_results",
]
