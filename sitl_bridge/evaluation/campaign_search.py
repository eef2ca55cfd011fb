"""The best constant ADRC on a campaign's distribution (issue 11), not only on the paper suite.

:mod:`.search` tunes ``adrc-best`` in-sample on paper-step/gust/sweep. A gain policy trained
on the campaign distribution must be compared with the best constant tuned on that same
distribution: :func:`search_on_campaign` flies the first ``runs`` runs of a *validation*
campaign (its own seed, never the test campaign) for every point of a
:class:`~.search.GridSpec` over the policy's action bounds and ranks the points by
:func:`campaign_score`.

Objective (:func:`campaign_score`): the mean over runs of the mean of log(ITAE), log(ITSE),
log(IAE) (paper convention, summed over the three axes as in runs.csv), i.e. the log of the
geometric mean, which tracks the medians the comparison is judged on and is not dominated by
the few runs with large yaw errors; a point with any diverged run scores +inf.
Roll and pitch take the point's (b, w_c); yaw keeps the base scenario's gains.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from sitl_bridge.evaluation.campaign import CampaignSpec, base_tables, flight_task, sample_run
from sitl_bridge.evaluation.controllers import ControllerChoice, adrc_key
from sitl_bridge.evaluation.flight import METRICS, FlightOutcome, fly
from sitl_bridge.evaluation.search import GridSpec, best_point


def campaign_score(outcomes: Sequence[FlightOutcome]) -> float:
    """Mean over runs of the mean log(ITAE, ITSE, IAE); +inf if any run diverged."""
    logs = []
    for o in outcomes:
        if o.diverged:
            return math.inf
        vals = [o.paper[m] for m in METRICS]
        if not all(v > 0 and math.isfinite(v) for v in vals):
            return math.inf
        logs.append(float(np.mean(np.log(vals))))
    return float(np.mean(logs)) if logs else math.inf


def campaign_tasks(spec: CampaignSpec, choice: ControllerChoice, runs: int, first: int = 0) -> list:
    """The flight tasks of runs ``first .. first + runs - 1`` of ``spec`` for one controller."""
    base = base_tables(spec)
    return [flight_task(spec, sample_run(spec, k), choice, base) for k in range(first, first + runs)]


def fly_points(
    spec: CampaignSpec,
    points: Sequence[tuple[float, float]],
    runs: int,
    executor,
    progress: Callable[[int, int], None] | None = None,
) -> dict[tuple[float, float], list[FlightOutcome]]:
    """Outcomes of the first ``runs`` runs for each constant (b, w_c)."""
    tasks, owner = [], []
    for p in points:
        choice = ControllerChoice(adrc_key(p[0], p[1]), "adrc", float(p[0]), float(p[1]))
        for t in campaign_tasks(spec, choice, runs):
            tasks.append(dataclasses.replace(t, task_id=f"{len(tasks)}"))
            owner.append(p)
    out: dict[tuple[float, float], list] = {p: [None] * runs for p in points}
    seen: dict[tuple[float, float], int] = {p: 0 for p in points}
    done = 0
    for i, o in executor.imap(fly, tasks):
        p = owner[i]
        out[p][i - points.index(p) * runs] = o
        seen[p] += 1
        done += 1
        if progress is not None:
            progress(done, len(tasks))
    return out


def search_on_campaign(
    spec: CampaignSpec,
    grid: GridSpec,
    runs: int,
    executor,
    progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Grid search of the constant (b, w_c) on the first ``runs`` runs of a validation campaign.

    Returns
    -------
    dict
        ``best`` (b, w_c), ``score`` of the best, ``points``: list of
        ``{"b", "wc", "score", "diverged", "median_itae", "median_itse", "median_iae"}``.
    """
    coarse = grid.coarse()
    res = fly_points(spec, coarse, runs, executor, progress)
    scores = {p: campaign_score(v) for p, v in res.items()}
    best = best_point(scores)
    fine = [p for p in grid.fine(best) if p not in res]
    if fine:
        more = fly_points(spec, fine, runs, executor, progress)
        res.update(more)
        scores.update({p: campaign_score(v) for p, v in more.items()})
        best = best_point(scores)
    pts = []
    for p, v in res.items():
        ok = [o for o in v if not o.diverged]
        pts.append(
            {
                "b": p[0],
                "wc": p[1],
                "score": scores[p],
                "diverged": len(v) - len(ok),
                **{f"median_{m}": float(np.median([o.paper[m] for o in ok])) if ok else math.nan for m in METRICS},
            }
        )
    pts.sort(key=lambda d: (d["score"], d["b"], d["wc"]))
    return {"best": best, "score": scores[best], "runs": runs, "campaign": spec.name, "seed": spec.seed, "points": pts}


def median_change(a: Sequence[float], b: Sequence[float], confidence: float = 0.95, n_boot: int = 2000, seed: int = 0) -> dict:
    """Relative change of the median of ``a`` against the median of ``b`` (paired runs), with a
    paired percentile-bootstrap interval (runs resampled together), and the median per-run ratio.

    Returns ``{"median_a", "median_b", "change", "ci_low", "ci_high", "median_ratio",
    "ratio_ci_low", "ratio_ci_high", "better_fraction"}``; ``change = median(a)/median(b) - 1``
    (negative: ``a`` smaller, i.e. better for an error metric).
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    ch = np.median(x[idx], axis=1) / np.median(y[idx], axis=1) - 1.0
    r = x / y
    rr = np.median(r[idx], axis=1)
    q = 0.5 * (1.0 - confidence)
    return {
        "median_a": float(np.median(x)),
        "median_b": float(np.median(y)),
        "change": float(np.median(x) / np.median(y) - 1.0),
        "ci_low": float(np.quantile(ch, q)),
        "ci_high": float(np.quantile(ch, 1.0 - q)),
        "median_ratio": float(np.median(r)),
        "ratio_ci_low": float(np.quantile(rr, q)),
        "ratio_ci_high": float(np.quantile(rr, 1.0 - q)),
        "better_fraction": float(np.mean(x < y)),
    }
