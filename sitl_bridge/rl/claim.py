"""The shipped policy's claim against the best constant ADRC on a campaign (issue 11).

``campaign_claim`` flies the first ``runs`` runs of a campaign with the policy and with the
constant ADRC (``best`` = (b, w_c) on roll and pitch, yaw at the scenario's gains) and
reduces them to the figures the policy card states: per metric (ITAE, ITSE, IAE, paper
convention summed over the three axes as in runs.csv) the change of the median with a paired
bootstrap interval (:func:`sitl_bridge.evaluation.campaign_search.median_change`), the median
per-run ratio, and the divergence counts. ``beats`` applies the issue's bar: at least
``margin`` (5 %) lower median ITSE and ITAE, the interval of each change below zero, and no
more divergences than the constant.

The per-run figures are kept (``per_run``) so that a test can fly a slice again and compare.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from sitl_bridge.evaluation.campaign import load_campaign
from sitl_bridge.evaluation.campaign_search import campaign_tasks, median_change
from sitl_bridge.evaluation.controllers import ControllerChoice, adrc_key
from sitl_bridge.evaluation.executors import LocalExecutor
from sitl_bridge.evaluation.flight import METRICS, fly

MARGIN = 0.05
CLAIM_METRICS = ("itse", "itae")


def fly_pair(campaign: str | Path, policy: str | Path, best: tuple[float, float], runs: int, jobs: int = 1) -> dict:
    """Per-run figures ``{"policy": [...], "best": [...]}`` (each ``{"itae", "itse", "iae", "diverged"}``)."""
    spec = load_campaign(campaign)
    policy_choice = ControllerChoice("ddpg-adrc", "ddpg-adrc")
    pol = [dataclasses.replace(t, policy=str(policy)) for t in campaign_tasks(spec, policy_choice, runs)]
    cst = campaign_tasks(spec, ControllerChoice(adrc_key(*best), "adrc", float(best[0]), float(best[1])), runs)
    tasks = [dataclasses.replace(t, task_id=str(i)) for i, t in enumerate(pol + cst)]
    out: list = [None] * len(tasks)
    for i, o in LocalExecutor(jobs).imap(fly, tasks):
        out[i] = {**{m: o.paper[m] for m in METRICS}, "diverged": bool(o.diverged)}
    return {"policy": out[:runs], "best": out[runs:]}


def summarise_pair(per_run: dict, margin: float = MARGIN, seed: int = 0, n_boot: int = 2000) -> dict:
    """Median changes (policy against best) with CIs, divergences and the verdict ``beats``."""
    a, b = per_run["policy"], per_run["best"]
    pairs = [(x, y) for x, y in zip(a, b) if not x["diverged"] and not y["diverged"]]
    res: dict = {
        "runs": len(a),
        "pairs": len(pairs),
        "diverged_policy": sum(x["diverged"] for x in a),
        "diverged_best": sum(y["diverged"] for y in b),
    }
    for m in METRICS:
        res[m] = median_change([x[m] for x, _ in pairs], [y[m] for _, y in pairs], seed=seed, n_boot=n_boot) if pairs else None
    res["beats"] = bool(
        pairs
        and res["diverged_policy"] <= res["diverged_best"]
        and all(res[m]["change"] <= -margin and res[m]["ci_high"] < 0.0 for m in CLAIM_METRICS)
    )
    return res


def campaign_claim(
    campaign: str | Path, policy: str | Path, best: tuple[float, float], runs: int, jobs: int = 1, seed: int = 0
) -> dict:
    """:func:`fly_pair` then :func:`summarise_pair`; the per-run figures under ``per_run``."""
    per_run = fly_pair(campaign, policy, best, runs, jobs)
    return {"campaign": str(campaign), "best": list(best), **summarise_pair(per_run, seed=seed), "per_run": per_run}
