"""Aggregate statistics of a campaign: percentiles per controller, paired differences.

Pure numpy, deterministic (the bootstrap has its own seeded generator).

* :func:`summarise` -- per controller: runs, divergence count, percentiles and mean of each
  metric over the runs that did not diverge (a diverged run stops early, so its integrals
  are not comparable; it is counted instead).
* :func:`paired` -- per controller against a reference, over the runs where neither
  diverged: mean difference (controller - reference) with a percentile-bootstrap confidence
  interval, the median difference, and how often the controller was better; plus the runs
  where exactly one of the two diverged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

PERCENTILES = (5, 25, 50, 75, 95)
#: Metrics where larger is better (the rest: smaller is better).
HIGHER_IS_BETTER = ("reward",)


def _f(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def summarise(rows: Sequence[dict], controllers: Sequence[str], metrics: Sequence[str]) -> dict:
    """Per controller ``runs``, ``diverged`` and per metric ``mean`` and ``p5`` .. ``p95``.

    Parameters
    ----------
    rows : sequence of dict
        One per run and controller, with ``controller``, ``diverged`` (bool) and the metrics.
    """
    out = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        ok = [r for r in mine if not r["diverged"]]
        entry: dict = {"runs": len(mine), "diverged": len(mine) - len(ok)}
        for m in metrics:
            v = np.array([r[m] for r in ok], dtype=float)
            if v.size:
                entry[m] = {"mean": _f(v.mean()), **{f"p{p}": _f(np.percentile(v, p)) for p in PERCENTILES}}
            else:
                entry[m] = None
        out[c] = entry
    return out


def bootstrap_mean_ci(d: np.ndarray, confidence: float, n_boot: int, seed: int) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of the mean of ``d``."""
    if d.size == 0:
        return (math.nan, math.nan)
    if d.size == 1:
        return (float(d[0]), float(d[0]))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.size, size=(n_boot, d.size))
    means = d[idx].mean(axis=1)
    a = 0.5 * (1.0 - confidence)
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def paired(
    rows: Sequence[dict],
    controllers: Sequence[str],
    reference: str,
    metrics: Sequence[str],
    confidence: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> dict:
    """Paired differences of each controller against ``reference``, run by run.

    Returns
    -------
    dict
        ``{controller: {"pairs", "only_this_diverged", "only_reference_diverged",
        metric: {"mean_diff", "ci_low", "ci_high", "median_diff", "better_fraction"}}}``;
        differences are controller - reference in the metric's unit.
    """
    by = {(r["run"], r["controller"]): r for r in rows}
    runs = sorted({r["run"] for r in rows})
    out = {}
    for ci, c in enumerate(controllers):
        if c == reference:
            continue
        both = [(by[(k, c)], by[(k, reference)]) for k in runs if (k, c) in by and (k, reference) in by]
        ok = [(a, b) for a, b in both if not a["diverged"] and not b["diverged"]]
        entry: dict = {
            "pairs": len(ok),
            "only_this_diverged": sum(1 for a, b in both if a["diverged"] and not b["diverged"]),
            "only_reference_diverged": sum(1 for a, b in both if b["diverged"] and not a["diverged"]),
        }
        for mi, m in enumerate(metrics):
            d = np.array([a[m] - b[m] for a, b in ok], dtype=float)
            if not d.size:
                entry[m] = None
                continue
            lo, hi = bootstrap_mean_ci(d, confidence, n_boot, seed + 1000 * ci + mi)
            better = (d > 0) if m in HIGHER_IS_BETTER else (d < 0)
            entry[m] = {
                "mean_diff": _f(d.mean()),
                "ci_low": _f(lo),
                "ci_high": _f(hi),
                "median_diff": _f(float(np.median(d))),
                "better_fraction": float(better.mean()),
            }
        out[c] = entry
    return out
