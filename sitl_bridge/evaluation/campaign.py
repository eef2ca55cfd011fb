"""Monte Carlo campaigns: a TOML file of seeded distributions -> one scenario per run.

A campaign file gives the number of runs, a seed, the base scenario (its [sim] and
[controller] tables are kept; payload, disturbances, wind and commands are drawn), the
controllers to compare (keys of :mod:`.controllers`), the reference of the paired
differences, and distributions::

    name = "robustness"
    runs = 200
    seed = 1
    base = "paper-step"
    duration_s = 4.0
    controllers = ["ddpg-adrc", "adrc-b12", "adrc-best", "mpc-b12", "pid"]
    reference = "adrc-b12"
    [adrc_best]            # gains of "adrc-best" (from `sitl-bridge evaluate`)
    b = 15.0
    wc = 45.0
    [payload]              # k_m, k_J, CG offset (each component, m, FRD)
    mass_scale = { uniform = [0.7, 1.6] }
    inertia_scale = { uniform = [0.7, 1.6] }
    cg_offset_m = { uniform = [-0.01, 0.01] }
    [gust]                 # one body-torque window per run (N m, s)
    torque_nm = { uniform = [0.0, 0.75] }
    sign = { choice = [-1.0, 1.0] }
    axis = { choice = ["roll", "pitch", "yaw"] }
    shape = { choice = ["step", "one-minus-cosine"] }
    start_s = { uniform = [0.5, 2.5] }
    length_s = { uniform = [0.2, 1.0] }
    [wind]
    speed_m_s = { uniform = [0.0, 8.0] }
    from_deg = { uniform = [0.0, 360.0] }
    turbulence = { choice = ["none", "light", "moderate"] }
    [command]              # one axis gets a profile; the other two hold 0 deg
    axis = { choice = ["roll", "pitch"] }
    kind = { choice = ["steps", "sweep"], weights = [0.7, 0.3] }
    step_deg = { uniform = [-15.0, 15.0] }
    second_step_deg = { uniform = [-15.0, 15.0] }
    second_step_s = { uniform = [1.0, 3.0] }
    sweep_amplitude_deg = { uniform = [5.0, 10.0] }
    sweep_f0_hz = { uniform = [0.05, 0.3] }
    sweep_f1_hz = { uniform = [0.5, 1.5] }

A distribution is a constant (number or string), ``{uniform = [lo, hi]}`` or
``{choice = [...], weights = [...]}``. Every parameter takes exactly one uniform draw (three
for ``cg_offset_m``) from the run's own generator, ``SeedSequence(seed, spawn_key=(run,))``,
in a fixed order, whether it is used or not: run K is the same whatever ``--runs`` and
whatever the other distributions' kinds, and a campaign of N runs is the first N of a
longer one. Angles are in degrees in the file and in runs.csv (the scenario file's units).

Each run is a scenario *document* (the dict a scenario file parses to), validated by
:func:`sitl_bridge.config.scenario_from_dict`; one per controller with that controller's
[controller] table. ``--export-run K`` writes exactly those documents as TOML files, so a
file flown alone builds the very Scenario the campaign flew and gives the same metrics.

Metrics of a run (runs.csv): paper convention (sums over 1 kHz samples, rad) summed over
the three axes (every axis is commanded: the profile on one, a 0 deg hold on the others);
SI integrals likewise; reward eqs. 9-11; ``diverged``.

Resume: finished rows are appended to ``DIR/rows.jsonl`` as they come; a new start with the
same campaign (the file's content apart from ``runs``) skips them. ``DIR/runs.csv`` is
rewritten, sorted by run and controller, after every run of the campaign is done.
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl_bridge.config import ScenarioError, load_scenario, resolve_scenario_path, scenario_from_dict
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.controllers import BEST_KEY, ControllerChoice, parse_controller
from sitl_bridge.evaluation.executors import LocalExecutor, RayExecutor
from sitl_bridge.evaluation.flight import METRICS, FlightOutcome, FlightTask, fly
from sitl_bridge.fileio import FileRefusedError, atomic_writer, read_regular, write_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

log = logging.getLogger(__name__)

AXES = ("roll", "pitch", "yaw")
MAX_RUNS = 100_000
MAX_SPEC_BYTES = 1 << 20
ROWS_FILE = "rows.jsonl"
RUNS_CSV = "runs.csv"
STATE_FILE = "campaign.json"


class CampaignError(UsageError):
    """A campaign file is malformed: one line naming the file and the key (exit 2)."""


# --------------------------------------------------------------------------- distributions
@dataclass(frozen=True)
class Dist:
    """A distribution of one parameter: constant, uniform [lo, hi] or weighted choice.

    Each :meth:`sample` consumes exactly one uniform draw of the generator.
    """

    kind: str
    lo: float = 0.0
    hi: float = 0.0
    options: tuple = ()
    cumulative: tuple[float, ...] = ()
    value: Any = None

    def sample(self, rng: np.random.Generator) -> Any:
        """One value (a float, or an option of a choice)."""
        u = float(rng.random())
        if self.kind == "constant":
            return self.value
        if self.kind == "uniform":
            return self.lo + (self.hi - self.lo) * u
        for opt, c in zip(self.options, self.cumulative):
            if u < c:
                return opt
        return self.options[-1]

    def values(self) -> tuple:
        """Every value a choice or constant can take (empty for uniform)."""
        return self.options if self.kind == "choice" else (() if self.kind == "uniform" else (self.value,))


class _Spec:
    """Typed access to one table of a campaign file (unknown keys refused)."""

    def __init__(self, data: Any, where: str, src: str, known: tuple[str, ...]) -> None:
        self.src, self.where = src, where
        if not isinstance(data, dict):
            raise self.err("", f"expected a table, got {type(data).__name__}")
        unknown = [k for k in data if k not in known]
        if unknown:
            raise self.err(str(unknown[0])[:40], f"unknown key (known: {', '.join(known)})")
        self.data = data

    def err(self, key: str, msg: str) -> CampaignError:
        loc = ".".join(x for x in (self.where, key) if x) or "top level"
        return CampaignError(f"{self.src}: {loc}: {msg}")

    def get(self, key: str, kinds: type | tuple, default: Any = ..., check=None, msg: str = "") -> Any:
        if key not in self.data:
            if default is ...:
                raise self.err(key, "required key is missing")
            return default
        v = self.data[key]
        if kinds is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kinds) or (isinstance(v, bool) and kinds is not bool):
            want = kinds.__name__ if isinstance(kinds, type) else "/".join(k.__name__ for k in kinds)
            raise self.err(key, f"expected {want}, got {type(v).__name__} {v!r:.60}")
        if isinstance(v, float) and not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v!r}")
        if check is not None and not check(v):
            raise self.err(key, f"{msg} (got {v!r:.60})")
        return v

    def dist(self, key: str, default: Any, lo_hi: tuple[float, float] | None = None, options: tuple = ()) -> Dist:
        """A distribution: numeric within ``lo_hi``, or one of ``options`` (strings or numbers)."""
        v = self.data.get(key, default)

        def check_value(x: Any) -> Any:
            if options:
                if x not in options or isinstance(x, bool):
                    raise self.err(key, f"{x!r:.40} is not one of {', '.join(map(str, options))}")
                return x
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                raise self.err(key, f"expected a finite number, got {x!r:.40}")
            x = float(x)
            if lo_hi is not None and not (lo_hi[0] <= x <= lo_hi[1]):
                raise self.err(key, f"{x:g} is outside {lo_hi[0]:g}..{lo_hi[1]:g}")
            return x

        if isinstance(v, dict):
            kinds = [k for k in v if k in ("uniform", "choice")]
            extra = [k for k in v if k not in ("uniform", "choice", "weights")]
            if len(kinds) != 1 or extra or ("weights" in v and kinds != ["choice"]):
                raise self.err(key, "a distribution is a constant, {uniform = [lo, hi]} or {choice = [...], weights = [...]}")
            if kinds[0] == "uniform":
                u = v["uniform"]
                if options:
                    raise self.err(key, f"takes a constant or a choice of {', '.join(map(str, options))}, not uniform")
                if not (isinstance(u, list) and len(u) == 2):
                    raise self.err(key, "uniform needs [lo, hi]")
                lo, hi = check_value(u[0]), check_value(u[1])
                if hi < lo:
                    raise self.err(key, f"uniform [lo, hi] needs lo <= hi, got [{lo:g}, {hi:g}]")
                return Dist("uniform", lo, hi)
            opts = v["choice"]
            if not (isinstance(opts, list) and opts):
                raise self.err(key, "choice needs a non-empty list")
            opts = tuple(check_value(x) for x in opts)
            w = v.get("weights", [1.0] * len(opts))
            if (
                not (isinstance(w, list) and len(w) == len(opts))
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0 for x in w)
                or not any(x > 0 for x in w)
            ):
                raise self.err(key, f"weights must be {len(opts)} non-negative numbers with a positive sum")
            wa = np.asarray(w, dtype=float)
            if not math.isfinite(sum(float(x) for x in w)):  # huge weights (1e308) overflow the sum: scale first
                wa = wa / wa.max()
            c = np.cumsum(wa) / float(wa.sum())
            return Dist("choice", options=opts, cumulative=tuple(float(x) for x in c))
        return Dist("constant", value=check_value(v))


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign file (see the module docstring for the schema).

    Attributes
    ----------
    name, description : str
    source : str
        The file.
    runs : int
    seed : int
    base : str
        Base scenario (name or file).
    duration_s : float
        Duration of every run, s.
    controllers : tuple of str
        Controller keys.
    reference : str
        Reference controller of the paired differences.
    best : (b, w_c in rad/s) or None
        Gains of ``adrc-best``.
    policy : str or None
        Policy of ``ddpg-adrc`` (None: the shipped one).
    confidence : float
        Confidence level of the intervals.
    bootstrap : int
        Bootstrap resamples.
    dists : dict
        ``{section.key: Dist}`` in the sampling order.
    fingerprint : str
        SHA-256 of the file's content without ``runs`` (resume checks it).
    """

    name: str
    description: str
    source: str
    runs: int
    seed: int
    base: str
    duration_s: float
    controllers: tuple[str, ...]
    reference: str
    best: tuple[float, float] | None
    policy: str | None
    confidence: float
    bootstrap: int
    dists: dict = field(repr=False)
    fingerprint: str = ""

    def choices(self) -> dict[str, ControllerChoice]:
        """Controller key -> choice."""
        return {k: parse_controller(k, self.best) for k in self.controllers}


#: (section, key, default, numeric range or None, options) in sampling order.
_PARAMS: tuple[tuple[str, str, Any, tuple[float, float] | None, tuple], ...] = (
    ("payload", "mass_scale", 1.0, (0.2, 2.2), ()),
    ("payload", "inertia_scale", 1.0, (0.2, 5.0), ()),
    ("payload", "cg_offset_m", 0.0, (-0.2, 0.2), ()),
    ("gust", "torque_nm", 0.0, (0.0, 5.0), ()),
    ("gust", "sign", 1.0, (-1.0, 1.0), ()),
    ("gust", "axis", "pitch", None, AXES),
    ("gust", "shape", "step", None, ("step", "one-minus-cosine")),
    ("gust", "start_s", 1.0, (0.0, 3600.0), ()),
    ("gust", "length_s", 0.5, (1e-3, 3600.0), ()),
    ("wind", "speed_m_s", 0.0, (0.0, 40.0), ()),
    ("wind", "from_deg", 0.0, (-360.0, 360.0), ()),
    ("wind", "turbulence", "none", None, ("none", "light", "moderate", "severe")),
    ("command", "axis", "pitch", None, AXES),
    ("command", "kind", "steps", None, ("steps", "sweep")),
    ("command", "step_deg", 10.0, (-90.0, 90.0), ()),
    ("command", "second_step_deg", 8.0, (-90.0, 90.0), ()),
    ("command", "second_step_s", 2.0, (0.0, 3600.0), ()),
    ("command", "sweep_amplitude_deg", 10.0, (1e-3, 45.0), ()),
    ("command", "sweep_f0_hz", 0.1, (0.0, 100.0), ()),
    ("command", "sweep_f1_hz", 1.0, (0.0, 100.0), ()),
)
_TOP = ("name", "description", "runs", "seed", "base", "duration_s", "controllers", "reference", "policy",
        "confidence", "bootstrap", "adrc_best", "payload", "gust", "wind", "command")  # fmt: skip


def load_campaign(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign file.

    Raises
    ------
    CampaignError
        Unreadable, not TOML, unknown key, bad type or value (the message names file and key).
    """
    p = Path(path)
    src = str(p)
    try:
        raw = read_regular(p, MAX_SPEC_BYTES)
    except FileRefusedError as exc:
        raise CampaignError(f"{src}: not a campaign file: {exc}") from None
    except OSError as exc:
        raise CampaignError(f"{src}: cannot read campaign file: {exc.strerror or exc}") from None
    if len(raw) > MAX_SPEC_BYTES:
        raise CampaignError(f"{src}: larger than {MAX_SPEC_BYTES} bytes: not a campaign file")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{src}: not UTF-8 text (offset {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{src}: invalid TOML: {exc}") from None
    except RecursionError:
        raise CampaignError(f"{src}: invalid TOML: nested too deeply") from None
    return campaign_from_dict(data, src)


def campaign_from_dict(data: dict, src: str = "<memory>") -> CampaignSpec:
    """Validate a parsed campaign document (see :func:`load_campaign`)."""
    top = _Spec(data, "", src, _TOP)
    name = top.get("name", str, check=lambda v: 0 < len(v) <= 40 and v.replace("-", "").replace("_", "").isalnum(),
                   msg="must be 1..40 letters, digits, '-' or '_'")  # fmt: skip
    runs = top.get("runs", int, check=lambda v: 1 <= v <= MAX_RUNS, msg=f"must be in 1..{MAX_RUNS}")
    seed = top.get("seed", int, 0, lambda v: 0 <= v < 2**63, "must be in 0..2^63-1")
    base = top.get("base", str, "paper-step")
    try:
        resolve_scenario_path(base)
    except ScenarioError as exc:
        raise top.err("base", str(exc)) from None
    duration = top.get("duration_s", float, 5.0, lambda v: 0.0 < v <= 600.0, "must be in (0, 600] s")
    ctrls = top.get("controllers", list, check=lambda v: 0 < len(v) <= 50, msg="needs 1..50 controller keys")
    if not all(isinstance(c, str) for c in ctrls) or len(set(ctrls)) != len(ctrls):
        raise top.err("controllers", "must be distinct strings")
    reference = top.get("reference", str, ctrls[0], lambda v: v in ctrls, "must be one of controllers")
    best = None
    if "adrc_best" in data:
        bs = _Spec(data["adrc_best"], "adrc_best", src, ("b", "wc"))
        best = (bs.get("b", float, check=lambda v: 0.1 <= v <= 1000, msg="must be in 0.1..1000"),
                bs.get("wc", float, check=lambda v: 0.5 <= v <= 200, msg="must be in 0.5..200 rad/s"))  # fmt: skip
    for c in ctrls:
        try:
            parse_controller(c, best)
        except UsageError as exc:
            hint = " (give [adrc_best] b and wc)" if c == BEST_KEY else ""
            raise top.err("controllers", f"{exc}{hint}") from None
    sections = {s: _Spec(data.get(s, {}), s, src, tuple(k for sec, k, *_ in _PARAMS if sec == s))
                for s in ("payload", "gust", "wind", "command")}  # fmt: skip
    dists = {f"{s}.{k}": sections[s].dist(k, d, r, o) for s, k, d, r, o in _PARAMS}
    sign = dists["gust.sign"]
    if sign.kind == "uniform" or not all(x in (-1.0, 1.0) for x in sign.values()):
        raise sections["gust"].err("sign", "must be 1, -1 or a choice of them")
    body = {k: v for k, v in data.items() if k != "runs"}
    fp = hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()
    return CampaignSpec(
        name=name,
        description=top.get("description", str, ""),
        source=src,
        runs=runs,
        seed=seed,
        base=base,
        duration_s=duration,
        controllers=tuple(ctrls),
        reference=reference,
        best=best,
        policy=top.get("policy", str, None),
        confidence=top.get("confidence", float, 0.95, lambda v: 0.5 <= v < 1.0, "must be in [0.5, 1)"),
        bootstrap=top.get("bootstrap", int, 2000, lambda v: 100 <= v <= 100_000, "must be in 100..100000"),
        dists=dists,
        fingerprint=fp,
    )


# --------------------------------------------------------------------------- runs
def sample_run(spec: CampaignSpec, run: int) -> dict:
    """The sampled parameters of run ``run`` (file units: deg, m, N m, s, m/s), and its seed."""
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(run,)))
    out: dict[str, Any] = {"run": run, "seed": int(rng.integers(0, 2**31))}
    for key, d in spec.dists.items():
        if key == "payload.cg_offset_m":
            out[key] = [float(d.sample(rng)) for _ in range(3)]
        else:
            out[key] = d.sample(rng)
    return out


def _base_tables(spec: CampaignSpec) -> tuple[dict, dict]:
    """The base scenario file's [sim] and [controller] tables (raw, file units)."""
    path = resolve_scenario_path(spec.base)
    load_scenario(path)  # validate once
    with path.open("rb") as fh:
        raw = tomllib.load(fh)
    return dict(raw.get("sim", {})), dict(raw.get("controller", {}))


def run_document(spec: CampaignSpec, params: dict, choice: ControllerChoice, base: tuple[dict, dict]) -> dict:
    """The scenario document of one run and one controller (what ``--export-run`` writes)."""
    sim, ctrl = base
    k = params["run"]
    doc: dict[str, Any] = {
        "name": f"{spec.name}-run{k:04d}-{choice.key}"[:64],
        "description": f"campaign {spec.name} run {k} ({spec.source}), controller {choice.key}",
        "duration_s": spec.duration_s,
        "seed": params["seed"],
        "sim": sim,
        "payload": {
            "mass_scale": params["payload.mass_scale"],
            "inertia_scale": params["payload.inertia_scale"],
            "cg_offset_m": list(params["payload.cg_offset_m"]),
        },
        "wind": {
            "speed_m_s": params["wind.speed_m_s"],
            "from_deg": params["wind.from_deg"],
            "turbulence": params["wind.turbulence"],
        },
    }
    mag = params["gust.torque_nm"] * params["gust.sign"]
    if mag != 0.0:
        torque = [0.0, 0.0, 0.0]
        torque[AXES.index(params["gust.axis"])] = mag
        start = params["gust.start_s"]
        doc["disturbance"] = [
            {"start_s": start, "end_s": start + params["gust.length_s"], "shape": params["gust.shape"], "torque_nm": torque}
        ]
    axis = params["command.axis"]
    if params["command.kind"] == "steps":
        prof: dict[str, Any] = {
            "axis": axis,
            "kind": "steps",
            "steps": [[0.0, params["command.step_deg"]], [params["command.second_step_s"], params["command.second_step_deg"]]],
        }
    else:
        prof = {
            "axis": axis,
            "kind": "sweep",
            "start_s": 0.0,
            "duration_s": spec.duration_s,
            "f0_hz": params["command.sweep_f0_hz"],
            "f1_hz": params["command.sweep_f1_hz"],
            "amplitude_deg": params["command.sweep_amplitude_deg"],
        }
    doc["command"] = [prof if a == axis else {"axis": a, "kind": "steps", "steps": [[0.0, 0.0]]} for a in AXES]
    table = choice.controller_table(ctrl)
    if choice.name == "ddpg-adrc" and spec.policy is not None:
        table["policy"] = spec.policy
    doc["controller"] = table
    return doc


def csv_params(params: dict) -> dict:
    """The sampled parameters as runs.csv columns (unused ones left blank)."""
    steps = params["command.kind"] == "steps"
    gust = params["gust.torque_nm"] != 0.0
    cg = params["payload.cg_offset_m"]
    return {
        "run": params["run"],
        "seed": params["seed"],
        "k_m": params["payload.mass_scale"],
        "k_J": params["payload.inertia_scale"],
        "cg_x_m": cg[0],
        "cg_y_m": cg[1],
        "cg_z_m": cg[2],
        "gust_axis": params["gust.axis"] if gust else "",
        "gust_torque_nm": params["gust.torque_nm"] * params["gust.sign"],
        "gust_shape": params["gust.shape"] if gust else "",
        "gust_start_s": params["gust.start_s"] if gust else "",
        "gust_length_s": params["gust.length_s"] if gust else "",
        "wind_speed_m_s": params["wind.speed_m_s"],
        "wind_from_deg": params["wind.from_deg"],
        "turbulence": params["wind.turbulence"],
        "command_axis": params["command.axis"],
        "command_kind": params["command.kind"],
        "step_deg": params["command.step_deg"] if steps else "",
        "second_step_s": params["command.second_step_s"] if steps else "",
        "second_step_deg": params["command.second_step_deg"] if steps else "",
        "sweep_amplitude_deg": "" if steps else params["command.sweep_amplitude_deg"],
        "sweep_f0_hz": "" if steps else params["command.sweep_f0_hz"],
        "sweep_f1_hz": "" if steps else params["command.sweep_f1_hz"],
    }


RESULT_COLUMNS = ("controller", "itae", "itse", "iae", "itae_si", "itse_si", "iae_si", "reward", "diverged", "steps", "reason")
PARAM_COLUMNS = tuple(csv_params(sample_run(campaign_from_dict({"name": "x", "runs": 1, "controllers": ["pid"]}), 0)))
CSV_COLUMNS = PARAM_COLUMNS + RESULT_COLUMNS


def _row(params: dict, o: FlightOutcome) -> dict:
    row = csv_params(params)
    row.update(
        controller=o.key,
        **{m: o.paper[m] for m in METRICS},
        **{f"{m}_si": o.si[m] for m in METRICS},
        reward=o.reward,
        diverged=o.diverged,
        steps=o.steps,
        reason=o.reason,
    )
    return row


@dataclass
class CampaignResult:
    """Rows (one per run and controller, sorted) and where they were written."""

    spec: CampaignSpec
    rows: list[dict]
    out_dir: Path
    flown: int
    resumed: int


def _task(spec: CampaignSpec, params: dict, choice: ControllerChoice, base: tuple[dict, dict]) -> FlightTask:
    doc = run_document(spec, params, choice, base)
    sc = scenario_from_dict(doc, f"{spec.source}#run{params['run']}/{choice.key}")
    return FlightTask(f"{params['run']}:{choice.key}", choice.key, sc, None)


def _load_done(out_dir: Path, spec: CampaignSpec) -> dict[tuple[int, str], dict]:
    state = out_dir / STATE_FILE
    rows_p = out_dir / ROWS_FILE
    if not state.is_file():
        if rows_p.exists():
            raise UsageError(f"{out_dir}: {ROWS_FILE} without {STATE_FILE}: not a campaign folder, use another --out")
        return {}
    try:
        st = json.loads(state.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"{state}: unreadable ({exc}); use another --out") from None
    if st.get("fingerprint") != spec.fingerprint:
        raise UsageError(f"{out_dir} holds another campaign ({st.get('source')}, different content): use another --out")
    done = {}
    if rows_p.is_file():
        for line in rows_p.read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
                done[(int(r["run"]), str(r["controller"]))] = r
            except (ValueError, KeyError, TypeError):
                log.warning("%s: ignoring a broken line (interrupted write)", rows_p)
    return done


def run_campaign(
    spec: CampaignSpec,
    out_dir: Path,
    executor: LocalExecutor | RayExecutor | None = None,
    runs: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> CampaignResult:
    """Fly every (run, controller) not already in ``out_dir`` and write runs.csv.

    Parameters
    ----------
    spec : CampaignSpec
    out_dir : Path
        Campaign folder (created; a folder of the same campaign is resumed).
    executor : executor, optional
        Default: this process.
    runs : int, optional
        Override the file's number of runs.
    progress : callable(done, total), optional
        Called with the (run, controller) pairs finished so far, resumed ones included.
    """
    executor = executor or LocalExecutor(1)
    n = spec.runs if runs is None else int(runs)
    if not 1 <= n <= MAX_RUNS:
        raise UsageError(f"--runs must be in 1..{MAX_RUNS}, got {n}")
    out_dir.mkdir(parents=True, exist_ok=True)
    done = _load_done(out_dir, spec)
    write_text(
        out_dir / STATE_FILE,
        json.dumps({"name": spec.name, "source": spec.source, "fingerprint": spec.fingerprint}, indent=2) + "\n",
    )
    base = _base_tables(spec)
    choices = spec.choices()
    total = n * len(spec.controllers)
    resumed = sum(1 for k in range(n) for c in spec.controllers if (k, c) in done)
    if resumed:
        log.info("%s: resuming, %d of %d flights already done", out_dir, resumed, total)
    flying: dict[str, dict] = {}  # task id -> the run's parameters, for the tasks handed out only

    def tasks():
        """The flights still to fly, built one at a time as the executor asks for them."""
        for k in range(n):
            if all((k, c) in done for c in spec.controllers):
                continue
            p = sample_run(spec, k)
            for c in spec.controllers:
                if (k, c) not in done:
                    task = _task(spec, p, choices[c], base)
                    flying[task.task_id] = p
                    yield task

    count = [resumed]
    if progress is not None:
        progress(count[0], total)
    flown = 0
    with _open_rows(out_dir / ROWS_FILE) as fh:
        for _, o in executor.imap(fly, tasks()):
            p = flying.pop(o.task_id)
            row = _row(p, o)
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done[(int(p["run"]), o.key)] = row
            flown += 1
            count[0] += 1
            if progress is not None:
                progress(count[0], total)
    rows = [done[(k, c)] for k in range(n) for c in spec.controllers]
    write_runs_csv(rows, out_dir / RUNS_CSV)
    return CampaignResult(spec, rows, out_dir, flown, resumed)


def _open_rows(path: Path):
    """The rows file, opened to append; a symbolic link planted at its name is refused (ELOOP)."""
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    return os.fdopen(fd, "a", encoding="utf-8")


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_runs_csv(rows: list[dict], path: Path) -> None:
    """runs.csv: :data:`CSV_COLUMNS`, floats as exact reprs, booleans true/false."""
    with atomic_writer(path, newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for r in rows:
            w.writerow([_cell(r[c]) for c in CSV_COLUMNS])


# --------------------------------------------------------------------------- export
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"non-finite value {v!r}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(doc: dict, header: str = "") -> str:
    """A scenario document as TOML text (floats written exactly, so it reads back identically)."""
    lines = [f"# {x}" for x in header.splitlines()]
    tables = []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v, False))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v, True))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v, is_array in tables:
        for t in v if is_array else [v]:
            lines += ["", f"[[{k}]]" if is_array else f"[{k}]"]
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in t.items()]
    return "\n".join(lines) + "\n"


def export_run(spec: CampaignSpec, run: int, out_dir: Path) -> list[Path]:
    """Write run ``run`` as one scenario file per controller: ``out_dir/run-K/<key>.toml``."""
    if not 0 <= run < MAX_RUNS:
        raise UsageError(f"--export-run must be in 0..{MAX_RUNS - 1}, got {run}")
    base = _base_tables(spec)
    params = sample_run(spec, run)
    d = out_dir / f"run-{run:04d}"
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, choice in spec.choices().items():
        doc = run_document(spec, params, choice, base)
        scenario_from_dict(doc, "export")  # what is written is a valid scenario
        p = d / f"{key}.toml"
        name = doc["controller"]["name"]
        header = (
            f"Run {run} of campaign {spec.name} ({spec.source}), controller {key}.\n"
            f"Fly it alone: sitl-bridge run {p} --controller {name}"
        )
        write_text(p, to_toml(doc, header))
        paths.append(p)
    return paths
