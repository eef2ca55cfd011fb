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

:func:`card_claim` is everything the policy card's ``campaign_claim`` states (the full
campaign, the slice the test re-flies, the paper scenarios against the same constant, the
verdicts), what ``sitl-bridge card`` writes; :func:`compare_claims` says where two differ.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from sitl_bridge.evaluation.campaign import load_campaign
from sitl_bridge.evaluation.campaign_search import campaign_tasks, median_change
from sitl_bridge.evaluation.controllers import ControllerChoice, adrc_key
from sitl_bridge.evaluation.executors import LocalExecutor
from sitl_bridge.evaluation.flight import METRICS, FlightTask, fly

MARGIN = 0.05
CLAIM_METRICS = ("itse", "itae")
PAPER_SCENARIOS = ("paper-step", "paper-gust", "paper-sweep")
#: Runs of the campaign the claim test re-flies (tests/rl/test_campaign_claim.py).
SLICE_RUNS = 6
#: Bootstrap resamples of the slice's summary (the claim test's; the full campaign takes 2000).
SLICE_BOOT = 500
BAR = (
    "beats = median ITSE and ITAE at least 5 % lower than the best constant, paired bootstrap CI (95 %, "
    "2000 resamples) of each change below zero, no more divergences; and lower ITAE, ITSE, IAE on "
    "paper-step, paper-gust, paper-sweep"
)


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


def paper_pair(policy: str | Path, best: tuple[float, float], scenarios=PAPER_SCENARIOS, jobs: int = 1) -> dict:
    """Paper-convention figures (summed over the commanded axes: pitch on the paper scenarios)
    of the policy and of the constant ``best`` on each scenario: ``{scenario: {"policy": {...},
    "best": {...}}}``."""
    from sitl_bridge.config import load_scenario

    policy_choice = ControllerChoice("ddpg-adrc", "ddpg-adrc")
    best_choice = ControllerChoice(adrc_key(*best), "adrc", float(best[0]), float(best[1]))
    tasks = []
    for name in scenarios:
        sc = load_scenario(name)
        tasks.append(FlightTask(f"{name}:policy", "ddpg-adrc", policy_choice.apply(sc), str(policy)))
        tasks.append(FlightTask(f"{name}:best", best_choice.key, best_choice.apply(sc), None))
    out: dict = {name: {} for name in scenarios}
    for i, o in LocalExecutor(jobs).imap(fly, tasks):
        name, who = tasks[i].task_id.rsplit(":", 1)
        out[name][who] = {m: o.paper[m] for m in METRICS}
    return {name: {"policy": out[name]["policy"], "best": out[name]["best"]} for name in scenarios}


def card_claim(
    campaign: str | Path,
    policy: str | Path,
    best: tuple[float, float],
    runs: int,
    slice_runs: int = SLICE_RUNS,
    jobs: int = 1,
    seed: int = 0,
    scenarios=PAPER_SCENARIOS,
) -> dict:
    """Every figure of the card's ``campaign_claim``: ``test`` (the first ``runs`` runs),
    ``slice`` (the first ``slice_runs`` of them with their per-run figures), ``paper``
    (:func:`paper_pair`), ``paper_beats`` and ``beats_best_constant``."""
    full = campaign_claim(campaign, policy, best, runs, jobs, seed)
    per_run = full.pop("per_run")
    k = min(slice_runs, runs)
    cut = {who: per_run[who][:k] for who in ("policy", "best")}
    paper = paper_pair(policy, best, scenarios, jobs)
    paper_beats = all(paper[s]["policy"][m] < paper[s]["best"][m] for s in paper for m in METRICS)
    test = {key: v for key, v in full.items() if key not in ("campaign", "best")}
    return {
        "campaign": str(campaign),
        "best": [float(best[0]), float(best[1])],
        "bar": BAR,
        "test": test,
        "slice": {"runs": k, "per_run": cut, **summarise_pair(cut, seed=seed, n_boot=SLICE_BOOT)},
        "paper": paper,
        "paper_beats": paper_beats,
        "beats_best_constant": bool(test["beats"] and paper_beats),
    }


def compare_claims(got: dict, want: dict, rel: float = 1e-6, abs_tol: float = 1e-9) -> list[str]:
    """Where two claims differ: one line per number (relative ``rel``, absolute ``abs_tol``) or
    value that differs, as ``path: got X, card Y``; keys only one side has are ignored (text
    such as the card's ``best_source``)."""
    out: list[str] = []

    def walk(a, b, path: str) -> None:
        if isinstance(a, dict) and isinstance(b, dict):
            for key in a.keys() & b.keys():
                walk(a[key], b[key], f"{path}.{key}" if path else str(key))
        elif isinstance(a, list) and isinstance(b, list):
            if len(a) != len(b):
                out.append(f"{path}: {len(a)} items, card {len(b)}")
            for i, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}[{i}]")
        elif isinstance(a, bool) or isinstance(b, bool) or not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
            if a != b and path not in ("campaign",):
                out.append(f"{path}: got {a!r}, card {b!r}")
        elif not math.isclose(float(a), float(b), rel_tol=rel, abs_tol=abs_tol):
            out.append(f"{path}: got {a!r}, card {b!r}")

    walk(got, want, "")
    return sorted(out)
