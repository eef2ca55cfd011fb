"""The best constant ADRC: a grid search over (b, w_c) inside the policy's action bounds.

So that every reader sees what gain scheduling adds over a *good* constant tuning, not only
over the paper's w_c = 22.2: ``adrc-best`` is the constant (b, w_c) (roll and pitch; yaw
keeps its gains) that minimises the objective over the tuning scenarios, searched on a grid
spanning the DDPG policy's action bounds (``action_low``/``action_high`` of its actor:
b in [12, 20] (rad/s^2)/N, w_c in [20, 45] rad/s for the shipped policy), then on a finer
3 x 3 grid (half the spacing) around the best coarse point.

Objective: the mean over scenarios and over ITAE, ITSE and IAE (paper convention) of
log(metric), i.e. the log of the geometric mean; a diverged run scores +inf. Ranking by it
does not depend on any reference, and ``exp(score - score_ref)`` is the geometric-mean
ratio to a reference controller (reported against ``adrc-b12``). Ties go to the smaller b,
then the smaller w_c. The search is in-sample: tuned on the very scenarios it is compared
on, so it is the best a constant tuning can do there (an upper bound for constant gains).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sitl_bridge.evaluation.flight import METRICS, FlightOutcome


@dataclass(frozen=True)
class GridSpec:
    """A grid of (b, w_c): ``n_b`` x ``n_wc`` points spanning the bounds, optional refinement.

    Attributes
    ----------
    b_bounds : (float, float)
        (rad/s^2)/N.
    wc_bounds_rad_s : (float, float)
        rad/s.
    n_b, n_wc : int
        Points per axis of the coarse grid (>= 1; 1 takes the middle).
    refine : bool
        Add a 3 x 3 grid of half the spacing around the best coarse point.
    """

    b_bounds: tuple[float, float]
    wc_bounds_rad_s: tuple[float, float]
    n_b: int = 5
    n_wc: int = 6
    refine: bool = True

    def _axis(self, lo: float, hi: float, n: int) -> list[float]:
        if n == 1:
            return [round(0.5 * (lo + hi), 6)]
        return [round(float(v), 6) for v in np.linspace(lo, hi, n)]

    def coarse(self) -> list[tuple[float, float]]:
        """The coarse grid points (b, w_c), b-major."""
        bs = self._axis(*self.b_bounds, self.n_b)
        ws = self._axis(*self.wc_bounds_rad_s, self.n_wc)
        return [(b, w) for b in bs for w in ws]

    def fine(self, centre: tuple[float, float]) -> list[tuple[float, float]]:
        """The refinement points around ``centre`` inside the bounds (centre excluded)."""
        if not self.refine:
            return []
        db = 0.5 * (self.b_bounds[1] - self.b_bounds[0]) / max(1, self.n_b - 1)
        dw = 0.5 * (self.wc_bounds_rad_s[1] - self.wc_bounds_rad_s[0]) / max(1, self.n_wc - 1)
        pts = []
        for i in (-1, 0, 1):
            for j in (-1, 0, 1):
                b = round(centre[0] + i * db, 6)
                w = round(centre[1] + j * dw, 6)
                if (i, j) == (0, 0) or db == 0 and i or dw == 0 and j:
                    continue
                if self.b_bounds[0] <= b <= self.b_bounds[1] and self.wc_bounds_rad_s[0] <= w <= self.wc_bounds_rad_s[1]:
                    pts.append((b, w))
        return pts


def score(outcomes: Sequence[FlightOutcome]) -> float:
    """Mean of log(metric) over the outcomes (scenarios) and ITAE/ITSE/IAE; +inf if any diverged."""
    logs = []
    for o in outcomes:
        if o.diverged:
            return math.inf
        for m in METRICS:
            v = o.paper[m]
            if not (v > 0 and math.isfinite(v)):
                return math.inf
            logs.append(math.log(v))
    return float(np.mean(logs)) if logs else math.inf


def best_point(scores: dict[tuple[float, float], float]) -> tuple[float, float]:
    """The point of lowest score (ties: smaller b, then smaller w_c)."""
    return min(scores, key=lambda p: (scores[p], p[0], p[1]))
