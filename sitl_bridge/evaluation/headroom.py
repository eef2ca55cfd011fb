"""Headroom of gain scheduling (issue 18, item 1): what a scheduler could earn at most.

On a *validation* campaign (its own seed, never the test campaign) every point of a
:class:`~.search.GridSpec` of constant ADRC gains (b, w_c; roll and pitch, yaw keeps the base
scenario's) flies every run, and three choices of constant are compared on the same runs:

* the **best single constant**: the point of lowest :func:`~.campaign_search.campaign_score`
  over all runs (mean log of ITAE, ITSE, IAE; a point with a diverged run scores +inf);
* the **best constant per condition**: for each bin of a run condition (rotor lag, noise,
  event, delay, payload inertia), the point of lowest score over the runs of that bin; each
  run flies its bin's constant. A scheduler that knew only that condition could do this;
* the **oracle per run**: each run flies the grid point of lowest mean log(ITAE, ITSE, IAE)
  on that very run (its non-diverged points). No causal scheduler restricted to the grid's
  constants can beat it on a run; it bounds what picking a constant per flight can earn.

Each choice is summarised by its median ITAE and ITSE (paper convention, summed over the
three axes as in runs.csv) and its paired change against the best single constant with a
bootstrap interval (:func:`~.campaign_search.median_change`). A time-varying schedule within
a flight is not bounded by the per-run oracle, but in the ideal world it earned no more
(issue 18); this is the bound the card states.

Per-run outcomes are appended to a JSON-lines file as they finish, so an interrupted search
resumes where it stopped (same campaign file and grid).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sitl_bridge.evaluation.campaign import CampaignSpec, sample_run
from sitl_bridge.evaluation.campaign_search import campaign_score, campaign_tasks, median_change
from sitl_bridge.evaluation.controllers import ControllerChoice, adrc_key
from sitl_bridge.evaluation.flight import METRICS, FlightOutcome, fly
from sitl_bridge.evaluation.search import GridSpec, best_point

__all__ = ["CONDITIONS", "condition_of", "fly_grid", "headroom", "headroom_markdown"]

log = logging.getLogger(__name__)

Point = tuple[float, float]


def _lag_bin(p: dict) -> str:
    tau = p["realism.rotor_tau_up_ms"]
    return "5-15 ms" if tau < 15.0 else "15-25 ms" if tau < 25.0 else "25-40 ms"


def _delay_bin(p: dict) -> str:
    d = int(round(p["realism.delay_steps"]))
    return "0-2 steps" if d <= 2 else "3-5 steps" if d <= 5 else "6-8 steps"


def _inertia_bin(p: dict) -> str:
    k = p["payload.inertia_scale"]
    return "k_J < 1" if k < 1.0 else "k_J 1-1.3" if k < 1.3 else "k_J >= 1.3"


#: Run conditions the per-condition constants are chosen on: name -> (run parameters -> bin).
CONDITIONS: dict[str, Callable[[dict], str]] = {
    "rotor lag (up)": _lag_bin,
    "noise and estimator": lambda p: str(p["realism.noise"]),
    "event": lambda p: str(p["realism.event"]),
    "delay": _delay_bin,
    "payload inertia": _inertia_bin,
    "lag x noise": lambda p: f"{_lag_bin(p)}, noise {p['realism.noise']}",
}


def condition_of(spec: CampaignSpec, run: int) -> dict[str, str]:
    """The bin of run ``run`` for every condition of :data:`CONDITIONS`."""
    p = sample_run(spec, run)
    return {name: f(p) for name, f in CONDITIONS.items()}


def _row(run: int, point: Point, o: FlightOutcome) -> dict:
    return {"run": run, "b": point[0], "wc": point[1], **{m: o.paper[m] for m in METRICS},
            "diverged": bool(o.diverged), "reason": o.reason}  # fmt: skip


def _fly_missing(spec, points, runs, executor, done, rows_file, progress) -> None:
    tasks, owner = [], []
    for p in points:
        choice = ControllerChoice(adrc_key(p[0], p[1]), "adrc", float(p[0]), float(p[1]))
        for t in campaign_tasks(spec, choice, runs):
            k = int(t.task_id.split(":")[0])
            if (k, p) in done:
                continue
            tasks.append(dataclasses.replace(t, task_id=str(len(tasks))))
            owner.append((k, p))
    if not tasks:
        return
    fh = rows_file.open("a", encoding="utf-8") if rows_file is not None else None
    try:
        for n, (i, o) in enumerate(executor.imap(fly, tasks), start=1):
            k, p = owner[i]
            done[(k, p)] = _row(k, p, o)
            if fh is not None:
                fh.write(json.dumps(done[(k, p)]) + "\n")
                fh.flush()
            if progress is not None:
                progress(n, len(tasks))
    finally:
        if fh is not None:
            fh.close()


def _read_rows(rows_file: Path | None) -> dict[tuple[int, Point], dict]:
    done: dict[tuple[int, Point], dict] = {}
    if rows_file is None or not rows_file.is_file():
        return done
    for line in rows_file.read_text(encoding="utf-8").splitlines():
        try:
            r = json.loads(line)
            done[(int(r["run"]), (float(r["b"]), float(r["wc"])))] = r
        except (ValueError, KeyError, TypeError):
            log.warning("%s: ignoring a broken line", rows_file)
    return done


def fly_grid(
    spec: CampaignSpec,
    grid: GridSpec,
    runs: int,
    executor,
    rows_file: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[tuple[int, Point], dict]:
    """Fly the coarse grid, then its refinement around the best coarse point, on runs 0..runs-1.

    Returns ``{(run, (b, w_c)): row}`` with the row's paper-convention ``itae``, ``itse``,
    ``iae`` (summed over the axes) and ``diverged``; rows already in ``rows_file`` are kept.
    """
    done = _read_rows(rows_file)
    coarse = grid.coarse()
    _fly_missing(spec, coarse, runs, executor, done, rows_file, progress)
    scores = _scores(done, coarse, range(runs))
    fine = grid.fine(best_point(scores))
    _fly_missing(spec, fine, runs, executor, done, rows_file, progress)
    return done


class _Outcome:
    """The part of a :class:`FlightOutcome` :func:`campaign_score` reads."""

    __slots__ = ("diverged", "paper")

    def __init__(self, row: dict) -> None:
        self.paper = {m: row[m] for m in METRICS}
        self.diverged = row["diverged"]


def _scores(done: dict, points: Sequence[Point], runs) -> dict[Point, float]:
    runs = list(runs)
    return {p: campaign_score([_Outcome(done[(k, p)]) for k in runs]) for p in points if all((k, p) in done for k in runs)}


def _run_score(row: dict) -> float:
    vals = [row[m] for m in METRICS]
    if row["diverged"] or not all(v > 0 and math.isfinite(v) for v in vals):
        return math.inf
    return float(np.mean(np.log(vals)))


def _summary(name: str, picks: dict[int, Point], done: dict, base: dict[int, Point], confidence: float, n_boot: int) -> dict:
    runs = sorted(picks)
    rows = [done[(k, picks[k])] for k in runs]
    ref = [done[(k, base[k])] for k in runs]
    out = {"choice": name, "runs": len(runs), "diverged": sum(r["diverged"] for r in rows)}
    for m in ("itae", "itse"):
        ch = median_change([r[m] for r in rows], [r[m] for r in ref], confidence, n_boot)
        out[f"median_{m}"] = ch["median_a"]
        out[f"{m}_change"] = ch["change"]
        out[f"{m}_ci"] = [ch["ci_low"], ch["ci_high"]]
    return out


def headroom(
    spec: CampaignSpec,
    done: dict[tuple[int, Point], dict],
    runs: int,
    conditions: Sequence[str] = tuple(CONDITIONS),
    n_boot: int | None = None,
) -> dict:
    """The headroom table from the flown grid (see the module docstring).

    Returns
    -------
    dict
        ``best`` (b, w_c) and its score, ``points`` (every point flown on every run: score,
        median ITAE/ITSE, diverged runs), ``per_condition`` (condition -> bin -> constant and
        runs), ``rows`` of the table (best single, each per-condition choice, oracle) with
        median ITAE/ITSE and the paired change against the best single constant.
    """
    n_boot = spec.bootstrap if n_boot is None else n_boot
    run_ids = list(range(runs))
    points = sorted({p for (_, p) in done})
    scores = _scores(done, points, run_ids)
    points = [p for p in points if p in scores]
    best = best_point(scores)
    single = {k: best for k in run_ids}
    table = [_summary("best single constant", single, done, single, spec.confidence, n_boot)]
    bins = {k: condition_of(spec, k) for k in run_ids}
    per_condition: dict[str, dict] = {}
    for cond in conditions:
        groups: dict[str, list[int]] = {}
        for k in run_ids:
            groups.setdefault(bins[k][cond], []).append(k)
        picks, info = {}, {}
        for label, ks in sorted(groups.items()):
            sc = _scores(done, points, ks)
            p = best_point(sc)
            info[label] = {"b": p[0], "wc": p[1], "runs": len(ks), "score": sc[p]}
            picks.update({k: p for k in ks})
        per_condition[cond] = info
        table.append(_summary(f"best constant per {cond}", picks, done, single, spec.confidence, n_boot))
    oracle = {k: min(points, key=lambda p, k=k: (_run_score(done[(k, p)]), p[0], p[1])) for k in run_ids}
    table.append(_summary("oracle per run (best grid point of each run)", oracle, done, single, spec.confidence, n_boot))
    pts = []
    for p in points:
        rows = [done[(k, p)] for k in run_ids]
        ok = [r for r in rows if not r["diverged"]]
        pts.append({"b": p[0], "wc": p[1], "score": scores[p], "diverged": len(rows) - len(ok),
                    **{f"median_{m}": float(np.median([r[m] for r in ok])) if ok else math.nan for m in METRICS}})  # fmt: skip
    pts.sort(key=lambda d: (d["score"], d["b"], d["wc"]))
    picked = {}
    for p in oracle.values():
        picked[f"{p[0]:g}/{p[1]:g}"] = picked.get(f"{p[0]:g}/{p[1]:g}", 0) + 1
    return {
        "campaign": spec.name,
        "source": spec.source,
        "seed": spec.seed,
        "runs": runs,
        "grid_points": len(points),
        "best": list(best),
        "score": scores[best],
        "table": table,
        "per_condition": per_condition,
        "oracle_picks": dict(sorted(picked.items(), key=lambda kv: -kv[1])),
        "points": pts,
    }


def _change(row: dict, m: str) -> str:
    lo, hi = row[f"{m}_ci"]
    return f"{100 * row[f'{m}_change']:+.1f} % [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def headroom_markdown(h: dict) -> str:
    """The headroom table as markdown (card and README)."""
    b, wc = h["best"]
    lines = [
        f"Validation campaign `{h['campaign']}` (seed {h['seed']}), {h['runs']} runs, {h['grid_points']} constant "
        f"(b, w_c) grid points each. Paper convention, summed over the three axes; change = paired median "
        f"change against the best single constant (b {b:g}, w_c {wc:g} rad/s), 95 % bootstrap CI.",
        "",
        "| choice | median ITAE | change | median ITSE | change | diverged |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in h["table"]:
        lines.append(f"| {r['choice']} | {r['median_itae']:.4g} | {_change(r, 'itae')} | {r['median_itse']:.4g} | "
                     f"{_change(r, 'itse')} | {r['diverged']} |")  # fmt: skip
    lines += ["", "Best constant per condition (b / w_c rad/s, runs):", ""]
    for cond, bins in h["per_condition"].items():
        cells = ", ".join(f"{label}: {v['b']:g} / {v['wc']:g} ({v['runs']})" for label, v in bins.items())
        lines.append(f"- {cond}: {cells}")
    return "\n".join(lines) + "\n"
