"""Monte Carlo campaigns: one scenario per run and controller, flown, resumable, exported.

The campaign file and its distributions are :mod:`.campaign_spec` (:func:`load_campaign`,
:class:`CampaignSpec`, :func:`sample_run`; importable from here too).

Each run is a scenario *document* (the dict a scenario file parses to), validated by
:func:`sitl_bridge.config.scenario_from_dict`; one per controller with that controller's
[controller] table. ``--export-run K`` writes exactly those documents as TOML files, so a
file flown alone builds the very Scenario the campaign flew and gives the same metrics.

Metrics of a run (runs.csv): paper convention (sums over 1 kHz samples, rad) summed over
the three axes (every axis is commanded: the profile on one, a 0 deg hold on the others);
SI integrals likewise; reward eqs. 9-11; ``diverged``; effort and smoothness (``du_dt_rms``:
RMS du/dt of roll and pitch together, N/s; ``time_at_motor_limit``) and a sustained
oscillation on any axis (``oscillation``, its ``oscillation_deg`` and ``oscillation_hz``).

Resume: finished rows are appended to ``DIR/rows.jsonl`` as they come; a new start with the
same campaign (the file's content apart from ``runs``) skips them. ``DIR/runs.csv`` is
rewritten, sorted by run and controller, after every run of the campaign is done.
"""

from __future__ import annotations

import csv
import functools
import json
import logging
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl_bridge.config import load_scenario, resolve_scenario_path, scenario_from_dict
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.campaign_spec import (
    AXES,
    MAX_RUNS,
    CampaignError,
    CampaignSpec,
    Dist,
    campaign_from_dict,
    load_campaign,
    sample_run,
)
from sitl_bridge.evaluation.controllers import ControllerChoice
from sitl_bridge.evaluation.executors import LocalExecutor, RayExecutor
from sitl_bridge.evaluation.flight import METRICS, FlightOutcome, FlightTask, fly
from sitl_bridge.fileio import atomic_writer, write_text
from sitl_bridge.paths import scenarios_dir
from sitl_bridge.schema import read_toml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "CSV_COLUMNS", "MAX_RUNS", "ROWS_FILE", "RUNS_CSV", "STATE_FILE", "CampaignError", "CampaignResult", "CampaignSpec", "Dist",
    "base_tables", "campaign_from_dict", "csv_params", "export_run", "flight_task", "load_campaign", "run_campaign",
    "run_document", "sample_run", "to_toml", "write_runs_csv",
]  # fmt: skip

log = logging.getLogger(__name__)

ROWS_FILE = "rows.jsonl"
RUNS_CSV = "runs.csv"
STATE_FILE = "campaign.json"


# --------------------------------------------------------------------------- runs
def base_tables(spec: CampaignSpec) -> tuple[dict, dict]:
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
        **({"twin": spec.twin} if spec.twin else {}),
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
    realism = _realism_table(params, sim)
    if realism:
        doc["realism"] = realism
    table = choice.controller_table(ctrl)
    if choice.name == "ddpg-adrc" and spec.policy is not None:
        table["policy"] = spec.policy
    doc["controller"] = table
    return doc


@functools.cache
def _preset_noise() -> tuple[dict, dict]:
    """What a campaign's noise = "on" means: the ``[realism.imu]`` and ``[realism.estimator]``
    tables of the realistic preset (``scenarios/presets/realistic.toml``), read once."""
    path = scenarios_dir() / "presets" / "realistic.toml"
    doc = read_toml(path, str(path), CampaignError, "realism preset")
    realism = doc.get("realism", {})
    return dict(realism.get("imu", {})), dict(realism.get("estimator", {}))


def _realism_table(params: dict, sim: dict) -> dict:
    """The run's ``[realism]`` table from its sampled realism parameters ({} : the ideal vehicle)."""
    r: dict[str, Any] = {}
    tau_ms = params["realism.rotor_tau_up_ms"]
    if tau_ms > 0.0:
        r["actuators"] = {"tau_up_s": tau_ms * 1e-3, "tau_down_s": tau_ms * params["realism.rotor_down_ratio"] * 1e-3}
    delay = int(round(params["realism.delay_steps"]))
    if delay:
        r["delay_steps"] = delay
    if params["realism.noise"] == "on":
        imu, estimator = _preset_noise()
        r["imu"] = {**imu, "sample_rate_hz": int(sim.get("control_rate_hz", sim.get("physics_rate_hz", 1000)))}
        r["estimator"] = estimator
    event = params["realism.event"]
    if event == "rotor_loss":
        r["event"] = [{"t_s": params["realism.event_t_s"], "kind": "rotor_loss", "rotor": int(params["realism.rotor"]),
                       "fraction": params["realism.rotor_loss_fraction"]}]  # fmt: skip
    elif event == "wind":
        r["event"] = [{"t_s": params["realism.event_t_s"], "kind": "wind",
                       "vector": [params["realism.wind_front_m_s"], math.radians(params["wind.from_deg"]), 0.0]}]  # fmt: skip
    elif event == "payload":
        t_s, mass_kg = params["realism.event_t_s"], params["realism.payload_kg"]
        offset_m = list(params["realism.payload_offset_m"])
        if params["realism.payload_action"] == "pick_up":
            r["event"] = [{"t_s": t_s, "kind": "payload", "mass_kg": mass_kg, "offset_m": offset_m}]
        else:  # carried from the start, dropped at t_s
            r["event"] = [{"t_s": 0.0, "kind": "payload", "mass_kg": mass_kg, "offset_m": offset_m},
                          {"t_s": t_s, "kind": "payload", "mass_kg": 0.0, "offset_m": offset_m}]  # fmt: skip
    return r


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
        "rotor_tau_up_ms": params["realism.rotor_tau_up_ms"] or "",
        "rotor_tau_down_ms": params["realism.rotor_tau_up_ms"] * params["realism.rotor_down_ratio"] or "",
        "delay_steps": int(round(params["realism.delay_steps"])),
        "noise": params["realism.noise"],
        "event": params["realism.event"],
        "event_t_s": params["realism.event_t_s"] if params["realism.event"] != "none" else "",
        "event_value": _event_value(params),
    }


def _event_value(params: dict) -> float | str:
    """runs.csv's ``event_value``: the lost fraction, the wind front (m/s) or the payload change (kg, < 0 dropped)."""
    event = params["realism.event"]
    if event == "payload":
        return params["realism.payload_kg"] * (1.0 if params["realism.payload_action"] == "pick_up" else -1.0)
    key = {"rotor_loss": "rotor_loss_fraction", "wind": "wind_front_m_s"}.get(event)
    return params[f"realism.{key}"] if key else ""


RESULT_COLUMNS = ("controller", "itae", "itse", "iae", "itae_si", "itse_si", "iae_si", "reward", "diverged", "steps", "reason",
                  "du_dt_rms", "time_at_motor_limit", "oscillation", "oscillation_deg", "oscillation_hz")  # fmt: skip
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
        du_dt_rms=o.effort.get("du_dt_rms", math.nan),
        time_at_motor_limit=o.effort.get("time_at_motor_limit", math.nan),
        oscillation=bool(o.oscillation.get("detected", False)),
        oscillation_deg=o.oscillation.get("amplitude_deg", math.nan),
        oscillation_hz=o.oscillation.get("frequency_hz", math.nan),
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


def flight_task(spec: CampaignSpec, params: dict, choice: ControllerChoice, base: tuple[dict, dict]) -> FlightTask:
    """The flight of one run and one controller (its scenario validated, named after the run)."""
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
    base = base_tables(spec)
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
                    task = flight_task(spec, p, choices[c], base)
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
            w.writerow([_cell(r.get(c, "")) for c in CSV_COLUMNS])  # rows resumed from before a column existed: blank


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
    """A scenario document as TOML text (floats written exactly, so it reads back identically).

    Sub-tables and arrays of tables at any depth (``[realism.actuators]``, ``[[realism.event]]``).
    """
    lines = [f"# {x}" for x in header.splitlines()]
    _toml_table(doc, "", lines)
    return "\n".join(lines) + "\n"


def _toml_table(table: dict, prefix: str, lines: list[str]) -> None:
    """Append ``table``'s keys, then its sub-tables under ``prefix`` (dotted), to ``lines``."""
    tables = []
    for k, v in table.items():
        if isinstance(v, dict):
            tables.append((k, v, False))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v, True))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v, is_array in tables:
        name = f"{prefix}{k}"
        for t in v if is_array else [v]:
            lines += ["", f"[[{name}]]" if is_array else f"[{name}]"]
            _toml_table(t, name + ".", lines)


def export_run(spec: CampaignSpec, run: int, out_dir: Path) -> list[Path]:
    """Write run ``run`` as one scenario file per controller: ``out_dir/run-K/<key>.toml``."""
    if not 0 <= run < MAX_RUNS:
        raise UsageError(f"--export-run must be in 0..{MAX_RUNS - 1}, got {run}")
    base = base_tables(spec)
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
